"""Shared fixtures (small synthetic campaigns generated on the fly, never committed) and the
rule that the browser tests run only when asked for."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _samples(repo: Path) -> Path:
    """``shared/reference/samples`` beside the repository, or beside a folder holding it (a
    git worktree under ``wt/``): the first ancestor that has it."""
    for d in repo.parents:
        p = d / "shared" / "reference" / "samples"
        if p.is_dir():
            return p
    return repo.parent / "shared" / "reference" / "samples"


SAMPLES = _samples(REPO)

# xdist's workers use the cores already: the simulations of each stay on one thread
# (tests/model/test_threads.py sets its own counts)
if os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") != "1":
    os.environ.setdefault("FTBSYSID_THREADS", "1")

#: Hypothesis examples per property test in the developer's loop (a ``-m`` expression
#: with ``not slow``): the full suite runs each test's own count (above 2000 in all),
#: the loop the same strategies on fewer draws, enough to catch a broken reader at once.
FAST_LOOP_EXAMPLES = 50


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Leave out the tests marked ``browser`` unless the ``-m`` expression names them (they
    need chromium, which a fresh machine lacks, and a ``-m`` given on the command line
    replaces the one in ``addopts``); in the developer's loop cap the property tests'
    examples; then group and order the tests for the workers."""
    expr = config.getoption("markexpr") or ""
    if "browser" not in expr:
        drop = [it for it in items if it.get_closest_marker("browser") is not None]
        if drop:
            config.hook.pytest_deselected(items=drop)
            items[:] = [it for it in items if it.get_closest_marker("browser") is None]
    if "not slow" in " ".join(expr.split()):
        _cap_examples(items, FAST_LOOP_EXAMPLES)
    _schedule(items)


def _cap_examples(items: list[pytest.Item], n: int) -> None:
    """At most ``n`` examples for each hypothesis test among ``items`` (its settings
    object replaced by a child of it; hypothesis reads it when the test runs)."""
    from hypothesis import settings

    for it in items:
        fn = getattr(it, "obj", None)
        own = getattr(fn, "_hypothesis_internal_use_settings", None)
        if own is not None and own.max_examples > n:
            fn._hypothesis_internal_use_settings = settings(own, max_examples=n)


def _uses_module_fixture(item: pytest.Item) -> bool:
    """Whether ``item`` uses a fixture built once per module (or class or package); True
    when pytest does not say, the safe side."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return True
    return any(d.scope in ("module", "class", "package")
               for defs in info.name2fixturedefs.values() for d in defs)


def _schedule(items: list[pytest.Item]) -> None:
    """Work units for ``--dist loadgroup``, long ones first.

    A test that uses a module fixture joins its file's group (``xdist_group``), so that
    the fixture is built on one worker only; every other test is a unit of its own and
    goes to whichever worker is free. Units holding a ``slow`` test are sent first
    (stable, with ``--no-loadscope-reorder``) so that no long one starts last while the
    other worker idles.
    """
    unit: dict[int, str] = {}
    for it in items:
        if _uses_module_fixture(it):
            group = it.nodeid.split("::")[0]
            it.add_marker(pytest.mark.xdist_group(group))
            unit[id(it)] = group
        else:
            unit[id(it)] = it.nodeid
    slow_units = {unit[id(it)] for it in items if it.get_closest_marker("slow") is not None}
    items.sort(key=lambda it: unit[id(it)] not in slow_units)


#: A short test day: one of each kind of run, enough for the round trip.
SMALL_PLAN = {
    "plan": {
        "phi_sweep_deg": [-20, -10, 0, 10, 20],
        "gamma_sweep_deg": [-10, 0, 10],
        "grid_phi_deg": [],
        "grid_gamma_deg": [],
        "phi_sweep_cmu": [0.0, 0.02],
        "gamma_sweep_cmu": [],
        "cmu_sweep": [],
        "cmu_sweep_phi_deg": [],
        "grid_cmu": [],
        "step_cmu": [[0.0, 0.02]],
        "step_repeats": 1,
        "n_free": 2,
        "hold_s": 0.6,
        "move_s": 0.4,
    }
}


@pytest.fixture(scope="session")
def small_plan() -> dict:
    """Overrides that make a short test day (see ``SMALL_PLAN``)."""
    return SMALL_PLAN


@pytest.fixture(scope="session")
def small_campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small campaign with the default truth, seed 11."""
    from ftbsysid.datasets import CampaignSpec, make_campaign

    out = tmp_path_factory.mktemp("small_campaign")
    make_campaign(out, seed=11, spec=CampaignSpec.from_dict(SMALL_PLAN))
    return out


@pytest.fixture
def no_dask(monkeypatch: pytest.MonkeyPatch) -> None:
    """Dask as if not installed (the core install): ``import dask.distributed`` raises
    ImportError for the rest of the test."""
    from ftbsysid.parallel import dask_available

    for name in [m for m in sys.modules if m.split(".")[0] in ("dask", "distributed")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "dask", None)
    monkeypatch.setitem(sys.modules, "distributed", None)
    assert not dask_available()
