"""The compiled kernel (smvs_cli/sim/kernel.py) held to the reference maths of smvs_cli.core,
primitive by primitive and stage by stage, with independent oracles where core itself could
be wrong: a closed-form Rodrigues rotation for theta-u, central finite differences for
L_thetau, the flange Jacobian, J_s and J-dot qd, a Runge-Kutta integration for the plant.

The njit functions are called directly (numba-compiled functions are callable from Python).
Every tolerance says its unit; matrix tolerances of the maps follow first-order perturbation
theory (a backward-stable SVD is exact for J + dJ with |dJ| ~ eps |J|).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smvs_cli.config import load_robot
from smvs_cli.core.control import (
    LAWS,
    RANK_RTOL,
    Gains,
    adaptive_gain_step,
    continuous_command,
    det_from_svd,
    jacobian_map,
    robot_level,
    smc_command,
    smc_command_gains,
)
from smvs_cli.core.features import feature_jacobian, interaction_matrix, pbvs_features
from smvs_cli.core.robot import RobotModel, chain_flange, chain_frames, flange_jacobian
from smvs_cli.core.spatial import (
    compact_to_matrix,
    inv_se3,
    l_thetau,
    thetau_from_rotation,
    twist_transform,
)
from smvs_cli.core.uncertainty import SIGMA, executed, perturb_jacobian, perturb_rate
from smvs_cli.sim import kernel as kn
from smvs_cli.sim import kernel_beyond as kb

EPS = float(np.finfo(float).eps)
MAPS = {
    "pinv": kn.MAP_PINV,
    "transpose": kn.MAP_TRANSPOSE,
    "dls": kn.MAP_DLS,
    "adjsat": kn.MAP_ADJSAT,
    "svd": kn.MAP_SVD,
}
FD_H_S = 5e-4  # the simulator's central-difference step (s), simulator.FD_STEP_S
SETTINGS = settings(max_examples=60, deadline=None, derandomize=True)
FEW = settings(max_examples=25, deadline=None, derandomize=True)

ROBOT = RobotModel.from_config(load_robot())
C = np.ascontiguousarray(ROBOT.link_constants)
T0 = np.ascontiguousarray(ROBOT.T_F_0)
OFF = np.ascontiguousarray(ROBOT.offset_rad)
NO_POINTS = np.zeros((0, 3))  # PBVS: no IBVS points


def kin_of(robot_C, eMc, feat=None, points=NO_POINTS):
    """The kernel's kin tuple of one robot and its features (PBVS unless ``feat``)."""
    f = kn.FEAT_PBVS if feat is None else feat
    return (robot_C, T0, OFF, eMc, f, points, np.empty((len(points), 3)))


KIN_T = kin_of(C, np.eye(4))  # true robot, camera at the flange (conventions §5)
CMC = compact_to_matrix([0.004, -0.003, 0.002, 0.02, -0.015, 0.01])  # a camera offset (mde, mre)


def w4():
    return (np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4)))


# ----------------------------------------------------------------------------- strategies

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
axis_st = st.tuples(finite, finite, finite).filter(lambda v: sum(x * x for x in v) > 1e-2)
angle_st = st.one_of(
    st.floats(1e-9, 1e-4),  # near 0
    st.floats(1e-4, math.pi - 1e-6),
    st.floats(math.pi - 1e-6, math.pi),  # near pi
)
q_st = st.lists(st.floats(-math.pi, math.pi), min_size=6, max_size=6).map(np.array)
vec6_st = st.lists(st.floats(-2.0, 2.0), min_size=6, max_size=6).map(np.array)
seed_st = st.integers(0, 2**32 - 1)


def rodrigues(u, theta):
    """R = I + sin(theta) [u]x + (1 - cos(theta)) [u]x^2 for a unit axis u (closed form)."""
    x, y, z = u
    c, s, v = math.cos(theta), math.sin(theta), 1.0 - math.cos(theta)
    return np.array(
        [
            [c + x * x * v, x * y * v - z * s, x * z * v + y * s],
            [y * x * v + z * s, c + y * y * v, y * z * v - x * s],
            [z * x * v - y * s, z * y * v + x * s, c + z * z * v],
        ]
    )


def unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def orthogonal(rng):
    Q, R = np.linalg.qr(rng.normal(size=(6, 6)))
    return Q * np.sign(np.diag(R))


def jacobian_with(seed, S):
    """J = U diag(S) V^T with random orthogonal U, V: the singular values are known."""
    rng = np.random.default_rng(seed)
    return np.ascontiguousarray(orthogonal(rng) @ np.diag(S) @ orthogonal(rng).T)


def kernel_map(J, name, lam=1e-3, eps=1e12, tol=1e-6, V=None, warm=False):
    """The kernel's map of J; ``V`` (given: updated in place) holds the SVD's V, the start
    of the SVD when ``warm``."""
    M, U = np.empty((6, 6)), np.empty((6, 6))
    S, w = np.empty(6), np.empty(6)
    V = np.empty((6, 6)) if V is None else V
    kn._jacobian_map(J, MAPS[name], lam, eps, tol, M, U, S, V, w, warm)
    return M


