"""Fixed-step simulator of Sec 9 and 10, for one scenario or a batch (leading axis B).

The plant is the true robot; the controller sees the possibly wrong model (SPEC section 6).
The commanded signal (velocity, acceleration or jerk) is held over a step and integrated
exactly to the executed joint quantities (Sec 3.3).

Measurements: s of the true camera pose; e = s - s_ref (s_ref = 0); ed and edd are the exact
time derivatives of e along the current state, by central differences of s along the
polynomial q(tau) = q + qd tau + qdd tau^2 / 2 at t + tau (no lag, no sampling noise).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence

import numpy as np

from ..config import TaskConfig
from ..core.control import COMMAND_KIND, jacobian_map
from ..core.features import interaction_matrix
from ..core.robot import fk, fk_chain, flange_jacobian
from ..core.spatial import Array, inv_se3, thetau_from_rotation, twist_transform
from ..core.uncertainty import SIGMA, perturb_jacobian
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
        self.robots = robots

    def features(self, q: Array, Tstar_inv: Array) -> Array:
        """q (B, P, 6), Tstar_inv (B, P, 4, 4) -> s (B, P, 6)."""
        theta = q + self.offset[:, None, :]
        c = np.cos(theta)[..., None]
        s = np.sin(theta)[..., None]
        C = self.C[:, None]
        A = np.empty((*theta.shape, 4, 4))
        A[..., 0, :] = c * C[..., 0, :] - s * C[..., 1, :]
        A[..., 1, :] = s * C[..., 0, :] + c * C[..., 1, :]
        A[..., 2:, :] = C[..., 2:, :]
        P = A[..., 0::2, :, :] @ A[..., 1::2, :, :]
        T = (self.T_F_0[:, None] @ P[..., 0, :, :]) @ (P[..., 1, :, :] @ P[..., 2, :, :])
        X = Tstar_inv @ (T @ self.eMc[:, None])
        return np.concatenate([X[..., :3, 3], thetau_from_rotation(X[..., :3, :3])], axis=-1)


def _refine_q0(sc: Scenario, q0: Array, iters: int = 20) -> Array:
    """Newton steps on the pose error so that e(0) = 0 (SPEC section 5)."""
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


def simulate(
    configs: Sequence[TaskConfig | Scenario],
    progress: Callable[[int, int], None] | None = None,
    max_records: int = 20000,
) -> SimResult:
    """Run all scenarios as one batch. All must share ``ts_s`` and ``duration_s``.

    ``progress(done_steps, total_steps)`` is called once per block of steps.
    ``max_records`` bounds the recorded samples per scenario (metrics use every step).
    """
    scs = [c if isinstance(c, Scenario) else build_scenario(c) for c in configs]
    if not scs:
        raise ValueError("no scenario to simulate")
    ts = scs[0].cfg.ts_s
    dur = scs[0].cfg.duration_s
    for sc in scs[1:]:
        if sc.cfg.ts_s != ts or sc.cfg.duration_s != dur:
            raise ValueError("a batch needs one sampling time and duration for all scenarios")
    n_steps = round(dur / ts)
    B = len(scs)
    h = FD_STEP_S

    # ---------------------------------------------------------------- per-scenario constants
    col = lambda vals: np.asarray(vals, dtype=float)[:, None]  # noqa: E731
    order = np.array([sc.law.order for sc in scs])
    sliding = col([sc.law.sliding for sc in scs]) > 0
    surf = np.array([sc.law.surface_order for sc in scs])
    ka = col([sc.gains.ka for sc in scs])
    kj1 = col([sc.gains.kj1 for sc in scs])
    kj2 = col([sc.gains.kj2 for sc in scs])
    c1 = np.where(surf[:, None] == 1, ka, np.where(surf[:, None] == 2, kj1, 0.0))
    c2 = np.where(surf[:, None] == 2, kj2, 0.0)
    k_smc = np.where(order[:, None] == 1, 1.0, np.where(order[:, None] == 2, ka, kj2))
    u_plus = col([sc.u_plus for sc in scs])
    smc_scale = u_plus / k_smc
    is_cvel = col([sc.law.name == "cont-vel" for sc in scs]) > 0
    is_cacc = col([sc.law.name == "cont-acc" for sc in scs]) > 0
    err = [sc.cfg.errors for sc in scs]
    ce = col([x.ce for x in err])
    te = col([x.te for x in err])
    qe_off = col([x.qe for x in err]) * SIGMA
    je = np.array([x.je for x in err])
    any_ce, any_te, any_je = bool(ce.any()), bool(te.any()), bool(je.any())
    need_dsdt = bool(is_cvel.any())
    need_acc_ff = bool(is_cacc.any())

    true_kin = _Kinematics(
        [sc.true_robot for sc in scs], _stack([inv_se3(sc.cMe_true) for sc in scs])
    )
    model_kin = _Kinematics(
        [sc.model_robot for sc in scs], _stack([inv_se3(sc.cMe_model) for sc in scs])
    )
    cVe_model = _stack([twist_transform(sc.cMe_model) for sc in scs])
    model_robots = [sc.model_robot for sc in scs]
    same_model = all(r is model_robots[0] for r in model_robots)
    groups: dict[str, list[int]] = {}
    for i, sc in enumerate(scs):
        groups.setdefault(sc.cfg.jacobian, []).append(i)
    jp = [sc.cfg.jacobian_params for sc in scs]

    # Point layout for the true kinematics: 0 centre, 1/2 the +-h state polynomial,
    # 3/4 (q +- qd h, t +- h), 5/6 (q +- qd h, t), 7/8 (q, t +- h).
    n_true = 9 if need_acc_ff else (5 if need_dsdt else 3)
    t_off = np.array([0.0, h, -h, h, -h, 0.0, 0.0, h, -h])
    t_idx = np.array([0, 1, 2, 1, 2, 0, 0, 1, 2])

    # ---------------------------------------------------------------- initial state
    q = _stack([np.asarray(sc.cfg.q0_rad, dtype=float) for sc in scs])
    for i, sc in enumerate(scs):
        if sc.cfg.refine_q0:
            q[i] = _refine_q0(sc, q[i])
    qd = np.zeros((B, 6))
    qdd = np.zeros((B, 6))

    def target_block(k0: int, k1: int) -> Array:
        """Inverse desired camera poses at t_k + {0, +h, -h}: (B, K, 3, 4, 4)."""
        t = np.arange(k0, k1 + 1)[:, None] * ts + t_off[None, :3]
        return _stack([desired_camera_pose(sc, t)[1] for sc in scs])

    def model_jacobian(qm: Array, Ti0: Array) -> Array:
        if same_model:
            frames = fk_chain(model_robots[0], qm, C=model_kin.C[0])
        else:
            frames = _stack([fk_chain(r, qm[i]) for i, r in enumerate(model_robots)])
        X = Ti0 @ (frames[:, 6] @ model_kin.eMc)
        s_m = np.concatenate([X[:, :3, 3], thetau_from_rotation(X[:, :3, :3])], axis=-1)
        J = interaction_matrix(s_m, X) @ (cVe_model @ flange_jacobian(frames))
        if any_je:
            J = perturb_jacobian(J, je)
        return J

    def jac_map(J: Array) -> Array:
        if len(groups) == 1:
            ((kind, _),) = groups.items()
            p = jp[0]
            return jacobian_map(J, kind, p.dls_lambda, p.adjsat_epsilon, p.svd_tol)
        M = np.empty_like(J)
        for kind, idx in groups.items():
            p = jp[idx[0]]
            M[idx] = jacobian_map(J[idx], kind, p.dls_lambda, p.adjsat_epsilon, p.svd_tol)
        return M

    def measure(q: Array, qd: Array, qdd: Array, Ti: Array) -> tuple[Array, ...]:
        """e, ed, edd, de/dt (frozen q), d(ed)/dt (frozen q, qd), all (B, 6).  Ti (B,3,4,4)."""
        dq1 = qd * h
        dq2 = 0.5 * qdd * h * h
        pts = [q, q + dq1 + dq2, q - dq1 + dq2]
        if n_true > 3:
            pts += [q + dq1, q - dq1, q + dq1, q - dq1, q, q][-(n_true - 3) :]
        idx = t_idx[:n_true] if n_true != 5 else np.array([0, 1, 2, 1, 2])
        qp = np.stack(pts, axis=1)
        s = true_kin.features(qp, Ti[:, idx])
        e = s[:, 0]
        ed = (s[:, 1] - s[:, 2]) / (2 * h)
        edd = (s[:, 1] - 2 * e + s[:, 2]) / (h * h)
        dsdt = ff_acc = jdqd_true = None
        if n_true == 5:
            dsdt = (s[:, 3] - s[:, 4]) / (2 * h)
        elif n_true == 9:
            dsdt = (s[:, 7] - s[:, 8]) / (2 * h)
            a2 = (s[:, 3] - 2 * e + s[:, 4]) / (h * h)
            b2 = (s[:, 5] - 2 * e + s[:, 6]) / (h * h)
            c2_ = (s[:, 7] - 2 * e + s[:, 8]) / (h * h)
            ff_acc = 0.5 * (a2 - b2 + c2_)
            jdqd_true = 0.5 * (a2 + b2 - c2_)
        return e, ed, edd, dsdt, ff_acc, jdqd_true  # type: ignore[return-value]

    def model_jdot_qd(qm: Array, qd: Array, Ti: Array, s0: Array) -> Array:
        """J-dot qd of the controller's model: 0.5 (A'' + B'' - C'') at (qm, t)."""
        dq = qd * h
        qp = np.stack([qm + dq, qm - dq, qm + dq, qm - dq, qm, qm], axis=1)
        s = model_kin.features(qp, Ti[:, [1, 2, 0, 0, 1, 2]])
        sm0 = model_kin.features(qm[:, None], Ti[:, :1])[:, 0] if s0 is None else s0
        a2 = s[:, 0] - 2 * sm0 + s[:, 1]
        b2 = s[:, 2] - 2 * sm0 + s[:, 3]
        c2_ = s[:, 4] - 2 * sm0 + s[:, 5]
        return 0.5 * (a2 + b2 - c2_) / (h * h)

    # On the sliding surface at t = 0 where asked (SPEC section 5), using the true Jacobian.
    Ti0 = target_block(0, 0)[:, 0]
    # at rest: ed0 = de/dt and edd0 = the drift term (static target: both zero)
    e0, ed0, edd0, *_ = measure(q, qd, qdd, Ti0)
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

    # ---------------------------------------------------------------- records and metrics
    stride = max(1, -(-(n_steps + 1) // max_records))
    n_rec = (n_steps // stride) + 1
    rec = {k: np.zeros((B, n_rec, 6)) for k in ("q", "qd", "qdd", "e", "ed", "edd", "phi", "u")}
    e_norm_max = np.zeros(B)
    e_t_max = np.zeros(B)
    e_r_max = np.zeros(B)
    qd_abs_max = np.zeros(B)
    qd_ratio_max = np.zeros(B)
    qd_lim = _stack([sc.true_robot.qd_max_rad_s for sc in scs])
    thr = 2.0 * ts * u_plus[:, 0]
    reach_k = np.full(B, -1)
    phi_sm_max = np.zeros(B)

    buf = {k: np.zeros((B, CHUNK + 1, 6)) for k in rec}

    def flush(k0: int, n: int) -> None:
        """Metrics and decimated records from buffer rows [0, n) = steps k0 .. k0+n-1."""
        nonlocal phi_sm_max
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
        first = (-k0) % stride
        sel = np.arange(first, n, stride)
        if sel.size:
            dst = (k0 + sel) // stride
            for key in rec:
                rec[key][:, dst] = buf[key][:, sel]

    # ---------------------------------------------------------------- the loop
    wall0 = time.perf_counter()
    m1 = (order == 1)[:, None]
    m2 = (order == 2)[:, None]
    m3 = (order == 3)[:, None]
    all1, all2, all3 = bool(m1.all()), bool(m2.all()), bool(m3.all())
    ts2, ts3 = 0.5 * ts * ts, ts**3 / 6.0
    k = 0
    while k <= n_steps:
        k1 = min(k + CHUNK, n_steps + 1)
        Tblk = target_block(k, k1 - 1)
        for j in range(k1 - k):
            Ti = Tblk[:, j]
            e, ed, edd, dsdt, ff_acc, _ = measure(q, qd, qdd, Ti)
            phi = e + c1 * ed + c2 * edd
            qm = q + qe_off
            M = jac_map(model_jacobian(qm, Ti[:, 0]))
            v = sliding * np.sign(phi) * smc_scale
            if need_dsdt:
                rate = perturb_rate(dsdt, te) if any_te else dsdt
                v = np.where(is_cvel, e / ka + rate, v)
            if need_acc_ff:
                rate = perturb_rate(ff_acc, te) if any_te else ff_acc
                jd = model_jdot_qd(qm, qd, Ti, None)
                v = np.where(is_cacc, e / kj2 + (kj1 / kj2) * ed + jd + rate, v)
            u = -(M @ v[..., None])[..., 0]
            row = j
            buf["q"][:, row] = q
            buf["qd"][:, row] = qd
            buf["qdd"][:, row] = qdd
            buf["e"][:, row] = e
            buf["ed"][:, row] = ed
            buf["edd"][:, row] = edd
            buf["phi"][:, row] = phi
            buf["u"][:, row] = u
            if k + j == n_steps:
                break
            x = u + ce * SIGMA * np.abs(u) if any_ce else u
            if all2:
                q = q + ts * qd + ts2 * x
                qd = qd + ts * x
                qdd = x
            elif all3:
                q = q + ts * qd + ts2 * qdd + ts3 * x
                qd = qd + ts * qdd + ts2 * x
                qdd = qdd + ts * x
            elif all1:
                qdd = (x - qd) / ts
                qd = x
                q = q + ts * x
            else:
                a = np.where(m2, x, qdd)
                jk = np.where(m3, x, 0.0)
                q_new = np.where(m1, q + ts * x, q + ts * qd + ts2 * a + ts3 * jk)
                qd_new = np.where(m1, x, qd + ts * a + ts2 * jk)
                qdd = np.where(m1, (x - qd) / ts, a + ts * jk)
                q, qd = q_new, qd_new
        flush(k, k1 - k)
        k = k1
        if progress is not None:
            progress(min(k, n_steps), n_steps)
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
        }
        result.metrics.append(m)
    return result


def perturb_rate(rate: Array, te: Array) -> Array:
    return rate + te * SIGMA * np.abs(rate)


def path_deviation(p: Array) -> float:
    """Largest distance of the points p (N, 3) from the segment p[0] -> p[-1] (m)."""
    a, b = p[0], p[-1]
    ab = b - a
    L2 = float(ab @ ab)
    if L2 == 0.0:
        return float(np.linalg.norm(p - a, axis=1).max())
    lam = np.clip((p - a) @ ab / L2, 0.0, 1.0)
    return float(np.linalg.norm(p - (a + lam[:, None] * ab), axis=1).max())
