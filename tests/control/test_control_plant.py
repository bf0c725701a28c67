"""Reading fit documents into a ControlPlant; relay tables (paper Eq. 14)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ftbsysid.control.plant import BadFitFile, RelayBlowing, load_plant, plant_from_dict, relay_tables
from ftbsysid.fits.result import Estimate, FitResult
from ftbsysid.model import PAPER_TABLE1, LinearBlowing, describing_function


def test_a_fit_result_document_round_trips() -> None:
    """The schema FitResult writes (fit-free --json) is read with values, sigmas and the
    correlation as covariance."""
    names = ("C_pd", "D_gdd", "tau_phi")
    vals = (-5e-4, -1.0e-3, 0.04)
    sig = (3e-5, 4e-5, 2e-3)
    corr = np.array([[1.0, -0.6, 0.2], [-0.6, 1.0, 0.0], [0.2, 0.0, 1.0]])
    res = FitResult(kind="free", parameters={n: Estimate(v, s, "") for n, v, s in zip(names, vals, sig)}
                    | {"tau_l": Estimate(0.041, None, "s", fixed=True)},
                    correlation_names=names, correlation=corr)
    plant = plant_from_dict(json.loads(res.to_json()), "free.json")
    assert plant.params.C_pd == -5e-4 and plant.params.tau_l == 0.041
    assert sorted(plant.cov_names) == sorted(names)
    idx = [plant.cov_names.index(n) for n in names]
    expect = corr * np.outer(sig, sig)
    assert np.allclose(plant.cov[np.ix_(idx, idx)], expect, rtol=1e-12, atol=0)
    # what a free fit does not hold comes from the paper, and is said so
    assert "I_Mx" in plant.defaulted and "C_B" in plant.defaulted and "C_pd" not in plant.defaulted
    assert any("Tables 1 and 2" in w for w in plant.warnings)


def test_identify_document_merges_parts() -> None:
    doc = {
        "static": {"parameters": {"C_phi": {"value": -0.03, "stderr": 0.001}, "C_gamma": 0.02, "D_phi": -0.15,
                                  "D_gamma": 0.15, "C_B": {"value": 0.3, "stderr": 0.01}, "D_B": 5.2,
                                  "C_mu0": {"value": 0.01, "fixed": True}, "phi_E": 0.01, "gamma_E": -0.004},
                   "extra": {"blowing": {"amplitude": 0.012, "M_phi": {"D": 0.002, "m": 0.06},
                                         "M_gamma": {"D": 0.03, "m": 1.1}}}},
        "step": {"parameters": {"tau_l": {"value": 0.042, "stderr": 0.001}, "tau_n": {"value": 0.024, "stderr": 0.0005}},
                 "correlation": {"names": ["tau_l", "tau_n"], "matrix": [[1, 0.5], [0.5, 1]]}},
        "free": {"parameters": {"C_pd": {"value": -4e-4, "stderr": 1e-4}, "tau_l": {"value": 0.042, "fixed": True}}},
    }
    plant = plant_from_dict(doc, "results.json")
    assert plant.blowing.C_phi == -0.03 and plant.blowing.D_B == 5.2
    assert (plant.phi_E, plant.gamma_E, plant.amplitude) == (0.01, -0.004, 0.012)
    assert plant.relay["M_gamma"] == RelayBlowing(0.03, 1.1)
    # the free fit holds tau_l fixed: the step fit's sigma no longer applies
    assert "tau_l" not in plant.cov_names and "tau_n" in plant.cov_names
    i, j = plant.cov_names.index("C_pd"), plant.cov_names.index("C_B")
    assert plant.cov[i, j] == 0.0


@pytest.mark.parametrize("doc, field", [
    ([], "(root)"),
    ({"kind": "free"}, "parameters"),
    ({"parameters": []}, "parameters"),
    ({"parameters": {"tau_l": "0.04"}}, "parameters.tau_l"),
    ({"parameters": {"tau_l": {"stderr": 0.001}}}, "parameters.tau_l"),
    ({"parameters": {"tau_l": {"value": 0.04, "stderr": -1}}}, "parameters.tau_l.stderr"),
    ({"parameters": {"tau_l": float("nan")}}, "parameters.tau_l"),
    ({"parameters": {"tau_n": 0.0}}, "parameters.tau_n"),
    ({"parameters": {"C_pdd": 3e-4}}, "parameters.C_pdd"),
    ({"parameters": {"C_mu0": 0.5}}, "parameters.C_mu0"),
    ({"parameters": {"C_pd": 1e-3}, "correlation": {"names": ["C_pd"], "matrix": [[1, 0]]}}, "correlation.matrix"),
    ({"free": {"parameters": {"D_gd": True}}}, "free.parameters.D_gd"),
    ({"parameters": {"unknown_thing": 1.0}}, "parameters"),
])
def test_malformed_documents_are_refused_naming_the_field(doc, field) -> None:
    with pytest.raises(BadFitFile) as e:
        plant_from_dict(doc, "fit.json")
    msg = str(e.value)
    assert msg.startswith(f"fit.json: {field}:") and "\n" not in msg
    assert isinstance(e.value, ValueError)


def test_load_plant_file_errors(tmp_path) -> None:
    p = tmp_path / "broken.json"
    p.write_text("{not json")
    with pytest.raises(BadFitFile, match="broken.json: \\(json\\)"):
        load_plant(p)
    with pytest.raises(FileNotFoundError):
        load_plant(tmp_path / "absent.json")


def test_relay_tables_have_the_describing_function_of_eq14() -> None:
    """Under C_mu = sign(u)(C_mu0 + |u|) the table's increment is a relay of amplitude D
    plus slope m: its numerical describing function is 4 D / (pi A) + m (paper Eq. 14)."""
    b = LinearBlowing()
    relay = {"M_phi": RelayBlowing(0.0018, 0.05), "M_gamma": RelayBlowing(0.032, 1.0)}
    tab = relay_tables(b, relay, 0.01, -0.005)
    for q, r in enumerate(relay.values()):
        for A in (0.005, 0.01, 0.03):
            N = describing_function(lambda c: tab.F(0.01, -0.005, c)[q], b.C_mu0, A)
            assert N == pytest.approx(4 * r.D / (math.pi * A) + r.m, rel=1e-6)
    # the static part is the linear model about the equilibrium
    m1, m2 = tab.M_AS(0.01 + 0.1, -0.005)
    assert float(m1) == pytest.approx(b.C_phi * 0.1) and float(m2) == pytest.approx(b.D_phi * 0.1)
    # and the fallback (no relay split known) keeps C_B, D_B at the design amplitude
    plant = plant_from_dict({"parameters": {"C_B": 0.28, "D_B": 5.05}})
    t2, note = plant.nonlinear_tables()
    assert "pure relay" in note
    for q, g in enumerate((0.28, 5.05)):
        assert describing_function(lambda c: t2.F(0.0, 0.0, c)[q], 0.01, plant.amplitude) == pytest.approx(g, rel=1e-6)
    assert plant.params.I_A == PAPER_TABLE1.I_A
