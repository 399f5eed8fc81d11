"""KR6 R900 sixx kinematics: DH chain, forward kinematics, flange Jacobian, limits.

All functions broadcast over leading axes of ``q`` (shape (..., 6)); the DH parameters of a
:class:`RobotModel` may carry a leading batch axis too (one model per scenario).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from .spatial import Array, trans

__all__ = [
    "DHSpec",
    "LimitsSpec",
    "RobotModel",
    "RobotSpec",
    "chain_flange",
    "chain_frames",
    "fk",
    "fk_chain",
    "flange_jacobian",
    "joint_to_dh_theta",
]


class DHSpec(Protocol):
    """Standard DH parameters, six of each (``smvs_cli.config.DHConfig``)."""

    @property
    def d_m(self) -> Sequence[float]: ...
    @property
    def a_m(self) -> Sequence[float]: ...
    @property
    def alpha_rad(self) -> Sequence[float]: ...
    @property
    def offset_rad(self) -> Sequence[float]: ...


class LimitsSpec(Protocol):
    """Joint limits in degrees (``smvs_cli.config.LimitsConfig``)."""

    @property
    def q_min_deg(self) -> Sequence[float]: ...
    @property
    def q_max_deg(self) -> Sequence[float]: ...
    @property
    def qd_max_deg_s(self) -> Sequence[float]: ...
    @property
    def qdd_max_deg_s2(self) -> Sequence[float]: ...


class RobotSpec(Protocol):
    """What :meth:`RobotModel.from_config` reads: the shape of ``smvs_cli.config.RobotConfig``
    (core reads no files, so it names the shape, not the config module)."""

    @property
    def name(self) -> str: ...
    @property
    def dh(self) -> DHSpec: ...
    @property
    def base_height_m(self) -> float: ...
    @property
    def limits(self) -> LimitsSpec: ...


@dataclasses.dataclass(frozen=True, eq=False)
class RobotModel:
    """Standard-DH serial chain. A_i = Rz(q_i + offset_i) Tz(d_i) Tx(a_i) Rx(alpha_i).

    Attributes
    ----------
    d_m, a_m, alpha_rad : ndarray, shape (..., 6)
    offset_rad : ndarray, shape (6,)
    T_F_0 : ndarray, shape (4, 4)
        Pose of DH frame 0 in the robot base frame F.
    q_min_rad, q_max_rad, qd_max_rad_s, qdd_max_rad_s2 : ndarray, shape (6,)
    """

    name: str
    d_m: Array
    a_m: Array
    alpha_rad: Array
    offset_rad: Array
    T_F_0: Array
    q_min_rad: Array
    q_max_rad: Array
    qd_max_rad_s: Array
    qdd_max_rad_s2: Array

    @classmethod
    def from_config(cls, cfg: RobotSpec) -> RobotModel:
        """From a :class:`smvs_cli.config.RobotConfig` (any object of its shape)."""
        dh, lim = cfg.dh, cfg.limits
        return cls(
            name=cfg.name,
            d_m=np.array(dh.d_m, dtype=float),
            a_m=np.array(dh.a_m, dtype=float),
            alpha_rad=np.array(dh.alpha_rad, dtype=float),
            offset_rad=np.array(dh.offset_rad, dtype=float),
            T_F_0=trans(0.0, 0.0, cfg.base_height_m),
            q_min_rad=np.deg2rad(lim.q_min_deg),
            q_max_rad=np.deg2rad(lim.q_max_deg),
            qd_max_rad_s=np.deg2rad(lim.qd_max_deg_s),
            qdd_max_rad_s2=np.deg2rad(lim.qdd_max_deg_s2),
        )

    def replace(self, **changes: ArrayLike) -> RobotModel:
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    @property
    def link_constants(self) -> Array:
        """C_i = Tz(d_i) Tx(a_i) Rx(alpha_i), shape (..., 6, 4, 4); A_i = Rz(theta_i) C_i."""
        d, a, al = np.broadcast_arrays(self.d_m, self.a_m, self.alpha_rad)
        C = np.zeros((*d.shape, 4, 4))
        ca, sa = np.cos(al), np.sin(al)
        C[..., 0, 0] = 1.0
        C[..., 0, 3] = a
        C[..., 1, 1] = ca
        C[..., 1, 2] = -sa
        C[..., 2, 1] = sa
        C[..., 2, 2] = ca
        C[..., 2, 3] = d
        C[..., 3, 3] = 1.0
        return C


def joint_to_dh_theta(model: RobotModel, q: ArrayLike) -> Array:
    return np.asarray(q, dtype=float) + model.offset_rad


def _link_transforms(C: Array, theta: Array) -> Array:
    """A_i = Rz(theta_i) C_i for theta (..., 6) and C (..., 6, 4, 4) -> (..., 6, 4, 4)."""
    c = np.cos(theta)[..., None]
    s = np.sin(theta)[..., None]
    shape = np.broadcast_shapes(C.shape[:-2], theta.shape)
    A = np.empty((*shape, 4, 4))
    C0 = C[..., 0, :]
    C1 = C[..., 1, :]
    A[..., 0, :] = c * C0 - s * C1
    A[..., 1, :] = s * C0 + c * C1
    A[..., 2, :] = C[..., 2, :]
    A[..., 3, :] = C[..., 3, :]
    return A


def chain_frames(C: Array, T_F_0: Array, offset: Array, q: ArrayLike) -> Array:
    """Poses in F of DH frames 0..6, shape (..., 7, 4, 4), from link constants C
    (..., 6, 4, 4), base pose T_F_0 (..., 4, 4) and joint offsets (..., 6); all broadcast."""
    A = _link_transforms(C, np.asarray(q, dtype=float) + offset)
    lead = np.broadcast_shapes(A.shape[:-3], np.shape(T_F_0)[:-2])
    frames = np.empty((*lead, 7, 4, 4))
    T = np.broadcast_to(T_F_0, (*lead, 4, 4))
    frames[..., 0, :, :] = T
    for i in range(6):
        T = T @ A[..., i, :, :]
        frames[..., i + 1, :, :] = T
    return frames


def chain_flange(C: Array, T_F_0: Array, offset: Array, q: ArrayLike) -> Array:
    """The last frame of :func:`chain_frames` only, by pairwise products (fewer matmuls)."""
    A = _link_transforms(C, np.asarray(q, dtype=float) + offset)
    P = A[..., 0::2, :, :] @ A[..., 1::2, :, :]
    return (T_F_0 @ P[..., 0, :, :]) @ (P[..., 1, :, :] @ P[..., 2, :, :])


def fk_chain(model: RobotModel, q: ArrayLike) -> Array:
    """Poses in F of DH frames 0..6, shape (..., 7, 4, 4)."""
    return chain_frames(model.link_constants, model.T_F_0, model.offset_rad, q)


def fk(model: RobotModel, q: ArrayLike) -> Array:
    """Flange pose F_M_E (DH frame 6 in F), shape (..., 4, 4)."""
    return chain_flange(model.link_constants, model.T_F_0, model.offset_rad, q)


def flange_jacobian(frames: Array) -> Array:
    """Geometric Jacobian eJe (..., 6, 6) of the flange twist (v, w), expressed in the flange.

    ``frames``: the output of :func:`fk_chain`. Joint i turns about z of DH frame i-1.
    """
    z = frames[..., :6, :3, 2]  # (..., 6, 3)
    p = frames[..., :6, :3, 3]
    pe = frames[..., 6, :3, 3]
    jv = np.cross(z, pe[..., None, :] - p)  # (..., 6, 3)
    J_F = np.concatenate([jv, z], axis=-1)  # (..., 6 joints, 6)
    J_F = np.swapaxes(J_F, -1, -2)  # (..., 6, 6 joints)
    Rt = np.swapaxes(frames[..., 6, :3, :3], -1, -2)
    out = np.empty_like(J_F)
    out[..., :3, :] = Rt @ J_F[..., :3, :]
    out[..., 3:, :] = Rt @ J_F[..., 3:, :]
    return out
