"""Fixed-step simulator of Sec 9 and 10, for one scenario or a batch (leading axis B).

The plant is the true robot; the controller sees the possibly wrong model (conventions §6).
The commanded signal (velocity, acceleration or jerk) is held over a step and integrated
exactly to the executed joint quantities (Sec 3.3).

Measurements: s of the true camera pose; e = s - s_ref (s_ref = 0); ed and edd are the exact
time derivatives of e along the current state, by central differences of s along the
polynomial q(tau) = q + qd tau + qdd tau^2 / 2 at t + tau (no lag, no sampling noise).
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..config import TaskConfig
from ..core.control import COMMAND_KIND, jacobian_map, robot_level
from ..core.features import interaction_matrix
from ..core.metrics import path_deviation
from ..core.robot import chain_flange, chain_frames, fk, fk_chain, flange_jacobian
from ..core.spatial import Array, inv_se3, thetau_from_rotation, twist_transform
from ..core.uncertainty import (
    commanded_for,
    executed,
    perturb_jacobian,
    perturb_q,
    perturb_rate,
)
from ..errors import InputError
from .scenario import Scenario, build_scenario, desired_camera_pose

__all__ = ["SimResult", "simulate"]

FD_STEP_S = 5e-4  # central-difference step for the measured derivatives (s)
CHUNK = 1000  # steps per block of precomputed target poses and metric updates


@dataclasses.dataclass
class SimResult:
    """Recorded arrays (every ``stride``-th step) and per-scenario metrics.

    Attributes
    ----------
    t_s : ndarray, shape (N,)
    q_rad, qd_rad_s, qdd_rad_s2, e, ed, edd, phi, command : ndarray, shape (B, N, 6)
        ``command`` is the commanded signal of each law (velocity, acceleration or jerk).
    metrics : list of dict, one per scenario
    """

    scenarios: list[Scenario]
    t_s: Array
    q_rad: Array
    qd_rad_s: Array
    qdd_rad_s2: Array
    e: Array
    ed: Array
    edd: Array
    phi: Array
    command: Array
    metrics: list[dict[str, float | int | str | None]]
    wall_s: float
    steps: int
    stride: int

    def camera_poses(self, i: int) -> Array:
        """True F_M_C of scenario i at the recorded samples, shape (N, 4, 4)."""
        sc = self.scenarios[i]
        return fk(sc.true_robot, self.q_rad[i]) @ inv_se3(sc.cMe_true)

    def target_poses(self, i: int) -> Array:
        return self.scenarios[i].trajectory.pose(self.t_s)


def _stack(arrs: Sequence[Array]) -> Array:
    return np.stack([np.asarray(a, dtype=float) for a in arrs])


class _Kinematics:
    """s(q, t) for a batch of robots and cameras: FK, camera pose, PBVS features."""

    def __init__(self, robots: Sequence[object], eMc: Array) -> None:
        self.C = _stack([r.link_constants for r in robots])  # type: ignore[attr-defined]
        self.offset = _stack([r.offset_rad for r in robots])  # type: ignore[attr-defined]
        self.T_F_0 = _stack([r.T_F_0 for r in robots])  # type: ignore[attr-defined]
        self.eMc = eMc  # (B, 4, 4)

    def features(self, q: Array, Tstar_inv: Array) -> Array:
        """q (B, P, 6), Tstar_inv (B, P, 4, 4) -> s (B, P, 6)."""
        T = chain_flange(self.C[:, None], self.T_F_0[:, None], self.offset[:, None], q)
        X = Tstar_inv @ (T @ self.eMc[:, None])
        return np.concatenate([X[..., :3, 3], thetau_from_rotation(X[..., :3, :3])], axis=-1)

    def chain(self, q: Array) -> Array:
        """DH frames (B, 7, 4, 4) at q (B, 6)."""
        return chain_frames(self.C, self.T_F_0, self.offset, q)


def _refine_q0(sc: Scenario, q0: Array, iters: int = 20) -> Array:
    """Newton steps on the pose error so that e(0) = 0 (conventions §5)."""
    _, Tstar_inv = desired_camera_pose(sc, np.array(0.0))
    eMc = inv_se3(sc.cMe_true)
    cVe = twist_transform(sc.cMe_true)
    q = q0.copy()
    for _ in range(iters):
        frames = fk_chain(sc.true_robot, q)
        X = Tstar_inv @ frames[6] @ eMc
        s = np.concatenate([X[:3, 3], thetau_from_rotation(X[:3, :3])])
        if np.linalg.norm(s) < 1e-12:
            break
        J = interaction_matrix(s, X) @ cVe @ flange_jacobian(frames)
        q = q - np.linalg.solve(J, s)
    return q


@dataclasses.dataclass
class _Batch:
    """Per-scenario constants of a batch, as arrays with a leading axis B."""

    scs: list[Scenario]
    ts: float
    h: float
    order: np.ndarray
    level: np.ndarray  # order of the signal the robot executes (where ce acts)
    law: np.ndarray  # 0 SMC, 1 cont-vel, 2 cont-acc
    c1: Array
    c2: Array
    smc_scale: Array
    ka: Array
    kj1: Array
    kj2: Array
    ce: Array
    te: Array
    qe: Array
    je: Array
    mapk: np.ndarray
    lam: Array
    eps: Array
    tol: Array
    true_kin: _Kinematics
    model_kin: _Kinematics
    cVe_model: Array

    @classmethod
    def build(cls, scs: list[Scenario], ts: float) -> _Batch:
        f = lambda vals: np.asarray(vals, dtype=float)  # noqa: E731
        order = np.array([sc.law.order for sc in scs], dtype=np.int64)
        surf = np.array([sc.law.surface_order for sc in scs])
        ka = f([sc.gains.ka for sc in scs])
        kj1 = f([sc.gains.kj1 for sc in scs])
        kj2 = f([sc.gains.kj2 for sc in scs])
        k_smc = np.where(order == 1, 1.0, np.where(order == 2, ka, kj2))
        err = [sc.cfg.errors for sc in scs]
        jp = [sc.cfg.jacobian_params for sc in scs]
        law = [0 if sc.law.sliding else (1 if sc.law.name == "cont-vel" else 2) for sc in scs]
        return cls(
            scs=scs,
            ts=ts,
            h=FD_STEP_S,
            order=order,
            level=np.array([robot_level(sc.law, sc.cfg.ce_level) for sc in scs], dtype=np.int64),
            law=np.array(law, dtype=np.int64),
            c1=np.where(surf == 1, ka, np.where(surf == 2, kj1, 0.0)),
            c2=np.where(surf == 2, kj2, 0.0),
            smc_scale=f([sc.u_plus for sc in scs]) / k_smc,
            ka=ka,
            kj1=kj1,
            kj2=kj2,
            ce=f([x.ce for x in err]),
            te=f([x.te for x in err]),
            qe=f([x.qe for x in err]),
            je=f([x.je for x in err]),
            mapk=np.array([MAP_CODES[sc.cfg.jacobian] for sc in scs], dtype=np.int64),
            lam=f([p.dls_lambda for p in jp]),
            eps=f([p.adjsat_epsilon for p in jp]),
            tol=f([p.svd_tol for p in jp]),
            true_kin=_Kinematics(
                [sc.true_robot for sc in scs], _stack([inv_se3(sc.cMe_true) for sc in scs])
            ),
            model_kin=_Kinematics(
                [sc.model_robot for sc in scs], _stack([inv_se3(sc.cMe_model) for sc in scs])
            ),
            cVe_model=_stack([twist_transform(sc.cMe_model) for sc in scs]),
        )

    def target_block(self, k0: int, k1: int) -> Array:
        """Inverse desired camera poses at t_k + {0, +h, -h}, k0 <= k < k1: (B, K, 3, 4, 4)."""
        t = np.arange(k0, k1)[:, None] * self.ts + np.array([0.0, self.h, -self.h])
        return _stack([desired_camera_pose(sc, t)[1] for sc in self.scs])


MAP_CODES = {"pinv": 0, "transpose": 1, "dls": 2, "adjsat": 3, "svd": 4}
REC_KEYS = ("q", "qd", "qdd", "e", "ed", "edd", "phi", "u")


def _measure(bt: _Batch, q: Array, qd: Array, qdd: Array, Ti: Array) -> tuple[Array, ...]:
    """e, ed, edd (exact, along the state polynomial) and, for the continuous laws, de/dt at
    frozen q and d(ed)/dt at frozen q and qd; all (B, 6). ``Ti``: (B, 3, 4, 4)."""
    h = bt.h
    dq1 = qd * h
    dq2 = 0.5 * qdd * h * h
    # points: 0 centre, 1/2 the state polynomial at t +- h, 3/4 (q, t +- h),
    # 5/6 (q +- qd h, t +- h), 7/8 (q +- qd h, t)
    qp = np.stack(
        [q, q + dq1 + dq2, q - dq1 + dq2, q, q, q + dq1, q - dq1, q + dq1, q - dq1], axis=1
    )
    s = bt.true_kin.features(qp, Ti[:, [0, 1, 2, 1, 2, 1, 2, 0, 0]])
    e = s[:, 0]
    ed = (s[:, 1] - s[:, 2]) / (2 * h)
    edd = (s[:, 1] - 2 * e + s[:, 2]) / (h * h)
    dsdt = (s[:, 3] - s[:, 4]) / (2 * h)
    c2 = s[:, 3] - 2 * e + s[:, 4]
    a2 = s[:, 5] - 2 * e + s[:, 6]
    b2 = s[:, 7] - 2 * e + s[:, 8]
    return e, ed, edd, dsdt, 0.5 * (a2 - b2 + c2) / (h * h)


def _model_jacobian(bt: _Batch, qm: Array, Ti0: Array) -> tuple[Array, Array]:
    """J_s of the controller's model at qm (B, 6), and the model's s."""
    frames = bt.model_kin.chain(qm)
    X = Ti0 @ (frames[:, 6] @ bt.model_kin.eMc)
    s_m = np.concatenate([X[:, :3, 3], thetau_from_rotation(X[:, :3, :3])], axis=-1)
    J = interaction_matrix(s_m, X) @ (bt.cVe_model @ flange_jacobian(frames))
    if bt.je.any():
        J = perturb_jacobian(J, bt.je)
    return J, s_m


def _model_jdot_qd(bt: _Batch, qm: Array, qd: Array, Ti: Array, s_m: Array) -> Array:
    """J-dot qd of the controller's model: 0.5 (A'' + B'' - C'') at (qm, t)."""
    dq = qd * bt.h
    qp = np.stack([qm + dq, qm - dq, qm + dq, qm - dq, qm, qm], axis=1)
    s = bt.model_kin.features(qp, Ti[:, [1, 2, 0, 0, 1, 2]])
    num = (s[:, 0] + s[:, 1]) + (s[:, 2] + s[:, 3]) - (s[:, 4] + s[:, 5]) - 2 * s_m
    return 0.5 * num / (bt.h * bt.h)


