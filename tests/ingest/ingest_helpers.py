"""Helpers of the ingest tests: where the samples are, and how to corrupt copies of them."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import h5py
import pytest

REPO = Path(__file__).resolve().parent.parent.parent


def _samples(repo: Path) -> Path:
    """``shared/reference/samples`` beside the repository, or beside a folder holding it (a
    git worktree under ``wt/``): the first ancestor that has it."""
    for d in repo.parents:
        p = d / "shared" / "reference" / "samples"
        if p.is_dir():
            return p
    return repo.parent / "shared" / "reference" / "samples"


SAMPLES = _samples(REPO)


def sample(name: str) -> Path:
    p = SAMPLES / name
    if not p.exists():
        pytest.fail(f"sample {p} not found (shared/ is expected beside the repository)")
    return p


def mutated(src: Path, dst: Path, fn: Callable[[h5py.File], None] | None = None) -> Path:
    """Copy an HDF5 file object by object and apply fn to the copy."""
    with h5py.File(src, "r") as a, h5py.File(dst, "w") as b:
        for k, v in a.attrs.items():
            b.attrs[k] = v
        for k in a:
            a.copy(a[k], b, name=k)
        if fn is not None:
            fn(b)
    return dst


def replace(h: h5py.File, path: str, data) -> None:
    """Replace a dataset keeping its attributes."""
    attrs = dict(h[path].attrs)
    del h[path]
    d = h.create_dataset(path, data=data)
    for k, v in attrs.items():
        d.attrs[k] = v


