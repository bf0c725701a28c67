"""Errors and warnings of the ingestion layer.

Every refusal of a file is a :class:`BadRunFile` (a ``ValueError``) that names the file,
the field (HDF5 path, ``@attr`` for an attribute) and why, on one line, so that a CLI can
print ``str(e)`` as is.
"""

from __future__ import annotations

import os


def _one_line(text: str) -> str:
    # Messages end up in logs and tables: never let a reason break the one-line promise.
    return " ".join(str(text).split())


class BadRunFile(ValueError):
    """A run file that does not follow the ``ftb-daq`` v1 contract.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    field : str
        What is wrong, as an HDF5 path: ``/daq/balance@calibration`` for an attribute of a
        dataset, ``@format`` for a root attribute, ``/events/label`` for a dataset,
        ``file`` for the file itself.
    reason : str
        Why, in words.
    """

    def __init__(self, path: "str | os.PathLike[str]", field: str, reason: str) -> None:
        self.path = os.fspath(path)
        self.field = _one_line(field)
        self.reason = _one_line(reason)
        super().__init__(f"{self.path}: {self.field}: {self.reason}")

    def __reduce__(self):  # keep pickling (multiprocessing) working with 3 arguments
        return (type(self), (self.path, self.field, self.reason))


class ClockSyncError(BadRunFile):
    """The sync line of a computer cannot be matched to the acquisition clock."""


class IngestWarning(UserWarning):
    """Something in a run file is odd but the run can still be used."""
