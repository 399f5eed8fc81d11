"""IBVS features and interaction matrix (docs/beyond.md), against independent oracles:
OpenCV's projection of the points, and finite differences under a finite camera motion."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from smvs_cli.core.control import jacobian_map
from smvs_cli.core.features import (
    ibvs_error_and_jacobian,
    ibvs_features,
    ibvs_interaction_matrix,
    ibvs_points_desired,
)
from smvs_cli.core.spatial import compact_to_matrix, inv_se3, thetau_to_rotation
from smvs_cli.errors import InputError

SQUARE = np.array([[-0.05, -0.05, 0.0], [0.05, -0.05, 0.0], [0.05, 0.05, 0.0], [-0.05, 0.05, 0]])
CSTAR_M_O = compact_to_matrix([0.0, 0.0, 0.5, 0.0, 0.0, 0.0])
# a camera pose away from the desired one: c*M_c
X = compact_to_matrix([0.03, -0.02, -0.05, 0.1, -0.15, 0.3])


def _exp_twist(xi: np.ndarray) -> np.ndarray:
    """exp of the body twist xi = (v, w) (C frame), by the closed form of SE(3)."""
    v, w = xi[:3], xi[3:]
    th = np.linalg.norm(w)
    R = thetau_to_rotation(w)
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th < 1e-12:
        Vm = np.eye(3) + 0.5 * K
    else:
        Vm = np.eye(3) + (1 - np.cos(th)) / th**2 * K + (th - np.sin(th)) / th**3 * (K @ K)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = Vm @ v
    return T


def test_features_match_opencv_projection() -> None:
    """s = normalized coordinates: OpenCV's projectPoints with K = I of the object's points
    seen from the camera pose cMo = inv(X) c*M_o."""
    P_star = ibvs_points_desired(CSTAR_M_O, SQUARE)
    s, Z = ibvs_features(X, P_star)
    cMo = inv_se3(X) @ CSTAR_M_O
    rvec, _ = cv2.Rodrigues(cMo[:3, :3])
    img, _ = cv2.projectPoints(SQUARE, rvec, cMo[:3, 3], np.eye(3), np.zeros(5))
    assert np.allclose(s, img.reshape(-1), atol=1e-12)  # normalized units
    Pc = SQUARE @ cMo[:3, :3].T + cMo[:3, 3]
    assert np.allclose(Z, Pc[:, 2], atol=1e-15)  # m


@pytest.mark.parametrize("pose", [X, np.eye(4), compact_to_matrix([0, 0, 0.1, 0.5, 0.2, -1.0])])
def test_interaction_matrix_matches_finite_motion(pose: np.ndarray) -> None:
    """ds/dt = L_s v_c for the camera twist in C: central differences of s under the finite
    motion X exp(tau xi^), the points static in C*."""
    P_star = ibvs_points_desired(CSTAR_M_O, SQUARE)
    s, Z = ibvs_features(pose, P_star)
    L = ibvs_interaction_matrix(s, Z)
    h = 1e-6
    for k in range(6):
        xi = np.zeros(6)
        xi[k] = h
        sp = ibvs_features(pose @ _exp_twist(xi), P_star)[0]
        sm = ibvs_features(pose @ _exp_twist(-xi), P_star)[0]
        assert np.allclose((sp - sm) / (2 * h), L[:, k], atol=1e-7), k  # 1/m or 1/rad


def test_batched_and_desired_depth() -> None:
    """A batch of poses gives the per-pose result; the desired depth is P*_z at every pose,
    and at X = I the error vanishes and both depth options agree."""
    P_star = ibvs_points_desired(CSTAR_M_O, SQUARE)
    Xs = np.stack([X, np.eye(4)])
    s, Z = ibvs_features(Xs, P_star)
    assert s.shape == (2, 8) and Z.shape == (2, 4)
    assert np.allclose(s[0], ibvs_features(X, P_star)[0], atol=0)
    eJe = np.eye(6)
    e_c, J_c = ibvs_error_and_jacobian(np.eye(4), P_star, "current", np.eye(6), eJe)
    _, J_d = ibvs_error_and_jacobian(np.eye(4), P_star, "desired", np.eye(6), eJe)
    assert np.abs(e_c).max() == 0.0 and np.allclose(J_c, J_d, atol=1e-15)
    _, J_x = ibvs_error_and_jacobian(X, P_star, "desired", np.eye(6), eJe)
    # translation columns scale with 1/Z*: Z* = 0.5 m for the square at c*M_o
    sx = ibvs_features(X, P_star)[0].reshape(4, 2)
    assert np.allclose(J_x[0::2, 0], -1 / 0.5, atol=1e-15)
    assert np.allclose(J_x[0::2, 2], sx[:, 0] / 0.5, atol=1e-15)


def test_three_points_square_jacobian() -> None:
    P3 = ibvs_points_desired(CSTAR_M_O, SQUARE[:3])
    _, J = ibvs_error_and_jacobian(X, P3, "current", np.eye(6), np.eye(6))
    assert J.shape == (6, 6) and np.linalg.matrix_rank(J) == 6


@pytest.mark.parametrize("kind", ["pinv", "transpose", "dls", "svd"])
def test_maps_of_an_8x6_jacobian(kind: str) -> None:
    """Every map but adj-sat gives a 6x8 M; pinv and svd equal numpy's pinv (full rank), dls
    tends to it for a small damping and is J^T (J J^T + l^2 I)^-1 = (J^T J + l^2 I)^-1 J^T."""
    P_star = ibvs_points_desired(CSTAR_M_O, SQUARE)
    _, J = ibvs_error_and_jacobian(X, P_star, "current", np.eye(6), np.eye(6))
    M = jacobian_map(J, kind, dls_lambda=1e-3)
    assert M.shape == (6, 8)
    if kind == "transpose":
        assert np.array_equal(M, J.T)
    elif kind == "dls":
        oracle = np.linalg.solve(J.T @ J + 1e-6 * np.eye(6), J.T)
        assert np.allclose(M, oracle, atol=1e-9)
    else:
        assert np.allclose(M, np.linalg.pinv(J), atol=1e-10)
        assert np.allclose(M @ J, np.eye(6), atol=1e-10)  # left inverse at full column rank


def test_adjsat_of_an_8x6_jacobian_refused() -> None:
    P_star = ibvs_points_desired(CSTAR_M_O, SQUARE)
    _, J = ibvs_error_and_jacobian(X, P_star, "current", np.eye(6), np.eye(6))
    # the reason: J J^T (8x8) has rank 6 <= 8 - 2, so its adjugate (cofactors of 7x7 minors)
    # is zero; numpy's determinant of a 7x7 minor is rounding noise against the scale
    JJt = J @ J.T
    minor = np.delete(np.delete(JJt, 0, 0), 0, 1)
    assert np.linalg.matrix_rank(JJt) == 6
    assert abs(np.linalg.det(minor)) < 1e-9 * np.linalg.norm(JJt) ** 7
    with pytest.raises(InputError, match="adjsat"):
        jacobian_map(J, "adjsat")
