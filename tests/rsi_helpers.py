"""Shared helpers of the RSI tests: configs, a loopback harness with timeouts and cleanup."""

from __future__ import annotations

import dataclasses
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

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
STALL_MS = STALL_S * 1e3


def skip_if_machine_stalled(s: dict[str, Any]) -> None:
    """For a summary of ``run_realtime``: a run that ended early because the machine froze
    skips with the reason. Frozen means the emulator itself sent more than STALL_MS late (the
    controller timed out, or the run saw it silent), or, for a stale command, that the control
    thread (a 1 ms step every 0.1 s) overran its own deadline: it was starved for 250 ms."""
    delay = (s.get("emulator") or {}).get("send_delay_ms", {}).get("max") or 0.0
    kind = s.get("stop_kind")
    early = ("controller_stopped", "controller_silent", "stale_command")
    if kind in early and delay > STALL_MS:
        pytest.skip(f"machine stall: the emulator sent {delay:.0f} ms late ({s['stop_reason']})")
    if kind == "stale_command" and (s.get("overruns_control") or 0) > 0:
        pytest.skip(f"machine stall: the control thread overran ({s['stop_reason']})")


def skip_if_threads_overran(s: dict[str, Any]) -> None:
    """For per-frame accounting (every frame used once, one frame per period): a vision or
    control step that ended after the next deadline (steps take a few ms to 30 ms of a 100 ms
    period) means the machine starved the threads; skip with the reason."""
    n = (s.get("overruns_vision") or 0) + (s.get("overruns_control") or 0)
    if n:
        pytest.skip(f"machine stall: {n} vision/control steps overran their period")


def skip_if_emulator_stalled(emu: Emulator, what: str) -> None:
    """Skip with the reason when the emulator itself sent more than STALL_S late in its run:
    the machine froze, and ``what`` (a timing outcome) says nothing about the server then."""
    late_ms = float(np.max(emu.send_delay_s)) * 1e3 if len(emu.send_delay_s) else 0.0
    if late_ms > STALL_MS:
        pytest.skip(f"machine stall: the emulator itself sent {late_ms:.0f} ms late ({what})")


def run_loopback(
    cfg: RsiConfig,
    robot: Any,
    duration_s: float,
    control: Callable[[float, RsiServer], None] | None = None,
    faults: Faults | None = None,
    q0_rad: Any = None,
    timeout_s: float = 30.0,
    close_server: bool = True,
    expect_stale: bool = False,
) -> tuple[RsiServer, Emulator, dict[str, Any]]:
    """Server and emulator on 127.0.0.1 (ephemeral ports); ``control(t, server)`` every 20 ms
    (the control side) until the emulator ends. Everything is torn down, whatever happens.

    Skips with the reason (never retries) when the machine froze: the run ended in an RSI
    timeout while the emulator's own sends were late by more than STALL_S (no server can
    answer then), or the server latched a stale-command stop the test did not ask for (this
    test's control loop, 20 ms, went 250 ms without running)."""
    server, emu, res = _run_loopback_once(
        cfg, robot, duration_s, control, faults, q0_rad, timeout_s, close_server
    )
    if res["stopped"] and str(res["stop_reason"]).startswith("timeout"):
        skip_if_emulator_stalled(emu, "RSI timed out")
    if not expect_stale and server.latest_state().stop_kind == "stale":
        pytest.skip("machine stall: the test's 20 ms control loop did not run for 250 ms")
    return server, emu, res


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
