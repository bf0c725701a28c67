"""The suite's own scheduling (tests/conftest.py) on the tests collected in this session:
a test that uses a module fixture is in its file's ``xdist_group`` (the fixture is built on
one worker), and the work units holding a slow test come before every other unit."""

from __future__ import annotations

import pytest


def _unit(item: pytest.Item) -> str:
    groups = [m.args[0] for m in item.iter_markers("xdist_group")]
    return groups[0] if groups else item.nodeid


def _uses_module_fixture(item: pytest.Item) -> bool:
    return any(d.scope == "module" for defs in item._fixtureinfo.name2fixturedefs.values() for d in defs)


def test_tests_sharing_a_module_fixture_are_one_group(request: pytest.FixtureRequest) -> None:
    items = request.session.items
    for it in items:
        if _uses_module_fixture(it):
            assert _unit(it) == it.nodeid.split("::")[0], it.nodeid
    mine = [it for it in items if it.nodeid.startswith("tests/test_scheduling.py")]
    assert mine and all(_unit(it) == it.nodeid for it in mine)  # no module fixture here: spread


def test_units_holding_a_slow_test_come_first(request: pytest.FixtureRequest) -> None:
    units = list(dict.fromkeys(_unit(it) for it in request.session.items))
    slow = {_unit(it) for it in request.session.items if it.get_closest_marker("slow") is not None}
    assert units[:len(slow)] == [u for u in units if u in slow]
