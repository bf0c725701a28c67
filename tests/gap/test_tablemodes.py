"""A candidate's evidence with the static table's uncertainty free beside it, on
constructed residuals: a misfit a plausible table change gives is not the candidate's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftbsysid.gap.tablemodes import region_table_modes, table_free_cost


def _case(in_span: bool):
    """2000 unit-noise residuals ``e``; 5 table modes ``J`` (each moves the residuals by
    sqrt(2000 x 0.05) = 10 noise units per prior sd); a base misfit ``m`` of 900 chi-square
    units, either a table change of 3 prior sd along the first mode (|z|^2 = 9) or a shape
    orthogonal to every mode; the candidate removes it exactly."""
    rng = np.random.default_rng(11)
    n = 2000
    e = rng.standard_normal(n)
    J = rng.standard_normal((n, 5)) * math.sqrt(0.05)
    J -= np.outer(e, e @ J) / (e @ e)  # modes orthogonal to the noise: exact figures
    if in_span:
        m = J[:, 0] * (30.0 / np.linalg.norm(J[:, 0]))
    else:
        v = rng.standard_normal(n)
        Q, _ = np.linalg.qr(np.column_stack([e, J]))
        v -= Q @ (Q.T @ v)
        m = v * (30.0 / np.linalg.norm(v))
    return e + m, e, J


def test_a_misfit_a_plausible_table_gives_leaves_the_candidate_little_evidence():
    """Against the noise alone the candidate's likelihood ratio is 900 (|m|^2). With the
    modes free, a misfit along a mode is fitted by z ~ 3 prior sd at a cost of about 9 in
    the prior: the candidate's ratio falls below 10 (p ~ 1e-3 for one field, no longer
    beyond alpha^2 = 1e-6). A misfit no mode can give keeps all of its 900."""
    r_b, r_c, J = _case(in_span=True)
    lr = float(r_b @ r_b - r_c @ r_c)
    assert lr == pytest.approx(900.0, rel=1e-6)
    lr_t = table_free_cost(r_b, J, 1.0) - table_free_cost(r_c, J, 1.0)
    assert 0.0 < lr_t < 10.0
    r_b, r_c, J = _case(in_span=False)
    assert table_free_cost(r_b, J, 1.0) - table_free_cost(r_c, J, 1.0) == pytest.approx(900.0, rel=1e-3)
    # the colour divides the data's share, not the prior's
    assert table_free_cost(r_c, np.zeros((r_c.size, 0)), 2.0) == pytest.approx(float(r_c @ r_c) / 2)


def test_no_database_no_modes():
    import types

    data = types.SimpleNamespace(free=[1])
    assert region_table_modes(None, data) == ()
    assert region_table_modes(object(), data) == ()


def test_the_database_modes_move_the_free_runs_where_they_go(small_campaign):
    """On a generated campaign with its own static database: modes over the region the free
    runs visit, each a column of the residuals' sensitivity that moves some run by more
    than a tenth of the noise per prior sd (the free fit is sensitive to the table), and
    none of them NaN."""
    import ftbsysid
    from ftbsysid.datasets import load_truth
    from ftbsysid.fits.static import build_static_database
    from ftbsysid.gap.data import gap_data
    from ftbsysid.gap.refit import RefitResult
    from ftbsysid.gap.tablemodes import mode_sensitivity
    from ftbsysid.model.params import pack_params

    camp = ftbsysid.load_campaign(small_campaign)
    db = build_static_database(camp)
    data = gap_data(camp).subset([d.run_id for d in gap_data(camp).free][:2])
    modes = region_table_modes(db, data)
    assert 0 < len(modes) <= 2 * 12
    fit = RefitResult(None, pack_params(load_truth(small_campaign).spec.model), {}, {}, 0.0, 0, 0,
                      np.zeros((0, 0)), True, 0)
    tm = mode_sensitivity(data, db.tables, fit, modes[:4])
    assert tm.n_modes == 4 and tm.J.shape[1] == 4 and np.all(np.isfinite(tm.J))
    assert np.max(np.abs(tm.J)) > 0.1
