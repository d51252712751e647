"""acevis.train"""
