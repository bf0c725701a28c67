"""The controller of the synthetic rig's closed_loop runs, designed on the truth.

The rig flies the paper's digital controller (:mod:`ftbsysid.model.closed_loop`) with a
gain designed on the truth's linearisation, i.e. on a perfect model, so that a closed_loop
run tests the prediction and not the identification.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ftbsysid.util import jsonable
from ftbsysid.model import linearise
from ftbsysid.model.closed_loop import (
    PAPER_K,
    TAU_F,
    PaperEstimator,
    controller_noise,
    lqr_gain,
    simulate_closed_loop,
)
from ftbsysid.model.effects import Effects
from ftbsysid.model.params import LinearBlowing
from ftbsysid.model.simulate import Trajectory
from ftbsysid.model.tables import StaticTables

#: The trajectory columns a closed_loop run hands to the sensor chain.
_COLUMNS = ("phi", "gamma", "phi_d", "gamma_d", "phi_dd", "gamma_dd", "lambda1", "lambda2", "zeta1", "zeta2",
            "M_phi_A", "M_gamma_A")


def truth_controller(spec: Any, tables: StaticTables) -> dict[str, Any]:
    """The controller the synthetic rig flies, as a JSON-safe description (it goes into truth.json).

    ``spec.plan.closed_loop_gain``: ``"lqr"`` (default
    :class:`~ftbsysid.model.closed_loop.LQRWeights` on the truth's linearisation at
    ``closed_loop_cmu0``, amplitude 0.01) or ``"paper"`` (Eq. 22).

    Parameters
    ----------
    spec : CampaignSpec
        The truth and the plan.
    tables : StaticTables
        The true static tables.
    """
    plan = spec.plan
    gain = str(plan.closed_loop_gain)
    if gain not in ("lqr", "paper"):
        raise ValueError(f"plan.closed_loop_gain: expected 'lqr' or 'paper', got {gain!r}")
    lm = linearise(spec.model, tables, C_mu0=float(plan.closed_loop_cmu0), amplitude=0.01)
    K = lqr_gain(lm.A, lm.B)[0] if gain == "lqr" else PAPER_K
    return jsonable({
        "gain": gain, "K": K, "blowing": lm.blowing.to_dict(), "phi_E": float(lm.x_E[2]),
        "gamma_E": float(lm.x_E[3]), "rate_hz": float(plan.closed_loop_rate_hz),
        "C_mu0": float(plan.closed_loop_cmu0), "cmu_max": float(plan.closed_loop_cmu_max),
        "tau_f": TAU_F, "noise_deg": float(spec.sensors.noise_pot_deg),
    })


def synthetic_closed_loop(spec: Any, tables: StaticTables, effects: Effects | None, t: np.ndarray,
                          phi0: float, gamma0: float, seed: int) -> tuple[Trajectory, dict[str, Any]]:
    """A closed_loop run of the synthetic rig on the generator's fine grid ``t`` [s].

    The controller reads the attitude with the potentiometer noise of ``spec.sensors``
    (drawn from ``seed``) from the release at (phi0, gamma0) [rad].

    Returns
    -------
    Trajectory
        On ``t`` (``cmu``: the command).
    dict
        The controller description (:func:`truth_controller`).
    """
    ctl = truth_controller(spec, tables)
    h = float(t[1] - t[0])
    rate = ctl["rate_hz"]
    n_sub = max(1, int(round(1.0 / (rate * h))))
    n_ctrl = int(math.ceil((t[-1] - t[0]) * rate)) + 1
    est = PaperEstimator(rate, ctl["tau_f"]).fit(spec.model, LinearBlowing(**ctl["blowing"]))
    run = simulate_closed_loop(spec.model, tables, est, np.asarray(ctl["K"]), (phi0, gamma0),
                               (ctl["phi_E"], ctl["gamma_E"]), rate_hz=rate, n_sub=n_sub, C_mu0=ctl["C_mu0"],
                               cmu_max=ctl["cmu_max"], noise=controller_noise(n_ctrl, ctl["noise_deg"], int(seed)),
                               effects=effects, t0=float(t[0]))
    tr = run.trajectory
    if tr.t.size >= t.size and abs(tr.t[1] - tr.t[0] - h) <= 1e-9 * h:
        cols = {n: getattr(tr, n)[: t.size] for n in (*_COLUMNS, "cmu")}
        stop = tr.stop_index if tr.stop_index < t.size else -1
    else:  # controller rate not a divisor of the fine rate: resample
        cols = {n: np.interp(t, tr.t, getattr(tr, n)) for n in _COLUMNS}
        k = np.clip(np.floor((t - t[0]) * rate + 1e-9).astype(int), 0, run.cmu.size - 1)
        cols["cmu"] = run.cmu[k]
        stop = int(np.searchsorted(t, tr.t[tr.stop_index])) if tr.stop_index >= 0 else -1
        stop = stop if stop < t.size else -1
    return Trajectory(t=np.asarray(t, float), stop_index=int(stop), **cols), ctl
