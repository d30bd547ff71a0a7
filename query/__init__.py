"""cocoa_db.query"""