# singular-value patterns (kind, S / scale), scaled by a drawn scale
sv_st = st.one_of(
    st.lists(st.floats(1e-3, 1.0), min_size=6, max_size=6).map(lambda s: ("random", s)),
    st.floats(1e-9, 1e-6).map(lambda r: ("near-singular", [1.0, 0.7, 0.5, 0.3, 0.2, r])),
    st.lists(st.floats(1e-2, 1.0), min_size=5, max_size=5).map(lambda s: ("rank 5", [*s, 0.0])),
    st.lists(st.floats(1e-2, 1.0), min_size=4, max_size=4).map(
        lambda s: ("rank 4", [*s, 0.0, 0.0])
    ),
)
scale_st = st.sampled_from([1e-2, 1.0, 3.0, 30.0])


# ----------------------------------------------------------------------------- theta-u


@SETTINGS
@given(axis=axis_st, theta=angle_st)
def test_thetau_equals_core_and_the_rodrigues_angle_axis(axis, theta):
    u = unit(axis)
    R = rodrigues(u, theta)
    out = np.empty(3)
    kn._thetau(R, out)
    np.testing.assert_allclose(out, thetau_from_rotation(R), rtol=0, atol=4 * EPS)  # rad
    # oracle: the angle-axis R was built from; at theta = pi (to rounding) u and -u are one R
    err = np.abs(out - theta * u).max()
    if math.pi - theta < 1e-12:
        err = min(err, np.abs(out + theta * u).max())
    assert err <= 2e-15  # rad: R's rounding (~eps per entry) moves theta-u by ~eps


@SETTINGS
@given(axis=axis_st, theta=angle_st)
def test_l_thetau_equals_core(axis, theta):
    tu = theta * unit(axis)
    L = np.empty((3, 3))
    kn._l_thetau(tu, L)
    np.testing.assert_allclose(L, l_thetau(tu), rtol=0, atol=8 * EPS)  # dimensionless


@SETTINGS
@given(
    axis=axis_st,
    theta=st.one_of(st.floats(1e-9, 1e-4), st.floats(1e-4, math.pi - 1e-2)),
    w=st.tuples(finite, finite, finite),
)
def test_l_thetau_maps_the_moving_frame_rate_to_the_thetau_rate(axis, theta, w):
    """Oracle: d(theta u)/dt of R(t) = R0 exp([w t]x) (w in the moving frame, conventions §3)
    by central differences (step 1e-6 s) of the kernel's own theta-u."""
    u = unit(axis)
    R0 = rodrigues(u, theta)
    w = np.asarray(w)
    nw = np.linalg.norm(w)
    dt = 1e-6
    tp, tm = np.empty(3), np.empty(3)
    if nw == 0.0:
        Rp = Rm = R0
    else:
        Rp = R0 @ rodrigues(w / nw, nw * dt)
        Rm = R0 @ rodrigues(w / nw, -nw * dt)
    kn._thetau(np.ascontiguousarray(Rp), tp)
    kn._thetau(np.ascontiguousarray(Rm), tm)
    L = np.empty((3, 3))
    kn._l_thetau(theta * u, L)
    # truncation ~ dt^2 |d3/dt3| and rounding ~ eps / dt: 1e-8 rad/s per rad/s of |w|
    np.testing.assert_allclose(L @ w, (tp - tm) / (2 * dt), rtol=0, atol=1e-8 * max(nw, 1.0))


# ----------------------------------------------------------------------------- kinematics


@SETTINGS
@given(q=q_st)
def test_frames_flange_and_features_equal_core(q):
    frames, A = np.empty((7, 4, 4)), np.empty((4, 4))
    kn._frames(C, T0, OFF, q, frames, A)
    np.testing.assert_allclose(frames, chain_frames(C, T0, OFF, q), rtol=0, atol=1e-14)  # m
    T, tmp = np.empty((4, 4)), np.empty((4, 4))
    kn._flange(C, T0, OFF, q, T, A, tmp)
    np.testing.assert_allclose(T, chain_flange(C, T0, OFF, q), rtol=0, atol=1e-14)  # m
    # the loop takes e from the frames when the model is the true robot: the same products
    np.testing.assert_array_equal(T, frames[6])
    Tstar = compact_to_matrix([0.6, 0.05, 0.5, 3.0, 0.1, 1.5])
    s, X = np.empty(6), np.empty((4, 4))
    kn._features(T, CMC, inv_se3(Tstar), s, X, tmp)
    s_ref, X_ref = pbvs_features(chain_flange(C, T0, OFF, q) @ CMC, Tstar)
    np.testing.assert_allclose(s, s_ref, rtol=0, atol=1e-13)  # m and rad
    np.testing.assert_allclose(X, X_ref, rtol=0, atol=1e-13)  # m


