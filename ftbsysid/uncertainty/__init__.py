"""ftbsysid.uncertainty: parameter uncertainty below the fits (the coloured-residual
Cramer-Rao bound of :mod:`ftbsysid.uncertainty.colored`); the calibration studies of
the fits' sigmas live with the fits, in :mod:`ftbsysid.fits.calibration`."""
