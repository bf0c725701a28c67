"""Engineering units, one time base, weight tare and inertial correction.

All outputs are SI with angles in radians, sampled at the acquisition computer's own
sample times (``/daq/t``, the clock of ``/setpoints`` and ``/events``).

Slices
    A run is converted in slices of :data:`CHUNK` acquisition samples
    (:func:`convert_slice`), each read with a halo of samples either side so that the
    filters give the same values however the run is cut; long runs need memory for one
    slice (plus the result, for :func:`~ftbsysid.ingest.load`).

Masks
    Samples of a channel clipped at an ADC limit are NaN, and so is every column
    computed from them (the six loads for any bridge; phi, gamma, gamma_dd and the
    moments for the attitude channels); derivatives are NaN within half a filter window
    of a masked sample or of a gap in ``/daq/t``; the columns of another computer are
    NaN inside its gaps (the command is a set value and is held across them).

Resampling
    ``/suspension`` (2 kHz) is first averaged over one acquisition period (a boxcar of
    ``round(rate_sus / rate_daq)`` samples, which removes what would alias) and then
    interpolated linearly; ``/blowing`` (500 Hz) is interpolated linearly, except the
    command, which is a set value and is held (zero-order hold) so that steps stay
    sharp. Where another computer's data do not cover the acquisition interval the run
    is trimmed to the common interval, with a warning.

Attitude and rates
    ``phi = deg_per_volt * (v - zero)``, ``gamma`` likewise (then radians);
    ``gamma_dd = (a0 - a1) / (r0 - r1)`` with ``a_i = mps2_per_volt_i * (v_i - zero_i)``
    (measured, not differentiated). ``phi_d`` and ``gamma_d`` are Savitzky-Golay first
    derivatives (cubic, 51 ms window) and ``phi_dd`` a Savitzky-Golay second derivative
    (quartic, 101 ms window). At 5 Hz the first derivative keeps 99.9 % of the amplitude
    and the second 99.3 % (at 10 Hz: 98.8 % and 90 %); no phase error (symmetric windows).

Loads
    ``L_B = calibration @ (volts - zero_volts)`` gives (F, M_B) at the balance centre,
    zeroed at wind off, phi = gamma = 0. Then (docs/architecture.md)::

        F_a   = F - tare_F(phi, gamma)
        M_B,a = M_B - tare_M(phi, gamma)
        M_P'  = M_B,a + balance_from_pivot_m x F_a
        M_aero = M_P' + dH/dt,  dH/dt = I w_dot + w x (I w),
        w = (phi_d, gamma_d sin phi, gamma_d cos phi)

    with the inertia tensor about P' ``[[I_Mx, 0, I_Mxz], [0, I_My, 0], [I_Mxz, 0,
    I_Mz]]``: the sign for which dH/dt reproduces model.md's equations of motion (its
    roll equation carries ``+ cos(phi) I_Mxz gamma_dd``); the samples have ``I_Mxz = 0``. The correction is applied everywhere: while the model is locked it
    only adds noise of zero mean.

Tare
    See :class:`Tare`. Without wind_off data the tare comes from the rig constants
    exactly as daq-format.md gives it (:func:`rig_tare`).
"""

from __future__ import annotations

from .convert import CHUNK, CONVERTED, Plan, convert_slice, plan
from .filters import SG_D1_ORDER, SG_D1_WINDOW_S, SG_D2_ORDER, SG_D2_WINDOW_S, smooth_derivative
from .loads import aero_loads, inertial_reaction
from .tare import G0, Tare, rig_tare

__all__ = [
    "CHUNK", "CONVERTED", "G0", "Plan", "SG_D1_ORDER", "SG_D1_WINDOW_S", "SG_D2_ORDER",
    "SG_D2_WINDOW_S", "Tare", "aero_loads", "convert_slice", "inertial_reaction", "plan",
    "rig_tare", "smooth_derivative",
]
