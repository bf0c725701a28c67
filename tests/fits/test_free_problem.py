"""The free fit's output-error problem (ftbsysid.fits.free.OutputErrorProblem).

Truths: its Jacobian from the compiled forward sensitivities equals its finite-difference
path, and its table-mode steps equal the table moved by the same z.
"""

from __future__ import annotations

import numpy as np
import pytest

from ftbsysid.model import PACKED_NAMES, PAPER_TABLE1, StaticTables, initial_state, pack_params
from ftbsysid.model.effects import NO_EFFECTS_ARRAY
from ftbsysid.model.sensitivity import simulate_sens_raw

H = 1e-3


def _field(p, g, c):
    """A smooth nonlinear static field with attitude-dependent blowing increments."""
    m1 = -0.025 * p + 0.022 * g - 0.03 * p**2 * g + 0.02 * np.sin(3 * p) * g + (0.28 + 0.5 * g) * c
    m2 = -0.143 * p + 0.143 * g + 0.05 * p**2 - 0.3 * g**2 * p + (5.05 - 2.0 * p) * c
    return m1, m2


@pytest.fixture(scope="module")
def tables() -> StaticTables:
    return StaticTables.from_function(_field, np.radians(np.arange(-110, 111, 10.0)),
                                      np.radians(np.arange(-35, 36, 5.0)), [-0.02, -0.01, 0.0, 0.01, 0.02])


def _run(th, tables, t_cat, c_cat, off, x0s, kmax=1):
    """The simulator's outputs (all 12 columns) of concatenated runs."""
    n = t_cat.size
    cols = np.arange(12, dtype=np.int64)
    out = np.empty((n, 12))
    sout = np.empty((n, cols.size, 0))
    stops = np.empty(len(off) - 1, np.int64)
    simulate_sens_raw(th, tables.packed(), t_cat, c_cat, off, x0s, np.zeros(0, np.int64), cols, out, sout,
                      stops, kmax=kmax, initial_conditions=False)
    return out, sout, stops


def test_free_fit_jacobian_equals_finite_differences(tables, monkeypatch) -> None:
    """The free fit's Jacobian (``OutputErrorProblem.sensitivities``) from the forward
    sensitivities against its finite-difference path (central, steps 1e-4 of each
    parameter's scale as the fit uses): agreement to the differences' truncation error,
    ~ (1e-4)^2 relative; 1e-5 of each column's largest entry allowed. Both on RK4 at the
    sample grid (``kmax`` 1); the globals and every run's initial conditions."""
    from ftbsysid.fits import free as ff
    from ftbsysid.model import FREE_FIT_NAMES

    p = PAPER_TABLE1
    t = np.arange(800) * H
    data = []
    for r, (ph, ga) in enumerate([(0.05, 0.02), (-0.03, 0.04)]):
        cmu = np.where(t > 0.3, 0.004 * (r + 1), 0.0)
        x0 = initial_state(p, tables, ph, ga, 0.1, -0.05)
        out = _run(pack_params(p), tables, t, cmu, np.array([0, t.size]),
                   np.concatenate([x0, [0.0, 0.0]])[None], kmax=1)[0]
        data.append(ff.FreeRunData(run_id=f"r{r}", path="-", t0=0.0, t=t, y=out[:, :2].copy(), cmu=cmu,
                                   x0=np.array([ph, ga, 0.1, -0.05]), sigma=np.array([4e-4, 2e-4]), t_stop=None))
    vary = [PACKED_NAMES.index(n) for n in FREE_FIT_NAMES]
    prob = ff.OutputErrorProblem(data, tables, pack_params(p), vary, ("phi", "gamma"), (), 0, NO_EFFECTS_ARRAY)
    prob.kmax = 1
    scale = np.concatenate([[max(abs(pack_params(p)[i]), ff.PARAM_SCALE[PACKED_NAMES[i]]) for i in vary],
                            np.tile(ff.NUISANCE_SCALE, 2)])
    steps = np.concatenate([1e-4 * scale[:8], np.tile([1e-5, 1e-5, 1e-4, 1e-4], 2)])
    x = np.concatenate([pack_params(p)[vary], data[0].x0, data[1].x0]) * (1 + 1e-3)
    assert prob.analytic()
    S = prob.sensitivities(x, steps, central=True)
    monkeypatch.setattr(ff.OutputErrorProblem, "analytic", lambda self: False)
    S_fd = prob.sensitivities(x, steps, central=True)
    scale = np.abs(S_fd).max(axis=0)
    assert np.all(scale > 0)
    np.testing.assert_array_less(np.abs(S - S_fd).max(axis=0), 1e-5 * scale)


