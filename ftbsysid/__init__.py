"""ftbsysid: system identification for forebody-tangential-blowing roll-yaw rigs.

The top-level names are imported lazily so that ``ftbsysid --help`` starts fast.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

__version__ = "0.1.0"

_LAZY = {
    "load": "ftbsysid.ingest",
    "load_campaign": "ftbsysid.ingest",
    "Run": "ftbsysid.ingest",
    "Campaign": "ftbsysid.ingest",
    "BadRunFile": "ftbsysid.ingest",
    "ModelParams": "ftbsysid.model",
    "StaticTables": "ftbsysid.model",
    "simulate": "ftbsysid.model",
    "make_campaign": "ftbsysid.datasets",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'ftbsysid' has no attribute {name!r}")
