"""IBVS in the compiled kernel (smvs_cli/sim/kernel.py, issue 15): the feature stage, the
measurement, the model's 8 x 6 (or 6 x 6) J_s, the thin SVD and the maps of a non-square J,
the laws over nf components and the step loop, held to the numpy reference in
smvs_cli.core (features.ibvs_error_and_jacobian, control.jacobian_map, ...) and to
independent oracles (central differences of core's e along q, numpy's SVD, numpy's lstsq).

The poses are near the tracking task's start (the target's four points 0.5 m in front of the
camera), so that every point stays in front of the camera.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smvs_cli.config import load_task, replace_task
from smvs_cli.core.control import (
    LAWS,
    adaptive_gain_step,
    continuous_command,
    jacobian_map,
    robot_level,
    smc_command,
    smc_command_gains,
)
from smvs_cli.core.features import ibvs_error_and_jacobian
from smvs_cli.core.robot import chain_flange, chain_frames, flange_jacobian
from smvs_cli.core.spatial import inv_se3, twist_transform
from smvs_cli.core.uncertainty import (
    JE_PATTERN,
    JE_PATTERN_FEATURES,
    SIGMA,
    SIGMA_FEATURES,
    perturb_jacobian,
    perturb_rate,
)
from smvs_cli.errors import InputError
from smvs_cli.sim import kernel as kn
from smvs_cli.sim import kernel_beyond as kb
from smvs_cli.sim import simulate
from smvs_cli.sim.scenario import build_scenario, desired_camera_pose
from smvs_cli.sim.simulator import _refine_q0

EPS = float(np.finfo(float).eps)
FD_H_S = 5e-4  # the simulator's central-difference step (s)
FEW = settings(max_examples=25, deadline=None, derandomize=True)

BASE = load_task("tracking")
SC = build_scenario(
    replace_task(BASE, features="ibvs", ibvs=dataclasses.replace(BASE.ibvs, points=4))
)
R = SC.true_robot
C, T0, OFF = (np.ascontiguousarray(a) for a in (R.link_constants, R.T_F_0, R.offset_rad))
EMC = np.ascontiguousarray(inv_se3(SC.cMe_true))  # the camera on the flange, eMc
CVE = np.ascontiguousarray(twist_transform(SC.cMe_true))
PSTAR = np.ascontiguousarray(SC.points_desired)  # (4, 3) in C*
Q0 = _refine_q0(SC, np.asarray(SC.cfg.q0_rad, dtype=float))


def w4():
    return tuple(np.empty((4, 4)) for _ in range(4))


def kin(npt=4, robot_C=C, eMc=EMC):
    P = np.ascontiguousarray(PSTAR[:npt])
    return (robot_C, T0, OFF, eMc, kn.FEAT_IBVS, P, np.empty((npt, 3)))


def targets(seed):
    """Inverse desired camera poses at t, t + h, t - h (3, 4, 4): the tracking target's
    at a drawn time (a moving target)."""
    t0 = np.random.default_rng(seed).uniform(0.0, 10.0)
    Ti = desired_camera_pose(SC, np.array([t0, t0 + FD_H_S, t0 - FD_H_S]))[1]
    return np.ascontiguousarray(Ti)


def core_e_j(q, Tinv, npt=4, depth="current", robot_C=C, eMc=EMC):
    """core's e and J_s of the camera at F_M_E(q) eMc."""
    frames = chain_frames(robot_C, T0, OFF, q)
    X = Tinv @ frames[6] @ eMc
    return ibvs_error_and_jacobian(
        X, PSTAR[:npt], depth, twist_transform(inv_se3(eMc)), flange_jacobian(frames)
    )


q_st = st.lists(st.floats(-0.05, 0.05), min_size=6, max_size=6).map(lambda d: Q0 + np.array(d))
vec6_st = st.lists(st.floats(-0.5, 0.5), min_size=6, max_size=6).map(np.array)
seed_st = st.integers(0, 2**32 - 1)


