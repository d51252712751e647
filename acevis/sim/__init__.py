"""acevis.sim"""
