"""Checks of numeric command-line options: a ValueError that names the option and the value,
which ``user_errors()`` reports as one line and exit code 2."""

from __future__ import annotations

import math

__all__ = ["check_number"]


def check_number(
    option: str,
    value: float,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    unit: str = "",
) -> float:
    """``value`` if finite and within [low, high] (``low_open``: > low), else ValueError."""
    u = f" {unit}" if unit else ""
    rng = ""
    if low is not None and high is not None:
        rng = f" in {low:g}..{high:g}{u}" + (f" (> {low:g})" if low_open else "")
    elif low is not None:
        rng = f" {'>' if low_open else '>='} {low:g}{u}"
    elif high is not None:
        rng = f" <= {high:g}{u}"
    ok = math.isfinite(value)
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value <= high
    if not ok:
        raise ValueError(f"{option}: must be a finite number{rng}, got {value!r}")
    return value