@SETTINGS
@given(q=q_st)
def test_flange_jacobian_equals_core_and_finite_differences(q):
    frames, A = np.empty((7, 4, 4)), np.empty((4, 4))
    kn._frames(C, T0, OFF, q, frames, A)
    J = np.empty((6, 6))
    kn._flange_jacobian(frames, J)
    np.testing.assert_allclose(J, flange_jacobian(frames), rtol=0, atol=1e-14)  # m/rad, 1
    # oracle: the flange twist in the flange frame per unit joint rate, central differences
    d = 1e-6  # rad
    R = frames[6, :3, :3]
    fd = np.empty((6, 6))
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = d
        Tp, Tm = chain_flange(C, T0, OFF, q + dq), chain_flange(C, T0, OFF, q - dq)
        fd[:3, i] = R.T @ (Tp[:3, 3] - Tm[:3, 3]) / (2 * d)
        Wx = R.T @ (Tp[:3, :3] - Tm[:3, :3]) / (2 * d)
        fd[3:, i] = [Wx[2, 1], Wx[0, 2], Wx[1, 0]]
    np.testing.assert_allclose(J, fd, rtol=0, atol=1e-8)  # m/rad and rad/rad


# ----------------------------------------------------------------------------- SVD and maps


@SETTINGS
@given(seed=seed_st, pattern=sv_st, scale=scale_st, warm=st.sampled_from([None, 1e-3, 1.0]))
def test_svd6_is_an_svd(seed, pattern, scale, warm):
    """Cold, and warm-started from the V of a J perturbed by ``warm`` (relative: a step's
    change, or a V unrelated to J's): an SVD to rounding either way."""
    _, ratios = pattern
    S_true = scale * np.asarray(ratios)
    J = jacobian_with(seed, S_true)
    U, S, V = np.empty((6, 6)), np.empty(6), np.empty((6, 6))
    if warm is not None:
        rng = np.random.default_rng(seed + 1)
        J0 = np.ascontiguousarray(J + warm * scale * rng.normal(size=(6, 6)))
        kn._svd6(J0, U, S, V, False)
    kn._svd6(J, U, S, V, warm is not None)
    smax = S_true.max()
    tol = 64 * EPS * smax  # backward error of a Jacobi SVD, in the units of J
    np.testing.assert_allclose(U @ np.diag(S) @ V.T, J, rtol=0, atol=tol)
    np.testing.assert_allclose(V.T @ V, np.eye(6), rtol=0, atol=64 * EPS)
    np.testing.assert_allclose(np.sort(S), np.sort(np.linalg.svd(J, compute_uv=False)), atol=tol)
    np.testing.assert_allclose(np.sort(S), np.sort(S_true), rtol=0, atol=tol)
    big = np.greater(S, 1e-8 * smax)  # U's columns are orthonormal where S is not rounding noise
    np.testing.assert_allclose(U[:, big].T @ U[:, big], np.eye(big.sum()), rtol=0, atol=1e-7)


def map_bound(name, S, lam, M_ref):
    """First-order bound on |M_kernel - M_core| (max-entry norm) for J known to |dJ| ~ eps |J|:
    the condition number of the map over the singular values it keeps, times |M|."""
    s = np.sort(np.asarray(S))[::-1]
    if name == "dls":
        cond = (s[0] ** 2 + lam**2) / (s[-1] ** 2 + lam**2)
    else:  # over the nonzero singular values (the truncated ones are 0 in S)
        kept = s[s > 0.0]
        cond = kept[0] / kept[-1]
    return 200 * EPS * cond * max(np.abs(M_ref).max(), 1e-300)


@SETTINGS
@given(
    seed=seed_st,
    pattern=sv_st,
    scale=scale_st,
    name=st.sampled_from(sorted(MAPS)),
    lam=st.sampled_from([1e-3, 1e-2, 0.1]),
    eps=st.sampled_from([1e12, 1e3, 1.0]),
)
def test_every_map_equals_core_at_random_singular_and_rank_deficient_J(
    seed, pattern, scale, name, lam, eps
):
    kind, ratios = pattern
    S = scale * np.asarray(ratios)
    J = jacobian_with(seed, S)
    # the svd map's tolerance away from every singular value (a cut at rounding level is
    # not a property of either implementation)
    tol = 3e-5
    M = kernel_map(J, name, lam, eps, tol)
    M_ref = jacobian_map(J, name, dls_lambda=lam, adjsat_epsilon=eps, svd_tol=tol)
    if name == "transpose":
        np.testing.assert_array_equal(M, J.T)
        return
    if name == "adjsat" and kind.startswith("rank"):
        # (49) at rank <= 5: J^T adj(J J^T) = 0 exactly, in both (core.control.jacobian_map)
        np.testing.assert_array_equal(M, np.zeros((6, 6)))
        np.testing.assert_array_equal(M_ref, np.zeros((6, 6)))
        return
    if name == "svd":
        S = np.where(np.greater(S, tol * S.max()), S, 0.0)
    np.testing.assert_allclose(M, M_ref, rtol=0, atol=map_bound(name, S, lam, M_ref))


@FEW
@given(seed=seed_st, scale=scale_st, eps=st.sampled_from([1e12, 1e3, 1.0]))
def test_adjsat_of_a_regular_J_is_its_saturated_inverse(seed, scale, eps):
    """Oracle: (49) = J^-1 where det(J J^T) >= 1 / eps, eps det(J J^T) J^-1 below, with
    numpy's LU inverse and determinant (another algorithm than the SVD both maps use)."""
    S = scale * np.array([1.0, 0.8, 0.6, 0.5, 0.3, 0.2])
    J = jacobian_with(seed, S)
    d = np.linalg.det(J) ** 2
    expected = np.linalg.inv(J) * min(1.0, eps * d)
    for M in (kernel_map(J, "adjsat", eps=eps), jacobian_map(J, "adjsat", adjsat_epsilon=eps)):
        np.testing.assert_allclose(M, expected, rtol=0, atol=1e4 * EPS * np.abs(expected).max())