def _numpy_chunk(
    bt: _Batch, Tblk: Array, n: int, last: int, state: list[Array], buf: dict[str, Array]
) -> None:
    """Reference implementation of one block of steps, from ``smvs_cli.core``."""
    q, qd, qdd, xc = state
    col = lambda a: a[:, None]  # noqa: E731
    sliding = col(bt.law == 0)
    is_cvel, is_cacc = col(bt.law == 1), col(bt.law == 2)
    for j in range(n):
        Ti = Tblk[:, j]
        e, ed, edd, dsdt, ff_acc = _measure(bt, q, qd, qdd, Ti)
        phi = e + col(bt.c1) * ed + col(bt.c2) * edd
        qm = perturb_q(q, bt.qe)
        J, s_m = _model_jacobian(bt, qm, Ti[:, 0])
        M = np.empty_like(J)
        for code in np.unique(bt.mapk):
            idx = np.flatnonzero(bt.mapk == code)
            kind = next(k for k, v in MAP_CODES.items() if v == code)
            i0 = idx[0]
            M[idx] = jacobian_map(J[idx], kind, bt.lam[i0], bt.eps[i0], bt.tol[i0])
        v = sliding * np.sign(phi) * col(bt.smc_scale)
        v = np.where(is_cvel, e / col(bt.ka) + perturb_rate(dsdt, bt.te), v)
        if is_cacc.any():
            jd = _model_jdot_qd(bt, qm, qd, Ti, s_m)
            ff = perturb_rate(ff_acc, bt.te)
            rhs = e / col(bt.kj2) + col(bt.kj1 / bt.kj2) * ed + jd + ff
            v = np.where(is_cacc, rhs, v)
        u = -(M @ v[..., None])[..., 0]
        for key, val in zip(REC_KEYS, (q, qd, qdd, e, ed, edd, phi, u), strict=True):
            buf[key][:, j] = val
        if j == last:
            break
        q, qd, qdd, xc = _plant_step(bt, q, qd, qdd, xc, u)
    state[:] = [q, qd, qdd, xc]


