"""cocoa_db.data"""