def test_table_mode_steps_equal_the_moved_table(tables) -> None:
    """The Jacobian's table-mode columns move one mode at a time from the current z
    (``OutputErrorProblem.mode_step``); that must be the table and initial lags of the moved z."""
    from ftbsysid.fits import free as ff

    rng = np.random.default_rng(3)
    shape = tables.M_phi.shape
    modes = [(1e-3 * rng.standard_normal(shape), 1e-3 * rng.standard_normal(shape)) for _ in range(3)]
    p = PAPER_TABLE1
    t = np.arange(300) * H
    data = [ff.FreeRunData(run_id=f"r{r}", path="-", t0=0.0, t=t, y=np.zeros((t.size, 2)),
                           cmu=np.full(t.size, c), x0=np.array([ph, 0.02, 0.0, 0.0]), sigma=np.array([4e-4, 2e-4]),
                           t_stop=None) for r, (ph, c) in enumerate([(0.05, 0.0), (-0.03, 0.006)])]
    prob = ff.OutputErrorProblem(data, tables, pack_params(p), [0, 1], ("phi", "gamma"), modes, 2, NO_EFFECTS_ARRAY)
    z = np.array([0.7, -1.3])
    ic = np.array([d.x0 for d in data])
    for k, dz in ((0, 1e-2), (1, -0.5), (2, 2.0)):
        zp = np.zeros(3)
        zp[:2] = z
        zp[k] += dz
        pk, x0 = prob.mode_step(prob.packed(z), prob.x0s(ic, z), ic, k, dz)
        np.testing.assert_allclose(pk.coef, prob.packed(zp).coef, rtol=0, atol=1e-14)
        np.testing.assert_allclose(x0, prob.x0s(ic, zp), rtol=0, atol=1e-14)


def test_levels_read_follow_the_interpolants_rule() -> None:
    """cmu is read from the two levels around it (piecewise linear, clamped to the axis:
    ``kernel.cmu_weights``), and the no-blowing level always: on the axis 0, 1, 2, 5, 10,
    20 e-3, a blowing of 10.5e-3 reads levels 4, 5; exactly 5e-3, levels 3, 4 (the rule
    puts a node's value in the interval to its right); 30e-3 and -10e-3, the end
    intervals; a range, every level it spans."""
    from ftbsysid.model.tables import cmu_levels_read

    cax = np.array([0.0, 1e-3, 2e-3, 5e-3, 10e-3, 20e-3])
    assert cmu_levels_read(cax, [(10.5e-3, 10.6e-3)]).tolist() == [0, 4, 5]
    assert cmu_levels_read(cax, [(5e-3, 5e-3)]).tolist() == [0, 3, 4]
    assert cmu_levels_read(cax, [(30e-3, 30e-3), (-10e-3, -10e-3)]).tolist() == [0, 1, 4, 5]
    assert cmu_levels_read(cax, [(0.5e-3, 6e-3)]).tolist() == [0, 1, 2, 3, 4]


def test_the_problem_on_its_runs_levels_is_the_full_tables_problem(tables) -> None:
    """A problem holds its table and modes on the cmu levels its runs read: its residuals
    and Jacobian (table modes fitted, the runs blown at 4e-3 after a step and at 6e-3
    throughout) are those of the same problem on every level, to rounding (1e-12)."""
    from ftbsysid.fits import free as ff

    rng = np.random.default_rng(5)
    shape = tables.M_phi.shape
    modes = [(1e-3 * rng.standard_normal(shape), 1e-3 * rng.standard_normal(shape)) for _ in range(3)]
    p = PAPER_TABLE1
    t = np.arange(600) * H
    cmus = [np.where(t > 0.2, 0.004, 0.0), np.full(t.size, 0.006)]
    data = [ff.FreeRunData(run_id=f"r{r}", path="-", t0=0.0, t=t, y=0.01 * rng.standard_normal((t.size, 2)),
                           cmu=c, x0=np.array([0.05 - 0.08 * r, 0.02, 0.1, 0.0]), sigma=np.array([4e-4, 2e-4]),
                           t_stop=None) for r, c in enumerate(cmus)]
    args = (data, tables, pack_params(p), [0, 1, 3], ("phi", "gamma"), modes, 2, NO_EFFECTS_ARRAY)
    sub = ff.OutputErrorProblem(*args)
    full = ff.OutputErrorProblem(*args, levels=np.arange(tables.cmu.size))
    assert sub.levels.tolist() == [2, 3]  # 0 and 0.01 of the axis -0.02 .. 0.02
    x = np.concatenate([pack_params(p)[[0, 1, 3]], data[0].x0, data[1].x0, [0.4, -0.8]])
    np.testing.assert_allclose(sub.residual(x), full.residual(x), rtol=1e-12, atol=1e-12)
    steps = np.full(x.size, 1e-6)
    Js, Jf = sub.jac(x, steps), full.jac(x, steps)
    np.testing.assert_allclose(Js, Jf, rtol=1e-10, atol=1e-10 * np.abs(Jf).max())
    # a second-order blowing response set later can overshoot the runs' blowing: all levels
    from ftbsysid.model import kernel

    eff = NO_EFFECTS_ARRAY.copy()
    eff[kernel.E_BLOW_WN] = 20.0
    sub.eff = eff
    assert sub.levels.size == tables.cmu.size and sub.pk.coef.shape == tables.packed().coef.shape
    assert len(sub.mode_coef) == 3 and sub.mode_coef[0].shape == sub.pk.coef.shape
