"""The real-time runner of Sec 11: RSI server (4 ms), control (Ts) and vision (Ts) threads.

Threads, highest priority first (SPEC section 7, DESIGN.md):

- **RSI** (:class:`~smvs_cli.rsi.server.RsiServer`, its own thread): answers the controller
  every 4 ms, integrates the latest command into the axis correction, enforces the limits and
  brings the joints to rest when the command goes stale or a stop is requested.
- **vision** (every Ts, absolute deadlines): a frame of the camera (here the synthetic camera,
  driven by the robot's measured joints and the target's motion), dots, pose, s, the IIR
  filter and the backward differences; publishes the latest :class:`Measurement`.
- **control** (every Ts, absolute deadlines): the law on the latest measurement, J_s at the
  measured joints; hands the command to the RSI thread. A lost target requests a safe stop.

Threads hand over the latest value by swapping one reference to an immutable object: no lock
on any hot path. With ``backend="sim"`` the KR C4 emulator runs in a process of its own, with
its own 4 ms clock (``smvs hil emulate``), and the code path is the one of a real cell.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shlex
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..config import (
    CameraConfig,
    ConfigError,
    TargetConfig,
    from_mapping,
    load_camera,
    load_robot,
    load_target,
    load_yaml,
    resolve_config_path,
)
from ..core.control import LAWS as CONTROL_LAWS
from ..core.control import Gains, jacobian_map, sliding_variable, smc_command
from ..core.features import interaction_matrix, pbvs_features
from ..core.filters import FeatureFilter
from ..core.plain import to_plain
from ..core.robot import RobotModel, fk, fk_chain, flange_jacobian
from ..core.spatial import (
    Array,
    compact_to_matrix,
    inv_se3,
    matrix_to_compact,
    thetau_to_rotation,
    twist_transform,
)
from ..core.trajectory import CircleTrajectory, StaticTrajectory, Trajectory
from ..core.uncertainty import perturb_jacobian

__all__ = ["CircleConfig", "Measurement", "RealtimeConfig", "load_realtime", "run_realtime"]

BACKENDS = ("sim", "rsi")
LAWS = ("smc-acc", "cont-vel")


@dataclasses.dataclass(frozen=True)
class CircleConfig:
    radius_m: float = 0.085
    omega_rad_s: float = 0.1
    alpha_rad_s2: float = 1.0
    direction: float = 1.0  # +1 counter-clockwise, -1 clockwise about the screen's normal


@dataclasses.dataclass(frozen=True)
class RealtimeConfig:
    task: str
    camera: str
    target: str
    rsi: str
    period_s: float
    duration_s: float
    controller: str
    ka: float
    u_plus: float
    iir_pole: float
    je: float
    cstar_M_o: tuple[float, ...]
    s0: tuple[float, ...]
    circle: CircleConfig | None = None


def load_realtime(name_or_path: str | Path) -> RealtimeConfig:
    path = resolve_config_path(name_or_path, "realtime")
    cfg = from_mapping(RealtimeConfig, load_yaml(path), f"{path}:")
    if cfg.controller not in LAWS:
        raise ConfigError(f"{path}: controller: {cfg.controller!r} is not one of {LAWS}")
    for key in ("period_s", "duration_s", "ka", "u_plus"):
        if not getattr(cfg, key) > 0:
            raise ConfigError(f"{path}: {key}: must be > 0, got {getattr(cfg, key)}")
    if not 0.0 <= cfg.iir_pole < 1.0:
        raise ConfigError(f"{path}: iir_pole: must be in [0, 1), got {cfg.iir_pole}")
    for key in ("cstar_M_o", "s0"):
        if len(getattr(cfg, key)) != 6:
            raise ConfigError(f"{path}: {key}: expected 6 values")
    return cfg


@dataclasses.dataclass(frozen=True)
class Measurement:
    """The vision thread's latest result (immutable). ``e``, ``ed``: filtered (IIR) error and
    its backward difference; ``ok`` False when the target was lost."""

    t_s: float
    ok: bool
    reason: str
    s: Array
    cstar_M_c: Array
    e: Array
    ed: Array
    q_rad: Array
    points_px: Array | None
    F_M_C: Array  # camera pose from the measured joints (forward kinematics)
    F_M_O: Array  # the target's pose (what the synthetic camera saw)
    stamp: float


class _Periodic(threading.Thread):
    """Calls ``step(k, t)`` every ``period_s`` at absolute deadlines until ``stop`` is set;
    counts overruns (a step that ended after the next deadline)."""

    def __init__(self, name: str, period_s: float, t0: float, step: Callable[[int, float], None]):
        super().__init__(name=name, daemon=True)
        self.period_s, self.t0, self.step = period_s, t0, step
        self.stop_event = threading.Event()
        self.overruns = 0
        self.steps = 0
        self.error: BaseException | None = None

    def run(self) -> None:
        k = 0
        try:
            while not self.stop_event.is_set():
                deadline = self.t0 + k * self.period_s
                delay = deadline - time.monotonic()
                if delay > 0 and self.stop_event.wait(delay):
                    break
                self.step(k, deadline - self.t0)
                self.steps += 1
                k += 1
                late = time.monotonic() - (self.t0 + k * self.period_s)
                if late > 0:
                    self.overruns += 1
                    k += math.ceil(late / self.period_s)  # skip missed deadlines, never burst
        except BaseException as exc:  # reported by the runner, which stops the robot
            self.error = exc


def _target_trajectory(cfg: RealtimeConfig, F_M_C0: Array) -> Trajectory:
    """SPEC section 7: the target placed from the printed s(0) and the start pose.

    The printed s(0) is used as the pose of C* in C (c_M_c*). Read as the pose of C in C*
    (our s), the Sec 11 target (0.17 m square at 0.45 m) would put two dots on the image
    border at the start; read this way all four are well inside and ||e(0)|| is the same.
    """
    s0 = np.asarray(cfg.s0, dtype=float)
    c_M_cstar0 = np.eye(4)
    c_M_cstar0[:3, :3] = thetau_to_rotation(s0[3:])
    c_M_cstar0[:3, 3] = s0[:3]
    F_M_O0 = F_M_C0 @ c_M_cstar0 @ compact_to_matrix(np.asarray(cfg.cstar_M_o))
    start = tuple(float(x) for x in matrix_to_compact(F_M_O0))
    if cfg.circle is None:
        return StaticTrajectory(start)
    c = cfg.circle
    return CircleTrajectory(start, c.radius_m, c.omega_rad_s, c.alpha_rad_s2, c.direction)


def _free_udp_port() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def run_realtime(
    cfg: RealtimeConfig,
    backend: str = "sim",
    duration_s: float | None = None,
    log: Path | None = None,
    progress: Callable[[float, float], None] | None = None,
) -> dict[str, Any]:
    """Run the task in real time; returns a summary. ``backend``: ``sim`` (the project's KR C4
    emulator in its own process on 127.0.0.1) or ``rsi`` (wait for the controller at the RSI
    config's bind address)."""
    from ..rsi.config import load_rsi
    from ..rsi.server import RsiServer
    from ..vision.render import SyntheticCamera
    from ..vision.tracking import TargetTracker

    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r} (one of {', '.join(BACKENDS)})")
    duration = cfg.duration_s if duration_s is None else duration_s
    if not duration > 0:
        raise ValueError(f"--duration: must be > 0 s, got {duration}")
    rsi_cfg = load_rsi(cfg.rsi)
    robot = RobotModel.from_config(load_robot())
    camera: CameraConfig = load_camera(cfg.camera)
    target: TargetConfig = load_target(cfg.target)
    cMe = compact_to_matrix(np.asarray(camera.cMe))
    eMc = inv_se3(cMe)
    cVe = twist_transform(cMe)
    cstar_M_o = compact_to_matrix(np.asarray(cfg.cstar_M_o))
    gains = Gains(ka=cfg.ka, kj1=3 * math.sqrt(cfg.ka), kj2=cfg.ka)
    ts = cfg.period_s

    sock = _free_udp_port() if backend == "sim" else None
    server = RsiServer(rsi_cfg, robot, sock=sock)
    emulator: subprocess.Popen[bytes] | None = None
    tmp = tempfile.TemporaryDirectory(prefix="smvs-run-")
    emu_json = Path(tmp.name) / "emulator.json"
    writer = None
    threads: list[_Periodic] = []
    summary: dict[str, Any] = {"task": cfg.task, "controller": cfg.controller, "backend": backend}
    try:
        server.start()
        if backend == "sim":
            host, port = server.address
            cmd = [
                sys.executable, "-c", "from smvs_cli.cli.main import main; main()",
                "hil", "emulate", "--server", f"{host}:{port}", "--config", cfg.rsi,
                "--duration", f"{duration + 3.0}", "--summary-json", str(emu_json),
            ]  # fmt: skip
            emulator = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        # wait for the controller's first datagram: the start position
        t_wait = time.monotonic() + (20.0 if backend == "sim" else 120.0)
        while server.latest_state().q_rad is None:
            if time.monotonic() > t_wait:
                raise RuntimeError("no RSI datagram from the controller (check the network)")
            if emulator is not None and emulator.poll() is not None:
                err = emulator.stderr.read().decode() if emulator.stderr else ""
                raise RuntimeError(f"the emulator ended early: {err.strip()[-300:]}")
            time.sleep(0.01)
        q0 = np.asarray(server.latest_state().q_rad)
        F_M_C0 = fk(robot, q0) @ eMc
        traj = _target_trajectory(cfg, F_M_C0)
        renderer = SyntheticCamera(camera, target, seed=0)
        tracker = TargetTracker(camera, target)
        filt = FeatureFilter(ts, cfg.iir_pole)
        if log is not None:
            from ..bag import schema
            from ..bag.writer import BagWriter

            writer = BagWriter(log)
            ch = {
                topic: writer.add_topic(topic, msgtype) for topic, msgtype in schema.TOPICS.items()
            }
        latest: list[Measurement | None] = [None]  # one reference, swapped by the vision thread
        stats: dict[str, Any] = {"lost": 0, "e_norm": []}
        t0 = time.monotonic() + 0.05

        def vision_step(k: int, t: float) -> None:
            st = server.latest_state()
            q = np.asarray(st.q_rad)
            F_M_C = fk(robot, q) @ eMc
            F_M_O = traj.pose(t)
            frame = renderer.render(inv_se3(F_M_C) @ F_M_O)
            res = tracker.process(frame)
            now = time.monotonic()
            if not res.ok or res.cMo is None:
                stats["lost"] += 1
                filt.reset()
                z = np.zeros(6)
                latest[0] = Measurement(
                    t, False, res.reason, z, np.eye(4), z, z, q, None, F_M_C, F_M_O, now
                )
                return
            # s: pose of C in C*, c*M_c = c*M_o (cM_o)^-1 (58)
            s, cstar_M_c = pbvs_features(inv_se3(res.cMo), inv_se3(cstar_M_o))
            _s_f, e, ed, _ = filt.update(s)
            latest[0] = Measurement(t, True, "", s, cstar_M_c, np.array(e), np.array(ed), q,
                                    res.points_px, F_M_C, F_M_O, now)  # fmt: skip

        def control_step(k: int, t: float) -> None:
            m = latest[0]
            st = server.latest_state()
            if m is None:
                return
            if not m.ok:
                server.request_stop(f"target lost: {m.reason}")
                return
            q = np.asarray(st.q_rad)
            frames = fk_chain(robot, q)
            # J_s = L_s cVe eJe (3), L_s from the measured pose (no target model here)
            J = interaction_matrix(m.s, m.cstar_M_c) @ cVe @ flange_jacobian(frames)
            if cfg.je:
                J = perturb_jacobian(J, cfg.je)
            M = jacobian_map(J, "pinv")
            if cfg.controller == "smc-acc":
                phi = sliding_variable(1, m.e, m.ed, m.ed, gains)
                u = smc_command(M, phi, cfg.u_plus, cfg.ka)
                server.set_command("acc", u)
                kind = "acceleration"
            else:
                # (43) with de/dt estimated by (44) from the measured ed and qd
                qd = np.asarray(st.qd_rad_s)
                de_dt = m.ed - J @ qd
                phi = m.e + cfg.ka * m.ed
                u = -(M @ (m.e / cfg.ka + de_dt))
                server.set_command("vel", u)
                kind = "velocity"
            stats["e_norm"].append((t, float(np.linalg.norm(m.e)), m.e.copy()))
            if writer is not None:  # one record per control step, with the measurement it used
                t_ns = int(t * 1e9)
                pts = np.asarray(m.points_px)
                writer.put(ch["/camera/pose"], t_ns, _pose_msg(schema, t_ns, m.F_M_C))
                writer.put(ch["/target/pose"], t_ns, _pose_msg(schema, t_ns, m.F_M_O))
                writer.put(
                    ch["/camera/points"], t_ns, schema.image_points(t_ns, pts[:, 0], pts[:, 1])
                )
                writer.put(
                    ch["/joint_states"], t_ns, schema.joint_state(t_ns, q, np.asarray(st.qd_rad_s))
                )
                writer.put(ch["/servo/state"], t_ns, schema.servo_state(
                    t_ns, controller=cfg.controller, jacobian="pinv", command_kind=kind,
                    s=m.s, s_ref=np.zeros(6), e=m.e, ed=m.ed, edd=np.zeros(6), phi=phi,
                    command=u, command_integral=np.asarray(st.qd_rad_s), qdd=np.zeros(6),
                    u_plus=cfg.u_plus if cfg.controller == "smc-acc" else 0.0,
                ))  # fmt: skip

        vision = _Periodic("vision", ts, t0, vision_step)
        control = _Periodic("control", ts, t0 + 0.5 * ts, control_step)
        threads = [vision, control]
        for th in threads:
            th.start()
        while time.monotonic() < t0 + duration:
            if any(th.error is not None for th in threads):
                break
            if server.latest_state().mode in ("stopping", "stopped"):
                break
            if emulator is not None and emulator.poll() is not None:
                break
            if progress is not None:
                progress(min(time.monotonic() - t0, duration), duration)
            time.sleep(0.05)
        summary.update(_finish(cfg, server, threads, stats))
    finally:
        for th in threads:
            th.stop_event.set()
        for th in threads:
            th.join(timeout=2.0)
        # bring the joints to rest, then stop RSI (the server sends <Stop>1</Stop>)
        server.request_stop("end of run")
        t_end = time.monotonic() + 3.0
        while server.latest_state().mode not in ("stopped", "waiting") and time.monotonic() < t_end:
            time.sleep(0.01)
        server.close()
        if emulator is not None:
            try:
                emulator.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                emulator.kill()
        if emu_json.exists():
            summary["emulator"] = json.loads(emu_json.read_text())
        summary["server"] = server.summary()
        if writer is not None:
            label = f"{cfg.controller} pinv real-time ({backend})"
            run_cfg = {
                # the keys of a simulated run's record, so that bag tools read both alike
                "task": {
                    "task": cfg.task, "controller": cfg.controller, "jacobian": "pinv",
                    "ts_s": ts, "duration_s": duration, "camera": cfg.camera,
                    "target": cfg.target,
                },
                "law": dataclasses.asdict(CONTROL_LAWS[cfg.controller]),
                "realtime": dataclasses.asdict(cfg),
                "u_plus": cfg.u_plus if cfg.controller == "smc-acc" else 0.0,
                "camera": dataclasses.asdict(camera),
                "target": dataclasses.asdict(target),
                "label": label,
            }  # fmt: skip
            writer.put(ch["/smvs/run"], 0, schema.run_info(
                0, __version__, shlex.join(sys.argv), label,
                json.dumps(to_plain(run_cfg)), json.dumps(to_plain(summary)),
            ))  # fmt: skip
            writer.close()
        tmp.cleanup()
    for th in threads:
        if th.error is not None:
            raise RuntimeError(f"{th.name} thread failed: {th.error!r}") from th.error
    return to_plain(summary)


