"""Checks of numeric command-line options: a ValueError that names the option and the value,
which ``user_errors()`` reports as one line and exit code 2."""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from typing import Any

from ..config import show
from ..errors import InputError
from .common import fail

__all__ = ["check_number", "integer", "number"]


# s: the longest real-time run a command accepts (smvs run --duration, reproduce
# --realtime-duration): a week; longer is a typo, not an experiment
MAX_RUN_S = 7 * 86400.0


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
        raise InputError(f"{option}: must be a finite number{rng}, got {value!r}")
    return value


# a decimal number, or nan / inf (refused by each command's range check, which names the
# range); Python's float() also takes "1_0" (read as 10), "infinity", "-nan"
_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?|[+-]?inf|nan", re.IGNORECASE)
_INTEGER = re.compile(r"[+-]?\d{1,30}")


def number(option: str) -> Callable[[Any], float]:
    """A typer ``parser=`` for a decimal number (or nan / inf, left to the range check): other
    text (``1_0``, ``[/x]``, empty) is one line naming the option and the value, exit 2 (not
    typer's usage box)."""

    def parse(value: Any) -> float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        text = str(value).strip()
        if not _NUMBER.fullmatch(text):
            fail(f"{option}: {show(str(value))} is not a decimal number")
        return float(text)

    return parse


def integer(option: str) -> Callable[[Any], int]:
    """A typer ``parser=`` for an integer, as :func:`number`."""

    def parse(value: Any) -> int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        text = str(value).strip()
        if not _INTEGER.fullmatch(text):
            fail(f"{option}: {show(str(value))} is not an integer")
        return int(text)

    return parse
