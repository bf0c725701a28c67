"""A synthetic test day written in the ``ftb-daq`` v1 format, and its truth.

:func:`make_campaign` plans the runs (:mod:`.scripts`), simulates each with the one model
simulator (:mod:`.physics`), passes it through the sensor chain (:mod:`.sense`) and writes
one file per run. The truth goes beside the run files, never inside them: ``truth.json``
(the spec, the seed, clocks and events of each run, and derived quantities such as the
equilibrium and the linearised gains) and ``truth/<run_id>.npz`` (true histories on the
acquisition samples).
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from ftbsysid.util import atomic_write_bytes, atomic_write_text
from ftbsysid.datasets.spec import CampaignSpec
from ftbsysid.datasets.writer import write_run
from ftbsysid.model import StaticTables, linearise

from .added import added_rng, added_scripts
from .physics import physics, truth_tables
from .scripts import plan_scripts
from .sense import Instruments, sense


class CampaignExists(FileExistsError):
    """The output folder already holds run files and overwriting was not asked for."""


@dataclass(frozen=True)
class CampaignInfo:
    """What :func:`make_campaign` wrote.

    Attributes
    ----------
    folder : Path
    files : tuple of Path
        One per run, in run order.
    kinds : dict
        run_id -> kind.
    truth_path : Path
        ``truth.json``.
    """

    folder: Path
    files: tuple[Path, ...]
    kinds: dict[str, str]
    truth_path: Path


def _derived_truth(spec: CampaignSpec, tables: Any) -> dict[str, Any]:
    """Equilibrium, static derivatives and linearised gains of the truth, for tests."""
    out: dict[str, Any] = {}
    try:
        lm = linearise(spec.model, tables, C_mu0=0.01, amplitude=0.01)
        out["equilibrium"] = {"phi": float(lm.x_E[2]), "gamma": float(lm.x_E[3])}
        out["linear"] = lm.blowing.to_dict()
        ev = np.linalg.eigvals(lm.A)
        out["eigenvalues"] = [[float(e.real), float(e.imag)] for e in ev]
        out["max_real_eigenvalue"] = float(ev.real.max())
    except Exception as e:  # derived truth is a convenience; the campaign is still valid
        out["error"] = f"{type(e).__name__}: {e}"
    return out


def make_campaign(
    outdir: str | Path,
    seed: int = 0,
    spec: CampaignSpec | None = None,
    *,
    overwrite: bool = False,
    truth_series: bool = True,
    progress: Callable[[int, int, str], None] | None = None,
    truth_extra: Mapping[str, Any] | None = None,
) -> CampaignInfo:
    """Simulate a test day and write it as ``ftb-daq`` v1 files.

    Parameters
    ----------
    outdir : path
        Folder to write into (created). Files already there are never replaced unless
        ``overwrite``.
    seed : int
        Seed of every random draw (sensors, clocks, initial attitudes).
    spec : CampaignSpec, optional
        The truth and the run plan; default: the paper's values and a full test day. A
        stress family's shapes are drawn from ``seed`` (:meth:`CampaignSpec.resolved`).
    truth_series : bool
        Also write ``truth/<run_id>.npz`` with the true histories on the acquisition samples.
    progress : callable, optional
        Called as ``progress(i, n, run_id)`` after each run.
    truth_extra : mapping, optional
        JSON-safe facts about how the truth was chosen (e.g. an effect's visibility),
        written to ``truth.json`` under ``extra``.

    Returns
    -------
    CampaignInfo
    """
    spec = (spec or CampaignSpec()).resolved(seed)
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    if not overwrite and (any(out.glob("*.h5")) or (out / "truth.json").exists()):
        raise CampaignExists(f"{out}: already holds a campaign (use overwrite to replace it)")
    rng = np.random.default_rng(seed)
    tables = truth_tables(spec)
    effects = getattr(spec, "effects", None)
    inst = Instruments.draw(rng)
    scripts = plan_scripts(spec, rng)
    files: list[Path] = []
    runs_truth: list[dict[str, Any]] = []
    start = np.datetime64("2026-03-02T09:00:00", "ms")
    if scripts and scripts[-1].kind == "free":
        scripts[-1].notes = "released by hand; <b>check</b> stop & \"limit\" switch ✓"
    scripts += added_scripts(spec, added_rng(seed), len(scripts) + 1)
    for i, sc in enumerate(scripts):
        phys = physics(sc, spec, tables, effects)
        started = str(start + np.timedelta64(int(i * 180_000 + rng.integers(0, 60_000)), "ms")) + "+00:00"
        run, truth_run, series = sense(sc, phys, spec, inst, rng, started)
        path = write_run(out / f"{sc.run_id}.h5", run)
        truth_run["file"] = path.name
        truth_run["sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
        runs_truth.append(truth_run)
        if truth_series:
            (out / "truth").mkdir(exist_ok=True)
            _atomic_npz(out / "truth" / f"{sc.run_id}.npz", series)
        files.append(path)
        if progress is not None:
            progress(i + 1, len(scripts), sc.run_id)
    truth = {
        "generator": "ftbsysid.datasets",
        "seed": seed,
        "spec": spec.to_dict(),
        "derived": _derived_truth(spec, tables),
        "runs": runs_truth,
    }
    if truth_extra:
        truth["extra"] = dict(truth_extra)
    truth_path = atomic_write_text(out / "truth.json", json.dumps(truth, indent=1))
    return CampaignInfo(out, tuple(files), {r["run_id"]: r["kind"] for r in runs_truth}, truth_path)


def _atomic_npz(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    """Write the arrays as one compressed .npz file, atomically."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


@dataclass(frozen=True)
class Truth:
    """The truth of a campaign written by :func:`make_campaign`."""

    folder: Path
    seed: int
    spec: CampaignSpec
    derived: dict[str, Any]
    runs: dict[str, dict[str, Any]]

    def series(self, run_id: str) -> dict[str, np.ndarray]:
        """True histories of a run on its acquisition samples."""
        with np.load(self.folder / "truth" / f"{run_id}.npz") as z:
            return {k: z[k] for k in z.files}

    def tables(self) -> StaticTables:
        """The true static tables of the campaign (:func:`truth_tables`)."""
        return truth_tables(self.spec)


def load_truth(folder: str | Path) -> Truth:
    """Read ``truth.json`` of a synthetic campaign."""
    folder = Path(folder)
    d = json.loads((folder / "truth.json").read_text(encoding="utf-8"))
    return Truth(
        folder=folder,
        seed=int(d["seed"]),
        spec=CampaignSpec.from_dict(d["spec"]),
        derived=d.get("derived", {}),
        runs={r["run_id"]: r for r in d["runs"]},
    )
