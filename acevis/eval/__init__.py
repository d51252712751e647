"""acevis.eval"""
