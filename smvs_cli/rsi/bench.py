"""RSI benchmarks (never timed asserts in tests): reply latency against a bare UDP echo, and
the 100,000-datagram fuzz run.

``bench_latency`` runs, side by side in one run and alternating in blocks, a bare Python UDP
echo thread and the RSI server, each answering the KR C4 emulator (in its own process, its own
4 ms clock) on 127.0.0.1. Both report receive-to-send latency measured the same way; the
emulator reports its round-trip time.
"""

from __future__ import annotations

import multiprocessing as mp
import socket
import sys
import threading
import time
from typing import Any

import numpy as np

from ..core.robot import RobotModel
from .config import RsiConfig
from .emulator import Emulator
from .fuzz import fuzz_server, mutated_datagrams
from .server import RsiServer, enable_realtime
from .stats import Ring, percentiles_ms

__all__ = ["bench_fuzz", "bench_latency"]


class _Echo:
    """A bare Python UDP echo: receive, send the same bytes back (no parsing)."""

    def __init__(self, cfg: RsiConfig) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.latency = Ring(cfg.server.stats_capacity)
        self._prio = cfg.server.sched_fifo_priority
        self._exit = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        enable_realtime(self._prio)
        sock, perf, lat = self.sock, time.perf_counter, self.latency
        while not self._exit.is_set():
            try:
                data, addr = sock.recvfrom(65536)
            except TimeoutError:
                continue
            t = perf()
            sock.sendto(data, addr)
            lat.append(perf() - t)

    def start(self) -> _Echo:
        self._thread.start()
        return self

    def close(self) -> None:
        self._exit.set()
        self._thread.join(2.0)
        self.sock.close()


def _emulate(
    cfg: RsiConfig, robot: RobotModel, addr: tuple[str, int], dur: float, echo: bool, q: Any
) -> None:
    # in a child process: the emulator's own clock, its own GIL
    emu = Emulator(cfg, robot, addr, duration_s=dur, echo_ok=echo)
    res = emu.run()
    q.put((res, emu.rtt_s))


def _emu_counts(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Totals of the emulator's counters over runs (``Emulator.run()`` results or their JSON)."""
    return {
        "cycles": sum(r["cycles"] for r in results),
        "replies": sum(r["replies"] for r in results),
        "lost": sum(r["lost"] for r in results),
        "late": sum(r["late"] for r in results),
        "max_consecutive_lost": max(r["max_consecutive_lost"] for r in results),
        # the emulator's own clock: how late its <Rob> went out (a stalled machine shows here)
        "overruns": sum(r["overruns"] for r in results),
        "send_delay_max_ms": max(r["send_delay_ms"]["max"] or 0.0 for r in results),
    }


def _emu_totals(results: list[tuple[dict[str, Any], np.ndarray]]) -> dict[str, Any]:
    return {
        **_emu_counts([r for r, _ in results]),
        "rtt_ms": percentiles_ms(np.concatenate([rtt for _, rtt in results])),
    }


def _run_block(
    ctx: Any, cfg: RsiConfig, robot: RobotModel, which: str, block_s: float
) -> tuple[np.ndarray, tuple[dict[str, Any], np.ndarray], str | None]:
    """One block: the bare echo (``which="echo"``) or the RSI server alone (``"server"``)
    answering the emulator in a child process for ``block_s``. Returns the receive-to-send
    latencies (s), the emulator's (result, round-trip times) and the server's real-time status.
    """
    target: Any
    if which == "echo":
        target = _Echo(cfg).start()
        addr = target.sock.getsockname()
    else:
        target = RsiServer(cfg, robot, bind=("127.0.0.1", 0)).start()
        addr = target.address
        target.set_command("vel", np.zeros(6))
    try:
        q = ctx.Queue()
        p = ctx.Process(target=_emulate, args=(cfg, robot, addr, block_s, which == "echo", q))
        p.start()
        t_end = time.monotonic() + block_s + 30.0
        while p.is_alive() and time.monotonic() < t_end:
            if which == "server":
                target.set_command("vel", np.zeros(6))  # a live control side
            time.sleep(0.05)
        res = q.get(timeout=10.0)
        p.join(5.0)
    finally:
        target.close()
    return target.latency.values(), res, target.realtime if which == "server" else None


def bench_latency(
    cfg: RsiConfig, robot: RobotModel, duration_s: float = 20.0, blocks: int = 4
) -> dict[str, Any]:
    """Echo and RSI server alternately, ``blocks`` blocks each of ``duration_s / (2 blocks)``."""
    if not duration_s > 0 or blocks < 1:
        raise ValueError("duration must be > 0 s and blocks >= 1")
    ctx = mp.get_context("spawn")
    old = sys.getswitchinterval()
    sys.setswitchinterval(cfg.server.switch_interval_s)
    block_s = duration_s / (2 * blocks)
    lat: dict[str, list[np.ndarray]] = {"echo": [], "server": []}
    emu_res: dict[str, list[tuple[dict[str, Any], np.ndarray]]] = {"echo": [], "server": []}
    realtime = enable_realtime(0)
    try:
        for _ in range(blocks):
            for which in ("echo", "server"):
                samples, res, rt = _run_block(ctx, cfg, robot, which, block_s)
                lat[which].append(samples)
                emu_res[which].append(res)
                if rt is not None:
                    realtime = rt
    finally:
        sys.setswitchinterval(old)
    return {
        "duration_s": duration_s,
        "blocks": blocks,
        "switch_interval_s": cfg.server.switch_interval_s,
        "realtime": realtime,
        "echo_reply_latency_ms": percentiles_ms(np.concatenate(lat["echo"])),
        "server_reply_latency_ms": percentiles_ms(np.concatenate(lat["server"])),
        "echo_emulator": _emu_totals(emu_res["echo"]),
        "server_emulator": _emu_totals(emu_res["server"]),
    }


def bench_fuzz(cfg: RsiConfig, robot: RobotModel, count: int = 100_000, seed: int = 1) -> dict:
    """Feed ``count`` generated and mutated datagrams to the server's cycle function."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    q0 = np.rad2deg(np.asarray(cfg.emulator.q0_rad))
    res = fuzz_server(cfg, robot, mutated_datagrams(count, seed, q0), seed=seed)
    res["ok"] = (
        res["exceptions"] == 0 and res["invalid_replies"] == 0 and res["accounted"] == res["fed"]
    )
    return res
