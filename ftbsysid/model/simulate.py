"""The one simulator of the rig model (model.md), shared by generator, fitters, reports.

Equations: model.md's equations of motion with the suspension cancelled by the motor,
the unsteady aerodynamic model with lags on the static moments and on the blowing
increments, and the apparent-mass terms solved together with the accelerations (a 2 x 2
linear system per right-hand-side evaluation). Switchable deviations in
:mod:`ftbsysid.model.effects`.

Numerics: classical fixed-step RK4 on the caller's uniform grid, compiled with numba;
the input ``cmu`` is linearly interpolated within a step (first-order hold: the two
midpoint stages see the mean of the two grid values). Output row n is the state at
t[n] and the accelerations and aerodynamic moments evaluated there.

Fitters can use :func:`simulate_sens_raw` (:mod:`ftbsysid.model.sensitivity`): the same
RK4 (bit-identical with one interval per step), optionally, without effects, with steps
of several intervals where the input is constant (cubic Hermite rows in between), and
the forward sensitivities of the outputs to parameters, effect fields and initial
conditions, differentiated through the RK4 stages (so they are the limit of finite
differences of the simulated outputs).

Mechanical stops: when |phi| reaches ``phi_limit`` or |gamma| reaches ``gamma_limit``
after a step, the offending coordinate is clamped to the stop, both rates are set to
zero and the attitude stays frozen for the rest of the run (the lags keep integrating
at the frozen attitude, accelerations are reported as zero). ``stop_index`` is the
first grid index at the stop (0 if the initial state is already there, -1 if never).

Low-level use by fitters: ``theta = pack_params(p)`` (order ``PACKED_NAMES``),
``pk = tables.packed()``, ``eff = effects.kernel_array()``, a preallocated
``out = np.empty((len(t), 12))``, then ``simulate_raw(theta, pk, t, cmu, x0_10, eff,
out)``: one Python call, the rest compiled.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import kernel
from .effects import NO_EFFECTS_ARRAY, Effects
from .params import PACKED_NAMES, ModelParams, pack_params
from .tables import PackedTables, StaticTables
from .threads import run_order, run_pieces

# The compiled kernel indexes the parameter vector by constants; keep them in step.
assert PACKED_NAMES.index("C_pd") == kernel.P_C_PD
assert PACKED_NAMES.index("tau_n") == kernel.P_TAU_N
assert PACKED_NAMES.index("I_A") == kernel.P_I_A
assert PACKED_NAMES.index("gamma_limit") == kernel.P_GAMMA_LIMIT
assert len(PACKED_NAMES) == kernel.N_PARAMS

#: Simulator state order.
STATE_NAMES: tuple[str, ...] = (
    "phi", "gamma", "phi_d", "gamma_d", "lambda1", "lambda2", "zeta1", "zeta2",
)
#: Columns of the kernel's output array ``out`` (N, 12).
OUT_COLUMNS: tuple[str, ...] = (
    "phi", "gamma", "phi_d", "gamma_d", "phi_dd", "gamma_dd",
    "lambda1", "lambda2", "zeta1", "zeta2", "M_phi_A", "M_gamma_A",
)
_UNITS = {
    "t": "s", "phi": "rad", "gamma": "rad", "phi_d": "rad/s", "gamma_d": "rad/s",
    "phi_dd": "rad/s^2", "gamma_dd": "rad/s^2", "lambda1": "N m", "lambda2": "N m",
    "zeta1": "N m", "zeta2": "N m", "M_phi_A": "N m", "M_gamma_A": "N m",
}
_DUMMY_PRES = np.zeros((1, 6))


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A simulated run on the grid t.

    Attributes
    ----------
    t : ndarray
        Time [s].
    phi, gamma : ndarray
        Attitude [rad].
    phi_d, gamma_d : ndarray
        Rates [rad/s].
    phi_dd, gamma_dd : ndarray
        Accelerations [rad/s^2].
    lambda1, lambda2 : ndarray
        Lagged static moments [N m].
    zeta1, zeta2 : ndarray
        Lagged blowing increments [N m].
    M_phi_A, M_gamma_A : ndarray
        Aerodynamic moments about P' (model.md Eq. 8) [N m].
    cmu : ndarray
        The blowing input on the grid [-] (before any dead time).
    stop_index : int
        First grid index at a mechanical stop, -1 if none.
    """

    t: np.ndarray
    phi: np.ndarray
    gamma: np.ndarray
    phi_d: np.ndarray
    gamma_d: np.ndarray
    phi_dd: np.ndarray
    gamma_dd: np.ndarray
    lambda1: np.ndarray
    lambda2: np.ndarray
    zeta1: np.ndarray
    zeta2: np.ndarray
    M_phi_A: np.ndarray
    M_gamma_A: np.ndarray
    cmu: np.ndarray
    stop_index: int = -1

    @classmethod
    def from_out(cls, t: np.ndarray, cmu: np.ndarray, out: np.ndarray, stop: int) -> Trajectory:
        """Wrap a kernel output array (N, 12) (columns ``OUT_COLUMNS``)."""
        cols = {name: out[:, i] for i, name in enumerate(OUT_COLUMNS)}
        return cls(t=t, cmu=cmu, stop_index=int(stop), **cols)

    def state(self) -> np.ndarray:
        """State history (N, 8) in simulator order ``STATE_NAMES``."""
        return np.column_stack([getattr(self, n) for n in STATE_NAMES])

    def to_frame(self) -> "pd.DataFrame":  # noqa: F821, UP037
        """DataFrame with column ``t`` and every signal; units and stop in ``attrs``."""
        import pandas as pd  # only here: the model layer itself needs numpy/numba/scipy

        df = pd.DataFrame({"t": self.t, **{n: getattr(self, n) for n in OUT_COLUMNS},
                           "cmu": self.cmu})
        df.attrs["units"] = dict(_UNITS, cmu="1")
        df.attrs["stop_index"] = self.stop_index
        return df


