"""The one progress display: shown only on a terminal and when asked, never for nothing."""

from __future__ import annotations

import sys

from ftbsysid.progress import Progress


def test_shown_only_on_a_terminal_unless_told(monkeypatch):
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False, raising=False)
    assert not Progress("x").enabled
    assert Progress("x", show=True).enabled
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    assert Progress("x").enabled and Progress("x", total=3).enabled
    assert not Progress("x", show=False).enabled
    assert not Progress("x", total=0, show=True).enabled  # nothing to count


def test_a_shown_bar_counts_and_notes(capsys):
    with Progress("fitting", total=4, show=True) as bar:
        bar.advance()
        bar.advance(2)
        task = bar._bar.tasks[0]
        assert task.completed == 3 and task.total == 4
        bar(1, 2, "static")
        assert task.completed == 1 and task.total == 2 and task.description == "fitting: static"
    assert bar._bar is None  # stopped at the end of the block
    assert capsys.readouterr().out == ""  # stdout carries the results only


def test_a_hidden_bar_is_silent(capsys):
    with Progress("x", total=2, show=False) as bar:
        bar.advance()
        bar(1, 2, "y")
    assert capsys.readouterr() == ("", "")