def test_adjsat_at_rank_5_is_exactly_zero_not_a_noise_determinant():
    """At 200 rank-5 J, det(J J^T) by LU is rounding noise of either sign; (49) is 0."""
    rng = np.random.default_rng(49)
    S = np.array([2.6, 2.0, 1.5, 1.0, 0.5, 0.0])
    lu_signs = set()
    for _ in range(200):
        J = np.ascontiguousarray(orthogonal(rng) @ np.diag(S) @ orthogonal(rng).T)
        lu_signs.add(float(np.sign(np.linalg.det(J @ J.T))))
        U, sv, Vt = np.linalg.svd(J)
        assert det_from_svd(U, sv, Vt) == 0.0
        np.testing.assert_array_equal(jacobian_map(J, "adjsat"), np.zeros((6, 6)))
        np.testing.assert_array_equal(kernel_map(J, "adjsat"), np.zeros((6, 6)))
    assert lu_signs >= {-1.0, 1.0}  # the noise the SVD determinant removes is really there
    # batched, as the numpy reference calls it: rank-5 and regular J side by side
    J5 = np.ascontiguousarray(orthogonal(rng) @ np.diag(S) @ orthogonal(rng).T)
    J6 = jacobian_with(1, [1.0, 0.9, 0.8, 0.7, 0.6, 0.5])
    Mb = jacobian_map(np.stack([J5, J6]), "adjsat")
    np.testing.assert_array_equal(Mb[0], np.zeros((6, 6)))
    np.testing.assert_allclose(Mb[1], np.linalg.inv(J6), rtol=0, atol=1e-13)  # unsaturated


@FEW
@given(seed=seed_st, scale=scale_st, flip=st.booleans())
def test_det_from_svd_is_the_signed_determinant(seed, scale, flip):
    J = jacobian_with(seed, scale * np.array([1.0, 0.9, 0.7, 0.5, 0.4, 0.3]))
    if flip:
        J = np.ascontiguousarray(J[[1, 0, 2, 3, 4, 5]])
    U, sv, Vt = np.linalg.svd(J)
    d = np.linalg.det(J)
    assert det_from_svd(U, sv, Vt) == pytest.approx(d, rel=1e-12)  # same sign, same size


@FEW
@given(q=q_st, name=st.sampled_from(["pinv", "transpose", "dls", "svd"]))
def test_maps_at_a_wrist_singularity_equal_core(q, name):
    """q5 = 0: axes 4 and 6 align and eJe has rank 5 (to rounding)."""
    q = q.copy()
    q[4] = 0.0
    frames = chain_frames(C, T0, OFF, q)
    J = np.ascontiguousarray(flange_jacobian(frames))
    S = np.linalg.svd(J, compute_uv=False)
    assert S.min() <= 1e-14 * S.max()
    S = np.where(np.greater(S, RANK_RTOL * S.max()), S, 0.0)  # what pinv truncates
    M = kernel_map(J, name)
    M_ref = jacobian_map(J, name)
    np.testing.assert_allclose(M, M_ref, rtol=0, atol=map_bound(name, S, 1e-3, M_ref))


# ----------------------------------------------------------------------------- stages


def target_poses(seed):
    """Inverse desired camera poses at t, t + h, t - h (3, 4, 4): a moving target, and the
    poses in F themselves."""
    rng = np.random.default_rng(seed)
    p0 = np.array([0.6, 0.0, 0.5, math.pi, 0.0, math.pi / 2]) + rng.uniform(-0.1, 0.1, 6)
    rate = rng.uniform(-0.3, 0.3, 6)  # m/s and rad/s of the compact coordinates
    acc = rng.uniform(-0.5, 0.5, 6)
    poses = [compact_to_matrix(p0 + rate * t + 0.5 * acc * t * t) for t in (0.0, FD_H_S, -FD_H_S)]
    return np.ascontiguousarray(np.stack([inv_se3(T) for T in poses])), poses


def core_s(q, Tinv, robot_C=C, eMc=np.eye(4)):
    X = Tinv @ chain_flange(robot_C, T0, OFF, q) @ eMc
    return np.concatenate([X[:3, 3], thetau_from_rotation(X[:3, :3])])


def core_js(q, Tinv, robot_C=C, eMc=np.eye(4)):
    """J_s = L_s cVe eJe (3) from core, camera pose F_M_E eMc."""
    frames = chain_frames(robot_C, T0, OFF, q)
    X = Tinv @ frames[6] @ eMc
    s = np.concatenate([X[:3, 3], thetau_from_rotation(X[:3, :3])])
    return feature_jacobian(
        interaction_matrix(s, X), twist_transform(inv_se3(eMc)), flange_jacobian(frames)
    )


