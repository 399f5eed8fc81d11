"""RSI settings: ``configs/rsi/*.yaml`` -> frozen dataclasses (unknown keys rejected)."""

from __future__ import annotations

import dataclasses
import ipaddress
import math
from pathlib import Path

from ..config import ConfigError, from_mapping, load_yaml, resolve_config_path, show
from ..errors import InputError

__all__ = [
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

MAX_STATS_CAPACITY = 1 << 24  # samples per statistic: 18 h at 4 ms, 128 MB
KNOWN_SEND = ("RIst", "RSol", "AIPos", "ASPos", "EIPos", "ESPos", "Delay")
KNOWN_RECEIVE = ("Stop", "AK")


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    bind_host: str = "127.0.0.1"
    bind_port: int = 49152
    # The only sender the server answers: the controller's IPv4 address, or "any" (emulator
    # and tests on loopback only). Once locked, also its port.
    controller_host: str = "127.0.0.1"


@dataclasses.dataclass(frozen=True)
class ProtocolConfig:
    sentype: str = "ImFree"
    cycle_s: float = 0.004
    timeout_cycles: int = 100
    holdon: int = 1
    max_datagram_bytes: int = 2048
    send: tuple[str, ...] = ("RIst", "RSol", "AIPos", "ASPos", "Delay")
    receive: tuple[str, ...] = ("Stop", "AK")


@dataclasses.dataclass(frozen=True)
class ServerConfig:
    limit_margin_deg: float = 5.0
    vel_scale: float = 0.1
    acc_scale: float = 0.25
    jerk_per_s: float = 20.0
    stop_acc_scale: float = 1.0
    max_step_deg: float = 0.2
    max_correction_deg: tuple[float, ...] = (30.0, 30.0, 30.0, 45.0, 45.0, 90.0)
    control_period_s: float = 0.1
    stale_multiple: float = 2.5
    stop_on_shutdown: bool = True
    switch_interval_s: float = 2e-4
    sched_fifo_priority: int = 80
    stats_capacity: int = 1 << 20
    ipoc_slack_cycles: int = 2
    max_advance_cycles: int = 5
    resync_cycles: int = 3


@dataclasses.dataclass(frozen=True)
class EmulatorConfig:
    q0_rad: tuple[float, ...] = (2.67, -1.80, 2.14, 0.79, -1.44, -0.97)
    servo_lag_s: float = 0.012
    ipoc_start: int = 1_000_000
    seed: int = 0
    # EIPos / ESPos E1..E6 in the controller's units (deg or mm), held constant: the KR6 has
    # no external axes; sent only where protocol.send lists EIPos / ESPos
    external_axes: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclasses.dataclass(frozen=True)
class KrcConfig:
    pc_ip: str = "192.168.1.25"
    controller_ip: str = "192.168.1.20"
    program_name: str = "smvs_rsi"
    ptp_velocity_percent: int = 10
    axiscorr_lower_deg: tuple[float, ...] = (-35.0, -35.0, -35.0, -50.0, -50.0, -95.0)
    axiscorr_upper_deg: tuple[float, ...] = (35.0, 35.0, 35.0, 50.0, 50.0, 95.0)
    axiscorrmon_max_deg: tuple[float, ...] = (40.0, 40.0, 40.0, 55.0, 55.0, 100.0)


@dataclasses.dataclass(frozen=True)
class RsiConfig:
    network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    protocol: ProtocolConfig = dataclasses.field(default_factory=ProtocolConfig)
    server: ServerConfig = dataclasses.field(default_factory=ServerConfig)
    emulator: EmulatorConfig = dataclasses.field(default_factory=EmulatorConfig)
    krc: KrcConfig = dataclasses.field(default_factory=KrcConfig)


def _six(where: str, values: tuple[float, ...]) -> None:
    if len(values) != 6:
        raise ConfigError(f"{where}: expected 6 values, got {len(values)}")


def _positive(where: str, value: float) -> None:
    if not value > 0:
        raise ConfigError(f"{where}: must be > 0, got {value}")


def validate_rsi(cfg: RsiConfig, where: str) -> RsiConfig:
    """Check values and cross-relations; ``where`` prefixes messages (file name)."""
    net, pro, srv, emu, krc = cfg.network, cfg.protocol, cfg.server, cfg.emulator, cfg.krc
    if not 0 <= net.bind_port <= 65535:
        raise ConfigError(f"{where} network.bind_port: not a UDP port: {net.bind_port}")
    try:
        ipaddress.IPv4Address(net.bind_host)
    except ValueError:
        raise ConfigError(
            f"{where} network.bind_host: not an IPv4 address: {show(net.bind_host)}"
        ) from None
    _check_controller_host(where, net)
    if not pro.sentype or not pro.sentype.isidentifier():
        raise ConfigError(
            f"{where} protocol.sentype: must be a plain name, got {show(pro.sentype)}"
        )
    if not 0.001 <= pro.cycle_s <= 0.1:
        raise ConfigError(f"{where} protocol.cycle_s: expected 0.001..0.1 s, got {pro.cycle_s}")
    if abs(pro.cycle_s * 1000 - round(pro.cycle_s * 1000)) > 1e-9:
        raise ConfigError(f"{where} protocol.cycle_s: must be whole ms, got {pro.cycle_s}")
    if pro.timeout_cycles < 1:
        raise ConfigError(f"{where} protocol.timeout_cycles: must be >= 1")
    if pro.holdon not in (0, 1):
        raise ConfigError(f"{where} protocol.holdon: must be 0 or 1, got {pro.holdon}")
    if not 256 <= pro.max_datagram_bytes <= 65507:
        raise ConfigError(f"{where} protocol.max_datagram_bytes: expected 256..65507")
    for name in pro.send:
        if name not in KNOWN_SEND:
            raise ConfigError(
                f"{where} protocol.send: unknown element {show(name)} "
                f"(one of {', '.join(KNOWN_SEND)})"
            )
    for key in ("send", "receive"):
        names = getattr(pro, key)
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ConfigError(f"{where} protocol.{key}: listed more than once: {', '.join(twice)}")
    if "AIPos" not in pro.send:
        raise ConfigError(f"{where} protocol.send: must contain AIPos (the measured joints)")
    for name in pro.receive:
        if name not in KNOWN_RECEIVE:
            raise ConfigError(
                f"{where} protocol.receive: unknown element {show(name)} "
                f"(one of {', '.join(KNOWN_RECEIVE)})"
            )
    if "AK" not in pro.receive:
        raise ConfigError(f"{where} protocol.receive: must contain AK (the joint correction)")
    for key in ("vel_scale", "acc_scale", "stop_acc_scale"):
        val = getattr(srv, key)
        if not 0 < val <= 1:
            raise ConfigError(f"{where} server.{key}: expected 0 < value <= 1, got {val}")
    for key in ("jerk_per_s", "max_step_deg", "control_period_s", "stale_multiple"):
        _positive(f"{where} server.{key}", getattr(srv, key))
    if srv.limit_margin_deg < 0:
        raise ConfigError(f"{where} server.limit_margin_deg: must be >= 0")
    _six(f"{where} server.max_correction_deg", srv.max_correction_deg)
    for i, v in enumerate(srv.max_correction_deg):
        _positive(f"{where} server.max_correction_deg[{i}]", v)
    if not 1e-6 <= srv.switch_interval_s <= 0.005:
        raise ConfigError(f"{where} server.switch_interval_s: expected 1e-6..0.005 s")
    if not 0 <= srv.sched_fifo_priority <= 99:
        raise ConfigError(f"{where} server.sched_fifo_priority: expected 0..99")
    if not 16 <= srv.stats_capacity <= MAX_STATS_CAPACITY:
        raise ConfigError(
            f"{where} server.stats_capacity: expected 16..{MAX_STATS_CAPACITY} samples "
            f"(8 bytes each, per statistic), got {srv.stats_capacity}"
        )
    if not 1 <= srv.max_advance_cycles <= pro.timeout_cycles:
        raise ConfigError(
            f"{where} server.max_advance_cycles: expected 1..protocol.timeout_cycles "
            f"({pro.timeout_cycles}), got {srv.max_advance_cycles}"
        )
    if not 1 <= srv.ipoc_slack_cycles <= 25:
        raise ConfigError(
            f"{where} server.ipoc_slack_cycles: expected 1..25, got {srv.ipoc_slack_cycles}"
        )
    if not 2 <= srv.resync_cycles <= 50:
        raise ConfigError(f"{where} server.resync_cycles: expected 2..50, got {srv.resync_cycles}")
    _six(f"{where} emulator.q0_rad", emu.q0_rad)
    for i, v in enumerate(emu.q0_rad):
        if not abs(v) <= 2 * math.pi:  # (also False for NaN)
            raise ConfigError(f"{where} emulator.q0_rad[{i}]: must be within +-2 pi rad, got {v}")
    if emu.servo_lag_s < 0:
        raise ConfigError(f"{where} emulator.servo_lag_s: must be >= 0")
    if not 0 <= emu.seed < 2**63:
        raise ConfigError(f"{where} emulator.seed: expected 0..2**63-1, got {emu.seed}")
    if not 0 <= emu.ipoc_start < 2**62:
        raise ConfigError(f"{where} emulator.ipoc_start: out of range")
    _six(f"{where} emulator.external_axes", emu.external_axes)
    for i, v in enumerate(emu.external_axes):
        if not abs(v) < 1e9:  # (also False for NaN)
            raise ConfigError(f"{where} emulator.external_axes[{i}]: must be within +-1e9, got {v}")
    for key in ("pc_ip", "controller_ip"):
        try:
            ipaddress.ip_address(getattr(krc, key))
        except ValueError:
            bad = getattr(krc, key)
            raise ConfigError(f"{where} krc.{key}: not an IP address: {show(bad)}") from None
    if not krc.program_name.isidentifier() or len(krc.program_name) > 24:
        raise ConfigError(f"{where} krc.program_name: must be a KRL name (<= 24 chars)")
    if not 1 <= krc.ptp_velocity_percent <= 100:
        raise ConfigError(f"{where} krc.ptp_velocity_percent: expected 1..100")
    for key in ("axiscorr_lower_deg", "axiscorr_upper_deg", "axiscorrmon_max_deg"):
        _six(f"{where} krc.{key}", getattr(krc, key))
    for i in range(6):
        lo, hi = krc.axiscorr_lower_deg[i], krc.axiscorr_upper_deg[i]
        mc = srv.max_correction_deg[i]
        if not lo < 0 < hi:
            raise ConfigError(f"{where} krc.axiscorr A{i + 1}: need lower < 0 < upper")
        # The server's own cap must bite before the controller's limits do.
        if mc > min(-lo, hi) or mc > krc.axiscorrmon_max_deg[i]:
            raise ConfigError(
                f"{where} server.max_correction_deg[{i}]: {mc} deg exceeds the controller's "
                f"AXISCORR/AXISCORRMON limits of A{i + 1}"
            )
    return cfg


def _check_controller_host(where: str, net: NetworkConfig) -> None:
    host = net.controller_host
    if host == "any":
        try:
            loopback = ipaddress.ip_address(net.bind_host).is_loopback
        except ValueError:
            loopback = False
        if not loopback:
            raise ConfigError(
                f"{where} network.controller_host: 'any' is allowed only with a loopback "
                f"bind_host (emulator, tests); with bind_host {net.bind_host!r} name the "
                "controller's address"
            )
        return
    try:
        ctrl = ipaddress.IPv4Address(host)
    except ValueError:
        raise ConfigError(
            f"{where} network.controller_host: not an IPv4 address or 'any': {show(host)}"
        ) from None
    try:
        bind = ipaddress.ip_address(net.bind_host)
    except ValueError:
        return
    if ctrl.is_loopback != bind.is_loopback and not bind.is_unspecified:
        raise ConfigError(
            f"{where} network.controller_host: {host} can never reach a server bound to "
            f"{net.bind_host}; at the cell set both (controller_host = krc.controller_ip)"
        )


def load_rsi(name_or_path: str | Path = "default") -> RsiConfig:
    """Load an RSI config by shipped name (``default``) or path, and validate it."""
    path = resolve_config_path(name_or_path, "rsi")
    cfg = from_mapping(RsiConfig, load_yaml(path), f"{path}:")
    return validate_rsi(cfg, f"{path}:")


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
