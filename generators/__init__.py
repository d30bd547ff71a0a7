"""cocoa_db.generators"""
