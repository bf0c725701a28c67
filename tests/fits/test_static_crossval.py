"""The held-out check of the static surfaces (ftbsysid.fits.static.crossval).

Truths: (1) on holds of a smooth surface with white hold noise of known SE, the GP's
held-out z has rms near 1 (the posterior is then honest by construction: a Matern 5/2 GP
with REML hyperparameters on a surface it represents well); (2) a feature that sits on
one grid row only cannot be predicted once that row is left out, and the check says so
(|z| above 2 on every hold of the row) while leaving single holds out, which keeps the
rest of the row, predicts them better.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from ftbsysid.fits.static.crossval import GROUPINGS, holdout_check
from ftbsysid.fits.static.holds import HoldArrays
from ftbsysid.fits.static.surfaces import fit_zero_surface, make_levels

D = np.pi / 180


def _holds(fun, se: float, seed: int) -> pd.DataFrame:
    """A sweep along phi, one along gamma and an off-axis grid (one run), unblown."""
    rng = np.random.default_rng(seed)
    pts = ([("sw_phi", p, 0.0) for p in range(-30, 31, 5)] + [("sw_gam", 0.0, g) for g in range(-25, 26, 5)]
           + [("grid", p, g) for p in (-30, -15, 15, 30) for g in (-20, -10, 10, 20)])
    rows = []
    for i, (run, p, g) in enumerate(pts):
        m1, m2 = fun(p * D, g * D)
        rows.append({"run_id": run, "hold": i, "phi": p * D, "gamma": g * D, "cmu": 0.0, "cmu_set": 0.0,
                     "M_phi": m1 + se * rng.standard_normal(), "M_phi_se": se,
                     "M_gamma": m2 + 5 * se * rng.standard_normal(), "M_gamma_se": 5 * se})
    return pd.DataFrame(rows)


def _check(df: pd.DataFrame, by: str):
    h = HoldArrays.of(df)
    lab = np.zeros(len(df), int)
    levels = make_levels(lab, np.array([0.0]), h.X)
    fit_zero_surface(levels[0], h)
    return holdout_check(df, levels, levels[0], by)


def _smooth(p, g):
    return -0.025 * p + 0.022 * g + 0.01 * np.sin(2 * p) * g, -0.143 * p + 0.143 * g + 0.05 * p**3


@pytest.mark.parametrize("by", ["hold", "row"])
def test_held_out_z_is_near_one_on_a_surface_the_gp_represents(by):
    zs = []
    for seed in range(4):
        chk = _check(_holds(_smooth, 1e-4, seed), by)
        zs += [chk.summary[c]["rms_z"] for c in ("M_phi", "M_gamma")]
        assert chk.summary["M_phi"]["n"] == 40
    assert 0.6 < float(np.median(zs)) < 1.5, zs


def test_a_feature_on_one_row_is_caught_when_that_row_is_left_out():
    def bumped(p, g):
        m1, m2 = _smooth(p, g)
        bump = np.exp(-((p - 15 * D) / (3 * D)) ** 2) * (np.abs(g) > 5 * D)
        return m1 + 6e-3 * bump, m2
    df = _holds(bumped, 1e-4, 0)
    row = _check(df, "row")
    r = row.rows
    on_row = (np.round(np.degrees(r["phi"])) == 15) & (r["run_id"] == "grid")
    assert np.nanmin(np.abs(r.loc[on_row, "M_phi_z"])) > 2.0
    # leaving single holds out keeps the rest of the row, which carries the feature
    single = _check(df, "hold").rows
    assert np.median(np.abs(single.loc[on_row, "M_phi_z"])) < np.median(np.abs(r.loc[on_row, "M_phi_z"]))
    assert row.summary["M_phi"]["worst_phi_deg"] == pytest.approx(15.0)
    # M_gamma has no bump: its held-out z stays honest
    assert row.summary["M_gamma"]["rms_z"] < 2.0


def test_the_summary_names_its_grouping_and_is_json_safe():
    import json

    chk = _check(_holds(_smooth, 1e-4, 1), "column")
    d = chk.to_dict()
    assert d["by"] == "column" and set(d["summary"]) == {"M_phi", "M_gamma"}
    json.dumps(d, allow_nan=False)
    assert chk.report_lines() and all("held-out holds (by column)" in line for line in chk.report_lines())
    with pytest.raises(ValueError, match="by"):
        holdout_check(pd.DataFrame(), [], None, "sweep")
    assert GROUPINGS == ("hold", "row", "column", "run")
