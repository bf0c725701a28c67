"""Starting values of the free fit: parameter set-up, equation error, further starts.

Output-error fits of divergent motion are multimodal, so the start matters: the first
comes from an equation-error regression on the measured balance moments, the second
is generic, and any further ones are random draws about the first.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np

from ftbsysid.fits.free.data import EQ_COLUMNS, FreeRunData
from ftbsysid.fits.free.problem import N_NUISANCE, NUISANCE_SCALE, NUISANCE_STEPS, PARAM_SCALE
from ftbsysid.fits.step import first_order_lag
from ftbsysid.model import ModelParams, StaticTables
from ftbsysid.model.params import FREE_FIT_NAMES, PACKED_NAMES


def default_parameters(base: ModelParams, names: Sequence[str] = FREE_FIT_NAMES) -> Any:
    """lmfit Parameters of a free fit: generic starting values (not the paper's), bounds
    that keep the model physical, everything else fixed at ``base``.

    The apparent-mass terms must leave the effective inertias positive:
    C_pdd < I_Mx and D_gdd < min(I_My, I_Mz).

    Parameters
    ----------
    base : ModelParams
        Values of the fixed parameters [SI].
    names : sequence of str
        The varied parameters.

    Returns
    -------
    lmfit.Parameters
        One entry per name of ``PACKED_NAMES``.
    """
    import lmfit

    p = lmfit.Parameters()
    start = {"C_pd": 0.0, "C_gd": 0.0, "C_pdd": 0.0, "D_pd": 0.0, "D_gd": 0.0, "D_gdd": 0.0,
             "tau_phi": 0.03, "tau_gamma": 0.03}
    for n in PACKED_NAMES:
        v = float(getattr(base, n))
        p.add(n, value=start.get(n, v) if n in names else v, vary=n in names)
    p["tau_phi"].set(min=1e-3, max=1.0)
    p["tau_gamma"].set(min=1e-3, max=1.0)
    p["tau_l"].set(min=1e-3, max=1.0)
    p["tau_n"].set(min=1e-3, max=1.0)
    p["C_pdd"].set(max=0.9 * base.I_Mx)
    p["D_gdd"].set(max=0.9 * min(base.I_My, base.I_Mz))
    return p



def apply_user_params(p: Any, user: Any) -> None:
    """Merge the caller's settings into lmfit Parameters ``p``, in place.

    Parameters
    ----------
    p : lmfit.Parameters
        The fit's parameters.
    user : lmfit.Parameters, mapping or None
        lmfit Parameters, or a mapping name -> value or {"value", "vary", "min", "max"}.

    Raises
    ------
    KeyError
        A name is not a model parameter.
    """
    if user is None:
        return
    items = user.items() if hasattr(user, "items") else []
    for name, spec in items:
        if name not in p:
            raise KeyError(f"unknown model parameter {name!r}")
        if hasattr(spec, "value") and hasattr(spec, "vary"):  # lmfit.Parameter
            p[name].set(value=spec.value, vary=spec.vary, min=spec.min, max=spec.max)
        elif isinstance(spec, Mapping):
            p[name].set(**{k: spec[k] for k in ("value", "vary", "min", "max") if k in spec})
        else:
            p[name].set(value=float(spec))



def equation_error_start(data: Sequence[FreeRunData], tables: StaticTables, base: ModelParams,
                         taus: np.ndarray | None = None) -> dict[str, float] | None:
    """Starting values by equation error (paper Eq. 8) on the measured balance moments.

    For each lag tau on a grid, the lagged static moment lambda = lag_tau(M^AS(phi,
    gamma)) is computed from the measured attitude; then M_phi^A - lambda1 - zeta1 is
    regressed on (phi_d, gamma_d, phi_dd) and M_gamma^A - lambda2 - zeta2 on (phi_d,
    gamma_d, gamma_dd); the tau with the smallest residual wins. Output-error fits of
    divergent motion are multimodal: this puts the start in the right basin.

    Parameters
    ----------
    data : sequence of FreeRunData
        The free runs, with their balance channels in ``eq``.
    tables : StaticTables
        Static tables.
    base : ModelParams
        Gives the blowing lag tau_l/tau_n and the inertias [SI].
    taus : ndarray, optional
        Grid of lags tried [s].

    Returns
    -------
    dict or None
        Name -> starting value [SI]; None when the runs lack the balance channels.
    """
    need = set(EQ_COLUMNS)
    if not data or any(not need <= set(d.eq) for d in data):
        return None
    taus = np.geomspace(0.003, 0.3, 40) if taus is None else taus
    cat = {k: np.concatenate([d.eq[k] for d in data]) for k in EQ_COLUMNS}
    if not all(np.all(np.isfinite(v)) for v in cat.values()):
        return None
    out: dict[str, float] = {}
    for ch, (Mcol, regs, names, tname, zname) in {
        0: ("M_phi", ("phi_d", "gamma_d", "phi_dd"), ("C_pd", "C_gd", "C_pdd"), "tau_phi", "tau_l"),
        1: ("M_gamma", ("phi_d", "gamma_d", "gamma_dd"), ("D_pd", "D_gd", "D_gdd"), "tau_gamma", "tau_n"),
    }.items():
        best = None
        X = np.column_stack([cat[k] for k in regs])
        # the static moments and the lagged blowing increments do not depend on tau
        pre = []
        for d in data:
            dt = float(d.t[1] - d.t[0])
            mas = np.asarray(tables.M_AS(d.eq["phi"], d.eq["gamma"])[ch], float)
            f = np.asarray(tables.F(d.eq["phi"], d.eq["gamma"], d.cmu)[ch], float)
            pre.append((dt, mas, first_order_lag(f, dt, getattr(base, zname))))
        for tau in taus:
            lam = [first_order_lag(mas, dt, tau) + zeta for dt, mas, zeta in pre]
            yv = cat[Mcol] - np.concatenate(lam)
            coef, *_ = np.linalg.lstsq(X, yv, rcond=None)
            rss = float(np.sum((yv - X @ coef) ** 2))
            if best is None or rss < best[0]:
                best = (rss, tau, coef)
        _, tau, coef = best
        out[tname] = float(tau)
        out.update({n: float(v) for n, v in zip(names, coef)})
    # keep the effective inertias positive whatever the regression said
    out["C_pdd"] = min(out["C_pdd"], 0.5 * base.I_Mx)
    out["D_gdd"] = min(out["D_gdd"], 0.5 * min(base.I_My, base.I_Mz))
    return out


@dataclass(frozen=True)
class Bounds:
    """Bounds, scales and difference steps of the free fit's unknown vector x.

    Attributes
    ----------
    lo, hi : list of float
        Bounds per element of x [SI] (infinite for the nuisances, z and clock offsets).
    scale : ndarray
        Typical magnitude per element: the optimiser's ``x_scale``.
    steps : ndarray
        Finite-difference step per element.
    """

    lo: list[float]
    hi: list[float]
    scale: np.ndarray
    steps: np.ndarray

    def clip(self, x: np.ndarray) -> np.ndarray:
        """x moved just inside the bounds (the optimiser needs a strictly feasible start)."""
        return np.clip(x, np.asarray(self.lo, float) + 1e-12 * self.scale,
                       np.asarray(self.hi, float) - 1e-12 * self.scale)

    def with_modes(self, k_g: int, z_scale: np.ndarray, n_s: int) -> "Bounds":
        """The same globals and nuisances (the first ``k_g`` elements), then new table
        modes scaled by ``z_scale``, then ``n_s`` clock offsets."""
        n_z = len(z_scale)
        return Bounds(lo=self.lo[:k_g] + [-np.inf] * (n_z + n_s), hi=self.hi[:k_g] + [np.inf] * (n_z + n_s),
                      scale=np.concatenate([self.scale[:k_g], z_scale, np.full(n_s, 1e-4)]),
                      steps=np.concatenate([self.steps[:k_g], 1e-2 * z_scale, np.full(n_s, 1e-6)]))


def initial_vector(P: Any, names: Sequence[str], data: Sequence[FreeRunData], n_z: int,
                   n_s: int) -> tuple[np.ndarray, Bounds]:
    """The first start x0 and the bounds of x = [globals, 4 nuisances per run, z, clock
    offsets]: globals from ``P``, initial conditions from the runs' first guesses,
    z and offsets 0."""
    lo = [P[n].min for n in names] + [-np.inf] * (N_NUISANCE * len(data)) + [-np.inf] * (n_z + n_s)
    hi = [P[n].max for n in names] + [np.inf] * (N_NUISANCE * len(data)) + [np.inf] * (n_z + n_s)
    x0 = np.concatenate([[P[n].value for n in names], np.concatenate([d.x0 for d in data]),
                         np.zeros(n_z + n_s)])
    scale = np.concatenate([[max(abs(P[n].value), PARAM_SCALE.get(n, 1e-3)) for n in names],
                            np.tile(NUISANCE_SCALE, len(data)), np.ones(n_z), np.full(n_s, 1e-4)])
    steps = np.concatenate([1e-4 * scale[: len(names)], np.tile(NUISANCE_STEPS, len(data)),
                            np.full(n_z, 1e-2), np.full(n_s, 1e-6)])
    bounds = Bounds(lo, hi, scale, steps)
    return bounds.clip(x0), bounds


def start_points(x0: np.ndarray, names: Sequence[str], bounds: Bounds, n_starts: int,
                 user_names: Iterable[str], seed: int) -> Iterator[np.ndarray]:
    """Starting points: ``x0``, then generic values for the parameters the caller did
    not set (zero damping, 30 ms lags), then random draws about ``x0``.

    Parameters
    ----------
    x0 : ndarray
        The first start (equation error or generic).
    names : sequence of str
        The varied global parameters (the first elements of x).
    bounds : Bounds
    n_starts : int
        How many starts.
    user_names : iterable of str
        Parameters the caller set: their values are kept in the generic start.
    seed : int
        Seed of the random draws.

    Yields
    ------
    ndarray
    """
    yield x0
    if n_starts < 2:
        return
    user = set(user_names)
    generic = x0.copy()
    for j, n in enumerate(names):
        if n not in user:
            generic[j] = 0.03 if n.startswith("tau_") else 0.0
    yield bounds.clip(generic)
    rng = np.random.default_rng(seed)
    for _ in range(n_starts - 2):
        xr = x0.copy()
        xr[: len(names)] += 0.5 * bounds.scale[: len(names)] * rng.standard_normal(len(names))
        yield bounds.clip(xr)
