"""Screening before refitting: each candidate's held-out gain predicted by one linearised
step from the reference fit, and which candidates get full refits.

The full refits of a candidate (three starts, horizons, folds) are most of a diagnosis's
cost, and most candidates explain nothing. From the reference fit (the base refit, or
the first round's winner) the screen predicts each candidate's held-out gain from its
fields' sensitivity against the reference's residual: one Gauss-Newton step on each
fold's training runs, with the reference's globals, initial conditions and clock
offsets free (the globals anchored as the fold refits are), the withheld runs'
initial conditions and offsets refitted linearly with the model held, and the
held-out chi-square compared with the same step without the effect. An effect's
column is the secant from the reference to the effect at the refits' small start
(:func:`ftbsysid.gap.starts.effect_start`, a tenth of the typical magnitude, with the
typical shapes): a boundary effect (a Coulomb torque, a delay) has no two-sided
derivative at zero, a second-order blowing response's "off" is wn -> infinity, and a
divergent motion makes the secant to a typical magnitude much steeper than the
derivative. The same holds for an effect far below a tenth of its typical value, so
each candidate's column is then made again as a secant to its own step on all runs,
until the step lands at the secant's end (:func:`gauss_newton_start`); the gains are
those of that column, and the step is the first start of the candidate's refits.
The step of every candidate on all runs is then simulated: where the reference's own
step is not what the linear model predicts (a reference far from the data, as when a
large effect is missing), the screen is not trusted and every candidate is refitted; a
candidate whose simulated step gains more than the linear prediction said is refitted
too.

A candidate is refitted (:func:`keep`) when its screened gain is above
:data:`KEEP_BAR` of the significance bar of the held-out gain (``min_gain``
noise-colour units), or within :data:`KEEP_FACTOR` of a best above it, or it is among
the :data:`KEEP_TOP` best: a linear step from a base that compensates for a large effect
underestimates that effect's gain, but not so far that the effect falls out of the
leading few. The others are the reference model (magnitudes 0, the base's held-out
residuals), as a refit that found nothing better is.

Every least-squares problem of the screen is solved from per-run Gram matrices of one
Jacobian of the reference (its globals, initial conditions and offsets) and the
candidates' columns, so the screen of a whole round costs about as much as one
iteration of one refit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from ftbsysid.gap.data import GapData
from ftbsysid.gap.lm import gram
from ftbsysid.gap.problem import effect_fields
from ftbsysid.gap.refit import RefitResult, linearisation
from ftbsysid.gap.starts import EFFECT_BOUNDS, effect_start, unfitted_fields
from ftbsysid.model import StaticTables
from ftbsysid.model.effects import EFFECTS, Effects

__all__ = ["KEEP_BAR", "KEEP_FACTOR", "KEEP_TOP", "AFFECT", "SECANT_FLOOR", "SECANT_ITERATIONS", "SECANT_RTOL",
           "Screen", "gauss_newton_start", "keep", "screen_candidates", "screened_out"]

#: Candidates always refitted: the best this many by screened gain.
KEEP_TOP = 3
#: ... and every one whose screened gain is at least this fraction of the best's.
KEEP_FACTOR = 0.1
#: ... and every one whose screened gain is above this fraction of the significance bar
#: of the held-out gain (``GapSettings.min_gain`` noise-colour units).
KEEP_BAR = 0.5
#: A run counts in a candidate's screened gain when the effect at its typical magnitude
#: (ten times the secant's, linearly) moves the model there by more than this many noise
#: floors somewhere (the rule of :func:`ftbsysid.gap.scoring.affected_runs`, the
#: initial conditions held).
AFFECT = 0.5


@dataclass(frozen=True)
class Screen:
    """One candidate's screen.

    Attributes
    ----------
    name : str
        The effect.
    gain : float
        Predicted held-out chi-square gain over the reference, summed over the folds, on
        the runs the effect moves [noise units].
    lr : float
        Predicted chi-square decrease of the fit on all runs over the noise colour [-].
    estimate : dict
        The effect's fields after the step on all runs [their units].
    checked : float
        The chi-square decrease on all runs of that step, simulated, beyond the
        reference's own step's [noise units]: where it is above the bar the linear
        prediction missed the effect and the candidate is refitted.
    rank : int
        Rank by ``gain`` among the round's candidates (1: best).
    refitted : bool
        Whether the candidate got full refits (:func:`keep`).
    start : dict
        The Gauss-Newton step on all runs with the effect's column a secant to the step
        itself (:func:`gauss_newton_start`): the first start of the full refits
        [their units].
    start_se : dict
        Its standard errors (white bound times the root of the noise colour) [their
        units].
    """

    name: str
    gain: float
    lr: float
    estimate: Mapping[str, float]
    checked: float = 0.0
    rank: int = 0
    refitted: bool = True
    start: Mapping[str, float] = field(default_factory=dict)
    start_se: Mapping[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"gain": self.gain, "lr": self.lr, "estimate": dict(self.estimate), "checked": self.checked,
                "rank": self.rank, "refitted": self.refitted, "start": dict(self.start),
                "start_se": dict(self.start_se)}


@dataclass(frozen=True)
class _Blocks:
    """The linearised problem as per-run Gram matrices over the columns
    ``[globals | every candidate's columns | every run's own nuisances | residual]``."""

    K: np.ndarray  # (n_runs, D, D)
    n_g: int
    ecols: Mapping[str, np.ndarray]  # candidate -> its column indices
    efields: Mapping[str, Mapping[str, float]]  # candidate -> field -> its value at a column's unit step
    own: Sequence[np.ndarray]  # per run, its nuisance columns
    moved: Mapping[str, np.ndarray]  # candidate -> (n_runs,) bool: the effect moves the run
    run_ids: tuple[str, ...]
    prob: Any  # the reference's GapProblem (its effects: evalues0)
    x: np.ndarray  # the reference's parameter vector in it
    chi_ref: float  # its chi-square (the prior rows included)
    n_e: int  # columns of all candidates together
    J: np.ndarray  # the reference's Jacobian (for the Gauss-Newton start's own columns)
    r0: np.ndarray  # its residual
    rows: Sequence[np.ndarray]  # per run, its rows of J
    own_j: Sequence[np.ndarray]  # per run, its nuisance columns of J


def _blocks(data: GapData, tables: StaticTables, ref: RefitResult, fixed: Mapping[str, float],
            names: Sequence[str], ends: Mapping[str, Mapping[str, float]] | None = None,
            lin: _Blocks | None = None) -> _Blocks:
    """One Jacobian of ``ref`` (the effects ``fixed`` held; that of ``lin`` when given)
    and the candidates' secant columns, as per-run Gram matrices: secants to ``ends``
    (candidate -> field -> value) where given, else to the refits' small start. The
    runs a candidate moves are ``lin``'s when given (the rule at the typical magnitude)."""
    if lin is None:
        prob, x, steps = linearisation(data, tables, ref, fixed)
        r0 = prob.residual(x)
        J = prob.jac(x, steps, r0)
    else:
        prob, x, r0, J = lin.prob, lin.x, lin.r0, lin.J
    nf, n_g = prob.nf, prob.n_g
    no = prob.prob.no if nf else 0
    nfree = prob.prob.y.size if nf else 0
    # rows of each run: its samples (free: all channels, then step: both moments) and the
    # prior row of its clock offset
    rows: list[np.ndarray] = []
    for r in range(nf):
        a, b = prob.prob.offsets[r], prob.prob.offsets[r + 1]
        extra = [nfree + prob.n_step_rows + r] if prob.n_s else []
        rows.append(np.concatenate([np.arange(a * no, b * no), np.asarray(extra, int)]))
    at = nfree
    for st in data.step:
        rows.append(np.arange(at, at + 2 * st.win.size))
        at += 2 * st.win.size
    own = [np.concatenate([n_g + 4 * r + np.arange(4), [prob.i_s + r] if prob.n_s else []]).astype(int)
           for r in range(nf)] + [np.zeros(0, int)] * len(data.step)
    cols, ecols, moved, efields = [], {}, {}, {}
    base_vals = dict(prob.evalues0)
    for n in names:
        on, spec, start = Effects.only(n), EFFECTS[n], {**effect_start(n), **dict((ends or {}).get(n, {}))}
        idx, units = [], {}
        for f in effect_fields(n):
            if f in unfitted_fields(n, data, tables):
                continue
            # this field at the refits' small start (close enough to zero for the secant
            # to be the derivative there, off the boundary), the effect's shapes with it,
            # its other magnitudes off
            vals = {k: float(getattr(on, k)) for k in spec.fields if k not in spec.magnitude_fields}
            vals[f] = float(start[f])
            prob.evalues0 = {**base_vals, **vals}
            c = prob.residual(x) - r0
            prob.evalues0 = base_vals
            idx.append(len(cols))
            units[f] = float(start[f])
            cols.append(np.where(np.isfinite(c), c, 0.0))
        ecols[n] = n_g + np.asarray(idx, int)
        efields[n] = units
        mv = np.zeros(len(rows), bool)
        for i in idx:
            mv |= np.array([10.0 * np.max(np.abs(cols[i][rw]), initial=0.0) > AFFECT for rw in rows])
        moved[n] = mv if lin is None else lin.moved[n]
    E = np.column_stack(cols) if cols else np.zeros((r0.size, 0))
    n_e = E.shape[1]
    D = n_g + n_e + (prob.n_x - n_g) + 1
    K = np.zeros((len(rows), D, D))
    for i, rw in enumerate(rows):
        oc = own[i]
        A = np.column_stack([J[rw][:, :n_g], E[rw], J[rw][:, oc], r0[rw]])
        g = np.concatenate([np.arange(n_g + n_e), n_e + oc, [D - 1]])
        K[i][np.ix_(g, g)] = gram(A)[0]
    own_g = [n_e + oc for oc in own]
    return _Blocks(K=K, n_g=n_g, ecols=ecols, efields=efields, own=own_g, moved=moved, run_ids=data.run_ids,
                   prob=prob, x=x, chi_ref=float(r0 @ r0), n_e=n_e, J=J, r0=r0, rows=rows, own_j=own)