def _plant_step(
    bt: _Batch, q: Array, qd: Array, qdd: Array, xc: Array, u: Array
) -> tuple[Array, Array, Array, Array]:
    """Hold the command u over Ts and integrate exactly; ce acts at the robot's level.

    Where the robot's level is below the law's order, the command is first integrated to
    ``xc`` (the commanded velocity or acceleration) and the robot executes that with the
    error; the executed signal is taken linear over the step."""
    ts = bt.ts
    o = bt.order[:, None]
    integ = (bt.level < bt.order)[:, None]
    x = executed(u, bt.ce)
    a = np.where(o == 2, x, qdd)
    jk = np.where(o == 3, x, 0.0)
    q_new = np.where(o == 1, q + ts * x, q + ts * qd + 0.5 * ts * ts * a + ts**3 / 6 * jk)
    qd_new = np.where(o == 1, x, qd + ts * a + 0.5 * ts * ts * jk)
    qdd_new = np.where(o == 1, (x - qd) / ts, a + ts * jk)
    if integ.any():
        xc_new = xc + ts * u
        v0, v1 = executed(xc, bt.ce), executed(xc_new, bt.ce)
        vel = (bt.level == 1)[:, None]
        q_i = np.where(vel, q + 0.5 * ts * (v0 + v1), q + ts * qd + ts * ts * (v0 / 3 + v1 / 6))
        qd_i = np.where(vel, v1, qd + 0.5 * ts * (v0 + v1))
        qdd_i = np.where(vel, (v1 - v0) / ts, v1)
        q_new = np.where(integ, q_i, q_new)
        qd_new = np.where(integ, qd_i, qd_new)
        qdd_new = np.where(integ, qdd_i, qdd_new)
        xc = np.where(integ, xc_new, xc)
    return q_new, qd_new, qdd_new, xc


