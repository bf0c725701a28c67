"""The one-run check: a candidate whose held-out gain is one run's must show its signature
beyond that run's own freedom before it is named."""

from __future__ import annotations

import numpy as np
import pytest

from ftbsysid.gap.isolation import isolation_verdict, run_gains


def test_run_gains_are_per_run_over_the_runs_given():
    before = {"a": np.full((10, 2), 2.0), "b": np.ones((10, 2)), "c": np.ones((10, 2))}
    after = {"a": np.ones((10, 2)), "b": np.ones((10, 2)), "c": np.zeros((10, 2))}
    assert run_gains(before, after, {"a", "b", "x"}) == {"a": 60.0, "b": 0.0}


def test_a_gain_in_one_run_that_its_own_freedom_gives_is_set_aside():
    """Run b carries 90 % of the gain, 30 units elsewhere (above min_gain 10): passes. No
    gain elsewhere, and in b the candidate gains 400 where b's own parameters gain 450
    (an effect nested in that freedom): set aside, with the run and the figures in the
    reason. The same with the candidate at 800 in b (beyond its own 450: a signature no
    parameter of the run's own gives, as a tubing moment beyond 40 deg): passes."""
    ok = isolation_verdict("blowing_dependent_damping", "b", 0.9, 30.0, 400.0, 450.0, 10.0)
    assert ok.passed and ok.reason == ""
    bad = isolation_verdict("blowing_dependent_damping", "b", 1.0, 0.0, 400.0, 450.0, 10.0)
    assert not bad.passed
    assert "100 % of its held-out gain is in run b" in bad.reason and "450" in bad.reason
    assert bad.to_dict()["run"] == "b" and bad.to_dict()["passed"] is False
    assert isolation_verdict("tubing_stiffness_roll", "b", 1.0, 0.0, 800.0, 450.0, 10.0).passed
    # within min_gain of its own freedom is not beyond it
    assert not isolation_verdict("x", "b", 1.0, 5.0, 455.0, 450.0, 10.0).passed