# --------------------------------------------------------------------------- helpers


def _grid(t: Any) -> np.ndarray:
    """The time grid as contiguous float64 [s]; at least 2 points, strictly increasing and
    uniform, because RK4 steps and delay histories are on that one spacing."""
    t = np.ascontiguousarray(t, dtype=np.float64).reshape(-1)
    if t.size < 2:
        raise ValueError("the time grid needs at least 2 points")
    dt = np.diff(t)
    if not np.all(dt > 0):
        raise ValueError("the time grid must be strictly increasing")
    h = (t[-1] - t[0]) / (t.size - 1)
    if np.max(np.abs(dt - h)) > 1e-6 * h:
        raise ValueError("the time grid must be uniform (fixed-step RK4, delay histories)")
    return t


def _input(cmu: Any, n: int) -> np.ndarray:
    """A finite signal of n samples as contiguous float64 (a scalar is held constant)."""
    c = np.asarray(cmu, dtype=np.float64)
    if c.ndim == 0:
        return np.full(n, float(c))
    c = np.ascontiguousarray(c).reshape(-1)
    if c.size != n:
        raise ValueError(f"cmu has {c.size} samples, the grid {n}")
    if not np.all(np.isfinite(c)):
        raise ValueError("cmu has non-finite values")
    return c


def _x10(x0: Any) -> np.ndarray:
    """The kernel's 10-entry state from the 8 simulator states (or 10 as given)."""
    x = np.asarray(x0, dtype=np.float64).reshape(-1)
    if x.size == 8:
        x = np.concatenate([x, [0.0, 0.0]])  # second-order blowing starts at rest
    if x.size != kernel.N_STATE:
        raise ValueError("x0 must have 8 entries (simulator state order)")
    return np.ascontiguousarray(x)


def _theta(params: ModelParams | np.ndarray) -> np.ndarray:
    """The packed parameter vector (``PACKED_NAMES`` order) of ``params``."""
    if isinstance(params, ModelParams):
        return pack_params(params)
    th = np.ascontiguousarray(params, dtype=np.float64)
    if th.shape != (len(PACKED_NAMES),):
        raise ValueError(f"parameter vector must have shape ({len(PACKED_NAMES)},)")
    return th


def _eff(effects: Effects | None) -> np.ndarray:
    """The kernel's effects array (all off for ``None``)."""
    return NO_EFFECTS_ARRAY if effects is None else effects.kernel_array()


# ------------------------------------------------------------------------ public API