def test_feature_patterns_continue_the_papers_with_period_6():
    np.testing.assert_array_equal(SIGMA_FEATURES[:6], SIGMA)
    np.testing.assert_array_equal(JE_PATTERN_FEATURES[:6], JE_PATTERN)
    np.testing.assert_array_equal(SIGMA_FEATURES[6:], SIGMA[:2])
    np.testing.assert_array_equal(JE_PATTERN_FEATURES[6:], JE_PATTERN[:2])


@FEW
@given(q=q_st, seed=seed_st, npt=st.sampled_from([4, 3]))
def test_feature_stage_and_pose_error_equal_core(q, seed, npt):
    Ti = targets(seed)
    e = np.empty(2 * npt)
    k = kin(npt)
    ws = w4()
    kn._s_kin(k, q, Ti[0], e, ws)
    e_ref, _ = core_e_j(q, Ti[0], npt)
    np.testing.assert_allclose(e, e_ref, rtol=0, atol=1e-14)  # normalized image units
    # the pose error recorded beside e: PBVS's s of the same X
    pose, s_pbvs = np.empty(6), np.empty(6)
    kn._pose_error(ws[3], pose)
    kn._s_kin((C, T0, OFF, EMC, kn.FEAT_PBVS, PSTAR[:0], np.empty((0, 3))), q, Ti[0], s_pbvs, ws)
    np.testing.assert_array_equal(pose, s_pbvs)


@FEW
@given(q=q_st, qd=vec6_st, qdd=vec6_st, seed=seed_st)
def test_measure_stage_equals_central_differences_of_core_and_j_qd(q, qd, qdd, seed):
    Ti = targets(seed)
    h = FD_H_S
    e, ed, edd, phi, sp, sm = (np.empty(8) for _ in range(6))
    kn._measure(kin(), q, qd, qdd, h, *Ti, 0.4, 0.1, e, ed, edd, phi, sp, sm, np.empty(6), w4())
    s0 = core_e_j(q, Ti[0])[0]
    s_p = core_e_j(q + qd * h + 0.5 * qdd * h * h, Ti[1])[0]
    s_m = core_e_j(q - qd * h + 0.5 * qdd * h * h, Ti[2])[0]
    np.testing.assert_allclose(e, s0, rtol=0, atol=1e-14)
    np.testing.assert_allclose(ed, (s_p - s_m) / (2 * h), rtol=0, atol=1e-10)  # per s
    np.testing.assert_allclose(edd, (s_p - 2 * s0 + s_m) / h**2, rtol=0, atol=1e-6)  # per s^2
    np.testing.assert_allclose(phi, e + 0.4 * ed + 0.1 * edd, rtol=0, atol=1e-12)
    # oracle: ed = J_s qd + de/dt at frozen q (the target's motion, +-1e-6 s differences)
    dt = 1e-6
    t0 = np.random.default_rng(seed).uniform(0.0, 10.0)
    Tt = desired_camera_pose(SC, np.array([t0 + dt, t0 - dt]))[1]
    dedt = (core_e_j(q, Tt[0])[0] - core_e_j(q, Tt[1])[0]) / (2 * dt)
    J = core_e_j(q, Ti[0])[1]
    np.testing.assert_allclose(ed, J @ qd + dedt, rtol=0, atol=1e-6)  # O(h^2) of h = 0.5 ms