@FEW
@given(
    q=q_st,
    qd=vec6_st,
    qdd=vec6_st,
    seed=seed_st,
    c=st.sampled_from([(0.0, 0.0), (0.4, 0.0), (1.9, 0.4)]),
)
def test_measure_stage_equals_core_and_the_analytic_rate(q, qd, qdd, seed, c):
    Ti, _ = target_poses(seed)
    h = FD_H_S
    e, ed, edd, phi, sp, sm, qp = (np.empty(6) for _ in range(7))
    kn._measure(KIN_T, q, qd, qdd, h, *Ti, c[0], c[1], e, ed, edd, phi, sp, sm, qp, w4())
    s0 = core_s(q, Ti[0])
    s_p = core_s(q + qd * h + 0.5 * qdd * h * h, Ti[1])
    s_m = core_s(q - qd * h + 0.5 * qdd * h * h, Ti[2])
    np.testing.assert_allclose(e, s0, rtol=0, atol=1e-13)  # m, rad
    # central differences of core's s along the state polynomial (the simulator's definition):
    # rounding of s (1e-14) over 2h and h^2
    np.testing.assert_allclose(ed, (s_p - s_m) / (2 * h), rtol=0, atol=1e-10)  # per s
    np.testing.assert_allclose(edd, (s_p - 2 * s0 + s_m) / h**2, rtol=0, atol=4e-7)  # per s^2
    np.testing.assert_allclose(phi, e + c[0] * ed + c[1] * edd, rtol=0, atol=1e-12)
    # oracle: ed = J_s qd + ds/dt, the target's rate from frozen-q differences over +-1e-6 s
    # of the same motion model; O(h^2) truncation of the h = 0.5 ms step
    rng = np.random.default_rng(seed)
    p0, rate = rng.uniform(-0.1, 0.1, 6), rng.uniform(-0.3, 0.3, 6)
    p0 = p0 + np.array([0.6, 0.0, 0.5, math.pi, 0.0, math.pi / 2])
    dt = 1e-6
    sp_t = core_s(q, inv_se3(compact_to_matrix(p0 + rate * dt)))
    sm_t = core_s(q, inv_se3(compact_to_matrix(p0 - rate * dt)))
    ed_true = core_js(q, Ti[0]) @ qd + (sp_t - sm_t) / (2 * dt)
    if np.linalg.norm(e[3:]) < math.pi - 1e-2:  # theta-u is continuous (away from pi)
        np.testing.assert_allclose(ed, ed_true, rtol=0, atol=2e-5)  # per s, |qd| <= 2 rad/s


@FEW
@given(q=q_st, qd=vec6_st, seed=seed_st)
def test_target_motion_stages_equal_core(q, qd, seed):
    Ti, _ = target_poses(seed)
    h = FD_H_S
    e = core_s(q, Ti[0])
    dsdt, ffa, sa, sb, qp = (np.empty(6) for _ in range(5))
    kn._target_rate(KIN_T, q, h, *Ti, e, dsdt, ffa, sa, sb, w4())
    c_p, c_m = core_s(q, Ti[1]), core_s(q, Ti[2])
    np.testing.assert_allclose(dsdt, (c_p - c_m) / (2 * h), rtol=0, atol=1e-10)  # per s
    np.testing.assert_allclose(ffa, c_p - 2 * e + c_m, rtol=0, atol=1e-13)  # m, rad
    kn._target_accel(KIN_T, q, qd, h, *Ti, ffa, sa, sb, qp, w4())
    a2 = core_s(q + qd * h, Ti[1]) - 2 * e + core_s(q - qd * h, Ti[2])
    b2 = core_s(q + qd * h, Ti[0]) - 2 * e + core_s(q - qd * h, Ti[0])
    expected = 0.5 * (a2 - b2 + (c_p - 2 * e + c_m)) / h**2  # conventions §4, d(ed)/dt
    np.testing.assert_allclose(ffa, expected, rtol=0, atol=4e-7)  # per s^2


@FEW
@given(q=q_st, seed=seed_st, je=st.sampled_from([0.0, 0.3]))
def test_model_jacobian_stage_equals_core_and_finite_differences_of_s(q, seed, je):
    Ti, _ = target_poses(seed)
    C_m = np.ascontiguousarray(C * 1.0)
    C_m[:, 2, 3] *= 1.05  # a DH error (63) on d
    kin_m = kin_of(C_m, CMC)
    cVe = np.ascontiguousarray(twist_transform(inv_se3(CMC)))
    J, smod = np.empty((6, 6)), np.empty(6)
    Ls = np.zeros((6, 6))
    kn._model_jacobian(
        kin_m, False, cVe, q, Ti[0], je, J, smod, np.empty((7, 4, 4)), np.empty((6, 6)), Ls,
        np.empty((3, 3)), np.empty((6, 6)), w4(),
    )  # fmt: skip
    J_ref = core_js(q, Ti[0], C_m, CMC)
    np.testing.assert_allclose(smod, core_s(q, Ti[0], C_m, CMC), rtol=0, atol=1e-13)
    if je != 0.0:
        J_ref = perturb_jacobian(J_ref, je)
    np.testing.assert_allclose(J, J_ref, rtol=0, atol=1e-13)  # per rad
    if je == 0.0:
        # oracle: ds/dq by central differences (1e-6 rad) of core's s
        d = 1e-6
        fd = np.stack(
            [
                (core_s(q + d * ei, Ti[0], C_m, CMC) - core_s(q - d * ei, Ti[0], C_m, CMC))
                / (2 * d)
                for ei in np.eye(6)
            ],
            axis=1,
        )
        if np.linalg.norm(smod[3:]) < math.pi - 1e-3:  # theta-u is continuous (away from pi)
            np.testing.assert_allclose(J, fd, rtol=0, atol=1e-7)  # m/rad, rad/rad


