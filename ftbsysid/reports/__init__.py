"""ftbsysid.reports"""