@FEW
@given(
    q=q_st,
    seed=seed_st,
    je=st.sampled_from([0.0, 0.3]),
    depth=st.sampled_from(["current", "desired"]),
    npt=st.sampled_from([4, 3]),
)
def test_model_jacobian_stage_equals_core_and_finite_differences(q, seed, je, depth, npt):
    Ti = targets(seed)
    C_m = np.ascontiguousarray(C * 1.0)
    C_m[:, 2, 3] *= 1.05  # a DH error (63) on d
    nf = 2 * npt
    J, smod, Ls = np.empty((nf, 6)), np.empty(nf), np.zeros((nf, 6))
    kn._model_jacobian(
        kin(npt, C_m), depth == "desired", CVE, q, Ti[0], je, J, smod, np.empty((7, 4, 4)),
        np.empty((6, 6)), Ls, np.empty((3, 3)), np.empty((6, 6)), w4(),
    )  # fmt: skip
    e_ref, J_ref = core_e_j(q, Ti[0], npt, depth, C_m)
    np.testing.assert_allclose(smod, e_ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(J, perturb_jacobian(J_ref, je), rtol=0, atol=1e-13)  # per rad
    if je == 0.0 and depth == "current":
        # oracle: de/dq by central differences (1e-6 rad) of core's e
        d = 1e-6
        fd = np.stack(
            [
                (core_e_j(q + d * ei, Ti[0], npt, robot_C=C_m)[0]
                 - core_e_j(q - d * ei, Ti[0], npt, robot_C=C_m)[0]) / (2 * d)
                for ei in np.eye(6)
            ],
            axis=1,
        )  # fmt: skip
        np.testing.assert_allclose(J, fd, rtol=0, atol=1e-8)  # per rad


def rect_jacobian(seed, S, m=8):
    """J (m, 6) = U diag(S) V^T with U's columns orthonormal: the singular values known."""
    rng = np.random.default_rng(seed)
    U, _ = np.linalg.qr(rng.normal(size=(m, 6)))
    V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    return np.ascontiguousarray(U @ np.diag(S) @ V.T)


sv_st = st.one_of(
    st.lists(st.floats(1e-3, 1.0), min_size=6, max_size=6),
    st.lists(st.floats(1e-2, 1.0), min_size=5, max_size=5).map(lambda s: [*s, 0.0]),
)


@FEW
@given(seed=seed_st, S=sv_st, warm=st.booleans())
def test_thin_svd_of_an_8x6_j_is_an_svd(seed, S, warm):
    J = rect_jacobian(seed, np.asarray(S))
    U, s, V = np.empty((8, 6)), np.empty(6), np.empty((6, 6))
    if warm:  # from the V of a nearby J (a step's change)
        J0 = np.ascontiguousarray(J + 1e-3 * np.random.default_rng(seed + 1).normal(size=J.shape))
        kn._svd_m(J0, U, s, V, False)
    kn._svd_m(J, U, s, V, warm)
    tol = 64 * EPS * max(S)  # backward error of a Jacobi SVD, in the units of J
    np.testing.assert_allclose(U @ np.diag(s) @ V.T, J, rtol=0, atol=tol)
    np.testing.assert_allclose(V.T @ V, np.eye(6), rtol=0, atol=64 * EPS)
    np.testing.assert_allclose(np.sort(s), np.sort(np.linalg.svd(J, compute_uv=False)), atol=tol)
    big = s > 1e-8 * max(S)
    np.testing.assert_allclose(U[:, big].T @ U[:, big], np.eye(big.sum()), rtol=0, atol=1e-7)


MAPS = {"pinv": kn.MAP_PINV, "transpose": kn.MAP_TRANSPOSE, "dls": kn.MAP_DLS, "svd": kn.MAP_SVD}


def kernel_map(J, kind, lam=1e-2, tol=3e-5):
    m = J.shape[0]
    M, U = np.empty((6, m)), np.empty((m, 6))
    kn._jacobian_map(
        J, kind, lam, 1e12, tol, M, U, np.empty(6), np.empty((6, 6)), np.empty(6), False
    )
    return M


@FEW
@given(seed=seed_st, S=st.lists(st.floats(1e-2, 1.0), min_size=6, max_size=6))
def test_maps_of_an_8x6_j_equal_core_and_lstsq(seed, S):
    J = rect_jacobian(seed, np.asarray(S))
    cond = max(S) / min(S)
    # core's DLS solves the 8x8 J J^T + lambda^2 I, whose two null directions of J J^T make
    # its condition number (S_max^2 + lambda^2) / lambda^2 (first-order rounding bound)
    cond_dls = (max(S) ** 2 + 1e-4) / 1e-4
    for name, code in MAPS.items():
        M = kernel_map(J, code)
        ref = jacobian_map(J, name, dls_lambda=1e-2, svd_tol=3e-5)
        bound = 200 * EPS * (cond_dls if name == "dls" else cond) * np.abs(ref).max()
        np.testing.assert_allclose(M, ref, rtol=0, atol=bound)
    # oracle: J^+ e is the least-squares solution (numpy's lstsq, an SVD of its own)
    e = np.random.default_rng(seed).normal(size=8)
    x = np.linalg.lstsq(J, e, rcond=None)[0]
    np.testing.assert_allclose(kernel_map(J, kn.MAP_PINV) @ e, x, rtol=0, atol=1e3 * EPS * cond)
    # adj-sat of 8 features: J J^T (8x8) has rank <= 6 = 8 - 2, adj = 0, M = 0 identically
    np.testing.assert_array_equal(kernel_map(J, kn.MAP_ADJSAT), np.zeros((6, 8)))
    with pytest.raises(InputError, match="adjsat"):
        jacobian_map(J, "adjsat")


G_KA, G_KJ1, G_KJ2 = 0.4, 1.9, 0.4


@FEW
@given(
    law=st.sampled_from(sorted(LAWS)),
    seed=seed_st,
    te=st.sampled_from([0.0, 0.2]),
    adaptive=st.booleans(),
)
def test_law_stage_over_8_components_equals_core(law, seed, te, adaptive):
    from smvs_cli.core.control import Gains

    g = Gains(G_KA, G_KJ1, G_KJ2)
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(6, 8))
    e, ed, phi, dsdt, ffa, jd = rng.normal(size=(6, 8)) * 0.1
    K = rng.uniform(0.01, 3.0, 8)
    lw = LAWS[law]
    k = {1: 1.0, 2: G_KA, 3: G_KJ2}[lw.order]
    code = kn.LAW_SMC if lw.sliding else (kn.LAW_CVEL if law == "cont-vel" else kn.LAW_CACC)
    v, u = np.empty(8), np.empty(6)
    kn._law(
        code, 0.5 / k, G_KA, G_KJ1, G_KJ2, te, M, e, ed, phi, dsdt, ffa, jd, v, u, K, k,
        adaptive,
    )  # fmt: skip
    if lw.sliding:
        ref = smc_command_gains(M, phi, K, k) if adaptive else smc_command(M, phi, 0.5, k)
    elif law == "cont-vel":
        ref = continuous_command(law, M, e, ed, g, perturb_rate(dsdt, te))
    else:
        ref = continuous_command(law, M, e, ed, g, perturb_rate(ffa, te), jd)
    np.testing.assert_allclose(u, ref, rtol=0, atol=1e-13)  # |M v| ~ 1 (rad/s^order)