def _pose_msg(schema: Any, t_ns: int, T: Array) -> Any:
    return schema.pose_stamped(t_ns, T[:3, 3], schema.quaternion_from_rotation(T[:3, :3]))


def _finish(
    cfg: RealtimeConfig, server: Any, threads: list[_Periodic], stats: dict[str, Any]
) -> dict[str, Any]:
    rows = stats["e_norm"]
    out: dict[str, Any] = {
        "duration_run_s": rows[-1][0] if rows else 0.0,
        "control_steps": threads[1].steps,
        "vision_frames": threads[0].steps,
        "vision_lost": stats["lost"],
        "overruns_vision": threads[0].overruns,
        "overruns_control": threads[1].overruns,
        "server_mode": server.latest_state().mode,
        "stop_reason": server.latest_state().stop_reason,
    }
    if rows:
        e_last = rows[-1][2]
        out.update(
            e_norm_initial=rows[0][1],
            e_norm_final=rows[-1][1],
            e_norm_max=max(r[1] for r in rows),
            e_t_final_max_m=float(np.abs(e_last[:3]).max()),
            e_r_final_max_rad=float(np.abs(e_last[3:]).max()),
            e_t_max_m=max(float(np.abs(r[2][:3]).max()) for r in rows),
            e_r_max_rad=max(float(np.abs(r[2][3:]).max()) for r in rows),
        )
    return out
