"""acevis.commands"""
