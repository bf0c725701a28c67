"""Step-response fit: truth-based checks on synthetic campaigns (fixed seeds), coverage of
the Cramer-Rao sigmas over noise realisations, refusals."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

import ftbsysid
from ftbsysid.datasets import CampaignSpec, load_truth, make_campaign
from ftbsysid.fits.step import (
    NotAStepRun,
    StepFit,
    StepFitError,
    StepFitResult,
    StepNotFound,
    StepTooSmall,
    delayed_lag,
    first_order_lag,
    fitted_curves,
)
from ftbsysid.ingest import Event, Run, RunMeta
from ftbsysid.model.effects import Effects

NO_SWEEPS = {
    "phi_sweep_deg": [], "gamma_sweep_deg": [], "grid_phi_deg": [], "grid_gamma_deg": [],
    "phi_sweep_cmu": [], "gamma_sweep_cmu": [], "cmu_sweep": [], "cmu_sweep_phi_deg": [],
    "grid_cmu": [], "n_free": 0, "step_repeats": 3,
}


def _campaign(tmp_path_factory, name, seed, model, steps, effects=None, post=1.5):
    spec = CampaignSpec.from_dict({"model": model, "plan": {**NO_SWEEPS, "step_cmu": steps,
                                                            "step_post_s": post}})
    if effects is not None:
        spec = dataclasses.replace(spec, effects=effects)
    out = tmp_path_factory.mktemp(name)
    make_campaign(out, seed=seed, spec=spec)
    return ftbsysid.load_campaign(out), load_truth(out)


@pytest.fixture(scope="module")
def camp_a(tmp_path_factory):
    """tau_l = 0.055, tau_n = 0.031 (not the paper's), 3 steps x 3 repeats."""
    return _campaign(tmp_path_factory, "step_a", 5, {"tau_l": 0.055, "tau_n": 0.031},
                     [[0.0, 0.02], [0.0, -0.02], [-0.01, 0.01]])


@pytest.fixture(scope="module")
def camp_b(tmp_path_factory):
    """tau_l = 0.030, tau_n = 0.045 and an 8 ms blowing dead time, 5 steps x 3 repeats."""
    return _campaign(tmp_path_factory, "step_b", 8, {"tau_l": 0.03, "tau_n": 0.045},
                     [[-0.03, 0.03], [0.03, -0.03], [0.0, 0.05], [0.0, -0.05], [-0.02, 0.04]],
                     effects=Effects.only("blowing_dead_time", T_d=0.008), post=1.0)


@pytest.fixture(scope="module")
def fit_a(camp_a):
    return StepFit().fit(camp_a[0])


def _check_tau(res: StepFitResult, name: str, true: float, rel: float = 0.10, nsig: float = 3.0):
    e = res.parameters[name]
    assert e.stderr is not None and e.stderr > 0
    assert abs(e.value - true) <= rel * true, (name, e.value, true)
    assert abs(e.value - true) <= nsig * e.stderr, (name, e.value, e.stderr, true)


# --------------------------------------------------------------------------- the lag itself
def test_lag_is_exact_for_piecewise_linear_input_and_smooth_in_delay():
    h, n, tau = 1e-3, 300, 0.012
    t = np.arange(n) * h
    u = np.interp(t, [0, 0.05, 0.053, 0.12, 0.3], [0, 0, 1, 1, 0.3])
    ff = 200
    tf = np.arange(n * ff) * h / ff
    for d in (0.0, 0.0004, 0.0031, -0.0013):
        ref = first_order_lag(np.interp(tf - d, t, u), h / ff, tau)[::ff]
        assert np.max(np.abs(delayed_lag(u, h, tau, d) - ref)) < 1e-12


# --------------------------------------------------------------------------- campaign A
def test_joint_and_per_run_taus_match_the_truth(camp_a, fit_a):
    camp, truth = camp_a
    m = truth.spec.model
    assert (m.tau_l, m.tau_n) == (0.055, 0.031)
    _check_tau(fit_a, "tau_l", m.tau_l)
    _check_tau(fit_a, "tau_n", m.tau_n)
    assert len(fit_a.per_run) == len(camp.step) == 9
    for pr in fit_a.per_run:
        for name, true in (("tau_l", m.tau_l), ("tau_n", m.tau_n)):
            e = pr.parameters[name]
            assert abs(e.value - true) <= 3 * e.stderr, (pr.extra["run_id"], name, e.value, e.stderr)
    # run-to-run scatter agrees with the sigmas: no warning, sane chi-square
    sp = fit_a.result.extra["spread"]
    for name in ("tau_l", "tau_n"):
        assert sp[name]["dof"] == 8 and sp[name]["p_value"] > 0.01
    assert not any("disagree" in w for w in fit_a.warnings)
    assert not any("first order" in w or "not first order" in w for w in fit_a.warnings)
    # gains: the truth's moment increments at the end of each run
    for sd_row, run in zip(fit_a.result.extra["per_run"], camp.step):
        s = truth.series(run.run_id)
        pre = s["t"] < sd_row["t_step"]
        dM = s["M_gamma"][-100:].mean() - s["M_gamma"][pre].mean()
        g = sd_row["M_gamma"]["gain_joint"]
        assert abs(g["value"] - dM) < 4 * g["stderr"] + 1e-3 * abs(dM)
    # residual rms is the noise level
    rms = fit_a.result.fit.rms
    for ch in ("M_phi", "M_gamma"):
        assert 0.9 < rms[ch] / rms[f"{ch}_noise"] < 1.1


def test_result_document_and_report(fit_a, camp_a, tmp_path):
    from ftbsysid.fits.result import FitResult, write_json

    d = fit_a.to_dict()
    assert d["schema"] == "ftbsysid.fit/1" and d["kind"] == "step"
    assert d["parameters"]["tau_l"]["unit"] == "s"
    assert "stderr_white" in d["parameters"]["tau_n"]
    assert {"tau_l", "tau_n"} <= set(d["parameters"]) and any(k.startswith("K_l_") for k in d["parameters"])
    row = d["extra"]["per_run"][0]
    for k in ("run_id", "file", "t_step", "step_source", "cmu_before", "cmu_after"):
        assert k in row
    assert row["step_source"] == "given" and row["file"].endswith(".h5")
    assert {"tau", "gain", "rms", "gain_per_cmu", "twin"} <= set(row["M_phi"])
    assert row["M_phi"]["twin"]["channel"] == "C_l"
    assert {"std", "chi2", "p_value"} <= set(d["extra"]["spread"]["tau_l"])
    json.dumps(d, allow_nan=False)
    # the one result surface: stderr a dict, lmfit's statistics of the weighted residual
    assert fit_a.stderr["tau_l"] == fit_a.parameters["tau_l"].stderr > 0
    assert fit_a.nvarys == 2 + 2 * 2 * len(camp_a[0].step)       # taus, gains, baselines
    assert fit_a.nfree == d["fit"]["n_data"] - fit_a.nvarys
    assert 0.8 < fit_a.redchi < 1.25                               # residual at the noise
    assert all(pr.fit.nvarys == 6 and pr.fit.chisqr > 0 for pr in fit_a.per_run)  # 2 x (tau, K, b)
    p = write_json(tmp_path / "step.json", fit_a.result)
    back = FitResult.from_dict(json.loads(p.read_text()))
    assert back.value("tau_n") == pytest.approx(fit_a.value("tau_n"))
    text = fit_a.report()
    assert "joint" in text and "tau_l" in text and camp_a[0].step[0].run_id in text
    # curves for plotting
    run = camp_a[0].step[0]
    c = fitted_curves(fit_a, run)
    assert c["M_phi"].shape == c["M_phi_fit"].shape == c["t"].shape
    k = c["t"] > c["t_step"] + 0.5
    assert abs(np.mean(c["M_gamma"][k] - c["M_gamma_fit"][k])) < 3e-3


def test_delay_recovers_zero_dead_time(camp_a):
    res = StepFit(delay=True).fit(camp_a[0])
    m = camp_a[1].spec.model
    for lag in ("l", "n"):
        e = res.parameters[f"T_d_{lag}"]
        assert e.value >= 0.0
        assert e.value <= 3 * e.stderr + 1e-4 and e.value < 0.003, (lag, e.value, e.stderr)
    _check_tau(res, "tau_n", m.tau_n, rel=0.10)
    _check_tau(res, "tau_l", m.tau_l, rel=0.15)


def test_dead_time_injected_by_shifting_the_data(camp_a):
    """Delay the measured moments by 6 ms: the fit must find T_d = 6 ms and the same taus."""
    shift = 6
    runs = []
    for r in camp_a[0].step:
        d = r.data.copy()
        for c in ("M_phi", "M_gamma", "C_l", "C_n"):
            v = d[c].to_numpy()
            d[c] = np.concatenate([np.full(shift, v[:shift].mean()), v[:-shift]])
        runs.append(dataclasses.replace(r, data=d))
    res = StepFit(delay=True).fit(runs)
    m = camp_a[1].spec.model
    for lag in ("l", "n"):
        e = res.parameters[f"T_d_{lag}"]
        assert abs(e.value - 0.006) <= 3 * e.stderr, (lag, e.value, e.stderr)
    _check_tau(res, "tau_n", m.tau_n)


def test_params_hook_fixes_and_bounds(camp_a):
    runs = camp_a[0].step[:3]
    est = StepFit(params={"tau_l": 0.05, "tau_n": {"min": 0.0, "max": 0.03}}, per_run=False)
    res = est.fit(runs)
    assert est.result_ is res
    assert res.parameters["tau_l"].fixed and res.value("tau_l") == 0.05
    assert res.value("tau_n") <= 0.03 + 1e-12


# --------------------------------------------------------------------------- campaign B
def test_other_truth_with_dead_time(camp_b):
    camp, truth = camp_b
    res = StepFit(delay=True).fit(camp)
    m = truth.spec.model
    _check_tau(res, "tau_l", m.tau_l)
    _check_tau(res, "tau_n", m.tau_n)
    for lag in ("l", "n"):
        e = res.parameters[f"T_d_{lag}"]
        assert abs(e.value - 0.008) <= 3 * e.stderr, (lag, e.value, e.stderr)
    # without the delay the first-order lag cannot follow: the fit says so
    res0 = StepFit(delay=False, per_run=False).fit(camp)
    assert any(w.startswith("M_gamma:") and "not first order" in w for w in res0.warnings)


# --------------------------------------------------------------------------- coverage
def _fake_run(run_id, t, cmd, y, kind="step", events=None):
    n = t.size
    data = pd.DataFrame({"t": t, "cmu_command": cmd, "M_gamma": y, "M_phi": np.zeros(n),
                         "C_l": np.zeros(n), "C_n": y / 0.36})
    meta = RunMeta(path="", run_id=run_id, kind=kind, started_utc="", alpha=0.785, operator_notes="",
                   conditions={}, rig={}, events=tuple(events or ()), holds=(), clocks={}, tare="",
                   warnings=(), rates_hz={})
    return Run(meta=meta, data=data)


def _ar1(rng, n, sigma, phi):
    e = rng.normal(0.0, sigma * np.sqrt(1 - phi**2), n)
    x = np.empty(n)
    x[0] = rng.normal(0.0, sigma)
    for i in range(1, n):  # tests only
        x[i] = phi * x[i - 1] + e[i]
    return x


def _realisation(rng, phi, tau=0.031, n_runs=3):
    h, n = 1e-3, 900
    runs = []
    for i in range(n_runs):
        t = 2.0 + np.arange(n) * h
        k = 300 + int(rng.integers(-20, 20))
        ts = t[k] - 0.5 * h  # the step half-way between samples: the command's linear centre
        cmd = np.where(t >= t[k], 0.02, 0.0)
        K = 0.05
        y = np.where(t >= ts, K * (1.0 - np.exp(-(t - ts) / tau)), 0.0)
        noise = rng.normal(0.0, 0.007, n) if phi == 0 else _ar1(rng, n, 0.007, phi)
        runs.append(_fake_run(f"sim_{i}", t, cmd, y + noise + 0.01))
    return runs


@pytest.mark.parametrize("phi", [0.0, 0.8])
def test_sigma_coverage(phi):
    rng = np.random.default_rng(20260 + int(10 * phi))
    tau, n_real = 0.031, 50
    fit = StepFit(channels=("M_gamma",), per_run=False)
    z, zw = [], []
    for _ in range(n_real):
        res = fit.fit(_realisation(rng, phi, tau, n_runs=5))
        e = res.parameters["tau_n"]
        z.append((e.value - tau) / e.stderr)
        zw.append((e.value - tau) / e.stderr_white)
    z, zw = np.abs(np.array(z)), np.abs(np.array(zw))
    c1, c2 = np.mean(z < 1), np.mean(z < 2)
    assert 0.55 <= c1 <= 0.80, (c1, c2)
    assert c2 >= 0.90, (c1, c2)
    if phi > 0:
        # the white bound is far too optimistic with AR(1) noise
        assert np.mean(zw < 1) < 0.45 and np.mean(zw < 2) < 0.75, (np.mean(zw < 1), np.mean(zw < 2))


# --------------------------------------------------------------------------- refusals
def test_refuses_other_kinds_naming_the_run():
    rng = np.random.default_rng(1)
    runs = _realisation(rng, 0.0)
    bad = dataclasses.replace(runs[1], meta=dataclasses.replace(runs[1].meta, kind="free"))
    with pytest.raises(NotAStepRun, match="sim_1") as ei:
        StepFit().fit([runs[0], bad])
    assert isinstance(ei.value, ValueError) and isinstance(ei.value, StepFitError)


def test_refuses_run_without_a_step():
    t = np.arange(800) * 1e-3
    r = _fake_run("flat_run", t, np.full(t.size, 0.01), np.random.default_rng(2).normal(0, 1e-3, t.size))
    with pytest.raises(StepNotFound, match="flat_run.*no step"):
        StepFit().fit([r])
    # a step event but the command never changes
    r2 = _fake_run("flat_event", t, np.full(t.size, 0.01), np.zeros(t.size) + 1e-3 * np.sin(t),
                   events=[Event("step", 0.3, "given")])
    with pytest.raises(StepNotFound, match="flat_event"):
        StepFit().fit(r2)


def test_refuses_a_step_too_small():
    t = np.arange(800) * 1e-3
    rng = np.random.default_rng(3)
    cmd = np.where(t >= 0.3, 0.0005, 0.0)
    r = _fake_run("tiny_cmd", t, cmd, rng.normal(0, 1e-3, t.size))
    with pytest.raises(StepTooSmall, match="tiny_cmd"):
        StepFit().fit([r])
    cmd = np.where(t >= 0.3, 0.02, 0.0)  # a real command, but nothing happens in the moments
    r = _fake_run("no_response", t, cmd, rng.normal(0, 1e-2, t.size))
    with pytest.raises(StepTooSmall, match="no_response.*within the noise"):
        StepFit().fit([r])
