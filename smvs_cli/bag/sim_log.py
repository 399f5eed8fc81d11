"""Log a simulated run (one scenario of a :class:`~smvs_cli.sim.SimResult`) to a bag.

Timestamps are simulated time (the run record says ``clock: sim`` and the wall-clock start,
``wall_start_ns``, for aligning with other recordings). s = e because s_ref = 0 in the
simulations (conventions §3); the markers' image coordinates are projected from the true
camera and target poses.
"""

from __future__ import annotations

import dataclasses
import json
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..core.control import COMMAND_KIND
from ..core.plain import to_plain
from ..core.spatial import Array, inv_se3
from ..outputs import atomic_path
from . import schema
from .writer import BagWriter

__all__ = ["project_points", "scenario_config", "write_sim_bag"]

BACKLOG_LIMIT = 20000  # offline producer: bound the queue (memory), the writer drains it


def project_points(
    F_M_C: Array, F_M_O: Array, points_O: Array, fx: float, fy: float, u0: float, v0: float
) -> tuple[Array, Array]:
    """Pinhole projection of target points, shapes: poses (N, 4, 4), points (P, 3) ->
    u, v (N, P) in pixels (no distortion)."""
    C_M_O = inv_se3(F_M_C) @ F_M_O
    P = np.asarray(points_O, dtype=float)
    X = np.einsum("nij,pj->npi", C_M_O[:, :3, :3], P) + C_M_O[:, None, :3, 3]
    z = X[..., 2]
    return u0 + fx * X[..., 0] / z, v0 + fy * X[..., 1] / z


def scenario_config(result: Any, index: int) -> dict[str, Any]:
    """Everything needed to say how the run was made, as JSON-able data."""
    sc = result.scenarios[index]
    return {
        "task": dataclasses.asdict(sc.cfg),
        "law": dataclasses.asdict(sc.law),
        "gains": dataclasses.asdict(sc.gains),
        "u_plus": sc.u_plus,
        "camera": dataclasses.asdict(sc.camera),
        "target": dataclasses.asdict(sc.target),
        "cMe_true": np.asarray(sc.cMe_true).tolist(),
        "cMe_model": np.asarray(sc.cMe_model).tolist(),
        "label": sc.label,
        "record_stride": result.stride,
        "record_interval_s": result.stride * sc.cfg.ts_s,
        "steps": result.steps,
    }


def _json(obj: Any) -> str:
    return json.dumps(to_plain(obj), allow_nan=False)


def write_sim_bag(
    path: str | Path,
    result: Any,
    index: int = 0,
    command_line: str | None = None,
    flush_interval_s: float = 1.0,
) -> int:
    """Write scenario ``index`` of ``result`` to the bag ``path``; returns the message count."""
    sc = result.scenarios[index]
    t_ns = np.round(np.asarray(result.t_s) * 1e9).astype(np.int64)
    q, qd, qdd = result.q_rad[index], result.qd_rad_s[index], result.qdd_rad_s2[index]
    e, ed, edd = result.e[index], result.ed[index], result.edd[index]
    phi, cmd = result.phi[index], result.command[index]
    order = sc.law.order
    integral = {1: q, 2: qd, 3: qdd}[order]
    kind = COMMAND_KIND[order]
    F_M_C = result.camera_poses(index)
    F_M_O = result.target_poses(index)
    cam_q = schema.quaternion_from_rotation(F_M_C[:, :3, :3])
    tgt_q = schema.quaternion_from_rotation(F_M_O[:, :3, :3])
    cam = sc.camera
    u, v = project_points(
        F_M_C, F_M_O, sc.target.points_m, cam.fx_px, cam.fy_px, cam.u0_px, cam.v0_px
    )
    zero6 = np.zeros(6)
    u_plus = float(sc.u_plus) if sc.law.sliding else 0.0
    cmdline = command_line if command_line is not None else shlex.join(["smvs", *sys.argv[1:]])

    run_cfg = {**scenario_config(result, index), "clock": "sim", "wall_start_ns": time.time_ns()}
    # written as NAME.part, renamed to NAME when the bag is complete
    with atomic_path(path) as part, BagWriter(part, flush_interval_s=flush_interval_s) as w:
        ch = {topic: w.add_topic(topic, msgtype) for topic, msgtype in schema.TOPICS.items()}
        w.put(
            ch["/smvs/run"],
            int(t_ns[0]),
            schema.run_info(
                int(t_ns[0]),
                __version__,
                cmdline,
                sc.label,
                _json(run_cfg),
                _json(result.metrics[index]),
            ),
        )
        for k in range(len(t_ns)):
            t = int(t_ns[k])
            w.put(ch["/joint_states"], t, schema.joint_state(t, q[k], qd[k]))
            w.put(
                ch["/servo/state"],
                t,
                schema.servo_state(
                    t,
                    controller=sc.law.name,
                    jacobian=sc.cfg.jacobian,
                    command_kind=kind,
                    s=e[k],
                    s_ref=zero6,
                    e=e[k],
                    ed=ed[k],
                    edd=edd[k],
                    phi=phi[k],
                    command=cmd[k],
                    command_integral=integral[k],
                    qdd=qdd[k],
                    u_plus=u_plus,
                ),
            )
            w.put(ch["/camera/pose"], t, schema.pose_stamped(t, F_M_C[k, :3, 3], cam_q[k]))
            w.put(ch["/target/pose"], t, schema.pose_stamped(t, F_M_O[k, :3, 3], tgt_q[k]))
            w.put(ch["/camera/points"], t, schema.image_points(t, u[k], v[k]))
            if k % 1000 == 999:
                w.wait_backlog(BACKLOG_LIMIT)
    return 1 + 5 * len(t_ns)
