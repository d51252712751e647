"""acevis.core.policies"""
