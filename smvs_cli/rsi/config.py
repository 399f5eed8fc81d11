"""RSI settings: ``configs/rsi/*.yaml`` -> frozen dataclasses (unknown keys rejected).

The schema lives in :mod:`smvs_cli.config.rsi` beside the other configs' schemas; this module
keeps the RSI side's names and adds ``HOST:PORT`` parsing for the options.
"""

from __future__ import annotations

import ipaddress

from ..config import show
from ..config.rsi import (
    KNOWN_RECEIVE,
    KNOWN_SEND,
    MAX_STATS_CAPACITY,
    EmulatorConfig,
    KrcConfig,
    NetworkConfig,
    ProtocolConfig,
    RsiConfig,
    ServerConfig,
    load_rsi,
    validate_rsi,
)
from ..errors import InputError

__all__ = [
    "KNOWN_RECEIVE",
    "KNOWN_SEND",
    "MAX_STATS_CAPACITY",
    "EmulatorConfig",
    "KrcConfig",
    "NetworkConfig",
    "ProtocolConfig",
    "RsiConfig",
    "ServerConfig",
    "load_rsi",
    "parse_host_port",
    "validate_rsi",
]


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
