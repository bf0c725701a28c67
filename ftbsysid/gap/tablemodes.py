"""Evidence against what the base is unsure of: a candidate's likelihood ratio with the
static table's uncertainty free beside the effect.

An identified base flies on static tables known only to their posterior (the static
database's Gaussian process): against the measurement noise alone, any misfit a
plausible table change would remove is "significant", and some candidate takes it. So
before a candidate is named, the likelihood-ratio test is repeated with the table's
uncertainty modes in the region the free runs visit (``StaticDatabase.region_modes``,
each with a N(0, 1) prior, as the free fit refines them) free beside the effect, to first
order: the residuals' sensitivity ``J`` to each mode's amplitude (the fit's initial
conditions and parameters held), and the cost with the modes at their optimum,
``min_z |r + J z|^2 / c + |z|^2`` (``c`` the noise colour). The candidate keeps its
evidence only when that cost still falls by what its test needs (``p < alpha``, or
``alpha**2`` when it is named on its own evidence); otherwise a table within its
uncertainty explains the same misfit, and the candidate is set aside.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from ftbsysid.gap.candidates import CandidateScore, p_value
from ftbsysid.gap.data import GapData
from ftbsysid.gap.problem import effect_fields
from ftbsysid.gap.refit import RefitResult, residuals_by_run
from ftbsysid.model import StaticTables

__all__ = ["TableCheck", "TableModes", "check_table", "region_table_modes", "table_free_cost"]

#: Leading region modes per channel taken (first order: the leading ones carry most of
#: the table's variance where the runs go) and the share of the region's variance kept.
MAX_MODES = 12
MODE_FRACTION = 0.99
#: Finite-difference step of a mode's amplitude [prior sd]: a small change of the table
#: keeps the divergent runs' response linear.
MODE_STEP = 0.3


@dataclass(frozen=True)
class TableModes:
    """The residuals' first-order sensitivity to the table's uncertainty modes.

    Attributes
    ----------
    J : ndarray
        (n residuals, n modes) sensitivity to each mode's amplitude [noise units per prior sd].
    runs : tuple of str
        The runs, in the order their residuals are stacked.
    n_modes : int
    """

    J: np.ndarray
    runs: tuple[str, ...]
    n_modes: int


@dataclass(frozen=True)
class TableCheck:
    """A candidate's likelihood ratio with the table free beside it.

    Attributes
    ----------
    name : str
    lr : float
        Its likelihood ratio against the base (noise-colour corrected) [-].
    lr_table : float
        The same with the table's modes free in both models [-].
    p_table : float
        The p-value of ``lr_table`` (the candidate's own null distribution).
    n_modes : int
    passed : bool
    reason : str
        Why it did not pass (empty when it did).
    """

    name: str
    lr: float
    lr_table: float
    p_table: float
    n_modes: int
    passed: bool
    reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "check": "table", "lr": self.lr, "lr_table": self.lr_table,
                "p_table": self.p_table, "n_modes": self.n_modes, "passed": self.passed, "reason": self.reason}


def region_table_modes(db: Any, data: GapData) -> tuple[Any, ...]:
    """The database's uncertainty modes over the region the free runs visit, at their
    blowing levels (empty without a database, free runs or surfaces of a level)."""
    if db is None or not hasattr(db, "region_modes") or not data.free:
        return ()
    phi = np.concatenate([d.eq.get("phi", d.y[:, 0]) for d in data.free])
    gamma = np.concatenate([d.eq.get("gamma", d.y[:, 1]) for d in data.free])
    cmu = np.concatenate([np.broadcast_to(d.cmu, d.t.shape) for d in data.free])
    try:
        return tuple(db.region_modes(phi, gamma, None if np.all(np.abs(cmu) < 1e-6) else cmu,
                                     frac=MODE_FRACTION, max_modes=MAX_MODES))
    except ValueError:  # a blowing level without its surfaces
        return ()


def _stack(res: Mapping[str, np.ndarray], runs: Sequence[str]) -> np.ndarray:
    return np.nan_to_num(np.concatenate([np.ravel(res[r]) for r in runs]))


def mode_sensitivity(data: GapData, tables: StaticTables, fit: RefitResult, modes: Sequence[Any]) -> TableModes:
    """:class:`TableModes` of ``fit`` (one simulation of every run per mode)."""
    r0 = residuals_by_run(data, tables, fit)
    runs = tuple(r0)
    cols = []
    # a mode of another grid than the tables' (tables given apart from the database) cannot be added
    for m in (m for m in modes if np.shape(m.M_phi) == tables.M_phi.shape):
        t = StaticTables(tables.phi, tables.gamma, tables.cmu, tables.M_phi + MODE_STEP * np.asarray(m.M_phi),
                         tables.M_gamma + MODE_STEP * np.asarray(m.M_gamma))
        # the residual is data - model: its change is minus the model's
        cols.append((_stack(residuals_by_run(data, t, fit), runs) - _stack(r0, runs)) / MODE_STEP)
    J = np.column_stack(cols) if cols else np.zeros((sum(np.size(v) for v in r0.values()), 0))
    return TableModes(J, runs, len(cols))


def table_free_cost(r: np.ndarray, J: np.ndarray, colour: float) -> float:
    """``min_z |r + J z|^2 / c + |z|^2``: the cost with the table's modes at their optimum
    under their N(0, 1) prior (first order)."""
    c = max(colour, 1.0)
    if J.shape[1] == 0:
        return float(r @ r) / c
    A = J.T @ J / c + np.eye(J.shape[1])
    b = J.T @ r / c
    return float(r @ r) / c - float(b @ np.linalg.solve(A, b))


def check_table(settings: Any, data: GapData, tables: StaticTables, tm: TableModes, base_fit: RefitResult,
                cand_fit: RefitResult, c: CandidateScore, colour: float, own_evidence: bool) -> TableCheck:
    """Whether candidate ``c`` keeps its evidence with the table's modes free beside it
    (see the module doc); ``own_evidence``: it is named without a significant region."""
    r_b = _stack(residuals_by_run(data, tables, base_fit), tm.runs)
    r_c = _stack(residuals_by_run(data, tables, cand_fit), tm.runs)
    lr_t = table_free_cost(r_b, tm.J, colour) - table_free_cost(r_c, tm.J, colour)
    k = len(cand_fit.fitted) or len(effect_fields(c.name))
    p, _ = p_value(c.name, lr_t, k)
    level = settings.alpha ** 2 if own_evidence else settings.alpha
    passed = p < level
    reason = "" if passed else (
        f"with the static table free beside it ({tm.n_modes} uncertainty modes of the static database where the "
        f"free runs go), its likelihood ratio falls from {c.lr:.0f} to {lr_t:.0f} (p = {p:.1e}): a table within "
        f"its uncertainty explains the same misfit; holds where the free runs go would settle it")
    return TableCheck(c.name, c.lr, lr_t, p, tm.n_modes, passed, reason)