class _NumbaRunner:
    """Calls the compiled step loop, the batch split over threads (the loop drops the GIL)."""

    def __init__(self, n_scenarios: int) -> None:
        self.workers = max(1, min(n_scenarios, os.cpu_count() or 1))
        bounds = np.linspace(0, n_scenarios, self.workers + 1).round().astype(int)
        self.ranges = [(int(a), int(b)) for a, b in itertools.pairwise(bounds)]
        self.pool = ThreadPoolExecutor(self.workers) if self.workers > 1 else None

    def __call__(
        self, bt: _Batch, Tblk: Array, n: int, last: int, state: list[Array], buf: dict[str, Array]
    ) -> None:
        from .kernel import run_chunk

        tk, mk = bt.true_kin, bt.model_kin
        args = (
            n, last, bt.ts, bt.h,
            (tk.C, tk.T_F_0, tk.offset, tk.eMc, mk.C, mk.T_F_0, mk.eMc, bt.cVe_model),
            np.ascontiguousarray(Tblk),
            (bt.order, bt.level, bt.law, bt.c1, bt.c2, bt.smc_scale, bt.ka, bt.kj1, bt.kj2),
            (bt.ce, bt.te, bt.qe, bt.je),
            (bt.mapk, bt.lam, bt.eps, bt.tol),
            tuple(state),
            tuple(buf[k] for k in REC_KEYS),
        )  # fmt: skip
        if self.pool is None:
            run_chunk(0, len(bt.scs), *args)
            return
        for fut in [self.pool.submit(run_chunk, b0, b1, *args) for b0, b1 in self.ranges]:
            fut.result()

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown()


