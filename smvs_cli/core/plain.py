"""Results and numpy values -> plain Python for JSON, in one place (CLI output, bag records,
run summaries): a dataclass becomes a dict of its fields in declaration order, an Enum its
value, a Path its string, numpy arrays lists, numpy scalars numbers, tuples lists and
non-finite floats None."""

from __future__ import annotations

import dataclasses
import enum
import math
from pathlib import PurePath
from typing import Any

import numpy as np

__all__ = ["to_plain"]


def to_plain(x: Any) -> Any:
    """``x`` with every dataclass, Enum, Path and numpy value replaced by plain Python."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: to_plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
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
