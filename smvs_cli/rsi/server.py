"""The RSI server: a UDP thread that answers every ``<Rob>`` of the KR C4 within its 4 ms cycle.

Hand-over with the control side never waits on a lock: :meth:`RsiServer.set_command` swaps one
reference to an immutable :class:`Command` (a frozen dataclass with a monotonic stamp); each
cycle the RSI thread reads that reference once, and publishes an immutable :class:`RsiState`
the same way for :meth:`RsiServer.latest_state`. (A single reference assignment is atomic in
CPython.)

Each cycle (:meth:`RsiServer.process`, which does no IO and is what the fuzz tests drive):

1. datagrams from any address but the locked peer are dropped and counted; malformed ones are
   counted and not answered; an IPOC not newer than the last one answered (duplicate,
   reordered; within a window of a few Timeouts) is counted and not answered, so no cycle is
   ever integrated twice;
2. the first valid datagram records the start position (AIPos) and locks onto its sender;
3. the latest command is integrated once (:class:`~smvs_cli.rsi.motion.CorrectionIntegrator`)
   into the absolute correction AK, within the robot model's limits; a command older than
   ``stale_multiple * control_period_s``, or a stop request, latches a safe stop (bounded
   deceleration and jerk, never a jump) until :meth:`RsiServer.clear_stop`;
4. the reply ``<Sen>`` echoes the IPOC.

On :meth:`RsiServer.close` the joints are first brought to rest, then (``stop_on_shutdown``) one
reply carries ``<Stop>1</Stop>``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import socket
import sys
import threading
import time
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..core.robot import RobotModel
from .codec import RsiProtocolError, build_sen, parse_rob
from .config import RsiConfig
from .motion import KINDS, CorrectionIntegrator
from .stats import Ring, percentiles_ms

__all__ = ["Command", "RsiServer", "RsiState", "enable_realtime"]

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True, slots=True)
class Command:
    """The control side's latest command: ``kind`` in acc | jerk | vel, ``value`` shape (6,)
    in rad/s^2, rad/s^3 or rad/s, ``stamp`` from :func:`time.monotonic` (s)."""

    kind: str
    value: tuple[float, ...]
    stamp: float


@dataclasses.dataclass(frozen=True, slots=True)
class RsiState:
    """What the RSI thread publishes after each cycle (angles in rad).

    ``mode``: waiting (no controller yet) | idle (no command) | command | stopping | stopped.
    """

    cycle: int
    ipoc: int | None
    q_rad: tuple[float, ...] | None
    q_start_rad: tuple[float, ...] | None
    ak_rad: tuple[float, ...]
    qd_rad_s: tuple[float, ...]
    mode: str
    stop_reason: str | None
    stamp: float


_ZERO6 = (0.0,) * 6
_R2D = 180.0 / math.pi


def enable_realtime(priority: int) -> str:
    """Try SCHED_FIFO for the calling thread; return what happened (warn, never raise)."""
    if priority <= 0:
        return "not requested"
    if not hasattr(os, "sched_setscheduler"):
        return "SCHED_FIFO not available on this OS"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        msg = f"SCHED_FIFO {priority} refused ({exc.strerror or exc}); running with normal priority"
        log.warning(msg)
        return msg
    return f"SCHED_FIFO {priority}"


class RsiServer:
    """KUKA RSI Ethernet server.

    Parameters
    ----------
    cfg : RsiConfig
    robot : RobotModel
        Joint limits (position, velocity, acceleration) come from here.
    sock : socket.socket, optional
        A bound UDP socket to use (tests pass one bound to port 0); by default one is created
        and bound to ``cfg.network`` at :meth:`start`. ``bind`` overrides the address.
    record : bool
        Keep ``trace``: (IPOC, AK in rad) of every reply (for tests and analysis).
    """

    def __init__(
        self,
        cfg: RsiConfig,
        robot: RobotModel,
        sock: socket.socket | None = None,
        bind: tuple[str, int] | None = None,
        record: bool = False,
    ) -> None:
        self.cfg = cfg
        srv, pro = cfg.server, cfg.protocol
        self._dt = pro.cycle_s
        self._sentype = pro.sentype
        self._with_stop = "Stop" in pro.receive
        self._max_bytes = pro.max_datagram_bytes
        self._stale_s = srv.stale_multiple * srv.control_period_s
        # IPOC counts ms; a datagram up to this much older than the last one answered is a
        # duplicate or reordered one (not answered, never integrated twice). Anything else is a
        # new cycle, so that one corrupted IPOC cannot lock the real ones out.
        self._ipoc_window = 4 * pro.timeout_cycles * round(pro.cycle_s * 1000)
        margin = np.deg2rad(srv.limit_margin_deg)
        self._q_lo = robot.q_min_rad + margin
        self._q_hi = robot.q_max_rad - margin
        self._max_corr = np.deg2rad(srv.max_correction_deg)
        self._v_max = robot.qd_max_rad_s * srv.vel_scale
        self._a_max = robot.qdd_max_rad_s2 * srv.acc_scale
        self._integ = self._make_integrator(np.zeros(6))
        self._sock = sock
        self._own_sock = sock is None
        self._bind = bind or (cfg.network.bind_host, cfg.network.bind_port)
        # hand-over slots: one reference each, swapped, never locked
        self._command: Command | None = None
        self._stop_request: str | None = None
        self._state = RsiState(0, None, None, None, _ZERO6, _ZERO6, "waiting", None, 0.0)
        # RSI-thread-only state
        self._peer: Any = None
        self._q_start: tuple[float, ...] | None = None
        self._last_ipoc: int | None = None
        self._latched: str | None = None
        self._send_stop = False
        self._final_sent = False
        self._t_prev_recv: float | None = None
        self._ahead: tuple[Any, ...] | None = None
        self._pending: tuple[Any, ...] = (None, None, "waiting", 0.0)
        # statistics
        cap = srv.stats_capacity
        self.latency = Ring(cap)
        self.interarrival = Ring(cap)
        self.counts = {
            "datagrams": 0,
            "cycles": 0,
            "replies": 0,
            "dropped": 0,
            "malformed": 0,
            "out_of_order": 0,
            "send_errors": 0,
        }
        self.delay_max = 0
        self.last_error: str | None = None
        self.realtime = "not started"
        self.record = record
        self.trace: list[tuple[int, tuple[float, ...]]] = []  # (IPOC, AK sent in rad)
        self._thread: threading.Thread | None = None
        self._exit = threading.Event()
        self._old_switch: float | None = None
        self._set_switch: float | None = None

    def _make_integrator(self, q_start: np.ndarray) -> CorrectionIntegrator:
        lo = np.maximum(self._q_lo - q_start, -self._max_corr)
        hi = np.minimum(self._q_hi - q_start, self._max_corr)
        srv = self.cfg.server
        return CorrectionIntegrator(
            self._dt,
            lo,
            hi,
            self._v_max,
            self._a_max,
            self._a_max * srv.jerk_per_s,
            self._a_max * srv.stop_acc_scale,
            np.full(6, np.deg2rad(srv.max_step_deg)),
        )

    # ------------------------------------------------------------------ control side API

    def set_command(self, kind: str, value: ArrayLike, stamp: float | None = None) -> None:
        """Hand over the latest command (never blocks). ``stamp``: time.monotonic() of it."""
        if kind not in KINDS:
            raise ValueError(f"unknown command kind {kind!r} (one of {', '.join(KINDS)})")
        v = np.asarray(value, dtype=float).reshape(-1)
        if v.shape != (6,) or not np.all(np.isfinite(v)):
            raise ValueError(f"command value must be 6 finite numbers, got {value!r}")
        t = time.monotonic() if stamp is None else float(stamp)
        self._command = Command(kind, tuple(v.tolist()), t)

    def request_stop(self, reason: str = "stop requested") -> None:
        """Bring the joints to rest (safe stop), latched until :meth:`clear_stop`."""
        self._stop_request = reason

    def clear_stop(self) -> None:
        """Allow motion again after a safe stop (the next fresh command moves the joints)."""
        self._command = None
        self._stop_request = None
        self._latched = None  # read by the RSI thread; a benign race (stop wins next cycle)

    def latest_state(self) -> RsiState:
        return self._state

    @property
    def address(self) -> tuple[str, int]:
        if self._sock is None:
            raise RuntimeError("server not started")
        addr = self._sock.getsockname()
        return addr[0], addr[1]

    # ------------------------------------------------------------------ one cycle (no IO)

    def process(self, data: bytes, addr: Any, now: float) -> bytes | None:
        """Handle one datagram from ``addr`` at ``now`` (monotonic s); return the reply or None.

        The RSI thread does the same in two halves, :meth:`_cycle` before the reply is sent
        and :meth:`_after_reply` after it.
        """
        reply = self._cycle(data, addr, now)
        if reply is not None:
            self._after_reply()
        return reply

    def _after_reply(self) -> None:
        """Bookkeeping off the reply's critical path: publish the state, integrate ahead."""
        ipoc, q, mode, now = self._pending
        integ = self._integ
        ak = tuple(integ.p)
        if self.record:
            self.trace.append((ipoc, ak))
        self._state = RsiState(
            self.counts["cycles"],
            ipoc,
            q,
            self._q_start,
            ak,
            tuple(integ.v),
            mode,
            self._latched,
            now,
        )
        self._prepare_ahead()

    def _prepare_ahead(self) -> None:
        """Integrate the next cycle now, on a copy, for the inputs as they are; the next
        datagram commits it if nothing changed meanwhile (same command object, same stop
        state), else integrates afresh. Only a datagram that arrives advances the state."""
        self._ahead = None
        cmd, latched = self._command, self._latched
        if latched is None and (self._stop_request is not None or cmd is None):
            return  # a stop is about to latch, or idle: cheap, done on arrival
        integ = self._integ
        saved = (integ.p[:], integ.v[:], integ.a[:])
        if latched is not None:
            integ.stop_step()
        else:
            assert cmd is not None
            integ.step(cmd.kind, cmd.value)
        self._ahead = (cmd, latched, integ.p, integ.v, integ.a)
        integ.p, integ.v, integ.a = saved

    def _cycle(self, data: bytes, addr: Any, now: float) -> bytes | None:
        c = self.counts
        c["datagrams"] += 1
        if self._peer is not None and addr != self._peer:
            c["dropped"] += 1
            return None
        try:
            frame = parse_rob(data, self._max_bytes)
        except RsiProtocolError as exc:
            c["malformed"] += 1
            self.last_error = str(exc)
            return None
        q = frame.aipos_rad if frame.aipos_rad is not None else frame.aspos_rad
        if self._peer is None:
            if q is None:
                c["malformed"] += 1
                self.last_error = "first datagram has no AIPos: cannot record the start position"
                return None
            self._peer = addr
            self._q_start = q
            self._integ = self._make_integrator(np.asarray(q))
        elif (
            self._last_ipoc is not None
            and self._last_ipoc - self._ipoc_window < frame.ipoc <= self._last_ipoc
        ):
            c["out_of_order"] += 1
            return None
        self._last_ipoc = frame.ipoc
        c["cycles"] += 1
        if frame.delay is not None and frame.delay > self.delay_max:
            self.delay_max = frame.delay
        if q is None:
            q = self._state.q_rad

        cmd = self._command
        stop_req = self._stop_request
        if self._latched is None:
            if stop_req is not None:
                self._latched = stop_req
            elif cmd is not None and now - cmd.stamp > self._stale_s:
                self._latched = f"stale command (older than {self._stale_s * 1e3:.0f} ms)"
        integ = self._integ
        ahead, self._ahead = self._ahead, None
        if ahead is not None and ahead[0] is cmd and ahead[1] == self._latched:
            integ.p, integ.v, integ.a = ahead[2], ahead[3], ahead[4]
            p = integ.p
            if self._latched is None:
                mode = "command"
            else:
                mode = "stopped" if integ.at_rest else "stopping"
        elif self._latched is not None or cmd is None:
            p = integ.stop_step()
            if self._latched is None:
                mode = "idle"
            elif integ.at_rest:
                mode = "stopped"
            else:
                mode = "stopping"
        else:
            p = integ.step(cmd.kind, cmd.value)
            mode = "command"
        send_stop = self._send_stop
        reply = build_sen(
            self._sentype, frame.ipoc, [x * _R2D for x in p], send_stop, self._with_stop
        )
        if send_stop:
            self._final_sent = True
        self._pending = (frame.ipoc, q, mode, now)
        return reply

    # ------------------------------------------------------------------ thread

    def start(self) -> RsiServer:
        """Bind (unless a socket was given), set the switch interval, start the RSI thread."""
        if self._thread is not None:
            raise RuntimeError("server already started")
        if self._sock is None:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                s.bind(self._bind)
            except OSError as exc:
                s.close()
                raise OSError(
                    exc.errno, f"cannot bind {self._bind[0]}:{self._bind[1]}: {exc.strerror}"
                ) from None
            self._sock = s
        self._sock.settimeout(0.05)
        self._old_switch = sys.getswitchinterval()
        self._set_switch = self.cfg.server.switch_interval_s
        sys.setswitchinterval(self._set_switch)
        self._thread = threading.Thread(target=self._run, name="rsi-server", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        self.realtime = enable_realtime(self.cfg.server.sched_fifo_priority)
        sock = self._sock
        assert sock is not None
        bufsize = self._max_bytes + 1  # a longer datagram shows as oversized, not truncated
        perf = time.perf_counter
        mono = time.monotonic
        lat, inter, c = self.latency, self.interarrival, self.counts
        while not self._exit.is_set():
            try:
                data, addr = sock.recvfrom(bufsize)
            except TimeoutError:
                continue
            except OSError:
                if self._exit.is_set() or sock.fileno() < 0:
                    break
                c["send_errors"] += 1
                time.sleep(0.001)
                continue
            t_recv = perf()
            reply = self._cycle(data, addr, mono())
            if reply is None:
                continue
            try:
                sock.sendto(reply, addr)
            except OSError:
                c["send_errors"] += 1
                self._after_reply()
                continue
            t_send = perf()
            self._after_reply()
            c["replies"] += 1
            lat.append(t_send - t_recv)
            if self._t_prev_recv is not None:
                inter.append(t_recv - self._t_prev_recv)
            self._t_prev_recv = t_recv
            if self._final_sent:
                break

    def close(self, stop_timeout_s: float = 2.0) -> None:
        """Safe stop, then ``<Stop>1</Stop>`` (if configured), then end the thread and socket."""
        th = self._thread
        if th is not None and th.is_alive() and self._peer is not None:
            self.request_stop("shutdown")
            deadline = time.monotonic() + stop_timeout_s
            # wait for rest while the controller is still sending
            while time.monotonic() < deadline and th.is_alive():
                st = self._state
                if st.mode in ("stopped", "idle") and self._integ.at_rest:
                    break
                if time.monotonic() - st.stamp > 0.1:  # controller gone
                    break
                time.sleep(0.005)
            if self.cfg.server.stop_on_shutdown and self._with_stop:
                self._send_stop = True
                t_end = time.monotonic() + 0.1
                while not self._final_sent and th.is_alive() and time.monotonic() < t_end:
                    time.sleep(0.002)
        self._exit.set()
        if th is not None:
            th.join(timeout=2.0)
        if self._own_sock and self._sock is not None:
            self._sock.close()
        if self._set_switch is not None and sys.getswitchinterval() == self._set_switch:
            sys.setswitchinterval(self._old_switch or 0.005)
            self._set_switch = None

    def __enter__(self) -> RsiServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ statistics

    def summary(self) -> dict[str, Any]:
        st = self._state
        return {
            **self.counts,
            "stop_sent": self._final_sent,
            "latency_ms": percentiles_ms(self.latency),
            "interarrival_ms": percentiles_ms(self.interarrival),
            "delay_max": self.delay_max,
            "last_error": self.last_error,
            "mode": st.mode,
            "stop_reason": st.stop_reason,
            "ak_final_deg": np.rad2deg(st.ak_rad).tolist(),
            "q_start_deg": None if st.q_start_rad is None else np.rad2deg(st.q_start_rad).tolist(),
            "realtime": self.realtime,
            "switch_interval_s": self.cfg.server.switch_interval_s,
        }
