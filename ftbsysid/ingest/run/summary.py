"""Summaries of runs for ``ftbsysid inspect``: a JSON-safe document and its text."""

from __future__ import annotations

import math
import os
from typing import Any

from ftbsysid.util import jsonable, safe_field, safe_text

from ..errors import BadRunFile
from .loading import load, load_campaign
from .records import Run



def inspect_run(run: Run) -> dict[str, Any]:
    """Summary of a run for ``ftbsysid inspect`` (JSON-safe)."""
    m = run.meta
    t = run.data["t"].to_numpy()
    d: dict[str, Any] = {
        "run_id": m.run_id, "path": m.path, "kind": m.kind, "started_utc": m.started_utc,
        "alpha_deg": math.degrees(m.alpha), "q_Pa": m.conditions.get("q_Pa"),
        "U_mps": m.conditions.get("U_mps"), "operator_notes": m.operator_notes,
        "t_start_s": float(t[0]) if t.size else None,
        "t_end_s": float(t[-1]) if t.size else None,
        "duration_s": run.duration, "n_samples": int(t.size),
        "rates_hz": dict(m.rates_hz),
        "clocks": {k: {"offset_s": c.offset_s, "drift_ppm": c.drift_ppm,
                       "residual_rms_ms": c.residual_rms_s * 1e3,
                       "residual_max_ms": c.residual_max_s * 1e3, "n_matched": c.n_matched}
                   for k, c in m.clocks.items()},
        "events": [{"label": e.label, "t_s": e.t, "source": e.source} for e in m.events],
        "holds": [{"t_start_s": h.t_start, "t_end_s": h.t_end,
                   "phi_set_deg": math.degrees(h.phi_set),
                   "gamma_set_deg": math.degrees(h.gamma_set),
                   "phi_mean_deg": math.degrees(h.phi_mean),
                   "gamma_mean_deg": math.degrees(h.gamma_mean),
                   "cmu_right": h.cmu_right, "cmu_left": h.cmu_left} for h in m.holds],
        "tare": m.tare, "masked": m.masked, "warnings": list(m.warnings),
    }
    return jsonable(d)


def format_inspect(d: dict[str, Any]) -> str:
    """Plain-text rendering of :func:`inspect_run`'s dict; the file's own text (run id,
    path, start time, notes, warnings) is escaped so that it stays on its line."""
    f = lambda x, p=4: "n/a" if x is None else f"{x:.{p}f}"  # noqa: E731
    d = {**d, **{k: safe_field(d[k]) for k in ("run_id", "path", "started_utc", "operator_notes", "tare")
                 if isinstance(d.get(k), str)}}
    d["warnings"] = [safe_field(w) for w in d["warnings"]]
    lines = [
        f"run {d['run_id']} ({d['kind']})  {d['path']}",
        f"  started {d['started_utc']}  alpha {f(d['alpha_deg'], 2)} deg  "
        f"q {f(d['q_Pa'], 1)} Pa  U {f(d['U_mps'], 2)} m/s",
        f"  t {f(d['t_start_s'])} .. {f(d['t_end_s'])} s  ({f(d['duration_s'], 3)} s, "
        f"{d['n_samples']} samples)",
        "  rates " + ", ".join(f"{k} {v:g} Hz" for k, v in d["rates_hz"].items()),
    ]
    if d.get("operator_notes"):
        lines.append(f"  notes: {d['operator_notes']}")
    lines.append("  clocks (t_acq = offset + (1 + drift) t):")
    for k, c in d["clocks"].items():
        lines.append(f"    {k:<11} offset {c['offset_s']:+.6f} s  drift {c['drift_ppm']:+7.1f} ppm"
                     f"  residual rms {c['residual_rms_ms']:.3f} ms max "
                     f"{c['residual_max_ms']:.3f} ms  ({c['n_matched']} transitions)")
    if d["events"]:
        lines.append("  events:")
        lines += [f"    {e['label']:<8} {e['t_s']:.4f} s  ({e['source']})" for e in d["events"]]
    if d["holds"]:
        lines.append(f"  holds ({len(d['holds'])}):")
        for i, h in enumerate(d["holds"]):
            lines.append(f"    {i:3d}  {h['t_start_s']:9.3f}..{h['t_end_s']:9.3f} s  "
                         f"phi {h['phi_set_deg']:+7.2f} (meas {f(h['phi_mean_deg'], 2)}) deg  "
                         f"gamma {h['gamma_set_deg']:+7.2f} (meas {f(h['gamma_mean_deg'], 2)}) "
                         f"deg  cmu R {h['cmu_right']:.4f} L {h['cmu_left']:.4f}")
    lines.append(f"  tare: {d['tare']}")
    if d["warnings"]:
        lines.append("  warnings:")
        lines += [f"    {w}" for w in d["warnings"]]
    return "\n".join(lines)


def inspect_path(path: "str | os.PathLike[str]") -> dict[str, Any]:
    """Inspect a run file or a campaign folder: ``{"runs": [...], "bad": [...]}``.

    A folder is read with :func:`load_campaign` (so each run gets the campaign's tare);
    its refused files are listed under ``bad`` with their reasons. A single file that
    cannot be read raises :class:`BadRunFile`.
    """
    p = os.fspath(path)
    if os.path.isdir(p):
        camp = load_campaign(p)
        runs = [inspect_run(r) for r in camp.runs]
        bad = [{"path": f, "reason": why} for f, why in camp.bad]
        if not runs and not bad:
            raise BadRunFile(p, "(folder)", "holds no *.h5 or *.hdf5 run file")
    elif os.path.exists(p):
        runs, bad = [inspect_run(load(p))], []
    else:
        raise BadRunFile(p, "(path)", "no such file or folder")
    return {"path": p, "runs": runs, "bad": bad}


def format_inspect_doc(doc: dict[str, Any]) -> str:
    """Text of :func:`inspect_path`'s document; file text is made terminal-safe."""
    parts = [format_inspect(r) for r in doc["runs"]]
    if doc["bad"]:
        parts.append("refused files:\n" + "\n".join(f"  {safe_field(b['reason'])}" for b in doc["bad"]))
    kinds: dict[str, int] = {}
    for r in doc["runs"]:
        kinds[r["kind"]] = kinds.get(r["kind"], 0) + 1
    summary = ", ".join(f"{n} {k}" for k, n in sorted(kinds.items()))
    parts.append(f"{len(doc['runs'])} run(s) read ({summary or 'none'}), {len(doc['bad'])} refused")
    return safe_text("\n\n".join(parts))