@FEW
@given(q=q_st, qd=vec6_st, seed=seed_st)
def test_model_jdot_qd_stage_equals_core_and_the_jacobian_rate(q, qd, seed):
    Ti, _ = target_poses(seed)
    h = FD_H_S
    smod = core_s(q, Ti[0])
    jd, sa, sb, sc, qp = (np.empty(6) for _ in range(5))
    kn._model_jdot_qd(KIN_T, q, qd, h, *Ti, smod, jd, sa, sb, sc, qp, w4())
    A = core_s(q + qd * h, Ti[1]) + core_s(q - qd * h, Ti[2])
    B = core_s(q + qd * h, Ti[0]) + core_s(q - qd * h, Ti[0])
    Cc = core_s(q, Ti[1]) + core_s(q, Ti[2])
    np.testing.assert_allclose(jd, 0.5 * (A + B - Cc - 2 * smod) / h**2, rtol=0, atol=4e-7)
    if np.linalg.norm(smod[3:]) < math.pi - 1e-2:  # theta-u is continuous (away from pi)
        # oracle: d/dt of J_s(q(t), t) along qd, central differences of core's J_s, times qd
        jrate = (core_js(q + qd * h, Ti[1]) - core_js(q - qd * h, Ti[2])) / (2 * h)
        # per s^2: O(h^2) truncation of both, h^2 = 2.5e-7 s^2 times third derivatives ~ 10
        np.testing.assert_allclose(jd, jrate @ qd, rtol=0, atol=1e-4)


def law_code(name):
    if LAWS[name].sliding:
        return kn.LAW_SMC
    return kn.LAW_CVEL if name == "cont-vel" else kn.LAW_CACC


G = Gains(ka=0.4, kj1=3 * math.sqrt(0.4), kj2=0.4)