def initial_state(
    params: ModelParams,
    tables: StaticTables,
    phi0: float,
    gamma0: float,
    phi_d0: float = 0.0,
    gamma_d0: float = 0.0,
    cmu0: float = 0.0,
) -> np.ndarray:
    """Initial state with the lags at their steady values.

    Parameters
    ----------
    params : ModelParams
        Unused by the steady lags (their gains are 1); kept for a uniform signature.
    tables : StaticTables
        Static tables.
    phi0, gamma0 : float
        Attitude [rad].
    phi_d0, gamma_d0 : float
        Rates [rad/s].
    cmu0 : float
        Blowing held before the start [-].

    Returns
    -------
    ndarray
        Shape (8,), simulator order: lambda = M^AS(phi0, gamma0), zeta = F(phi0,
        gamma0, cmu0) [N m] (table values, without effects).
    """
    m1, m2 = tables.M_AS(phi0, gamma0)
    f1, f2 = tables.F(phi0, gamma0, cmu0)
    return np.array([phi0, gamma0, phi_d0, gamma_d0, float(m1), float(m2), float(f1),
                     float(f2)], dtype=np.float64)


def simulate_raw(
    theta: np.ndarray,
    packed: PackedTables,
    t: np.ndarray,
    cmu: np.ndarray,
    x0: np.ndarray,
    eff: np.ndarray,
    out: np.ndarray,
) -> int:
    """Low-level free-motion run for fitters: no validation, no allocation.

    Parameters
    ----------
    theta : ndarray
        (21,) float64 parameters in ``PACKED_NAMES`` order: C_pd, C_gd, C_pdd, D_pd,
        D_gd, D_gdd, tau_phi, tau_gamma (``FREE_FIT_NAMES``), tau_l, tau_n, C_F, D_F,
        I_Mx, I_My, I_Mz, I_Mxz, I_A, k_G, k_T, phi_limit, gamma_limit (SI).
    packed : PackedTables
        ``tables.packed()``.
    t, cmu : ndarray
        Uniform grid [s] and blowing [-], float64, contiguous, same length N.
    x0 : ndarray
        (10,) state: the 8 simulator states then zeta1_d, zeta2_d (zeros).
    eff : ndarray
        ``Effects.kernel_array()`` (or ``effects.NO_EFFECTS_ARRAY``).
    out : ndarray
        (N, 12) float64, filled with columns ``OUT_COLUMNS``.

    Returns
    -------
    int
        Stop index, -1 if none.
    """
    return kernel.simulate_into(theta, packed.phi, packed.gamma, packed.cmu, packed.coef,
                                 packed.k0, eff, t, cmu, x0, kernel.MODE_FREE, _DUMMY_PRES,
                                 out)


def simulate(
    params: ModelParams | np.ndarray,
    tables: StaticTables,
    t: Any,
    cmu: Any,
    x0: Any,
    effects: Effects | None = None,
) -> Trajectory:
    """Free motion from ``x0`` under the blowing ``cmu``.

    Parameters
    ----------
    params : ModelParams or ndarray
        Parameters, or a packed vector (``PACKED_NAMES`` order).
    tables : StaticTables
        Static tables.
    t : array_like
        Uniform time grid [s] (the RK4 step is its spacing).
    cmu : array_like or float
        Signed blowing on the grid [-], or a constant.
    x0 : array_like
        (8,) initial state, simulator order (see :func:`initial_state`).
    effects : Effects, optional
        Unmodelled effects (dynamics side only; sensors: ``apply_sensor_effects``).

    Returns
    -------
    Trajectory
    """
    t = _grid(t)
    c = _input(cmu, t.size)
    out = np.empty((t.size, kernel.N_OUT))
    stop = simulate_raw(_theta(params), tables.packed(), t, c, _x10(x0), _eff(effects), out)
    return Trajectory.from_out(t, c, out, stop)


def simulate_locked(
    params: ModelParams | np.ndarray,
    tables: StaticTables,
    t: Any,
    phi: Any,
    gamma: Any,
    cmu: Any,
    effects: Effects | None = None,
    x0: Any = None,
) -> Trajectory:
    """Model locked on the balance: prescribed attitude, lags integrated, moments out.

    Rates and accelerations are the second-order finite differences
    (``numpy.gradient``) of the prescribed attitude (exactly zero for a constant one);
    they enter the damping and apparent-mass terms of the moments.

    Parameters
    ----------
    params : ModelParams or ndarray
        Parameters (only the aerodynamic ones matter).
    tables : StaticTables
        Static tables.
    t : array_like
        Uniform time grid [s].
    phi, gamma : array_like or float
        Prescribed attitude [rad].
    cmu : array_like or float
        Blowing [-].
    effects : Effects, optional
        Effects; the mechanical ones have no influence here.
    x0 : array_like, optional
        (8,) initial state; default: lags steady at the first attitude and the first
        blowing value (``initial_state(..., cmu0=cmu[0])``), as for a model that was held
        before the record started; a step must then lie inside the record.

    Returns
    -------
    Trajectory
        ``stop_index`` is always -1.
    """
    return simulate_locked_inputs(params, tables, locked_inputs(tables, t, phi, gamma, cmu, x0), effects)


