"""A KR C4 stand-in for hardware-in-the-loop runs: speaks RSI Ethernet like the controller.

Strict like the real thing (conventions §8):

- its own clock with absolute deadlines ``t0 + k * cycle_s`` (never sleep-after-receive); each
  cycle it sends one ``<Rob>`` to the server with exactly the elements of ``protocol.send``, in
  that order, IPOC last (default RIst, RSol, AIPos, ASPos, Delay; EIPos / ESPos carry the
  constant ``emulator.external_axes``: the KR6 has none);
- a reply counts only if it arrives before the next cycle starts, echoes this cycle's IPOC and
  carries ``Type`` = SENTYPE; anything else is a loss (late: an older IPOC; malformed; wrong
  type). ``Delay`` = the number of consecutive losses so far;
- after ``timeout_cycles`` consecutive losses it stops RSI (stop_reason ``timeout``);
- on a loss, HOLDON=1 holds the last correction, HOLDON=0 resets it to zero (a jump; the
  emulator does it because the real controller does);
- AXISCORR: the correction of each axis is clamped to [LowerLim, UpperLim] (krc.axiscorr_*);
  AXISCORRMON: a requested correction beyond ``axiscorrmon_max_deg`` stops RSI (and is not
  applied);
- ``<Stop>1</Stop>`` in an accepted reply stops RSI;
- the correction drives a servo model: the set point ASPos = q0 + AK, the actual AIPos follows
  it with a first-order lag ``servo_lag_s``, so AIPos differs from ASPos as on a real robot.

RIst / RSol are the flange pose (DH frame 6) in the project's base frame F (conventions §2,
ceiling mount), from the forward kinematics of AIPos / ASPos: X, Y, Z in mm, A, B, C in degrees
as KUKA's ZYX Euler angles (R = Rz(A) Ry(B) Rx(C)). The real controller reports them in its
$BASE/$TOOL frames instead; the server does not use them for control.

Fault injection on the emulator's outgoing datagrams, each with a probability, from a seeded
generator: drop, delay (by ``delay_ms``), duplicate, reorder (held back and sent after the next
cycle's datagram) and corrupt (truncated, so never well-formed).
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import select
import socket
import struct
import sys
import threading
import time
from typing import Any

import numpy as np

from ..core.robot import RobotModel, fk
from ..core.spatial import matrix_to_compact
from ..errors import InputError
from .codec import RsiProtocolError, SenFrame, build_rob, parse_sen
from .config import RsiConfig
from .server import enable_realtime
from .stats import percentiles_ms

__all__ = ["Emulator", "Faults", "kuka_abc_deg", "rist_mm_deg"]

# Linux: SO_TIMESTAMPNS = SCM_TIMESTAMPNS = 35 (asm-generic/socket.h); Python does not export it
_SO_TIMESTAMPNS = 35 if sys.platform == "linux" else -1
_ANC_SPACE = socket.CMSG_SPACE(16) if hasattr(socket, "CMSG_SPACE") else 0


def kuka_abc_deg(R: np.ndarray) -> np.ndarray:
    """KUKA A, B, C (deg) of a rotation matrix: R = Rz(A) Ry(B) Rx(C) (ZYX Euler)."""
    A = math.atan2(R[1, 0], R[0, 0])
    B = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    C = math.atan2(R[2, 1], R[2, 2])
    return np.rad2deg([A, B, C])


def rist_mm_deg(model: RobotModel, q_rad: np.ndarray) -> list[float]:
    """Flange pose in F for RIst/RSol: [X Y Z] mm (from ``matrix_to_compact``), [A B C] deg."""
    T = fk(model, q_rad)
    xyz_mm = matrix_to_compact(T)[:3] * 1e3
    return [*xyz_mm.tolist(), *kuka_abc_deg(T[:3, :3]).tolist()]


@dataclasses.dataclass(frozen=True)
class Faults:
    """Fault probabilities per outgoing datagram (each in [0, 1]); ``delay_ms`` with ``delay``."""

    drop: float = 0.0
    delay: float = 0.0
    delay_ms: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0

    def __post_init__(self) -> None:
        for f in ("drop", "delay", "duplicate", "reorder", "corrupt"):
            p = getattr(self, f)
            if not (isinstance(p, int | float) and 0.0 <= p <= 1.0):
                raise InputError(f"fault probability {f}={p!r}: must be in [0, 1]")
        if not (math.isfinite(self.delay_ms) and 0.0 <= self.delay_ms <= 1000.0):
            raise InputError(f"delay_ms={self.delay_ms!r}: must be in 0..1000 ms")


class Emulator:
    """The KR C4 emulator. :meth:`run` blocks for the run; :meth:`start` runs it in a thread.

    Parameters
    ----------
    cfg : RsiConfig
    robot : RobotModel
    server : (host, port)
        Where the RSI server listens.
    duration_s : float
        Run length; the run ends earlier if RSI stops.
    faults : Faults
    sock : socket.socket, optional
        A UDP socket to use (else one bound to an ephemeral port on 127.0.0.1 or any).
    q0_rad : array_like, optional
        Start position (default: ``cfg.emulator.q0_rad``).
    record : bool
        Keep the per-cycle applied correction (``trace_ak_deg``) and actual joints.
    echo_ok : bool
        Benchmark baseline only: a reply equal to the datagram sent (a bare UDP echo) counts as
        an accepted reply with the correction unchanged.
    """

    def __init__(
        self,
        cfg: RsiConfig,
        robot: RobotModel,
        server: tuple[str, int],
        duration_s: float = 10.0,
        faults: Faults | None = None,
        sock: socket.socket | None = None,
        q0_rad: Any = None,
        record: bool = False,
        echo_ok: bool = False,
    ) -> None:
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise InputError(f"duration must be > 0 s, got {duration_s}")
        self.cfg = cfg
        self.robot = robot
        self.server = server
        self.faults = faults or Faults()
        self.n_cycles = max(1, round(duration_s / cfg.protocol.cycle_s))
        self.q0_deg = np.rad2deg(
            np.asarray(cfg.emulator.q0_rad if q0_rad is None else q0_rad, dtype=float)
        )
        if self.q0_deg.shape != (6,):
            raise InputError("q0 must have 6 values")
        self._sock = sock
        self._own_sock = sock is None
        self.record = record
        self.echo_ok = echo_ok
        self.trace_ak_deg: list[list[float]] = []
        self.trace_q_deg: list[list[float]] = []
        self.result: dict[str, Any] | None = None
        self.rtt_s = np.zeros(0)  # round-trip times of the accepted replies (s)
        self.send_delay_s = np.zeros(0)  # per cycle: when <Rob> went out after its deadline
        self.error: BaseException | None = None
        self._exit = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ thread helpers

    def start(self) -> Emulator:
        self._thread = threading.Thread(target=self._run_catch, name="krc-emulator", daemon=True)
        self._thread.start()
        return self

    def _run_catch(self) -> None:
        try:
            self.run()
        except BaseException as exc:  # reported by join()
            self.error = exc

    def join(self, timeout: float | None = None) -> dict[str, Any]:
        assert self._thread is not None
        self._thread.join(timeout)
        if self._thread.is_alive():
            self._exit.set()
            self._thread.join(2.0)
            raise TimeoutError("emulator did not finish in time")
        if self.error is not None:
            raise self.error
        assert self.result is not None
        return self.result

    def stop(self) -> None:
        self._exit.set()
        if self._thread is not None:
            self._thread.join(2.0)

    # ------------------------------------------------------------------ the run

    def run(self) -> dict[str, Any]:
        sock = self._sock
        if sock is None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(("127.0.0.1" if self.server[0].startswith("127.") else "", 0))
        try:
            self.result = self._loop(sock)
        finally:
            if self._own_sock:
                sock.close()
        return self.result

    def _corrupt(self, data: bytes, rng: np.random.Generator) -> bytes:
        # truncation: the document can never be well-formed
        return data[: int(rng.integers(1, len(data) - 1))]

    def _loop(self, sock: socket.socket) -> dict[str, Any]:
        return _Run(self, sock).execute()

    @staticmethod
    def _drain(sock: socket.socket, bufsize: int, perf: Any) -> list[tuple[bytes, Any, float]]:
        """Everything queued on ``sock`` now: (data, sender, arrival time on ``perf``'s clock).

        The arrival time is the kernel's receive stamp (SO_TIMESTAMPNS) where Linux gives one,
        so a reply that arrived in time is not counted late because this process woke late.
        """
        out = []
        while True:
            try:
                data, anc, _flags, addr = sock.recvmsg(bufsize, _ANC_SPACE)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable: nobody listens
                break
            t_rx = perf()
            for level, kind, cdata in anc:
                if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(cdata) >= 16:
                    sec, nsec = struct.unpack("qq", cdata[:16])
                    # map CLOCK_REALTIME to perf_counter with a fresh offset (no drift)
                    t_rx = sec + nsec * 1e-9 - (time.time() - perf())
            out.append((data, addr, t_rx))
        return out

    @staticmethod
    def _send(sock: socket.socket, data: bytes, dest: tuple[str, int]) -> int:
        try:
            sock.sendto(data, dest)
        except OSError:
            return 1
        return 0


_COUNTS = (
    "cycles",
    "replies",
    "lost",
    "late",
    "malformed",
    "wrong_type",
    "wrong_ipoc",
    "duplicate_replies",
    "sent",
    "dropped_tx",
    "delayed_tx",
    "duplicated_tx",
    "reordered_tx",
    "corrupted_tx",
    "overruns",
    "send_errors",
)


@dataclasses.dataclass
class _Reply:
    """What the receive phase of one cycle found."""

    ak: np.ndarray  # the correction to apply if accepted (deg, clamped by AXISCORR)
    accepted: tuple[float, ...] | None = None  # the accepted reply's requested AK (deg)
    stop_reason: str | None = None  # the accepted reply stops RSI (AXISCORRMON, <Stop>)
    prepared: bytes | None = None  # the next cycle's <Rob>, built as soon as its inputs are known


class _Run:
    """The state of one emulator run, and its cycle in three phases: :meth:`_transmit` (fault
    injection and sending), :meth:`_receive` (replies until the next cycle starts) and
    :meth:`_end_cycle` (accept or count the loss, Timeout, the correction's statistics)."""

    def __init__(self, emu: Emulator, sock: socket.socket) -> None:
        cfg = emu.cfg
        pro, em, krc = cfg.protocol, cfg.emulator, cfg.krc
        self.emu, self.sock, self.cfg, self.pro = emu, sock, cfg, pro
        self.dt = pro.cycle_s
        self.ipoc_start = em.ipoc_start
        self.ipoc_step = round(self.dt * 1000)
        self.alpha = 1.0 if em.servo_lag_s <= 0 else 1.0 - math.exp(-self.dt / em.servo_lag_s)
        self.lower = np.asarray(krc.axiscorr_lower_deg)
        self.upper = np.asarray(krc.axiscorr_upper_deg)
        self.mon = np.asarray(krc.axiscorrmon_max_deg)
        self.rng = np.random.default_rng(em.seed)
        self.faults = emu.faults
        self.dest = emu.server
        self.ext = list(em.external_axes)
        self.q0 = emu.q0_deg
        self.ak = np.zeros(6)  # applied correction (deg)
        self.ak_prev = self.ak.copy()
        self.ak_prev2 = self.ak.copy()
        self.q_sp = self.q0.copy()
        self.q_act = self.q0.copy()
        self.counts = dict.fromkeys(_COUNTS, 0)
        self.consecutive = 0
        self.max_consecutive = 0
        self.stopped = False
        self.stop_reason: str | None = None
        self.rtts: list[float] = []
        self.send_delays: list[float] = []  # own clock quality: send time - deadline
        self.max_step = 0.0
        self.max_vel = 0.0
        self.max_acc = 0.0
        self.pending: list[tuple[float, int, bytes]] = []  # (send time, seq, data)
        self.seq = 0
        self.held: bytes | None = None
        self.perf = time.perf_counter
        self.kernel_stamps = False
        self.realtime = False
        self.t0 = 0.0

    # ------------------------------------------------------------------ the run

    def execute(self) -> dict[str, Any]:
        cfg, emu, sock = self.cfg, self.emu, self.sock
        sock.setblocking(False)
        if _SO_TIMESTAMPNS > 0:
            try:
                sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self.kernel_stamps = True
            except OSError:
                pass
        self.realtime = enable_realtime(cfg.server.sched_fifo_priority)
        old_switch = sys.getswitchinterval()
        sys.setswitchinterval(cfg.server.switch_interval_s)
        self.t0 = self.perf() + 0.002
        k = 0
        # The next cycle's datagram is built as soon as its inputs are known (when this
        # cycle's reply is accepted), so that it leaves right at its deadline.
        prepared: bytes | None = None
        try:
            while k < emu.n_cycles and not emu._exit.is_set():
                data = prepared if prepared is not None else self._prepare(k, self.ak)
                t_sent, data = self._transmit(k, data)
                reply = self._receive(k, data, t_sent)
                prepared = reply.prepared
                self._end_cycle(reply)
                k += 1
                if self.stopped:
                    break
        finally:
            if sys.getswitchinterval() == cfg.server.switch_interval_s:
                sys.setswitchinterval(old_switch)
            emu.rtt_s = np.asarray(self.rtts)
            emu.send_delay_s = np.asarray(self.send_delays)
        return self._summary()

    def _prepare(self, k: int, ak_applied: np.ndarray, delay: int | None = None) -> bytes:
        """Servo step to cycle ``k`` under the correction ``ak_applied``, and its <Rob>.

        ``delay``: the Delay value (default: the consecutive losses so far)."""
        self.q_sp = self.q0 + ak_applied
        self.q_act = self.q_act + self.alpha * (self.q_sp - self.q_act)
        robot = self.emu.robot
        return build_rob(
            self.ipoc_start + k * self.ipoc_step,
            send=self.pro.send,
            rist_mm_deg=rist_mm_deg(robot, np.deg2rad(self.q_act)),
            rsol_mm_deg=rist_mm_deg(robot, np.deg2rad(self.q_sp)),
            aipos_deg=self.q_act.tolist(),
            aspos_deg=self.q_sp.tolist(),
            eipos=self.ext,
            espos=self.ext,
            delay=self.consecutive if delay is None else delay,
        )

    def _send(self, data: bytes) -> None:
        self.counts["send_errors"] += self.emu._send(self.sock, data, self.dest)
        self.counts["sent"] += 1

    def _transmit(self, k: int, data: bytes) -> tuple[float, bytes]:
        """Wait for cycle ``k``'s deadline, inject faults, send; return (send time, the datagram
        as sent: corrupted or not)."""
        counts, fl, rng = self.counts, self.faults, self.rng
        t_k = self.t0 + k * self.dt
        now = self.perf()
        if now < t_k:
            time.sleep(t_k - now)
        elif now - t_k > self.dt:
            counts["overruns"] += 1
        counts["cycles"] += 1
        send_now: list[bytes] = []
        hold_next: bytes | None = None
        if rng.random() < fl.drop:
            counts["dropped_tx"] += 1
        else:
            if rng.random() < fl.corrupt:
                data = self.emu._corrupt(data, rng)
                counts["corrupted_tx"] += 1
            copies = 2 if rng.random() < fl.duplicate else 1
            counts["duplicated_tx"] += copies - 1
            if self.held is None and rng.random() < fl.reorder:
                hold_next = data
                counts["reordered_tx"] += 1
            elif rng.random() < fl.delay:
                counts["delayed_tx"] += 1
                for _ in range(copies):
                    heapq.heappush(self.pending, (t_k + fl.delay_ms * 1e-3, self.seq, data))
                    self.seq += 1
            else:
                send_now = [data] * copies
        for d in send_now:
            self._send(d)
        t_sent = self.perf()
        self.send_delays.append(t_sent - t_k)
        if self.held is not None:  # last cycle's datagram, now behind this one
            self._send(self.held)
        self.held = hold_next
        return t_sent, data

    def _receive(self, k: int, data: bytes, t_sent: float) -> _Reply:
        """Replies to cycle ``k`` until the next cycle starts (delayed datagrams go out
        meanwhile); at the deadline, what is queued is judged by its kernel arrival time."""
        perf, pending = self.perf, self.pending
        t_next = self.t0 + (k + 1) * self.dt
        reply = _Reply(ak=self.ak)
        while True:
            now = perf()
            while pending and pending[0][0] <= now:
                self._send(heapq.heappop(pending)[2])
            wait_until = min(t_next, pending[0][0]) if pending else t_next
            remaining = wait_until - now
            final = False
            if remaining <= 0:
                if wait_until < t_next:
                    continue
                final = True
            elif not select.select([self.sock], [], [], remaining)[0]:
                continue
            for datagram, addr, t_rx in self.emu._drain(
                self.sock, self.pro.max_datagram_bytes + 1, perf
            ):
                if addr[1] != self.dest[1]:
                    continue
                if t_rx > t_next:
                    self.counts["late"] += 1  # arrived after this cycle ended
                    continue
                self._judge(k, datagram, data, t_rx - t_sent, reply)
            if final:
                return reply

    def _judge(self, k: int, datagram: bytes, sent: bytes, rtt: float, reply: _Reply) -> None:
        """One datagram that arrived in time for cycle ``k``: accept it into ``reply`` or count
        why not."""
        if self.emu.echo_ok and datagram == sent:
            if reply.accepted is None:  # a bare echo: the correction unchanged
                reply.accepted = tuple(self.ak.tolist())
                self.rtts.append(rtt)
                self._prepare_next(k, reply)
            return
        try:
            sen = parse_sen(datagram, self.pro.max_datagram_bytes)
        except RsiProtocolError:
            self.counts["malformed"] += 1
            return
        rejected = self._rejection(k, sen, reply)
        if rejected is not None:
            self.counts[rejected] += 1
            return
        reply.accepted = sen.ak_deg
        self.rtts.append(rtt)
        requested = np.asarray(reply.accepted)
        reply.ak = np.clip(requested, self.lower, self.upper)  # AXISCORR
        over = np.abs(requested) > self.mon
        if np.any(over):
            axis = int(np.argmax(over)) + 1
            reply.stop_reason = f"AXISCORRMON: correction of A{axis} beyond its maximum"
        elif sen.stop:
            reply.stop_reason = "Stop requested by the sensor (<Stop>1</Stop>)"
        else:
            self._prepare_next(k, reply)

    def _rejection(self, k: int, sen: SenFrame, reply: _Reply) -> str | None:
        """The count a well-formed reply to cycle ``k`` falls under if not accepted, else None."""
        if sen.type != self.pro.sentype:
            return "wrong_type"
        ipoc = self.ipoc_start + k * self.ipoc_step
        if sen.ipoc < ipoc:
            return "late"
        if sen.ipoc != ipoc:
            return "wrong_ipoc"
        if reply.accepted is not None:
            return "duplicate_replies"
        return None

    def _prepare_next(self, k: int, reply: _Reply) -> None:
        if k + 1 < self.emu.n_cycles:
            reply.prepared = self._prepare(k + 1, reply.ak, 0)

    def _end_cycle(self, reply: _Reply) -> None:
        """Accept the reply or count the loss (HOLDON, Timeout); the correction's statistics."""
        pro, counts = self.pro, self.counts
        if reply.accepted is not None:
            counts["replies"] += 1
            self.consecutive = 0
            ak_new = reply.ak
            if reply.stop_reason is not None:
                self.stopped = True
                self.stop_reason = reply.stop_reason
        else:
            counts["lost"] += 1
            self.consecutive += 1
            self.max_consecutive = max(self.max_consecutive, self.consecutive)
            ak_new = self.ak.copy() if pro.holdon == 1 else np.zeros(6)
            if self.consecutive >= pro.timeout_cycles:
                self.stopped = True
                self.stop_reason = (
                    f"timeout: {self.consecutive} consecutive replies lost "
                    f"(Timeout = {pro.timeout_cycles})"
                )
        if not self.stopped:
            dt = self.dt
            self.ak_prev2, self.ak_prev, self.ak = self.ak_prev, self.ak, ak_new
            step = float(np.abs(self.ak - self.ak_prev).max())
            self.max_step = max(self.max_step, step)
            self.max_vel = max(self.max_vel, step / dt)
            acc = float(np.abs(self.ak - 2 * self.ak_prev + self.ak_prev2).max()) / dt**2
            self.max_acc = max(self.max_acc, acc)
        if self.emu.record:
            self.emu.trace_ak_deg.append(self.ak.tolist())
            self.emu.trace_q_deg.append(self.q_act.tolist())

    def _summary(self) -> dict[str, Any]:
        pro = self.pro
        return {
            **self.counts,
            "max_consecutive_lost": self.max_consecutive,
            "stopped": self.stopped,
            "stop_reason": self.stop_reason,
            "rtt_ms": percentiles_ms(np.asarray(self.rtts)),
            "send_delay_ms": percentiles_ms(np.asarray(self.send_delays)),
            "q_final_deg": self.q_act.tolist(),
            "q_setpoint_final_deg": self.q_sp.tolist(),
            "ak_final_deg": self.ak.tolist(),
            "q0_deg": self.q0.tolist(),
            "max_step_deg": self.max_step,
            "max_vel_deg_s": self.max_vel,
            "max_acc_deg_s2": self.max_acc,
            "holdon": pro.holdon,
            "timeout_cycles": pro.timeout_cycles,
            "sentype": pro.sentype,
            "realtime": self.realtime,
            "kernel_rx_stamps": self.kernel_stamps,
            "faults": dataclasses.asdict(self.faults),
        }
