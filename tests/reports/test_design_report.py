"""The design report: one self-contained page with the plane figure and the sigma table."""

from __future__ import annotations

import numpy as np

from ftbsysid.design import DesignResult, FreeRelease, Hold
from ftbsysid.design.plan import Choice
from ftbsysid.reports.design import render_design_report


def _result() -> DesignResult:
    t = np.linspace(0, 1, 50)
    ph, ga = np.radians(np.linspace(-55, 55, 23)), np.radians(np.linspace(-30, 30, 13))
    now = np.abs(np.add.outer(np.degrees(ph), np.degrees(ga))) * 1e-5
    sig = {"phi": np.degrees(ph), "gamma": np.degrees(ga), "now": {"M_phi": now, "M_gamma": now},
           "after": {"M_phi": 0.5 * now, "M_gamma": 0.5 * now}}
    choices = (Choice(Hold(10.0, 20.0, 0.0), 0.78, "hold at ...: serves D_gd (sigma -20 %)"),
               Choice(FreeRelease(5.0, 0.0, 0.01), 4.5, "free release <b>x</b>: serves C_pd"))
    return DesignResult(choices=choices, now={"C_pd": 2e-5, "D_gd": 1e-4}, after={"C_pd": 1e-5, "D_gd": 8e-5},
                        table_now={"C_pd": 1e-5, "D_gd": 5e-5}, table_after={"C_pd": 5e-6, "D_gd": 3e-5},
                        reported={"C_pd": 2e-5, "D_gd": 1e-4}, values={"C_pd": -4e-4, "D_gd": -2.5e-3},
                        budget_min=10.0, targets={"D_gd": 0.03},
                        paths=((0.3 * np.sin(t), 0.4 * t, 0.0), (0.2 * t, -0.4 * t, 0.01)),
                        planned_paths=((0.1 * t, 0.3 * t, 0.01),), holds=np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]),
                        table_sigma=sig)


def test_design_report_is_self_contained() -> None:
    html = render_design_report(_result())
    assert html.lstrip().lower().startswith("<!doctype html")
    assert 'data-figure="design-plane"' in html and "data:image/png;base64," in html
    assert "<b>x</b>" not in html  # text from the result is escaped
    assert "C_pd" in html and "D_gd" in html and "5.3 of 10 tunnel minutes" in html
    assert "http://" not in html and "https://" not in html


def test_report_text_lists_runs_and_ratio() -> None:
    txt = _result().report()
    assert "2 runs, 5.3 of 10 min" in txt
    assert "0.50" in txt  # C_pd after / now
    assert "serves D_gd" in txt
