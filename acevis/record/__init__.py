"""acevis.record"""
