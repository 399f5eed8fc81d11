"""Checks of numeric command-line options: a ValueError that names the option and the value,
which ``user_errors()`` reports as one line and exit code 2."""

from __future__ import annotations

import ipaddress
import math
import re
from collections.abc import Callable
from typing import Any

from ..config import show
from ..errors import InputError
from .common import fail

__all__ = ["check_number", "integer", "number", "parse_host_port"]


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


def parse_host_port(
    text: str, what: str = "address", allow_port_zero: bool = True
) -> tuple[str, int]:
    """``HOST:PORT`` (IPv4 literal or ``localhost``) -> (host, port); ValueError names it.

    Port 0 (any free port) makes sense to listen on, not to send to: ``allow_port_zero``
    False for the address of a server."""
    shown = show(text)
    host, sep, port_s = text.rpartition(":")
    if not sep or not host:
        raise InputError(f"{what} {shown}: expected HOST:PORT, e.g. 127.0.0.1:49152")
    if host == "localhost":
        host = "127.0.0.1"
    try:
        ipaddress.IPv4Address(host)
    except ValueError:
        raise InputError(f"{what} {shown}: {show(host)} is not an IPv4 address") from None
    if not (port_s.isascii() and port_s.isdigit() and len(port_s) <= 5):
        raise InputError(f"{what} {shown}: port {show(port_s)} is not a number 0..65535")
    port = int(port_s)
    if not 0 <= port <= 65535:
        raise InputError(f"{what} {shown}: port {port} out of range 0..65535")
    if port == 0 and not allow_port_zero:
        raise InputError(f"{what} {shown}: port 0 is not a server's port (1..65535)")
    return host, port
