"""Runs of an experiment-design document added to a campaign's plan (``--plan-add``).

The document is the ``ftbsysid.design/1`` plan that ``ftbsysid design`` writes
(docs/fit-schema.md); only its run lists are read here, so that a plan can be flown
on the generator without the design layer.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

from ftbsysid.datasets.spec import BadSpec, CampaignSpec
from ftbsysid.util import read_json_object

#: The schema name of an experiment-design document.
DESIGN_SCHEMA = "ftbsysid.design/1"

#: Run list of the document -> (PlanSpec field, the fields of one entry in order).
RUN_LISTS: Mapping[str, tuple[str, tuple[str, ...]]] = {
    "holds": ("added_holds", ("phi_deg", "gamma_deg", "cmu", "seconds")),
    "free_releases": ("added_free", ("phi_deg", "gamma_deg", "cmu")),
    "step_runs": ("added_steps", ("phi_deg", "gamma_deg", "cmu_from", "cmu_to")),
}


def plan_runs(doc: Mapping[str, Any], source: str) -> dict[str, tuple[tuple[float, ...], ...]]:
    """The runs of a design document as ``PlanSpec.added_*`` values.

    Parameters
    ----------
    doc : mapping
        An ``ftbsysid.design/1`` document.
    source : str
        Its name, for the error messages.

    Returns
    -------
    dict
        PlanSpec field -> tuple of entries [deg, -, s].

    Raises
    ------
    BadSpec
        Another schema, a missing list or a field that is not a finite number.
    """
    if doc.get("schema") != DESIGN_SCHEMA:
        raise BadSpec(f"{source}: schema: expected {DESIGN_SCHEMA!r}, got {doc.get('schema')!r}")
    out: dict[str, tuple[tuple[float, ...], ...]] = {}
    for key, (field, names) in RUN_LISTS.items():
        entries = doc.get(key, [])
        if not isinstance(entries, list):
            raise BadSpec(f"{source}: {key}: expected a list")
        out[field] = tuple(_entry(e, names, f"{source}: {key}[{i}]") for i, e in enumerate(entries))
    return out


def _entry(e: Any, names: Sequence[str], where: str) -> tuple[float, ...]:
    if not isinstance(e, Mapping):
        raise BadSpec(f"{where}: expected an object with {', '.join(names)}")
    vals = []
    for n in names:
        v = e.get(n)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
            raise BadSpec(f"{where}.{n}: expected a finite number, got {v!r}")
        vals.append(float(v))
    if len(names) == 4 and names[3] == "seconds" and vals[3] <= 0:
        raise BadSpec(f"{where}.seconds: a hold lasts more than 0 s, got {vals[3]}")
    return tuple(vals)


def with_plan_add(spec: CampaignSpec, path: str | Path) -> CampaignSpec:
    """``spec`` with the runs of the design document at ``path`` added to its plan (after
    any it adds already).

    Raises
    ------
    BadSpec
        The file is not a readable design document (:func:`plan_runs`).
    """
    doc = read_json_object(path, "design document", BadSpec)
    runs = plan_runs(doc, str(path))
    plan = spec.plan
    plan = dataclasses.replace(plan, **{f: getattr(plan, f) + v for f, v in runs.items()})
    return dataclasses.replace(spec, plan=plan)
