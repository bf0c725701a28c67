"""The ``NAME[=VALUE],...`` text that names unmodelled effects for a campaign's truth
(``ftbsysid datasets make --effects``), as :class:`~ftbsysid.model.effects.Effects` fields."""

from __future__ import annotations

from ftbsysid.datasets.spec import BadSpec
from ftbsysid.model.effects import EFFECTS

__all__ = ["parse_effects"]


def parse_effects(text: str) -> dict[str, float]:
    """``NAME[=VALUE],...`` -> Effects fields.

    A registry name (:data:`ftbsysid.model.effects.EFFECTS`) sets that effect's typical
    values (VALUE, if given, replaces its first magnitude field); any other name must be an
    Effects field with a value, which it sets.

    Parameters
    ----------
    text : str
        Comma-separated items, e.g. ``"tubing,T_d=0.01"``.

    Returns
    -------
    dict
        Effects field -> value (the field's unit).

    Raises
    ------
    BadSpec
        An item that is neither an effect name nor ``FIELD=VALUE``, or a value that is
        not a number.
    """
    out: dict[str, float] = {}
    for item in (x.strip() for x in text.split(",")):
        if not item:
            continue
        name, _, val = item.partition("=")
        name = name.strip()
        try:
            v = float(val) if val.strip() else None
        except ValueError:
            raise BadSpec(f"--effects: {item!r}: {val!r} is not a number") from None
        if name in EFFECTS:
            spec = EFFECTS[name]
            out.update(dict(spec.typical))
            if v is not None:
                out[spec.magnitude_fields[0]] = v
        else:
            if v is None:
                raise BadSpec(f"--effects: {name!r} is neither an effect name ({', '.join(EFFECTS)}) nor FIELD=VALUE")
            out[name] = v
    return out
