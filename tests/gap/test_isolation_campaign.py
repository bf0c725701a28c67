"""The one-run check on a generated campaign whose one blown free run flies on a wrong
table."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.mark.slow
def test_a_wrong_table_in_the_one_blown_run_is_not_named_as_a_blowing_dependent_damping(
        tmp_path_factory, small_plan):
    """A campaign of 4 free runs, one of them blown (C_mu 0.02), no effect; the base gets
    the true model and tables whose blowing increment is 1.5 times the truth's: only the
    blown free run sees the error (the step runs' gain is projected out). The
    blowing-dependent damping acts in that run alone, and a damping offset of it absorbs
    part of the table's error; the run's own damping gives the same, so it is set aside
    with the run named, and not claimed. The bar on the gap closed is lowered to 0.2
    (the candidate closes about 0.4 of the blown run's excess) so that the one-run check
    alone stands between the candidate and the verdict."""
    import copy

    import ftbsysid
    from ftbsysid.datasets import CampaignSpec, load_truth, make_campaign
    from ftbsysid.gap import GapDiagnosis, GapSettings
    from ftbsysid.model import StaticTables

    d = copy.deepcopy(small_plan)
    d["plan"]["n_free"] = 4
    d["plan"]["free_cmu"] = [0.0, 0.0, 0.0, 0.02]
    d["plan"]["step_cmu"] = [[0.0, 0.02], [0.0, -0.02]]
    out = tmp_path_factory.mktemp("gap_iso")
    make_campaign(out, seed=3, spec=CampaignSpec.from_dict(d), truth_series=False)
    truth = load_truth(out)
    t = truth.tables()
    i0 = int(np.flatnonzero(t.cmu == 0.0)[0])
    wrong = StaticTables(t.phi, t.gamma, t.cmu, t.M_phi + 0.5 * (t.M_phi - t.M_phi[:, :, i0:i0 + 1]),
                         t.M_gamma + 0.5 * (t.M_gamma - t.M_gamma[:, :, i0:i0 + 1]))
    res = GapDiagnosis(GapSettings(candidates=("blowing_dependent_damping",), second_round=False,
                                   min_closed=0.2)).fit(
        ftbsysid.load_campaign(out), base=truth.spec.model, tables=wrong)
    c = res.candidates[0]
    assert res.verdict["effect"] != "blowing_dependent_damping"
    assert not c.qualifies and "cannot tell it from that run's own misfit" in c.note
    assert "blowing_dependent_damping" in res.verdict["set_aside"]
