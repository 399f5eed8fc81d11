"""Target motions F_M_O(t): static, the ellipsoidal motion of Sec 10.1 v, and a circle with a
trapezoidal angular-speed profile (Sec 11.1 ix). Each ``pose(t)`` takes t of any shape (s) and
returns (..., 4, 4)."""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import ArrayLike

from .spatial import Array, compact_to_matrix, homogeneous

__all__ = ["CircleTrajectory", "EllipseTrajectory", "StaticTrajectory", "Trajectory"]


class Trajectory:
    """Base class: a target pose in F as a function of time."""

    def compact(self, t: ArrayLike) -> Array:  # pragma: no cover - overridden
        raise NotImplementedError

    def pose(self, t: ArrayLike) -> Array:
        return compact_to_matrix(self.compact(t))


@dataclasses.dataclass(frozen=True)
class StaticTrajectory(Trajectory):
    """A still target at ``pose_F_O`` (compact notation)."""

    pose_F_O: tuple[float, ...]

    def compact(self, t: ArrayLike) -> Array:
        t = np.asarray(t, dtype=float)
        return np.broadcast_to(np.asarray(self.pose_F_O, dtype=float), (*t.shape, 6)).copy()


@dataclasses.dataclass(frozen=True)
class EllipseTrajectory(Trajectory):
    """Sec 10.1 v, in compact notation; zero velocity and acceleration at t = 0."""

    def compact(self, t: ArrayLike) -> Array:
        t = np.asarray(t, dtype=float)
        ex = np.exp(-t)
        c, s = np.cos(t), np.sin(t)
        ramp = t - 1.0 + ex * c
        return np.stack(
            [
                0.542 + 0.1 * c + 0.01 * t + ex * (0.1 - 0.09 * c),
                -0.15 * (s + ex * c - 1.0),
                0.105 + (t + ex * c) / 40.0,
                np.pi - 0.00763 * ramp,
                -0.00763 * ramp,
                np.pi / 2 + 0.061 * ramp,
            ],
            axis=-1,
        )


@dataclasses.dataclass(frozen=True)
class CircleTrajectory(Trajectory):
    """A circle of ``radius_m`` in the xy plane of the start pose, starting at ``start_pose``.

    The angle phi(t) follows a trapezoidal speed profile: from 0 at ``alpha_rad_s2`` up to
    ``omega_rad_s``, then constant. The orientation stays that of the start pose.
    """

    start_pose: tuple[float, ...]
    radius_m: float = 0.085
    omega_rad_s: float = 0.1
    alpha_rad_s2: float = 1.0
    # +1: counter-clockwise about the start pose's z axis, -1: clockwise
    direction: float = 1.0

    def angle(self, t: ArrayLike) -> Array:
        tt: Array = np.maximum(np.asarray(t, dtype=float), 0.0)
        t_acc = self.omega_rad_s / self.alpha_rad_s2
        return np.where(
            tt < t_acc,
            0.5 * self.alpha_rad_s2 * tt**2,
            0.5 * self.alpha_rad_s2 * t_acc**2 + self.omega_rad_s * (tt - t_acc),
        )

    def pose(self, t: ArrayLike) -> Array:
        T0 = compact_to_matrix(np.asarray(self.start_pose, dtype=float))
        phi = self.angle(t)
        local = np.stack(
            [
                self.radius_m * (np.cos(phi) - 1.0),
                self.direction * self.radius_m * np.sin(phi),
                np.zeros_like(phi),
            ],
            axis=-1,
        )
        p = T0[:3, 3] + local @ T0[:3, :3].T
        return homogeneous(np.broadcast_to(T0[:3, :3], (*phi.shape, 3, 3)), p)

    def compact(self, t: ArrayLike) -> Array:
        from .spatial import matrix_to_compact

        return matrix_to_compact(self.pose(t))
