"""ftbsysid.fits"""
