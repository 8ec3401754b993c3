"""vehicles/mavlink"""
