"""ftbsysid.uncertainty"""