@dataclass(frozen=True)
class LockedInputs:
    """What :func:`simulate_locked` derives from its arguments before it integrates: the
    grid [s], the blowing [-], the prescribed attitude with its rates and accelerations
    (N, 6) [rad, rad/s, rad/s^2] and the kernel's initial state (10,). Made once by
    :func:`locked_inputs` for many parameter sets on the same run (a refit's Jacobian)."""

    t: np.ndarray
    cmu: np.ndarray
    prescribed: np.ndarray
    x0: np.ndarray


def locked_inputs(tables: StaticTables, t: Any, phi: Any, gamma: Any, cmu: Any, x0: Any = None) -> LockedInputs:
    """The :class:`LockedInputs` of :func:`simulate_locked` (the same arguments, checked
    the same way; ``tables`` set the default initial state's lags)."""
    t = _grid(t)
    n = t.size
    p = _input(phi, n)
    g = _input(gamma, n)
    c = _input(cmu, n)
    # The grid is uniform: differencing with the scalar step keeps a constant attitude's
    # rates exactly zero (the t array's rounding would leave 1e-14 noise).
    h = (t[-1] - t[0]) / (n - 1)
    pd_ = np.gradient(p, h)
    gd_ = np.gradient(g, h)
    pres = np.ascontiguousarray(np.column_stack(
        [p, g, pd_, gd_, np.gradient(pd_, h), np.gradient(gd_, h)]))
    if x0 is None:
        x0 = initial_state(ModelParams(), tables, p[0], g[0], 0.0, 0.0, c[0])
    return LockedInputs(t, c, pres, _x10(x0))


def simulate_locked_inputs(params: ModelParams | np.ndarray, tables: StaticTables, inputs: LockedInputs,
                           effects: Effects | None = None) -> Trajectory:
    """:func:`simulate_locked` on inputs prepared by :func:`locked_inputs` (the same
    numbers, without preparing them again)."""
    return simulate_locked_many(params, tables, [inputs], effects)[0]


def simulate_locked_many(params: ModelParams | np.ndarray, tables: StaticTables, inputs: Sequence[LockedInputs],
                         effects: Effects | None = None) -> list[Trajectory]:
    """:func:`simulate_locked_inputs` of several locked runs, split over the simulation
    threads (:mod:`ftbsysid.model.threads`; the same numbers as one by one)."""
    pk = tables.packed()
    th, eff = _theta(params), _eff(effects)
    outs = [np.empty((i.t.size, kernel.N_OUT)) for i in inputs]

    def piece(i: LockedInputs, out: np.ndarray) -> Any:
        return lambda: kernel.simulate_into(th, pk.phi, pk.gamma, pk.cmu, pk.coef, pk.k0, eff, i.t, i.cmu, i.x0,
                                            kernel.MODE_PRESCRIBED, i.prescribed, out)

    order = sorted(range(len(inputs)), key=lambda k: -inputs[k].t.size)
    run_pieces([piece(inputs[k], outs[k]) for k in order], sum(i.t.size for i in inputs))
    return [Trajectory.from_out(i.t, i.cmu, o, -1) for i, o in zip(inputs, outs)]


