"""Shared helpers of the RSI tests: configs, a loopback harness with timeouts and cleanup."""

from __future__ import annotations

import dataclasses
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from smvs_cli.rsi.config import RsiConfig, load_rsi, validate_rsi
from smvs_cli.rsi.emulator import Emulator, Faults
from smvs_cli.rsi.server import RsiServer

DT = 0.004  # s


def rsi_config(**sections: dict[str, Any]) -> RsiConfig:
    """The shipped default with some keys replaced, e.g. ``server={"vel_scale": 0.05}``."""
    cfg = load_rsi("default")
    changes = {k: dataclasses.replace(getattr(cfg, k), **v) for k, v in sections.items()}
    return validate_rsi(dataclasses.replace(cfg, **changes), "test")


def udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


STALL_S = 0.05  # the emulator itself sent this late: the machine froze, not the server


def run_loopback(
    cfg: RsiConfig,
    robot: Any,
    duration_s: float,
    control: Callable[[float, RsiServer], None] | None = None,
    faults: Faults | None = None,
    q0_rad: Any = None,
    timeout_s: float = 30.0,
    close_server: bool = True,
    attempts: int = 3,
) -> tuple[RsiServer, Emulator, dict[str, Any]]:
    """Server and emulator on 127.0.0.1 (ephemeral ports); ``control(t, server)`` every 20 ms
    (the control side) until the emulator ends. Everything is torn down, whatever happens.

    A run that ended in an RSI timeout while the emulator's own sends were late by more than
    STALL_S (a frozen shared VM starves both sides; no server can answer then) is run again,
    up to ``attempts`` times in all; any other outcome is returned as it is."""
    args = (cfg, robot, duration_s, control, faults, q0_rad, timeout_s, close_server)
    for _ in range(attempts - 1):
        out = _run_loopback_once(*args)
        if not _stalled_timeout(out[1], out[2]):
            return out
    return _run_loopback_once(*args)


def _stalled_timeout(emu: Emulator, res: dict[str, Any]) -> bool:
    stalled = len(emu.send_delay_s) > 0 and float(np.max(emu.send_delay_s)) > STALL_S
    return stalled and bool(res["stopped"]) and str(res["stop_reason"]).startswith("timeout")


def _run_loopback_once(
    cfg: RsiConfig,
    robot: Any,
    duration_s: float,
    control: Callable[[float, RsiServer], None] | None,
    faults: Faults | None,
    q0_rad: Any,
    timeout_s: float,
    close_server: bool,
) -> tuple[RsiServer, Emulator, dict[str, Any]]:
    srv_sock = udp_socket()
    emu_sock = udp_socket()
    server = RsiServer(cfg, robot, sock=srv_sock, record=True)
    emu = Emulator(
        cfg,
        robot,
        srv_sock.getsockname(),
        duration_s=duration_s,
        faults=faults,
        sock=emu_sock,
        q0_rad=q0_rad,
        record=True,
    )
    try:
        if control is not None:
            control(0.0, server)
        server.start()
        emu.start()
        t0 = time.monotonic()
        while emu._thread is not None and emu._thread.is_alive():
            t = time.monotonic() - t0
            if t > timeout_s:
                raise TimeoutError("loopback run did not finish in time")
            if control is not None:
                control(t, server)
            time.sleep(0.02)
        result = emu.join(timeout=5.0)
    finally:
        emu.stop()
        if close_server:
            server.close(stop_timeout_s=0.5)
        srv_sock.close()
        emu_sock.close()
    return server, emu, result


def rsi_threads_alive() -> list[str]:
    names = ("rsi-server", "krc-emulator")
    return [t.name for t in threading.enumerate() if t.name in names and t.is_alive()]
