"""Names every module of the step fit shares: channels, lags, units, grid settings."""

from __future__ import annotations

#: Which lag each channel belongs to.
CHANNEL_LAG: dict[str, str] = {"M_phi": "l", "C_l": "l", "M_gamma": "n", "C_n": "n"}
#: The coefficient (or moment) twin of each channel, whose gain is also reported.
TWIN: dict[str, str] = {"M_phi": "C_l", "C_l": "M_phi", "M_gamma": "C_n", "C_n": "M_gamma"}
#: Unit of each channel.
UNIT: dict[str, str] = {"M_phi": "N m", "M_gamma": "N m", "C_l": "-", "C_n": "-"}

TAU_MIN = 1e-4  # [s]
N_TAU_GRID = 36  # starting-value grid of tau, log spaced
SHORT_LAGS = 5  # samples, for the whiteness diagnostic

