"""What a run is once read: :class:`RunMeta`, :class:`Run` (its data and segments) and
:class:`Campaign` (the runs of a folder)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from ftbsysid.util import jsonable

from .. import segment as seg
from ..clocks import ClockAlignment
from ..segment import Event, Hold
from ..units import Tare

COLUMNS: tuple[str, ...] = (
    "t", "phi", "gamma", "phi_d", "gamma_d", "phi_dd", "gamma_dd", "M_phi", "M_gamma",
    "C_l", "C_n", "cmu", "cmu_right", "cmu_left", "cmu_command", "Fx", "Fy", "Fz", "Mx",
    "My", "Mz", "motor_torque", "hold",
)
STOP_GUARD_S = 0.020  # the free segment ends this much before the stop event
_N_BLOCKS = 10


@dataclass(frozen=True)
class RunMeta:
    """Everything about a run except the time series (SI, radians).

    Attributes
    ----------
    path : str
        The file.
    run_id, kind, started_utc : str
        From the root attributes.
    alpha : float
        Nominal angle of attack [rad].
    operator_notes : str
        Free text ('' when absent).
    conditions : dict
        ``U_mps, rho_kgm3, q_Pa, T_K, p_Pa`` as in the file (SI).
    rig : dict
        Rig constants with the file's SI names; the stops as ``phi_limit`` and
        ``gamma_limit`` [rad]; vectors as float arrays.
    events : tuple of Event
        ``(label, t, source)``, sorted by time; source ``"given"`` or ``"detected"``.
    holds : tuple of Hold
        One per row of ``/setpoints`` (empty for free runs without setpoints).
    clocks : dict
        ``"suspension"``, ``"blowing"`` -> :class:`ClockAlignment` to the acquisition clock.
    tare : str
        Where the weight tare came from.
    warnings : tuple of str
        Everything odd noticed while reading.
    rates_hz : dict
        Nominal ``rate_hz`` of each computer.
    balance_hold_loads : tuple
        Per hold, mean zeroed loads at the balance centre before the tare
        (Fx, Fy, Fz [N], Mx, My, Mz [N m]); what a :class:`Tare` is built from.
    masked : dict
        ADC channel (``/daq/balance[Mz]``, ``/daq/pot_phi``, ``/suspension/pot_gamma``,
        ``/suspension/accel[0]`` ...) -> ``{"reason", "n", "limit_low", "limit_high",
        "t_first", "t_last"}`` for every channel clipped at an ADC limit: those samples
        are NaN in ``data`` and so is every column computed from them.
    """

    path: str
    run_id: str
    kind: str
    started_utc: str
    alpha: float
    operator_notes: str
    conditions: dict[str, float]
    rig: dict[str, Any]
    events: tuple[Event, ...]
    holds: tuple[Hold, ...]
    clocks: dict[str, ClockAlignment]
    tare: str
    warnings: tuple[str, ...]
    rates_hz: dict[str, float] = field(default_factory=dict)
    balance_hold_loads: tuple[tuple[float, ...], ...] = ()
    masked: dict[str, dict[str, Any]] = field(default_factory=dict)

    def event(self, label: str) -> float | None:
        """Time of the first event with this label [s], or None."""
        for e in self.events:
            if e.label == label:
                return e.t
        return None

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict (NaN/Inf become None)."""
        return jsonable({
            "path": self.path, "run_id": self.run_id, "kind": self.kind,
            "started_utc": self.started_utc, "alpha": self.alpha,
            "operator_notes": self.operator_notes, "conditions": self.conditions,
            "rig": self.rig,
            "events": [{"label": e.label, "t": e.t, "source": e.source} for e in self.events],
            "holds": [h.to_dict() for h in self.holds],
            "clocks": {k: v.to_dict() for k, v in self.clocks.items()},
            "tare": self.tare, "warnings": list(self.warnings), "rates_hz": self.rates_hz,
            "masked": self.masked,
        })


def _block_se(x: np.ndarray) -> float:
    """Standard error of the mean from block means (robust to correlated noise)."""
    x = x[np.isfinite(x)]
    if x.size < 2 * _N_BLOCKS:
        return float(np.std(x, ddof=1) / np.sqrt(x.size)) if x.size > 1 else float("nan")
    blocks = np.array_split(x, _N_BLOCKS)
    means = np.array([b.mean() for b in blocks])
    return float(np.std(means, ddof=1) / np.sqrt(_N_BLOCKS))


