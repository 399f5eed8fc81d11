"""Results and numpy values -> plain Python for JSON, in one place (CLI output, bag records,
run summaries): a dataclass becomes a dict of its fields in declaration order, an Enum its
value, a Path its string, numpy arrays lists, numpy scalars numbers, tuples lists and
non-finite floats None.

Two field options (``dataclasses.field(metadata=...)``) keep a flat JSON from a structured
result: ``OMIT_NONE`` leaves the field out while it is None (a key that only some runs have),
``FLATTEN`` puts the fields of a nested dataclass (or the items of a dict) at the level of
its parent (None: nothing)."""

from __future__ import annotations

import dataclasses
import enum
import math
from pathlib import PurePath
from typing import Any

import numpy as np

__all__ = ["FLATTEN", "OMIT_NONE", "to_plain"]

OMIT_NONE = {"plain": "omit_none"}  # metadata: the key is left out while the value is None
FLATTEN = {"plain": "flatten"}  # metadata: the nested fields go at the parent's level


def to_plain(x: Any) -> Any:
    """``x`` with every dataclass, Enum, Path and numpy value replaced by plain Python."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return _fields(x)
    if isinstance(x, enum.Enum):
        return to_plain(x.value)
    if isinstance(x, dict):
        return {str(k): to_plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [to_plain(v) for v in x]
    if isinstance(x, PurePath):
        return str(x)
    if isinstance(x, np.ndarray):
        return to_plain(x.tolist())
    if isinstance(x, np.generic):
        return to_plain(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _fields(x: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in dataclasses.fields(x):
        v = getattr(x, f.name)
        how = f.metadata.get("plain")
        if v is None and how in ("omit_none", "flatten"):
            continue
        if how == "flatten":
            out.update(to_plain(v))
        else:
            out[f.name] = to_plain(v)
    return out
