"""PBVS features s = (c*t_c, theta-u(c*R_c)) (58) and their interaction matrix L_s."""

from __future__ import annotations

import numpy as np

from .spatial import Array, inv_se3, l_thetau, thetau_from_rotation

__all__ = ["feature_jacobian", "interaction_matrix", "pbvs_features"]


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
    """J_s = L_s cVe eJe (3), shape (..., 6, 6)."""
    return L_s @ (cVe @ eJe)
