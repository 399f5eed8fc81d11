"""numpy values -> plain Python (for JSON): arrays to lists, scalars to numbers, non-finite
floats to None. One conversion for CLI output, bag records and run summaries."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["to_plain"]


def to_plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): to_plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [to_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return to_plain(x.tolist())
    if isinstance(x, np.generic):
        return to_plain(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
