"""cocoa_db.cli"""
