"""SE(3) helpers: compact notation, theta-u, twist transforms. Batched over leading axes.

Compact notation (conventions §2): ``[x y z alpha gamma theta]`` means
``T = Trans(x, y, z) Rx(alpha) Ry(gamma) Rz(theta)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError

Array = NDArray[Any]

__all__ = [
    "compact_to_matrix",
    "homogeneous",
    "inv_se3",
    "l_thetau",
    "matrix_to_compact",
    "rot_x",
    "rot_y",
    "rot_z",
    "skew",
    "thetau_from_rotation",
    "thetau_to_rotation",
    "trans",
    "twist_transform",
]


def skew(v: ArrayLike) -> Array:
    """[v]x for v of shape (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def _rot(axis: int, angle: ArrayLike) -> Array:
    a = np.asarray(angle, dtype=float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((*a.shape, 3, 3))
    i, j = [(1, 2), (0, 2), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    if axis == 1:
        R[..., 0, 2] = s
        R[..., 2, 0] = -s
    else:
        R[..., i, j] = -s
        R[..., j, i] = s
    return R


def rot_x(a: ArrayLike) -> Array:
    return _rot(0, a)


def rot_y(a: ArrayLike) -> Array:
    return _rot(1, a)


def rot_z(a: ArrayLike) -> Array:
    return _rot(2, a)


def homogeneous(R: ArrayLike, t: ArrayLike) -> Array:
    """4x4 transform from R (..., 3, 3) and t (..., 3)."""
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros((*shape, 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def trans(x: float, y: float, z: float) -> Array:
    return homogeneous(np.eye(3), np.array([x, y, z]))


def compact_to_matrix(p: ArrayLike) -> Array:
    """[x y z alpha gamma theta] (..., 6) -> T (..., 4, 4) = Trans Rx(alpha) Ry(gamma) Rz(theta)."""
    p = np.asarray(p, dtype=float)
    if p.shape[-1] != 6:
        raise InputError(f"compact pose needs 6 values in the last axis, got shape {p.shape}")
    R = rot_x(p[..., 3]) @ rot_y(p[..., 4]) @ rot_z(p[..., 5])
    return homogeneous(R, p[..., :3])


def matrix_to_compact(T: ArrayLike) -> Array:
    """T (..., 4, 4) -> [x y z alpha gamma theta] (..., 6), conventions §2's extraction."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    alpha = np.arctan2(-R[..., 1, 2], R[..., 2, 2])
    gamma = np.arcsin(np.clip(R[..., 0, 2], -1.0, 1.0))
    theta = np.arctan2(-R[..., 0, 1], R[..., 0, 0])
    return np.concatenate([T[..., :3, 3], np.stack([alpha, gamma, theta], axis=-1)], axis=-1)


def inv_se3(T: ArrayLike) -> Array:
    """Inverse of rigid transforms (..., 4, 4)."""
    T = np.asarray(T, dtype=float)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ T[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def thetau_from_rotation(R: ArrayLike) -> Array:
    """theta-u (..., 3) of rotation matrices (..., 3, 3), theta in [0, pi].

    Accurate at small angles (atan2 of the sine and cosine parts, no arccos) and handles
    theta near pi from the symmetric part of R.
    """
    R = np.asarray(R, dtype=float)
    v = 0.5 * np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        axis=-1,
    )
    s = np.sqrt(np.einsum("...i,...i->...", v, v))  # sin(theta)
    c = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0)  # cos(theta)
    theta = np.arctan2(s, c)
    # theta / sin(theta), by its series where sin is tiny
    small = s < 1e-8
    ratio = np.where(small, 1.0 + theta**2 / 6.0, theta / np.where(small, 1.0, s))
    out = v * ratio[..., None]
    near_pi = np.atleast_1d(c < -0.99).ravel()
    if near_pi.any():
        flat_R = R.reshape(-1, 3, 3)
        flat_v = v.reshape(-1, 3)
        flat_th = np.atleast_1d(theta).ravel()
        flat_out = np.array(out, copy=True).reshape(-1, 3)
        for k in np.flatnonzero(near_pi):
            Rk, th = flat_R[k], flat_th[k]
            B = 0.5 * (Rk + Rk.T) - np.cos(th) * np.eye(3)  # = (1 - cos theta) u u^T
            i = int(np.argmax(np.diag(B)))
            u = B[:, i] / np.sqrt(B[i, i] * (1.0 - np.cos(th)))
            if np.dot(u, flat_v[k]) < 0:  # sign from the antisymmetric part, sin(theta) u
                u = -u
            flat_out[k] = th * u
        out = flat_out.reshape(out.shape)
    return out


def thetau_to_rotation(tu: ArrayLike) -> Array:
    """Rodrigues: theta-u (..., 3) -> R (..., 3, 3)."""
    tu = np.asarray(tu, dtype=float)
    theta = np.sqrt(np.einsum("...i,...i->...", tu, tu))
    small = theta < 1e-8
    th = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(th) / th)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(th)) / th**2)
    K = skew(tu)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def l_thetau(tu: ArrayLike) -> Array:
    """L_thetau (..., 3, 3): d(theta u)/dt = L_thetau omega for theta-u of R with
    dR/dt = R [omega]x (omega expressed in the moving frame, here the camera frame C).

    L = I + (theta/2)[u]x + (1 - sinc(theta)/sinc^2(theta/2)) [u]x^2, the inverse right
    Jacobian of SO(3). The paper prints the Chaumette & Hutchinson form with
    -(theta/2)[u]x, which holds for the opposite convention (omega applied on the left, or
    theta-u of the inverse rotation); the sign here is the one that matches numerical
    derivatives of s for a camera twist in C (tests/test_spatial.py).
    """
    tu = np.asarray(tu, dtype=float)
    theta = np.sqrt(np.einsum("...i,...i->...", tu, tu))
    small = theta < 1e-6
    th = np.where(small, 1.0, theta)
    # coefficient on [theta u]x^2: (1 - sinc(th)/sinc^2(th/2)) / th^2, series 1/12 at 0
    sinc = np.sin(th) / th
    sinc_half = np.sin(th / 2) / (th / 2)
    coef = np.where(small, 1.0 / 12.0 + theta**2 / 720.0, (1.0 - sinc / sinc_half**2) / th**2)
    K = skew(tu)
    return np.eye(3) + 0.5 * K + coef[..., None, None] * (K @ K)


def twist_transform(aMb: ArrayLike) -> Array:
    """aV_b (..., 6, 6): maps a twist (v, w) in frame b to frame a, for aMb (..., 4, 4)."""
    aMb = np.asarray(aMb, dtype=float)
    R = aMb[..., :3, :3]
    t = aMb[..., :3, 3]
    V = np.zeros((*aMb.shape[:-2], 6, 6))
    V[..., :3, :3] = R
    V[..., 3:, 3:] = R
    V[..., :3, 3:] = skew(t) @ R
    return V
