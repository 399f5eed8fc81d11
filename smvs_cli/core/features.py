"""PBVS features s = (c*t_c, theta-u(c*R_c)) (58) and their interaction matrix L_s; IBVS
features (normalized image coordinates of the target's points) and theirs (docs/beyond.md)."""

from __future__ import annotations

import numpy as np

from .spatial import Array, inv_se3, l_thetau, thetau_from_rotation

__all__ = [
    "feature_jacobian",
    "ibvs_desired_features",
    "ibvs_error_and_jacobian",
    "ibvs_features",
    "ibvs_interaction_matrix",
    "ibvs_points_current",
    "ibvs_points_desired",
    "interaction_matrix",
    "pbvs_features",
]


def pbvs_features(F_M_C: Array, F_M_Cstar: Array) -> tuple[Array, Array]:
    """s (..., 6) and cstar_M_c (..., 4, 4) for current and desired camera poses in F."""
    cstar_M_c = inv_se3(F_M_Cstar) @ F_M_C
    s = np.concatenate([cstar_M_c[..., :3, 3], thetau_from_rotation(cstar_M_c[..., :3, :3])], -1)
    return s, cstar_M_c


def interaction_matrix(s: Array, cstar_M_c: Array) -> Array:
    """L_s (..., 6, 6) = [[c*R_c, 0], [0, L_thetau]]: ds/dt = L_s v_c, v_c in C."""
    L = np.zeros((*s.shape[:-1], 6, 6))
    L[..., :3, :3] = cstar_M_c[..., :3, :3]
    L[..., 3:, 3:] = l_thetau(s[..., 3:])
    return L


def feature_jacobian(L_s: Array, cVe: Array, eJe: Array) -> Array:
    """J_s = L_s cVe eJe (3), shape (..., m, 6) (m = 6 for PBVS, 2n for IBVS)."""
    return L_s @ (cVe @ eJe)


# ------------------------------------------------------------------------ IBVS (beyond the paper)
# s = (x_1, y_1, ..., x_n, y_n), the normalized image coordinates (X/Z, Y/Z) of the target's
# points in the current camera frame C; s* the same at the desired pose (docs/beyond.md). The
# functions take the relative pose X = c*M_c (what the kernel's ``_features`` computes) and the
# points in the desired camera frame C*, P* = c*M_o P_o, so that P_c = R^T (P* - t).


def ibvs_points_desired(cstar_M_o: Array, points_o: Array) -> Array:
    """P* (n, 3): the target's points (n, 3, object frame) in the desired camera frame."""
    P = np.asarray(points_o, dtype=float)
    return P @ cstar_M_o[:3, :3].T + cstar_M_o[:3, 3]


def ibvs_points_current(X: Array, P_star: Array) -> Array:
    """P_c (..., n, 3) = R^T (P* - t) for X = c*M_c = [R t] (..., 4, 4) and P* (n, 3)."""
    d = P_star - X[..., None, :3, 3]
    return np.einsum("...ji,...nj->...ni", X[..., :3, :3], d)


def ibvs_features(X: Array, P_star: Array) -> tuple[Array, Array]:
    """s (..., 2n) = (x_1, y_1, ...) = (X/Z, Y/Z) of the points P_c, and their depths Z
    (..., n)."""
    Pc = ibvs_points_current(X, P_star)
    Z = Pc[..., 2]
    xy = Pc[..., :2] / Z[..., None]
    return xy.reshape(*xy.shape[:-2], -1), Z


def ibvs_desired_features(P_star: Array) -> Array:
    """s* (2n,): the features at the desired pose (X = I)."""
    return ibvs_features(np.eye(4), P_star)[0]


def ibvs_interaction_matrix(s: Array, Z: Array) -> Array:
    """L_s (..., 2n, 6): per point [[-1/Z, 0, x/Z, xy, -(1+x^2), y], [0, -1/Z, y/Z, 1+y^2,
    -xy, -x]] (Chaumette and Hutchinson 2006, (11); ViSP's vpFeaturePoint): ds/dt = L_s v_c
    for a static point and the camera twist v_c = (v, omega) expressed in C, the convention of
    the PBVS L_s (conventions §3). ``Z``: the depths, current (from :func:`ibvs_features`) or
    desired (P*_z), broadcast against the points."""
    xy = s.reshape(*s.shape[:-1], -1, 2)
    x, y = xy[..., 0], xy[..., 1]
    iz = 1.0 / np.broadcast_to(Z, x.shape)
    L = np.zeros((*x.shape, 2, 6))
    L[..., 0, 0] = -iz
    L[..., 0, 2] = x * iz
    L[..., 0, 3] = x * y
    L[..., 0, 4] = -(1.0 + x * x)
    L[..., 0, 5] = y
    L[..., 1, 1] = -iz
    L[..., 1, 2] = y * iz
    L[..., 1, 3] = 1.0 + y * y
    L[..., 1, 4] = -x * y
    L[..., 1, 5] = -x
    return L.reshape(*x.shape[:-1], -1, 6)


def ibvs_error_and_jacobian(
    X: Array, P_star: Array, depth: str, cVe: Array, eJe: Array
) -> tuple[Array, Array]:
    """e = s - s* (..., 2n) and J_s = L_s cVe eJe (..., 2n, 6) at X = c*M_c: what the
    simulator's initial state (``_refine_q0``, ``_sliding_start``) needs for IBVS. ``depth``:
    ``current`` (Z of the points at X) or ``desired`` (Z* = P*_z)."""
    s, Z = ibvs_features(X, P_star)
    e = s - ibvs_desired_features(P_star)
    Zl = Z if depth == "current" else np.broadcast_to(P_star[:, 2], Z.shape)
    return e, ibvs_interaction_matrix(s, Zl) @ (cVe @ eJe)
