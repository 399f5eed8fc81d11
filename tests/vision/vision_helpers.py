"""Helpers of the vision tests (imported by name: tests/vision is on sys.path)."""

from __future__ import annotations

import numpy as np

from smvs_cli.core.spatial import Array, homogeneous, thetau_from_rotation, thetau_to_rotation


def random_pose(rng: np.random.Generator, z_range=(0.4, 0.7), tilt_deg=30.0, roll_deg=30.0):
    """A target pose in the camera frame: depth in z_range (m), tilt about an in-plane axis up
    to tilt_deg, roll about the target normal up to +-roll_deg, small lateral offset."""
    z = rng.uniform(*z_range)
    tilt = np.radians(rng.uniform(0.0, tilt_deg))
    phi = rng.uniform(0.0, 2 * np.pi)
    roll = np.radians(rng.uniform(-roll_deg, roll_deg))
    R = thetau_to_rotation(tilt * np.array([np.cos(phi), np.sin(phi), 0.0])) @ thetau_to_rotation(
        np.array([0.0, 0.0, roll])
    )
    xy = rng.uniform(-0.03, 0.03, 2) * z / 0.5
    return homogeneous(R, [xy[0], xy[1], z])


def pose_errors(est: Array, true: Array) -> tuple[float, float]:
    """Translation error (m) and rotation error angle (rad) of est against true (4x4)."""
    dt = float(np.linalg.norm(est[:3, 3] - true[:3, 3]))
    dr = float(np.linalg.norm(thetau_from_rotation(est[:3, :3].T @ true[:3, :3])))
    return dt, dr