def concat_runs(runs: Sequence[tuple[Any, Any, Any]]) -> tuple[np.ndarray, ...]:
    """Validate and concatenate runs [(t, cmu, x0), ...] for :func:`simulate_many_raw`.

    Returns
    -------
    t_cat, cmu_cat : ndarray
        Concatenated grids [s] and inputs [-].
    offsets : ndarray
        int64 (n_runs + 1,): run r is rows offsets[r]:offsets[r+1].
    x0s : ndarray
        (n_runs, 10) initial states.
    """
    ts, cs, xs = [], [], []
    for t, cmu, x0 in runs:
        tt = _grid(t)
        ts.append(tt)
        cs.append(_input(cmu, tt.size))
        xs.append(_x10(x0))
    offsets = np.zeros(len(ts) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([tt.size for tt in ts])
    return (np.concatenate(ts), np.concatenate(cs), offsets,
            np.ascontiguousarray(np.vstack(xs)))


def simulate_many_raw(
    thetas: np.ndarray,
    packed: PackedTables,
    t_cat: np.ndarray,
    cmu_cat: np.ndarray,
    offsets: np.ndarray,
    x0s: np.ndarray,
    eff: np.ndarray,
    out: np.ndarray,
    stops: np.ndarray,
) -> None:
    """Several parameter vectors x several free runs in one compiled call.

    For finite-difference Jacobians: ``thetas`` (m, 21) holds the nominal vector and
    its perturbations; ``out`` (m, N_total, 12) and ``stops`` (m, n_runs) int64 are
    filled in place. Arguments as returned by :func:`concat_runs`.
    """
    def piece(j: slice, r: slice) -> Any:
        a, b = offsets[r.start], offsets[r.stop]
        return lambda: kernel.simulate_batch(thetas[j], packed.phi, packed.gamma, packed.cmu, packed.coef,
                                             packed.k0, eff, t_cat[a:b], cmu_cat[a:b], offsets[r.start:r.stop + 1] - a,
                                             x0s[r], out[j, a:b], stops[j, r])

    m, n_runs = thetas.shape[0], offsets.shape[0] - 1
    if m > 1:  # parameter vectors apart: each piece's rows stay contiguous
        pieces = [piece(slice(j, j + 1), slice(0, n_runs)) for j in range(m)]
    else:
        pieces = [piece(slice(0, 1), slice(r, r + 1)) for r in run_order(offsets)]
    run_pieces(pieces, m * t_cat.shape[0])


def simulate_many(
    params: ModelParams | np.ndarray,
    tables: StaticTables,
    runs: Sequence[tuple[Any, Any, Any]],
    effects: Effects | None = None,
) -> list[Trajectory]:
    """Free runs [(t, cmu, x0), ...] with one parameter set, in one compiled call.

    Parameters
    ----------
    params : ModelParams or ndarray
        Parameters or packed vector.
    tables : StaticTables
        Static tables.
    runs : sequence of (t, cmu, x0)
        As for :func:`simulate`.
    effects : Effects, optional
        Effects, shared by all runs.

    Returns
    -------
    list of Trajectory
    """
    t_cat, c_cat, offsets, x0s = concat_runs(runs)
    th = _theta(params)[None, :].copy()
    out = np.empty((1, t_cat.size, kernel.N_OUT))
    stops = np.empty((1, len(runs)), dtype=np.int64)
    simulate_many_raw(th, tables.packed(), t_cat, c_cat, offsets, x0s, _eff(effects), out,
                      stops)
    res = []
    for r in range(len(runs)):
        a, b = offsets[r], offsets[r + 1]
        res.append(Trajectory.from_out(t_cat[a:b], c_cat[a:b], out[0, a:b], stops[0, r]))
    return res


def state_derivative(
    params: ModelParams | np.ndarray,
    tables: StaticTables,
    x: Any,
    cmu: float,
    effects: Effects | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Instantaneous right-hand side of the free motion (same compiled code as the loop).

    Delays (``tau_c``, ``T_d``) are treated as zero here and the second-order blowing
    effect is not allowed (its extra states are not part of the 8-state).

    Parameters
    ----------
    x : array_like
        (8,) simulator state.
    cmu : float
        Blowing [-].

    Returns
    -------
    dx : ndarray
        (8,) time derivative of the state.
    aux : ndarray
        (4,) phi_dd [rad/s^2], gamma_dd [rad/s^2], M_phi_A [N m], M_gamma_A [N m].
    """
    eff = _eff(effects).copy()
    if eff[kernel.E_BLOW_WN] > 0.0:
        raise ValueError("state_derivative does not support the second-order blowing effect")
    eff[kernel.E_TAU_C] = 0.0
    eff[kernel.E_T_D] = 0.0
    pk = tables.packed()
    dx = np.empty(kernel.N_STATE)
    aux = kernel.rhs_free(_theta(params), pk.phi, pk.gamma, pk.cmu, pk.coef, pk.k0, eff,
                           _x10(x), float(cmu), dx)
    return dx[:8].copy(), aux