@dataclass(frozen=True, eq=False)
class Run:
    """One run: metadata and the time series on the acquisition clock.

    Attributes
    ----------
    meta : RunMeta
    data : pandas.DataFrame
        Columns in :data:`COLUMNS` (module docstring).
    """

    meta: RunMeta
    data: pd.DataFrame

    @property
    def kind(self) -> str:
        """The run's kind (:data:`ftbsysid.ingest.reader.KINDS`)."""
        return self.meta.kind

    @property
    def run_id(self) -> str:
        """The run's identifier from the file."""
        return self.meta.run_id

    @property
    def duration(self) -> float:
        """Length of the (trimmed) run [s]."""
        t = self.data["t"].to_numpy()
        return float(t[-1] - t[0]) if t.size else 0.0

    def _between(self, t0: float | None, t1: float | None) -> pd.DataFrame:
        """A copy of the rows with ``t0 <= t < t1`` (None: no bound)."""
        t = self.data["t"]
        m = np.ones(len(t), bool)
        if t0 is not None:
            m &= (t >= t0).to_numpy()
        if t1 is not None:
            m &= (t < t1).to_numpy()
        return self.data.loc[m].copy()

    def segment(self, name: str) -> pd.DataFrame:
        """A piece of the run.

        Parameters
        ----------
        name : str
            ``"free"`` (release to 20 ms before the stop, or to the end), ``"locked"``
            (before release), ``"after_stop"``, ``"pre_step"``, ``"post_step"``, or
            ``"hold<i>"`` / ``"hold:<i>"`` (analysis window of hold i).

        Raises
        ------
        KeyError
            Unknown name, or the event it needs is absent.
        """
        ev = self.meta.event
        if name == "free":
            tr = ev("release")
            if tr is None:
                raise KeyError(f"{self.run_id}: no release event: no free segment")
            ts = ev("stop")
            return self._between(tr, None if ts is None else ts - STOP_GUARD_S)
        if name in ("locked", "after_stop", "pre_step", "post_step"):
            lab = {"locked": "release", "after_stop": "stop", "pre_step": "step",
                   "post_step": "step"}[name]
            te = ev(lab)
            if te is None:
                raise KeyError(f"{self.run_id}: no {lab} event")
            return self._between(None, te) if name in ("locked", "pre_step") else \
                self._between(te, None)
        if name.startswith("hold"):
            i = int(name[4:].lstrip(":"))
            h = self.meta.holds[i]
            a, b = seg.hold_window(h.t_start, h.t_end)
            d = self.data
            return d.loc[((d["t"] >= a) & (d["t"] <= b)).to_numpy()].copy()
        raise KeyError(f"unknown segment {name!r}")

    def free_segment(self) -> pd.DataFrame:
        """Free motion: from release to just (20 ms) before the stop."""
        return self.segment("free")

    def hold_means(self) -> pd.DataFrame:
        """Per-hold means and standard errors over the middle of each hold.

        The window skips the first 20 % (settling) and the last 10 % of each hold
        (:func:`ftbsysid.ingest.segment.hold_window`). Standard errors come from the
        spread of 10 block means, which stays honest when the noise is correlated.

        Returns
        -------
        pandas.DataFrame
            One row per hold: ``hold, t_start, t_end, phi_set, gamma_set, cmu_right_set,
            cmu_left_set, n`` and, for ``M_phi, M_gamma, C_l, C_n, phi, gamma, cmu``,
            the mean ``<name>`` and its standard error ``<name>_se``.
        """
        rows = []
        for i, h in enumerate(self.meta.holds):
            w = self.segment(f"hold{i}")
            r: dict[str, Any] = dict(hold=i, t_start=h.t_start, t_end=h.t_end,
                                     phi_set=h.phi_set, gamma_set=h.gamma_set,
                                     cmu_right_set=h.cmu_right, cmu_left_set=h.cmu_left,
                                     n=len(w))
            for c in ("M_phi", "M_gamma", "C_l", "C_n", "phi", "gamma", "cmu"):
                x = w[c].to_numpy(float)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    r[c] = float(np.nanmean(x)) if np.isfinite(x).any() else float("nan")
                r[f"{c}_se"] = _block_se(x)
            rows.append(r)
        cols = ["hold", "t_start", "t_end", "phi_set", "gamma_set", "cmu_right_set",
                "cmu_left_set", "n"] + [f"{c}{s}" for c in ("M_phi", "M_gamma", "C_l", "C_n",
                                                             "phi", "gamma", "cmu")
                                        for s in ("", "_se")]
        return pd.DataFrame(rows, columns=cols)


@dataclass(frozen=True, eq=False)
class Campaign:
    """All runs of a folder.

    Attributes
    ----------
    runs : tuple of Run
        Every run read, in file-name order.
    bad : tuple of (str, str)
        ``(path, reason)`` of every file refused.
    tare : Tare or None
        The wind_off tare (the one for the most common angle of attack if several).
    tares : dict
        Angle of attack [rad, rounded to 1e-6] -> Tare.
    """

    runs: tuple[Run, ...]
    bad: tuple[tuple[str, str], ...]
    tare: Tare | None
    tares: dict[float, Tare] = field(default_factory=dict)

    def of_kind(self, kind: str) -> list[Run]:
        """The runs of one kind, in file-name order."""
        return [r for r in self.runs if r.kind == kind]

    @property
    def static(self) -> list[Run]:
        """The static runs."""
        return self.of_kind("static")

    @property
    def wind_off(self) -> list[Run]:
        """The wind_off runs."""
        return self.of_kind("wind_off")

    @property
    def step(self) -> list[Run]:
        """The step runs."""
        return self.of_kind("step")

    @property
    def free(self) -> list[Run]:
        """The free runs."""
        return self.of_kind("free")

    @property
    def closed_loop(self) -> list[Run]:
        """The closed_loop runs."""
        return self.of_kind("closed_loop")

