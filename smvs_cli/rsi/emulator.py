"""A KR C4 stand-in for hardware-in-the-loop runs: speaks RSI Ethernet like the controller.

Strict like the real thing (SPEC section 8):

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

RIst / RSol are the flange pose (DH frame 6) in the project's base frame F (SPEC section 2,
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
from .codec import RsiProtocolError, build_rob, parse_sen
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
                raise ValueError(f"fault probability {f}={p!r}: must be in [0, 1]")
        if not (math.isfinite(self.delay_ms) and 0.0 <= self.delay_ms <= 1000.0):
            raise ValueError(f"delay_ms={self.delay_ms!r}: must be in 0..1000 ms")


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
            raise ValueError(f"duration must be > 0 s, got {duration_s}")
        self.cfg = cfg
        self.robot = robot
        self.server = server
        self.faults = faults or Faults()
        self.n_cycles = max(1, round(duration_s / cfg.protocol.cycle_s))
        self.q0_deg = np.rad2deg(
            np.asarray(cfg.emulator.q0_rad if q0_rad is None else q0_rad, dtype=float)
        )
        if self.q0_deg.shape != (6,):
            raise ValueError("q0 must have 6 values")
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
        cfg, pro, emu, krc = self.cfg, self.cfg.protocol, self.cfg.emulator, self.cfg.krc
        dt = pro.cycle_s
        ipoc_step = round(dt * 1000)
        alpha = 1.0 if emu.servo_lag_s <= 0 else 1.0 - math.exp(-dt / emu.servo_lag_s)
        lower = np.asarray(krc.axiscorr_lower_deg)
        upper = np.asarray(krc.axiscorr_upper_deg)
        mon = np.asarray(krc.axiscorrmon_max_deg)
        rng = np.random.default_rng(emu.seed)
        fl = self.faults
        sock.setblocking(False)
        kernel_stamps = False
        if _SO_TIMESTAMPNS > 0:
            try:
                sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                kernel_stamps = True
            except OSError:
                pass
        dest = self.server
        realtime = enable_realtime(cfg.server.sched_fifo_priority)
        old_switch = sys.getswitchinterval()
        sys.setswitchinterval(cfg.server.switch_interval_s)

        q0 = self.q0_deg
        ext = list(emu.external_axes)
        ak = np.zeros(6)  # applied correction (deg)
        ak_prev = ak.copy()
        ak_prev2 = ak.copy()
        q_sp = q0.copy()
        q_act = q0.copy()
        counts = dict.fromkeys(
            (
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
            ),
            0,
        )
        consecutive = 0
        max_consecutive = 0
        stopped = False
        stop_reason: str | None = None
        rtts: list[float] = []
        send_delays: list[float] = []  # own clock quality: send time - deadline
        max_step = 0.0
        max_vel = 0.0
        max_acc = 0.0
        pending: list[tuple[float, int, bytes]] = []  # (send time, seq, data)
        seq = 0
        held: bytes | None = None
        perf = time.perf_counter
        t0 = perf() + 0.002
        k = 0

        def prepare(k: int, ak_applied: np.ndarray, delay: int) -> bytes:
            """Servo step to cycle ``k`` under the correction ``ak_applied``, and its <Rob>."""
            nonlocal q_sp, q_act
            q_sp = q0 + ak_applied
            q_act = q_act + alpha * (q_sp - q_act)
            return build_rob(
                emu.ipoc_start + k * ipoc_step,
                send=pro.send,
                rist_mm_deg=rist_mm_deg(self.robot, np.deg2rad(q_act)),
                rsol_mm_deg=rist_mm_deg(self.robot, np.deg2rad(q_sp)),
                aipos_deg=q_act.tolist(),
                aspos_deg=q_sp.tolist(),
                eipos=ext,
                espos=ext,
                delay=delay,
            )

        # The next cycle's datagram is built as soon as its inputs are known (when this
        # cycle's reply is accepted), so that it leaves right at its deadline.
        prepared: bytes | None = None
        try:
            while k < self.n_cycles and not self._exit.is_set():
                t_k = t0 + k * dt
                ipoc = emu.ipoc_start + k * ipoc_step
                data = prepared if prepared is not None else prepare(k, ak, consecutive)
                prepared = None
                now = perf()
                if now < t_k:
                    time.sleep(t_k - now)
                elif now - t_k > dt:
                    counts["overruns"] += 1
                counts["cycles"] += 1
                # faults, then transmit
                send_now: list[bytes] = []
                hold_next: bytes | None = None
                if rng.random() < fl.drop:
                    counts["dropped_tx"] += 1
                else:
                    if rng.random() < fl.corrupt:
                        data = self._corrupt(data, rng)
                        counts["corrupted_tx"] += 1
                    copies = 2 if rng.random() < fl.duplicate else 1
                    counts["duplicated_tx"] += copies - 1
                    if held is None and rng.random() < fl.reorder:
                        hold_next = data
                        counts["reordered_tx"] += 1
                    elif rng.random() < fl.delay:
                        counts["delayed_tx"] += 1
                        for _ in range(copies):
                            heapq.heappush(pending, (t_k + fl.delay_ms * 1e-3, seq, data))
                            seq += 1
                    else:
                        send_now = [data] * copies
                for d in send_now:
                    counts["send_errors"] += self._send(sock, d, dest)
                    counts["sent"] += 1
                t_sent = perf()
                send_delays.append(t_sent - t_k)
                if held is not None:  # last cycle's datagram, now behind this one
                    counts["send_errors"] += self._send(sock, held, dest)
                    counts["sent"] += 1
                held = hold_next
                # receive until the next cycle starts
                t_next = t0 + (k + 1) * dt
                accepted: tuple[float, ...] | None = None
                ak_accepted = ak
                stop_by_reply: str | None = None
                while True:
                    now = perf()
                    while pending and pending[0][0] <= now:
                        counts["send_errors"] += self._send(sock, heapq.heappop(pending)[2], dest)
                        counts["sent"] += 1
                    wait_until = min(t_next, pending[0][0]) if pending else t_next
                    remaining = wait_until - now
                    final = False
                    if remaining <= 0:
                        if wait_until < t_next:
                            continue
                        # the deadline: judge what is queued by its kernel arrival time
                        final = True
                    elif not select.select([sock], [], [], remaining)[0]:
                        continue
                    for reply, addr, t_rx in self._drain(sock, pro.max_datagram_bytes + 1, perf):
                        if addr[1] != dest[1]:
                            continue
                        if t_rx > t_next:
                            counts["late"] += 1  # arrived after this cycle ended
                            continue
                        if self.echo_ok and reply == data:
                            if accepted is None:
                                accepted = tuple(ak.tolist())
                                rtts.append(t_rx - t_sent)
                                if k + 1 < self.n_cycles:
                                    prepared = prepare(k + 1, ak_accepted, 0)
                            continue
                        try:
                            sen = parse_sen(reply, pro.max_datagram_bytes)
                        except RsiProtocolError:
                            counts["malformed"] += 1
                            continue
                        if sen.type != pro.sentype:
                            counts["wrong_type"] += 1
                        elif sen.ipoc < ipoc:
                            counts["late"] += 1
                        elif sen.ipoc != ipoc:
                            counts["wrong_ipoc"] += 1
                        elif accepted is not None:
                            counts["duplicate_replies"] += 1
                        else:
                            accepted = sen.ak_deg
                            rtts.append(t_rx - t_sent)
                            requested = np.asarray(accepted)
                            ak_accepted = np.clip(requested, lower, upper)
                            over = np.abs(requested) > mon
                            if np.any(over):
                                axis = int(np.argmax(over)) + 1
                                stop_by_reply = (
                                    f"AXISCORRMON: correction of A{axis} beyond its maximum"
                                )
                            elif sen.stop:
                                stop_by_reply = "Stop requested by the sensor (<Stop>1</Stop>)"
                            elif k + 1 < self.n_cycles:
                                prepared = prepare(k + 1, ak_accepted, 0)
                    if final:
                        break
                # end of cycle k: accept or count the loss
                if accepted is not None:
                    counts["replies"] += 1
                    consecutive = 0
                    ak_new = ak_accepted
                    if stop_by_reply is not None:
                        stopped = True
                        stop_reason = stop_by_reply
                else:
                    counts["lost"] += 1
                    consecutive += 1
                    max_consecutive = max(max_consecutive, consecutive)
                    ak_new = ak.copy() if pro.holdon == 1 else np.zeros(6)
                    if consecutive >= pro.timeout_cycles:
                        stopped = True
                        stop_reason = (
                            f"timeout: {consecutive} consecutive replies lost "
                            f"(Timeout = {pro.timeout_cycles})"
                        )
                if not stopped:
                    ak_prev2, ak_prev, ak = ak_prev, ak, ak_new
                    step = np.abs(ak - ak_prev)
                    max_step = max(max_step, float(step.max()))
                    max_vel = max(max_vel, float(step.max()) / dt)
                    max_acc = max(max_acc, float(np.abs(ak - 2 * ak_prev + ak_prev2).max()) / dt**2)
                if self.record:
                    self.trace_ak_deg.append(ak.tolist())
                    self.trace_q_deg.append(q_act.tolist())
                k += 1
                if stopped:
                    break
        finally:
            if sys.getswitchinterval() == cfg.server.switch_interval_s:
                sys.setswitchinterval(old_switch)
            self.rtt_s = np.asarray(rtts)
            self.send_delay_s = np.asarray(send_delays)
        return {
            **counts,
            "max_consecutive_lost": max_consecutive,
            "stopped": stopped,
            "stop_reason": stop_reason,
            "rtt_ms": percentiles_ms(np.asarray(rtts)),
            "send_delay_ms": percentiles_ms(np.asarray(send_delays)),
            "q_final_deg": q_act.tolist(),
            "q_setpoint_final_deg": q_sp.tolist(),
            "ak_final_deg": ak.tolist(),
            "q0_deg": q0.tolist(),
            "max_step_deg": max_step,
            "max_vel_deg_s": max_vel,
            "max_acc_deg_s2": max_acc,
            "holdon": pro.holdon,
            "timeout_cycles": pro.timeout_cycles,
            "sentype": pro.sentype,
            "realtime": realtime,
            "kernel_rx_stamps": kernel_stamps,
            "faults": dataclasses.asdict(self.faults),
        }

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
