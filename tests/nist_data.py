"""The NIST StRD nonlinear-regression files (``shared/reference/nist``) read for the
optimiser tests: data, both certified starts, certified estimates and standard
deviations."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

#: The certified files sit in ``shared/`` beside the clone (``<root>/../shared``); a
#: worktree nested deeper finds them in the first ancestor that has them.
_ROOT = Path(__file__).resolve().parents[1]
NIST = next((a / "shared/reference/nist" for a in _ROOT.parents if (a / "shared/reference/nist").is_dir()),
            _ROOT.parent / "shared/reference/nist")


def read_nist(name: str) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], np.ndarray, np.ndarray]:
    """(x, y, [start 1, start 2], certified estimates, certified standard deviations) of
    a NIST StRD file."""
    path = NIST / f"{name}.dat"
    assert path.is_file(), f"{path}: the NIST StRD reference is missing (shared/ must sit beside the clone)"
    starts: list[list[float]] = [[], []]
    cert, sd, data = [], [], []
    in_data = False
    for line in path.read_text().splitlines():
        m = re.match(r"\s*b\d\s*=\s*(\S+)\s+(\S+)\s+(\S+)\s+(\S+)\s*$", line)
        if m:
            starts[0].append(float(m[1]))
            starts[1].append(float(m[2]))
            cert.append(float(m[3]))
            sd.append(float(m[4]))
        elif re.match(r"Data:\s+y\s+x\s*$", line):
            in_data = True
        elif in_data and line.strip():
            y, x = map(float, line.split())
            data.append((x, y))
    xy = np.array(data)
    return xy[:, 0], xy[:, 1], [np.array(s) for s in starts], np.array(cert), np.array(sd)


