"""acevis.viewer"""
