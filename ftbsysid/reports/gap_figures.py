"""Figures of a gap diagnosis (:class:`ftbsysid.gap.GapResult`), as PNG bytes.

``matplotlib.figure.Figure`` is used directly (not pyplot): no backend is switched and
no global figure state is left behind. The diagnosis itself draws nothing: it keeps the
held-out residuals before and after the winner (``GapResult.curves``), and this module
draws them.
"""

from __future__ import annotations

import io
from typing import Any

__all__ = ["gap_figures_png", "heldout_residuals_png"]


def heldout_residuals_png(res: Any, dpi: int = 80) -> bytes | None:
    """The held-out residuals of every withheld run, base and winner, per channel of
    phi and gamma (or M_phi and M_gamma) [units of the noise floor]; None without a
    winner (no curves)."""
    from matplotlib.figure import Figure

    if not res.curves:
        return None
    data = res.curves["data"]
    before, after = res.curves["before"], res.curves["after"]
    ids = [r for r in data.run_ids if r in before and r in after]
    fig = Figure(figsize=(9, 1.8 * max(1, len(ids))))
    axes = fig.subplots(len(ids), 2, squeeze=False)
    for i, rid in enumerate(ids):
        for c in range(2):
            ax = axes[i, c]
            ax.plot(before[rid][:, c], lw=0.6, label="base")
            ax.plot(after[rid][:, c], lw=0.6, label=res.verdict["effect"])
            ax.set_ylabel(f"{rid} [noise]", fontsize=7)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("held-out residuals before and after (units of the noise floor)", fontsize=9)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def gap_figures_png(res: Any) -> dict[str, bytes]:
    """name -> PNG bytes of every figure of the diagnosis ``res`` (the names its
    document lists under ``figures``)."""
    png = heldout_residuals_png(res)
    return {"heldout_residuals": png} if png is not None else {}