@pytest.mark.parametrize("npt", [4, 3])
def test_the_ibvs_stages_make_the_step_loop(npt):  # noqa: PLR0915 (one batch, then its replay)
    """run_chunk over 150 steps of IBVS scenarios (smc-acc adaptive with J^+, smc-jerk with
    DLS, cont-vel, cont-acc; current and desired depth; a model error) equals the stages
    called from Python, bit for bit, and the adaptive gain core's step to rounding."""
    steps, ts, h = 150, 1e-3, FD_H_S
    nf = 2 * npt
    names = ["smc-acc", "smc-jerk", "cont-vel", "cont-acc"]
    B = len(names)
    lws = [LAWS[n] for n in names]
    order = np.array([lw.order for lw in lws], dtype=np.int64)
    level = np.array([robot_level(lw, "robot") for lw in lws], dtype=np.int64)
    code = np.array(
        [kn.LAW_SMC if lw.sliding else (kn.LAW_CVEL if n == "cont-vel" else kn.LAW_CACC)
         for n, lw in zip(names, lws, strict=True)], dtype=np.int64,
    )  # fmt: skip
    k_smc = np.array([{1: 1.0, 2: G_KA, 3: G_KJ2}[o] for o in order])
    c1 = np.array([G_KA, G_KJ1, G_KA, G_KJ1])
    c2 = np.array([0.0, G_KJ2, 0.0, G_KJ2])
    ones = np.ones(B)
    adaptive = np.array([True, False, False, False])
    gpar = (2e3 * ones, 3e-4 * ones, 0.01 * ones)
    laws = (order, level, code, c1, c2, 0.5 / k_smc, G_KA * ones, G_KJ1 * ones, G_KJ2 * ones,
            k_smc, adaptive, *gpar)  # fmt: skip
    C_m = np.ascontiguousarray(C * 1.0)
    C_m[:, 2, 3] *= 1.02
    desired = np.array([False, True, False, True])
    same = np.array([False, False, True, False])  # scenario 2: the model is the true robot
    Cms = np.stack([C if s else C_m for s in same])
    pst = np.zeros((B, 4, 3))
    pst[:, :npt] = PSTAR[:npt]
    kin_b = (
        np.stack([C] * B), np.stack([T0] * B), np.stack([OFF] * B), np.stack([EMC] * B),
        Cms, np.stack([T0] * B), np.stack([EMC] * B), np.stack([CVE] * B), same,
        np.full(B, kn.FEAT_IBVS), pst, np.full(B, npt, dtype=np.int64), desired,
    )  # fmt: skip
    qe = np.where(same, 0.0, 0.01)
    je = np.array([0.1, 0.0, 0.0, 0.2])
    errs = (0.1 * ones, 0.2 * ones, qe, je)
    maps = (np.array([kn.MAP_PINV, kn.MAP_DLS, kn.MAP_PINV, kn.MAP_SVD]), 1e-3 * ones,
            1e12 * ones, 1e-6 * ones)  # fmt: skip
    rng = np.random.default_rng(15)
    q0 = Q0 + rng.normal(size=(B, 6)) * 0.01
    K0 = np.where([lw.sliding for lw in lws], 0.5, 0.0)[:, None] * np.ones((B, nf))
    state = (q0.copy(), np.zeros((B, 6)), np.zeros((B, 6)), np.zeros((B, 6)), K0.copy(),
             np.zeros((B, 6, 6)), np.zeros(B, dtype=np.int64))  # fmt: skip
    widths = (6, 6, 6, nf, nf, nf, nf, 6, nf, 6)
    out = tuple(np.full((B, steps, w), -7.0) for w in widths)
    Ti_all = desired_camera_pose(SC, np.arange(steps)[:, None] * ts + np.array([0, h, -h]))[1]
    Tinv = (np.ascontiguousarray(Ti_all[None]), np.zeros(B, dtype=np.int64))
    kn.run_chunk(0, B, steps, steps - 1, ts, h, kin_b, Tinv, laws, errs, maps, state, out, 0)
    for b in range(B):
        q, qd, qdd, xc = q0[b].copy(), np.zeros(6), np.zeros(6), np.zeros(6)
        kt, km = kin(npt), kin(npt, Cms[b])
        e, ed, edd, phi, sp, sm, sa, sb = (np.empty(nf) for _ in range(8))
        dsdt, ffa, jd, v, smod = (np.zeros(nf) for _ in range(5))
        u, qp, pose = np.zeros(6), np.empty(6), np.empty(6)
        J, V, K = np.empty((nf, 6)), np.zeros((6, 6)), K0[b].copy()
        for j in range(steps):
            Ti = Ti_all[j]
            ws = w4()
            kn._s_kin(kt, q, Ti[0], e, ws)
            kn._pose_error(ws[3], pose)
            kn._measure_rates(kt, q, qd, qdd, h, Ti[1], Ti[2], c1[b], c2[b], e, ed, edd, phi,
                              sp, sm, qp, w4())  # fmt: skip
            if code[b] != kn.LAW_SMC:
                kn._target_rate(kt, q, h, *Ti, e, dsdt, ffa, sp, sm, w4())
            if code[b] == kn.LAW_CACC:
                kn._target_accel(kt, q, qd, h, *Ti, ffa, sa, sb, qp, w4())
            qm = q + qe[b] * SIGMA
            kn._model_jacobian(
                km, desired[b], CVE, qm, Ti[0], je[b], J, smod, np.empty((7, 4, 4)),
                np.empty((6, 6)), np.zeros((nf, 6)), np.empty((3, 3)), np.empty((6, 6)), w4(),
            )  # fmt: skip
            M, U = np.empty((6, nf)), np.empty((nf, 6))
            kn._jacobian_map(J, maps[0][b], 1e-3, 1e12, 1e-6, M, U, np.empty(6), V, np.empty(6),
                             j % kn.SVD_REFRESH != 0)  # fmt: skip
            if code[b] == kn.LAW_CACC:
                kn._model_jdot_qd(km, qm, qd, h, *Ti, smod, jd, sa, sb, np.empty(nf), qp, w4())
            kn._law(code[b], 0.5 / k_smc[b], G_KA, G_KJ1, G_KJ2, 0.2, M, e, ed, phi, dsdt, ffa,
                    jd, v, u, K, k_smc[b], adaptive[b])  # fmt: skip
            got = (q, qd, qdd, e, ed, edd, phi, u, K, pose)
            for name, rec, val in zip(range(10), out, got, strict=True):
                np.testing.assert_array_equal(rec[b, j], val, err_msg=f"{b} {j} {name}")
            kn._plant(order[b], level[b], ts, 0.1, u, q, qd, qdd, xc)
            if adaptive[b]:
                K_core = adaptive_gain_step(K, phi, ts, *(g[b] for g in gpar))
                kb._adaptive_gain(K, phi, nf, ts, *(g[b] for g in gpar))
                np.testing.assert_allclose(K, K_core, rtol=1e-14, atol=0)
        assert np.isfinite(out[3][b]).all() and np.abs(out[3][b]).max() < 0.05  # still tracking


