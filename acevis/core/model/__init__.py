"""acevis.core.model"""