@SETTINGS
@given(
    law=st.sampled_from(sorted(LAWS)),
    seed=seed_st,
    te=st.sampled_from([0.0, 0.2, -0.4]),
    zeros=st.lists(st.booleans(), min_size=6, max_size=6),
    adaptive=st.booleans(),
)
def test_law_stage_equals_core_for_every_law(law, seed, te, zeros, adaptive):
    """Every law; the SMC laws with the fixed u+ and with a gain per component (adaptive:
    core.control.smc_command_gains; a continuous law ignores the flag)."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(6, 6))
    e, ed, phi, dsdt, ffa, jd = rng.normal(size=(6, 6)) * 0.1
    phi = np.where(zeros, 0.0, phi)  # sign(0) = 0
    lw = LAWS[law]
    u_plus = 0.5
    k = {1: 1.0, 2: G.ka, 3: G.kj2}[lw.order]
    code = law_code(law)
    v, u = np.empty(6), np.empty(6)
    K = rng.uniform(0.01, 3.0, 6)  # a gain per component (its unit: phi's per s^order)
    kn._law(
        code, u_plus / k, G.ka, G.kj1, G.kj2, te, M, e, ed, phi, dsdt, ffa, jd, v, u, K, k,
        adaptive,
    )  # fmt: skip
    if lw.sliding and adaptive:
        expected = smc_command_gains(M, phi, K, k)
        v_ref = np.sign(phi) * K / k
        # oracle: the command is the sum over components of -M[:, i] sign(phi_i) K_i / k
        by_column = -sum(M[:, i] * np.sign(phi[i]) * K[i] / k for i in range(6))
        np.testing.assert_allclose(u, by_column, rtol=0, atol=32 * EPS * np.abs(by_column).max())
    elif lw.sliding:
        expected = smc_command(M, phi, u_plus, k)
        v_ref = np.sign(phi) * u_plus / k
    elif law == "cont-vel":
        v_ref = e / G.ka + perturb_rate(dsdt, te)
        expected = continuous_command(law, M, e, ed, G, perturb_rate(dsdt, te))
    else:
        v_ref = e / G.kj2 + G.kj1 / G.kj2 * ed + jd + perturb_rate(ffa, te)
        expected = continuous_command(law, M, e, ed, G, perturb_rate(ffa, te), jd)
    # rounding of six-term sums of |M| |v| (rad/s, rad/s^2 or rad/s^3)
    atol = 32 * EPS * (np.abs(M) @ np.abs(v_ref)).max()
    np.testing.assert_allclose(u, expected, rtol=0, atol=atol)


def rk4_plant(order, level, ts, ce, u, q, qd, qdd, xc, substeps=8):
    """Oracle for the plant: RK4 of the held command (exact for these polynomial motions).

    level == order: the robot executes executed(u) as its order's derivative of q.
    level < order: the command integrates to xc (commanded velocity or acceleration); the robot
    executes executed(xc), taken linear over the step (Sec 3.3). qdd of a velocity-level
    robot is the step's mean acceleration, of an acceleration-level one the acceleration at
    the end of the step."""
    x = executed(u, ce)
    v0, v1 = executed(xc, ce), executed(xc + ts * u, ce)

    def f(tau, y):
        _, qd_, qdd_ = y
        if level < order:
            sig = v0 + (v1 - v0) * tau / ts
            return (sig, 0 * qd_, 0 * qdd_) if level == 1 else (qd_, sig, 0 * qdd_)
        if order == 1:
            return (x, 0 * qd_, 0 * qdd_)
        if order == 2:
            return (qd_, x, 0 * qdd_)
        return (qd_, qdd_, x)

    y = (q.copy(), qd.copy(), qdd.copy())
    dt = ts / substeps
    for k in range(substeps):
        t = k * dt
        k1 = f(t, y)
        k2 = f(t + dt / 2, tuple(a + dt / 2 * b for a, b in zip(y, k1, strict=True)))
        k3 = f(t + dt / 2, tuple(a + dt / 2 * b for a, b in zip(y, k2, strict=True)))
        k4 = f(t + dt, tuple(a + dt * b for a, b in zip(y, k3, strict=True)))
        y = tuple(
            a + dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
            for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4, strict=True)
        )
    q1, qd1, qdd1 = y
    if level < order:
        xc1 = xc + ts * u
        if level == 1:
            return q1, v1, (v1 - v0) / ts, xc1
        return q1, qd1, v1, xc1
    if order == 1:
        return q1, x, (x - qd) / ts, xc
    if order == 2:  # qdd is the acceleration held over the step
        return q1, qd1, x, xc
    return q1, qd1, qdd1, xc


@SETTINGS
@given(
    law=st.sampled_from(sorted(LAWS)),
    ce_level=st.sampled_from(["robot", "command"]),
    ce=st.sampled_from([0.0, 0.2, -0.3]),
    u=vec6_st,
    q=q_st,
    qd=vec6_st,
    qdd=vec6_st,
    xc=vec6_st,
)
def test_plant_stage_equals_an_rk4_integration_for_every_law_and_ce_level(
    law, ce_level, ce, u, q, qd, qdd, xc
):
    lw = LAWS[law]
    o, lv = lw.order, robot_level(lw, ce_level)
    ts = 1e-3
    expected = rk4_plant(o, lv, ts, ce, u, q, qd, qdd, xc)
    state = [a.copy() for a in (q, qd, qdd, xc)]
    kn._plant(o, lv, ts, ce, u, *state)
    for name, got, exp in zip(("q", "qd", "qdd", "xc"), state, expected, strict=True):
        # rad, rad/s, rad/s^2; qdd = (qd1 - qd0) / ts loses 1e-3 of qd's rounding
        np.testing.assert_allclose(got, exp, rtol=0, atol=1e-11, err_msg=name)


@pytest.mark.parametrize("ce_level", ["robot", "command"])
def test_the_stages_make_the_step_loop(ce_level):  # noqa: PLR0915 (one batch set up, then its replay)
    """run_chunk over 200 steps of every law (one map each) equals the stages called from
    Python, bit for bit: the loop adds nothing but the order of the calls."""
    rng = np.random.default_rng(7)
    steps, ts, h = 200, 1e-3, FD_H_S
    Ti1, _ = target_poses(3)
    B = 5
    Tinv = np.ascontiguousarray(np.broadcast_to(Ti1, (B, steps, 3, 4, 4)))
    laws_list = sorted(LAWS)
    order = np.array([LAWS[n].order for n in laws_list], dtype=np.int64)
    level = np.array([robot_level(LAWS[n], ce_level) for n in laws_list], dtype=np.int64)
    code = np.array([law_code(n) for n in laws_list], dtype=np.int64)
    ones = np.ones(B)
    # the last scenario's model is the true robot (camera at the flange) and its qe 0: the
    # kernel shares the kinematics at q between measurement and model, the stages below do
    # not, and the two must agree bit for bit
    eMc_m = np.stack([CMC] * (B - 1) + [np.eye(4)])
    same = np.array([False] * (B - 1) + [True])
    kin = (
        np.stack([C] * B), np.stack([T0] * B), np.stack([OFF] * B), np.stack([np.eye(4)] * B),
        np.stack([C] * B), np.stack([T0] * B), eMc_m,
        np.stack([twist_transform(inv_se3(M)) for M in eMc_m]), same,
        np.full(B, kn.FEAT_PBVS), np.zeros((B, 4, 3)), np.zeros(B, dtype=np.int64),
        np.zeros(B, dtype=np.bool_),
    )  # fmt: skip
    k_smc = np.array([{1: 1.0, 2: 0.4, 3: 0.4}[o] for o in order])
    # the adaptive gain on every SMC law but the last one (smc-vel: fixed u+, so both kinds
    # run in one batch); its kbar, epsilon, mu such that K both grows and shrinks in 200 steps
    adaptive = np.array([LAWS[n].sliding and n != "smc-vel" for n in laws_list])
    gpar = (2e3 * ones, 3e-4 * ones, 0.01 * ones)
    laws = (order, level, code, 0.4 * ones, 0.0 * ones, 0.5 / k_smc, 0.4 * ones, 1.9 * ones,
            0.4 * ones, k_smc, adaptive, *gpar)  # fmt: skip
    qe = np.where(same, 0.0, 0.05)
    errs = (0.2 * ones, 0.2 * ones, qe, 0.1 * ones)
    maps = (np.array([0, 1, 2, 3, 4], dtype=np.int64), 1e-3 * ones, 1e12 * ones, 1e-6 * ones)
    q0 = (
        np.stack([np.array([0.0, 0.17, -1.22, 0.0, -0.52, -1.57])] * B)
        + rng.normal(size=(B, 6)) * 0.01
    )
    # the SVD's warm start: scenario 0 from a cold start at step 0; the others carry the V of
    # an earlier SVD (a rotation) and their age, so that their cold start comes at step 50
    V0 = np.zeros((B, 6, 6))
    for b in range(1, B):
        kn._svd6(
            jacobian_with(b, np.linspace(1.0, 0.2, 6)), np.empty((6, 6)), np.empty(6), V0[b], False
        )
    svd_age = np.array([0, *[kn.SVD_REFRESH - 50] * (B - 1)], dtype=np.int64)
    K0 = np.where([LAWS[n].sliding for n in laws_list], 0.5, 0.0)[:, None] * np.ones((B, 6))
    state = (
        q0.copy(), np.zeros((B, 6)), np.zeros((B, 6)), np.zeros((B, 6)), K0.copy(), V0.copy(),
        svd_age.copy(),
    )  # fmt: skip
    j0 = 3  # recorded from row 3 on: rows 0..2 stay as they were
    out = tuple(np.full((B, j0 + steps, 6), -7.0) for _ in range(10))
    targets = (Tinv[:1].copy(), np.zeros(B, dtype=np.int64))  # one target for all
    kn.run_chunk(0, B, steps, steps - 1, ts, h, kin, targets, laws, errs, maps, state, out, j0)
    for rec in out:
        np.testing.assert_array_equal(rec[:, :j0], -7.0)
    for b in range(B):
        q, qd, qdd, xc = q0[b].copy(), np.zeros(6), np.zeros(6), np.zeros(6)
        kt = kin_of(kin[0][b], kin[3][b])
        km = kin_of(kin[4][b], kin[6][b])
        e, ed, edd, phi, sp, sm, qp, sa, sb = (np.empty(6) for _ in range(9))
        dsdt, ffa, jd, v, u, smod = (np.zeros(6) for _ in range(6))
        J, M, V = np.empty((6, 6)), np.empty((6, 6)), V0[b].copy()
        K = K0[b].copy()
        for j in range(steps):
            Ti = Tinv[b, j]
            kn._measure(kt, q, qd, qdd, h, *Ti, 0.4, 0.0, e, ed, edd, phi, sp, sm, qp, w4())
            if code[b] != kn.LAW_SMC:
                kn._target_rate(kt, q, h, *Ti, e, dsdt, ffa, sp, sm, w4())
            if code[b] == kn.LAW_CACC:
                kn._target_accel(kt, q, qd, h, *Ti, ffa, sa, sb, qp, w4())
            qm = q + qe[b] * SIGMA
            kn._model_jacobian(
                km, False, kin[7][b], qm, Ti[0], 0.1, J, smod, np.empty((7, 4, 4)),
                np.empty((6, 6)), np.zeros((6, 6)), np.empty((3, 3)), np.empty((6, 6)), w4(),
            )  # fmt: skip
            warm = (svd_age[b] + j) % kn.SVD_REFRESH != 0
            M = kernel_map(J, sorted(MAPS, key=MAPS.get)[b], V=V, warm=warm)
            if code[b] == kn.LAW_CACC:
                kn._model_jdot_qd(km, qm, qd, h, *Ti, smod, jd, sa, sb, np.empty(6), qp, w4())
            kn._law(
                code[b], 0.5 / k_smc[b], 0.4, 1.9, 0.4, 0.2, M, e, ed, phi, dsdt, ffa, jd, v, u,
                K, k_smc[b], adaptive[b],
            )  # fmt: skip
            for rec, val in zip(out, (q, qd, qdd, e, ed, edd, phi, u, K, e), strict=True):
                np.testing.assert_array_equal(rec[b, j0 + j], val)
            kn._plant(order[b], level[b], ts, 0.2, u, q, qd, qdd, xc)
            if adaptive[b]:
                K_core = adaptive_gain_step(K, phi, ts, *(g[b] for g in gpar))
                kb._adaptive_gain(K, phi, 6, ts, *(g[b] for g in gpar))
                # held to core's explicit Euler step (another association of the product)
                np.testing.assert_allclose(K, K_core, rtol=1e-14, atol=0)  # phi's unit / s^o
        if adaptive[b]:  # the gain moved both ways over the run (the law was exercised)
            Kr = out[8][b, j0:]
            assert (np.diff(Kr, axis=0) > 0).any() and (np.diff(Kr, axis=0) < 0).any()
        else:
            np.testing.assert_array_equal(out[8][b, j0:], np.tile(K0[b], (steps, 1)))  # u+, or 0
