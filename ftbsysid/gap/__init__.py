"""ftbsysid.gap"""
