"""Closed-loop runs as the gap diagnosis (and the free fit) read them."""

from __future__ import annotations

import numpy as np
import pytest

import ftbsysid
from ftbsysid.datasets import CampaignSpec, load_truth, make_campaign
from dataclasses import replace

from ftbsysid.fits.free import prepare_free_runs
from ftbsysid.gap.data import FREE_COLUMNS, GapData
from ftbsysid.gap.refit import refit, residuals_by_run


@pytest.fixture(scope="module")
def closed_loop_campaign(tmp_path_factory):
    """One closed-loop run (the truth's LQR loop released at 38, 14 deg) and nothing else."""
    plan = {"phi_sweep_deg": [], "gamma_sweep_deg": [], "grid_phi_deg": [], "grid_gamma_deg": [],
            "phi_sweep_cmu": [], "gamma_sweep_cmu": [], "cmu_sweep": [], "cmu_sweep_phi_deg": [], "grid_cmu": [],
            "step_cmu": [], "n_free": 0, "n_closed_loop": 1, "closed_loop_s": 1.5}
    folder = tmp_path_factory.mktemp("cl")
    make_campaign(folder, seed=3, spec=CampaignSpec.from_dict({"plan": plan}), overwrite=True, truth_series=True)
    return folder


def test_lags_start_from_the_blowing_before_release(closed_loop_campaign):
    """The controller switches on at release: the blowing lags were steady at the locked
    record's command (none), not at the first command of the loop.

    Derivation of the bounds: replaying the truth's own command with the model at the
    truth and the four initial conditions fitted (as the diagnosis does), the measured phi
    and gamma differ from the model only by the potentiometer noise: rms/noise 1, up to
    the noise floor's own error (some 10 %). Lags started at the first command begin a
    whole blowing transient off (C_mu jumps by the loop's first command, about 0.02).
    Measured on this seed: 1.11 and 1.13 against 7.9 and 5.2 (bounds 1.25 and 2).
    """
    camp = ftbsysid.load_campaign(closed_loop_campaign)
    truth = load_truth(closed_loop_campaign)
    (run,) = camp.closed_loop
    (d,) = prepare_free_runs([run], FREE_COLUMNS)
    assert d.cmu_pre == pytest.approx(0.0, abs=1e-9)
    assert abs(d.cmu[0]) > 1e-3  # the loop commands blowing at once
    ts = truth.series(run.run_id)
    i0 = int(np.argmin(np.abs(ts["t"] - d.t0)))
    # the truth's command: the blowing log's record of a faster controller aliases its
    # chatter, which is not what is tested here
    d = replace(d, cmu=np.ascontiguousarray(ts["cmu_command"][i0:i0 + d.t.size]))
    tables = truth.tables()

    def rms(cmu_pre):
        data = GapData((replace(d, cmu_pre=cmu_pre),), ())
        # initial conditions fitted, the model held at the truth (as the diagnosis does)
        f = refit(data, tables, truth.spec.model, fix_globals=True, max_nfev=30)
        return np.sqrt(np.mean(residuals_by_run(data, tables, f)[d.run_id][:, :2] ** 2, axis=0))  # phi, gamma

    assert np.all(rms(d.cmu_pre) < 1.25)
    assert np.max(rms(float(d.cmu[0]))) > 2.0