def simulate(
    configs: Sequence[TaskConfig | Scenario],
    progress: Callable[[int, int], None] | None = None,
    max_records: int = 20000,
    backend: str = "numba",
) -> SimResult:
    """Run all scenarios as one batch. All must share ``ts_s`` and ``duration_s``.

    ``progress(done_steps, total_steps)`` is called once per block of steps.
    ``max_records`` bounds the recorded samples per scenario (metrics use every step).
    ``backend``: ``numba`` (compiled step loop) or ``numpy`` (the reference, from core).
    """
    if backend not in ("numba", "numpy"):
        raise InputError(f"unknown simulator backend {backend!r} (numba or numpy)")
    scs = [c if isinstance(c, Scenario) else build_scenario(c) for c in configs]
    if not scs:
        raise InputError("no scenario to simulate")
    ts = scs[0].cfg.ts_s
    dur = scs[0].cfg.duration_s
    for sc in scs[1:]:
        if sc.cfg.ts_s != ts or sc.cfg.duration_s != dur:
            raise InputError("a batch needs one sampling time and duration for all scenarios")
    n_steps = round(dur / ts)
    B = len(scs)
    bt = _Batch.build(scs, ts)
    chunk_fn = _NumbaRunner(B) if backend == "numba" else _numpy_chunk

    # ---------------------------------------------------------------- initial state
    q = _stack([np.asarray(sc.cfg.q0_rad, dtype=float) for sc in scs])
    for i, sc in enumerate(scs):
        if sc.cfg.refine_q0:
            q[i] = _refine_q0(sc, q[i])
    qd = np.zeros((B, 6))
    qdd = np.zeros((B, 6))
    # On the sliding surface at t = 0 where asked (conventions §5), with the true Jacobian.
    Ti0 = bt.target_block(0, 1)[:, 0]
    # at rest, ed0 = de/dt and edd0 = the drift term (both zero for a static target)
    e0, ed0, edd0, *_ = _measure(bt, q, qd, qdd, Ti0)
    for i, sc in enumerate(scs):
        if sc.cfg.initial_state != "sliding" or sc.law.surface_order == 0:
            continue
        frames = fk_chain(sc.true_robot, q[i])
        X = Ti0[i, 0] @ frames[6] @ inv_se3(sc.cMe_true)
        J = interaction_matrix(e0[i], X) @ twist_transform(sc.cMe_true) @ flange_jacobian(frames)
        Jp = np.linalg.pinv(J)
        if sc.law.surface_order == 1:
            # ed(0) = -e(0)/Ka, with ed = J qd + de/dt
            qd[i] = Jp @ (-e0[i] / sc.gains.ka - ed0[i])
        else:
            # qd(0) = 0 and edd(0) = -(e + Kj1 ed)/Kj2, with edd = J qdd + drift
            edd_goal = -(e0[i] + sc.gains.kj1 * ed0[i]) / sc.gains.kj2
            qdd[i] = Jp @ (edd_goal - edd0[i])
    # the robot's commanded velocity or acceleration where a law's command is integrated first
    xc = np.where((bt.level == 1)[:, None], qd, qdd)
    xc = commanded_for(xc, bt.ce)
    state = [q, qd, qdd, xc]

    # ---------------------------------------------------------------- records and metrics
    stride = max(1, -(-(n_steps + 1) // max_records))
    n_rec = (n_steps // stride) + 1
    rec = {k: np.zeros((B, n_rec, 6)) for k in REC_KEYS}
    buf = {k: np.zeros((B, CHUNK, 6)) for k in REC_KEYS}
    e_norm_max = np.zeros(B)
    e_t_max = np.zeros(B)
    e_r_max = np.zeros(B)
    qd_abs_max = np.zeros(B)
    qd_ratio_max = np.zeros(B)
    qd_lim = _stack([sc.true_robot.qd_max_rad_s for sc in scs])
    u_plus = np.array([sc.u_plus for sc in scs])
    thr = 2.0 * ts * u_plus
    reach_k = np.full(B, -1)
    phi_sm_max = np.zeros(B)

    def flush(k0: int, n: int) -> None:
        """Metrics and decimated records from buffer rows [0, n) = steps k0 .. k0+n-1."""
        e = buf["e"][:, :n]
        en = np.sqrt(np.einsum("bki,bki->bk", e, e))
        np.maximum(e_norm_max, en.max(axis=1), out=e_norm_max)
        np.maximum(e_t_max, np.abs(e[..., :3]).max(axis=(1, 2)), out=e_t_max)
        np.maximum(e_r_max, np.abs(e[..., 3:]).max(axis=(1, 2)), out=e_r_max)
        qdb = np.abs(buf["qd"][:, :n])
        np.maximum(qd_abs_max, qdb.max(axis=(1, 2)), out=qd_abs_max)
        np.maximum(qd_ratio_max, (qdb / qd_lim[:, None]).max(axis=(1, 2)), out=qd_ratio_max)
        pa = np.abs(buf["phi"][:, :n]).max(axis=2)  # (B, n)
        inside = pa <= thr[:, None]
        for b in range(B):
            if reach_k[b] < 0:
                hit = np.flatnonzero(inside[b])
                if hit.size:
                    reach_k[b] = k0 + hit[0]
                    phi_sm_max[b] = max(phi_sm_max[b], pa[b, hit[0] :].max())
            else:
                phi_sm_max[b] = max(phi_sm_max[b], pa[b].max())
        sel = np.arange((-k0) % stride, n, stride)
        if sel.size:
            dst = (k0 + sel) // stride
            for key in REC_KEYS:
                rec[key][:, dst] = buf[key][:, sel]

    # ---------------------------------------------------------------- the loop
    if isinstance(chunk_fn, _NumbaRunner):  # compile (or load the cache) before the clock
        chunk_fn(bt, bt.target_block(0, 1), 1, 0, [x.copy() for x in state], buf)
    wall0 = time.perf_counter()
    k = 0
    try:
        while k <= n_steps:
            k1 = min(k + CHUNK, n_steps + 1)
            chunk_fn(bt, bt.target_block(k, k1), k1 - k, n_steps - k, state, buf)
            flush(k, k1 - k)
            k = k1
            if progress is not None:
                progress(min(k, n_steps), n_steps)
    finally:
        if isinstance(chunk_fn, _NumbaRunner):
            chunk_fn.close()
    wall = time.perf_counter() - wall0

    t_rec = np.arange(n_rec) * stride * ts
    result = SimResult(
        scenarios=scs,
        t_s=t_rec,
        q_rad=rec["q"],
        qd_rad_s=rec["qd"],
        qdd_rad_s2=rec["qdd"],
        e=rec["e"],
        ed=rec["ed"],
        edd=rec["edd"],
        phi=rec["phi"],
        command=rec["u"],
        metrics=[],
        wall_s=wall,
        steps=n_steps,
        stride=stride,
    )
    for b, sc in enumerate(scs):
        p = result.camera_poses(b)[:, :3, 3]
        e_last = rec["e"][b, -1]
        m: dict[str, float | int | str | None] = {
            "task": sc.cfg.task,
            "controller": sc.law.name,
            "jacobian": sc.cfg.jacobian,
            "command_kind": COMMAND_KIND[sc.law.order],
            "ts": ts,
            "duration": dur,
            "steps": n_steps,
            "u_plus": sc.u_plus if sc.law.sliding else None,
            "errors": ",".join(f"{k}={v:g}" for k, v in sc.cfg.errors.nonzero().items()) or None,
            "e_norm_initial": float(np.linalg.norm(rec["e"][b, 0])),
            "e_norm_max": float(e_norm_max[b]),
            "e_norm_final": float(np.linalg.norm(e_last)),
            "e_t_max_m": float(e_t_max[b]),
            "e_r_max_rad": float(e_r_max[b]),
            "e_t_final_max_m": float(np.abs(e_last[:3]).max()),
            "e_r_final_max_rad": float(np.abs(e_last[3:]).max()),
            "chattering_band": ts * sc.u_plus if sc.law.sliding else None,
            "reaching_time_s": (
                float(reach_k[b] * ts) if sc.law.sliding and reach_k[b] >= 0 else None
            ),
            "phi_abs_max_sm": (
                float(phi_sm_max[b]) if sc.law.sliding and reach_k[b] >= 0 else None
            ),
            "qd_abs_max": float(qd_abs_max[b]),
            "qd_limit_ratio_max": float(qd_ratio_max[b]),
            "path_deviation_max_m": path_deviation(p),
            "wall_s": wall,
            "steps_per_s": n_steps / wall if wall > 0 else None,
            "backend": backend,
        }
        result.metrics.append(m)
    return result