def test_ibvs_simulation_records_core_errors_and_refuses_mixed_feature_counts():
    """A short IBVS tracking run: e at every recorded q is core's image error, pose_e core's
    pose error (PBVS s), e(0) = 0 after the refinement; 8 and 6 features do not share a
    batch, 3-point IBVS and PBVS do (and equal their runs alone)."""
    from smvs_cli.core.features import pbvs_features
    from smvs_cli.sim.scenario import camera_poses

    cfg = replace_task(SC.cfg, duration_s=0.2, controller="smc-acc")
    res = simulate([cfg])
    sc = res.scenarios[0]
    assert res.e.shape[2] == 8 and res.pose_e.shape[2] == 6 and res.gain.shape[2] == 8
    Fs, _ = desired_camera_pose(sc, res.t_s)
    F_M_C = camera_poses(sc, res.q_rad[0])
    s_pose, X = pbvs_features(F_M_C, Fs)
    np.testing.assert_allclose(res.pose_e[0], s_pose, rtol=0, atol=1e-12)  # m, rad
    e_ref = np.stack([ibvs_error_and_jacobian(x, PSTAR, "current", CVE, np.eye(6))[0] for x in X])
    np.testing.assert_allclose(res.e[0], e_ref, rtol=0, atol=1e-12)
    assert np.abs(res.e[0, 0]).max() < 1e-12
    m = res.metrics[0]
    assert m["features"] == "ibvs" and m["n_features"] == 8
    assert m["e_t_max_m"] == np.abs(res.pose_e[0, :, :3]).max()
    with pytest.raises(InputError, match="number of features"):
        simulate([cfg, replace_task(cfg, features="pbvs")])
    three = replace_task(cfg, ibvs=dataclasses.replace(cfg.ibvs, points=3))
    pbvs = replace_task(cfg, features="pbvs")
    both = simulate([three, pbvs])
    for i, alone in enumerate((simulate([three]), simulate([pbvs]))):
        np.testing.assert_array_equal(both.e[i], alone.e[0])
        np.testing.assert_array_equal(both.pose_e[i], alone.pose_e[0])


def test_chain_flange_of_the_test_pose_sees_the_points_in_front():
    """The fixture: at Q0 the camera is at its desired pose (e = 0) and the points are 0.5 m
    in front of it."""
    Ti = desired_camera_pose(SC, np.array(0.0))[1]
    X = Ti @ chain_flange(C, T0, OFF, Q0) @ EMC
    e, _ = ibvs_error_and_jacobian(X, PSTAR, "current", CVE, np.eye(6))
    assert np.abs(e).max() < 1e-12
    assert (PSTAR[:, 2] > 0.4).all()
