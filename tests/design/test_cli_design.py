"""``ftbsysid design``: bad input is one line naming the option, exit 2, before any work."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from ftbsysid.cli import app


@pytest.mark.parametrize("args, where", [
    (["--target", "C_xx=0.3"], "--target: unknown parameter 'C_xx'"),
    (["--target", "C_pd"], "--target: 'C_pd': expected NAME=REL"),
    (["--target", "C_pd=zero"], "--target: C_pd='zero'"),
    (["--target", "C_pd=0"], "--target: C_pd=0"),
    (["--budget-min", "0.5"], "--budget-min: 0.5 min cannot buy one run"),
    (["--budget-min", "-5"], "--budget-min: must be a positive"),
    (["--discriminate", "coulomb_friction_roll,no_such_effect"], "--discriminate: unknown effect 'no_such_effect'"),
    (["--discriminate", "coulomb_friction_roll"], "--discriminate: expected two effect names"),
    (["--discriminate", "blowing_dead_time,blowing_dead_time"], "--discriminate: the two effects must differ"),
])
def test_bad_options_exit_2(tmp_path: Path, args: list[str], where: str) -> None:
    camp = tmp_path / "camp"
    camp.mkdir()
    r = CliRunner().invoke(app, ["design", str(camp), *args])
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and where in lines[0], r.output


def test_bad_fit_document_exit_2(tmp_path: Path) -> None:
    camp = tmp_path / "camp"
    camp.mkdir()
    bad = tmp_path / "free.json"
    bad.write_text('{"parameters": {"C_pd": {"value": "x"}}}')
    r = CliRunner().invoke(app, ["design", str(camp), "--fit", str(bad)])
    assert r.exit_code == 2
    assert "free.json" in r.output and len(r.output.strip().splitlines()) == 1


def test_help_lists_the_options() -> None:
    r = CliRunner().invoke(app, ["design", "--help"])
    assert r.exit_code == 0
    for opt in ("--fit", "--target", "--discriminate", "--budget-min", "--json", "--report"):
        assert opt in r.output