def _scaled_inverse(H: np.ndarray) -> np.ndarray:
    """Pseudo-inverse of a symmetric normal matrix, solved at unit diagonal: its columns
    (angles, rates, moments, clock offsets) differ by orders of magnitude in size."""
    d = np.sqrt(np.clip(np.diag(H), 0.0, None))
    d = np.where(d > 0, d, 1.0)
    return np.linalg.pinv(H / np.outer(d, d), rcond=1e-12, hermitian=True) / np.outer(d, d)


def _solve(K: np.ndarray, cols: np.ndarray, w: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """The step ``d`` over ``cols`` minimising ``|r + J d|^2 + sum w (d - m)^2`` from the
    summed Gram ``K``; returns d, the data rows' chi-square at d, and the inverse of the
    normal matrix."""
    Hd = K[np.ix_(cols, cols)]
    g = K[cols, -1]
    Hi = _scaled_inverse(Hd + np.diag(w))
    d = Hi @ (w * m - g)
    chi = float(K[-1, -1] + 2 * d @ g + d @ Hd @ d)
    return d, chi, Hi


def _heldout_chi2(Kr: np.ndarray, cols: np.ndarray, d: np.ndarray, own: np.ndarray) -> float:
    """The chi-square of one withheld run under the step ``d`` over ``cols``, its own
    nuisances refitted (linearly) with the model held."""
    u_idx = np.concatenate([cols, [Kr.shape[0] - 1]])
    u = np.concatenate([d, [1.0]])
    chi = float(u @ Kr[np.ix_(u_idx, u_idx)] @ u)
    if own.size:
        b = Kr[np.ix_(own, u_idx)] @ u
        chi -= float(b @ _scaled_inverse(Kr[np.ix_(own, own)]) @ b)
    return chi


def _gains(bl: _Blocks, name: str, splits: Sequence[tuple[Sequence[str], Sequence[str]]],
           anchor_g: np.ndarray, colour: float, fold_anchor: float) -> tuple[float, float, dict[str, float], np.ndarray]:
    """(screened held-out gain, screened LR, the fields' estimate on all runs, the step
    of the reference's parameter vector with them) of candidate ``name``."""
    ix = {r: i for i, r in enumerate(bl.run_ids)}
    G = np.arange(bl.n_g)
    ec = bl.ecols[name]
    if ec.size == 0:
        return 0.0, 0.0, {}, np.zeros(bl.x.size)

    def model(runs: Sequence[int], with_e: bool, w: np.ndarray, m: np.ndarray):
        """The step on ``runs`` (the globals, the effect's columns with ``with_e``, the
        runs' own nuisances), anchored at ``m`` with weights ``w`` over the globals and
        the effect's columns."""
        own = np.concatenate([bl.own[i] for i in runs]) if runs else np.zeros(0, int)
        cols = np.concatenate([G, ec if with_e else np.zeros(0, int), own]).astype(int)
        k = cols.size - own.size
        return _solve(bl.K[list(runs)].sum(axis=0), cols, np.concatenate([w[:k], np.zeros(own.size)]),
                      np.concatenate([m[:k], np.zeros(own.size)])), cols

    every = list(range(len(bl.run_ids)))
    none = np.zeros(G.size + ec.size)
    (_d0, chi0, _h0), _c0 = model(every, False, none, none)
    (d1, chi1, Hi), c1 = model(every, True, none, none)
    lr = (chi0 - chi1) / colour
    nb, nc = G.size, G.size + ec.size
    # the fold refits are anchored at the full fit, fold_anchor of its standard errors wide
    sd_e = np.sqrt(np.clip(np.diag(Hi)[nb:nc], 0.0, None) * max(colour, 1.0)) * fold_anchor
    w_e = np.where(sd_e > 0, 1.0 / np.where(sd_e > 0, sd_e, 1.0) ** 2, 0.0)
    w_b = np.concatenate([anchor_g, np.zeros(ec.size)])
    w_c = np.concatenate([anchor_g, w_e])
    gain = 0.0
    for train, test in splits:
        tr = [ix[r] for r in train if r in ix]
        te = [ix[r] for r in test if r in ix and bl.moved[name][ix[r]]]
        if not tr or not te:
            continue
        (db, _cb, _hb), cb_cols = model(tr, False, w_b, none)
        (dc, _cc, _hc), cc_cols = model(tr, True, w_c, d1[:nc])
        for i in te:
            gain += (_heldout_chi2(bl.K[i], cb_cols[:nb], db[:nb], bl.own[i])
                     - _heldout_chi2(bl.K[i], cc_cols[:nc], dc[:nc], bl.own[i]))
    # a column's unit is its field's value at the secant's end; a second-order blowing
    # response acts as its time scale 1/wn, so its wn is that value over the step
    est = {f: (float(v / a) if a > 0 else float("inf")) if f == "blowing_wn" else float(a * v)
           for (f, v), a in zip(bl.efields[name].items(), d1[nb:nc])}
    return float(gain), float(lr), est, _to_x(bl, c1, d1)


def _to_x(bl: _Blocks, cols: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The step ``d`` over the Gram's columns ``cols`` as a step of the reference's
    parameter vector (its globals and nuisances; the effects' columns dropped)."""
    dx = np.zeros(bl.x.size)
    for c, v in zip(cols, d):
        if c < bl.n_g:
            dx[c] = v
        elif c >= bl.n_g + bl.n_e:
            dx[c - bl.n_e] = v
    return dx


def _step_chi2(bl: _Blocks, dx: np.ndarray, values: Mapping[str, float]) -> float:
    """The reference's chi-square, simulated, after the step ``dx`` with the effect
    fields ``values`` on (clipped to their refit bounds)."""
    p = bl.prob
    base = dict(p.evalues0)
    p.evalues0 = {**base, **{f: float(np.clip(v, *EFFECT_BOUNDS.get(f, (-np.inf, np.inf))))
                             for f, v in values.items() if np.isfinite(v)}}
    try:
        r = p.residual(bl.x + dx)
    finally:
        p.evalues0 = base
    c = float(r @ r)
    return c if np.isfinite(c) else np.inf


def screen_candidates(settings: Any, data: GapData, tables: StaticTables, ref: RefitResult,
                      fixed: Mapping[str, float], names: Sequence[str],
                      splits: Sequence[tuple[Sequence[str], Sequence[str]]], colour: float) -> dict[str, Screen]:
    """The screen of every candidate of ``names`` on top of ``ref`` (the effects
    ``fixed`` held), ranked, with which are refitted (:func:`keep`).

    ``settings`` is the diagnosis's :class:`~ftbsysid.gap.diagnose.GapSettings`
    (``min_gain``, ``fold_anchor``), ``splits`` the folds' (train, test) run ids,
    ``colour`` the noise colour."""
    if not names:
        return {}
    bl = _blocks(data, tables, ref, fixed, names)
    sd_g = _global_sd(ref, bl.n_g, colour, settings.fold_anchor)
    anchor_g = np.where(sd_g > 0, 1.0 / np.where(sd_g > 0, sd_g, 1.0) ** 2, 0.0)
    raw = {n: _gains(bl, n, splits, anchor_g, colour, settings.fold_anchor) for n in names}
    # every candidate's column again as a secant to its own Gauss-Newton step: a secant
    # to the small start can be far steeper than the derivative near a small effect, and
    # its step and gain far too small (gauss_newton_start)
    gn = {n: gauss_newton_start(bl, n, raw[n][2], colour) for n in names}
    ends = {n: g[2] for n, g in gn.items() if g[2] and g[2] != bl.efields[n]}
    if ends:
        bl2 = _blocks(data, tables, ref, fixed, list(ends), ends=ends, lin=bl)
        raw.update({n: _gains(bl2, n, splits, anchor_g, colour, settings.fold_anchor) for n in ends})
    bar = settings.min_gain * colour
    order = sorted(names, key=lambda n: -raw[n][0])
    kept = keep([raw[n][0] for n in order], bar)
    # the check of the linearisation: every candidate's step on all runs, simulated,
    # against the reference's own step (the linear model predicts both)
    every = np.arange(len(bl.run_ids))
    own = np.concatenate([bl.own[i] for i in every]).astype(int)
    cols0 = np.concatenate([np.arange(bl.n_g), own])
    d0, chi0, _h = _solve(bl.K.sum(axis=0), cols0, np.zeros(cols0.size), np.zeros(cols0.size))
    c0 = _step_chi2(bl, _to_x(bl, cols0, d0), {})
    trusted = not (bl.chi_ref - chi0 > bar and bl.chi_ref - c0 < 0.5 * (bl.chi_ref - chi0))
    out = {}
    for i, (n, k) in enumerate(zip(order, kept)):
        checked = c0 - _step_chi2(bl, raw[n][3], raw[n][2]) if raw[n][2] else 0.0
        out[n] = Screen(n, raw[n][0], raw[n][1], raw[n][2], checked, rank=i + 1,
                        refitted=bool(k or not trusted or checked >= KEEP_BAR * bar), start=gn[n][0],
                        start_se=gn[n][1])
    return out


def _secant_columns(bl: _Blocks, name: str, ends: Mapping[str, float]) -> np.ndarray:
    """The residual's change from the reference to effect ``name`` with each field of
    ``ends`` at its value (one column per field; the effect's shapes typical, its
    other magnitudes off)."""
    on, spec = Effects.only(name), EFFECTS[name]
    shapes = {k: float(getattr(on, k)) for k in spec.fields if k not in spec.magnitude_fields}
    base = dict(bl.prob.evalues0)
    cols = []
    for f, u in ends.items():
        bl.prob.evalues0 = {**base, **shapes, f: float(u)}
        try:
            c = bl.prob.residual(bl.x) - bl.r0
        finally:
            bl.prob.evalues0 = base
        cols.append(np.where(np.isfinite(c), c, 0.0))
    return np.column_stack(cols)


def _step_on_all(bl: _Blocks, E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Gauss-Newton step on all runs over the reference's globals, every run's own
    nuisances and the columns ``E``: the multipliers of ``E``'s columns and their
    inverse normal matrix (white noise)."""
    n_g, m = bl.n_g, E.shape[1]
    n_own = sum(oc.size for oc in bl.own_j)
    D = n_g + m + n_own + 1
    H = np.zeros((D, D))
    at = n_g + m
    for rw, oc in zip(bl.rows, bl.own_j):
        A = np.column_stack([bl.J[rw][:, :n_g], E[rw], bl.J[rw][:, oc], bl.r0[rw]])
        g = np.concatenate([np.arange(n_g + m), at + np.arange(oc.size), [D - 1]]).astype(int)
        H[np.ix_(g, g)] += gram(A)[0]
        at += oc.size
    cols = np.arange(D - 1)
    d, _chi, Hi = _solve(H, cols, np.zeros(cols.size), np.zeros(cols.size))
    return d[n_g:n_g + m], Hi[n_g:n_g + m, n_g:n_g + m]


#: Secants of :func:`gauss_newton_start` at most.
SECANT_ITERATIONS = 4
#: ... stopped when every field's step lies within this fraction of its secant's end [-].
SECANT_RTOL = 0.05
#: A secant's end is at least this fraction of the screen's (its small start) from 0: a
#: shorter one would difference the simulation at its rounding error.
SECANT_FLOOR = 1e-3


def gauss_newton_start(bl: _Blocks, name: str, estimate: Mapping[str, float],
                       colour: float) -> tuple[dict[str, float], dict[str, float], dict[str, float]]:
    """The Gauss-Newton step of effect ``name``'s fields on all runs (the reference's
    globals, initial conditions and clock offsets free beside them), its column a
    secant from 0 to the step itself, its standard errors, and the last secant's ends
    (empty where the screen's column was kept) [the fields' units].

    The screen's column is a secant to a tenth of the typical magnitude. For an effect
    far smaller than that its slope can be far from the derivative near 0 (a Coulomb
    torque of a twentieth of the secant's end that changes a divergent motion: the
    secant's step was seen 20 times too small), so the step is repeated with the
    column a secant to the last step (regula falsi on the linearised base), until the
    step lands within :data:`SECANT_RTOL` of its secant's end. At that fixed point the
    effect's signature is exact at the step and only the base is linearised. A field
    whose sign is fixed (>= 0) and whose step points below 0 stops the iteration (the
    step is returned as is: no start, :func:`ftbsysid.gap.starts.projection_starts`).
    A second-order blowing response (its column in the time scale ``1/wn``) keeps the
    screen's step.
    """
    units = dict(bl.efields.get(name, {}))
    est = {f: float(v) for f, v in estimate.items() if np.isfinite(v)}
    if not units or set(est) != set(units) or "blowing_wn" in units:
        return est, {}, {}
    se: dict[str, float] = {}
    used: dict[str, float] = {}
    for _it in range(SECANT_ITERATIONS):
        ends = {}
        for f, a in est.items():
            lo, hi = EFFECT_BOUNDS.get(f, (-np.inf, np.inf))
            floor = SECANT_FLOOR * abs(units[f])
            if a < 0.0 <= lo:
                return est, se, used
            ends[f] = float(np.clip(np.sign(a or 1.0) * max(abs(a), floor), lo, hi))
        if se and all(abs(est[f] - ends[f]) <= SECANT_RTOL * abs(ends[f]) for f in ends):
            break
        d, Hi = _step_on_all(bl, _secant_columns(bl, name, ends))
        used = ends
        est = {f: float(u * a) for (f, u), a in zip(ends.items(), d)}
        se = {f: float(abs(u) * np.sqrt(max(Hi[i, i], 0.0) * max(colour, 1.0))) for i, (f, u) in enumerate(ends.items())}
    return est, se, used


def _global_sd(ref: RefitResult, n_g: int, colour: float, inflate: float) -> np.ndarray:
    """The fold refits' anchor widths of the globals (``RefitResult.anchor``), in the
    order of the linearised problem's columns (0: no anchor)."""
    a = ref.anchor(inflate, colour)
    names = ref.model_names[:n_g]
    return np.array([a[n][1] if n in a else 0.0 for n in names] + [0.0] * (n_g - len(names)))


def keep(gains: Sequence[float], bar: float) -> list[bool]:
    """Which of ``gains`` (sorted, best first) are refitted: the first :data:`KEEP_TOP`,
    those above :data:`KEEP_BAR` times ``bar`` [noise units], and, when the best is
    above that too, those within :data:`KEEP_FACTOR` of the best."""
    best = gains[0] if gains else 0.0
    # the best's fraction only when the best itself could matter: a fraction of a
    # noise-sized best is noise
    near = best >= KEEP_BAR * bar
    return [i < KEEP_TOP or g >= KEEP_BAR * bar or (near and g >= KEEP_FACTOR * best)
            for i, g in enumerate(gains)]


def screened_out(ref: RefitResult, name: str, fixed: Mapping[str, float]) -> RefitResult:
    """The full fit of a candidate that is not refitted: the reference model, its effect
    at 0 (``floored``, as a refit that finds nothing better than the base)."""
    off = {f: 0.0 for f in effect_fields(name)}
    return RefitResult(name, ref.theta, off, ref.ics, ref.chi2, ref.n, ref.n_params + len(off),
                       np.full((len(off), len(off)), np.nan), ref.converged, 0, ref.shifts, floored=True,
                       fixed=dict(fixed))
