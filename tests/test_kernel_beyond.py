"""The compiled stages beyond the paper (smvs_cli/sim/kernel_beyond.py) against independent
oracles: OpenCV's pinhole projection for the IBVS error, central finite differences of the
projection under a camera twist for the interaction matrix, and a hand-stepped gain for the
adaptive law."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smvs_cli.core.spatial import compact_to_matrix, inv_se3
from smvs_cli.sim import kernel_beyond as kb

SETTINGS = settings(max_examples=40, deadline=None, derandomize=True)
# the square target 0.5 m in front of the desired camera (configs/target/sim_square.yaml,
# configs/tasks/*.yaml c*M_o), in C*
PSTAR = np.array([[-0.05, -0.05, 0.5], [0.05, -0.05, 0.5], [0.05, 0.05, 0.5], [-0.05, 0.05, 0.5]])
TWIST_DT_S = 1e-6  # finite-difference step of the camera motion (s, at unit twist)

poses = st.lists(st.floats(-0.08, 0.08), min_size=6, max_size=6).map(
    lambda p: compact_to_matrix([p[0], p[1], p[2], 2 * p[3], 2 * p[4], 2 * p[5]])
)


def _opencv_s(X: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Normalized image coordinates of P (in C*) seen from the camera at X = c*M_c, by
    cv2.projectPoints with an identity camera matrix."""
    cMcs = inv_se3(X)
    rvec, _ = cv2.Rodrigues(cMcs[:3, :3])
    uv, _ = cv2.projectPoints(P.reshape(-1, 1, 3), rvec, cMcs[:3, 3], np.eye(3), np.zeros(5))
    return uv.reshape(-1)


def _kernel_e(X: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = P.shape[0]
    e = np.empty(2 * n)
    Pc = np.empty((n, 3))
    kb._ibvs_error(np.ascontiguousarray(X), P, n, e, Pc)
    return e, Pc


def _moved(X: np.ndarray, twist: np.ndarray, dt: float) -> np.ndarray:
    """The camera moved by its own twist (v, omega in C) for dt: X [R(omega dt), v dt]
    (first order; the central difference cancels the second-order term)."""
    R, _ = cv2.Rodrigues(np.asarray(twist[3:]) * dt)
    D = np.eye(4)
    D[:3, :3] = R
    D[:3, 3] = np.asarray(twist[:3]) * dt
    return X @ D


def _fd_rate(X: np.ndarray, P: np.ndarray, twist: np.ndarray) -> np.ndarray:
    ep, _ = _kernel_e(_moved(X, twist, TWIST_DT_S), P)
    em, _ = _kernel_e(_moved(X, twist, -TWIST_DT_S), P)
    return (ep - em) / (2 * TWIST_DT_S)


@SETTINGS
@given(X=poses)
def test_ibvs_error_is_opencv_projection_minus_desired(X: np.ndarray) -> None:
    e, Pc = _kernel_e(X, PSTAR)
    s_star = (PSTAR[:, :2] / PSTAR[:, 2:]).reshape(-1)
    np.testing.assert_allclose(e + s_star, _opencv_s(X, PSTAR), atol=1e-12)  # normalized units
    np.testing.assert_allclose(Pc, (inv_se3(X) @ np.c_[PSTAR, np.ones(4)].T).T[:, :3], atol=1e-15)


def test_ibvs_error_zero_at_the_desired_pose() -> None:
    e, _ = _kernel_e(np.eye(4), PSTAR)
    assert np.all(e == 0.0)


def _L(X: np.ndarray, P: np.ndarray, desired: bool) -> np.ndarray:
    n = P.shape[0]
    _, Pc = _kernel_e(X, P)
    L = np.empty((2 * n, 6))
    kb._ibvs_interaction(Pc, P, n, desired, L)
    return L


@SETTINGS
@given(X=poses, w=st.lists(st.floats(-1, 1), min_size=6, max_size=6))
def test_interaction_matrix_is_the_rate_under_a_camera_twist(X: np.ndarray, w: list) -> None:
    twist = np.asarray(w)
    # the FD's truncation error is ~ (dt |twist|)^2 |s'''| and rounding ~ eps / dt
    np.testing.assert_allclose(_L(X, PSTAR, False) @ twist, _fd_rate(X, PSTAR, twist), atol=2e-8)


@SETTINGS
@given(X=poses, w=st.lists(st.floats(-1, 1), min_size=3, max_size=3))
def test_desired_depth_scales_only_the_translation_columns(X: np.ndarray, w: list) -> None:
    """With Z* in place of Z the rotational columns are the true rate of a pure rotation; the
    translational ones, scaled per point by Z*/Z, the true rate of a pure translation."""
    Ld = _L(X, PSTAR, True)
    _, Pc = _kernel_e(X, PSTAR)
    rot = np.r_[0.0, 0.0, 0.0, w]
    np.testing.assert_allclose(Ld @ rot, _fd_rate(X, PSTAR, rot), atol=2e-8)
    tra = np.r_[w, 0.0, 0.0, 0.0]
    scale = np.repeat(PSTAR[:, 2] / Pc[:, 2], 2)
    np.testing.assert_allclose(scale * (Ld @ tra), _fd_rate(X, PSTAR, tra), atol=2e-8)


def test_desired_depth_equals_current_depth_at_the_desired_pose() -> None:
    np.testing.assert_array_equal(_L(np.eye(4), PSTAR, True), _L(np.eye(4), PSTAR, False))


def test_three_point_variant_uses_the_first_points_only() -> None:
    X = compact_to_matrix([0.01, -0.02, 0.03, 0.1, -0.05, 0.2])
    e4, _ = _kernel_e(X, PSTAR)
    e3, _ = _kernel_e(X, np.ascontiguousarray(PSTAR[:3]))
    np.testing.assert_array_equal(e3, e4[:6])


def _gain_steps(K0: float, phis: list[float], ts: float, kbar: float, eps: float, mu: float):
    K = np.array([K0])
    out = []
    for p in phis:
        kb._adaptive_gain(K, np.array([p]), 1, ts, kbar, eps, mu)
        out.append(float(K[0]))
    return out


def test_adaptive_gain_grows_outside_the_band() -> None:
    # |phi| = 0.02 > epsilon = 0.01: dK/dt = kbar |phi| = 5 * 0.02 = 0.1 per s
    ks = _gain_steps(0.5, [0.02] * 10, 1e-3, 5.0, 0.01, 1e-3)
    np.testing.assert_allclose(ks, 0.5 + 1e-4 * np.arange(1, 11), rtol=0, atol=1e-15)


def test_adaptive_gain_shrinks_inside_the_band_and_stays_positive() -> None:
    # |phi| = 0.005 < epsilon: dK/dt = -kbar |phi| = -0.025 per s; from 0.0011 with Ts = 0.01 s
    # the steps are -2.5e-4 until K <= mu = 1e-3, then +Ts mu = +1e-5
    ks = _gain_steps(0.0011, [0.005, 0.005, 0.005], 0.01, 5.0, 0.01, 1e-3)
    assert ks == pytest.approx([0.00085, 0.00086, 0.00087], abs=1e-15)  # gain units


def test_adaptive_gain_holds_on_the_band_edge_and_per_component() -> None:
    K = np.array([0.3, 0.3, 0.3])
    kb._adaptive_gain(K, np.array([0.01, -0.02, 0.0]), 3, 1e-3, 5.0, 0.01, 1e-3)
    np.testing.assert_allclose(K, [0.3, 0.3 + 1e-3 * 5.0 * 0.02, 0.3], atol=1e-15)
