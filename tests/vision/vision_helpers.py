"""Helpers of the vision tests (imported by name: tests/vision is on sys.path)."""

from __future__ import annotations

import numpy as np

from smvs_cli.core.spatial import Array, thetau_from_rotation
from smvs_cli.vision.accuracy import sample_pose


def random_pose(rng: np.random.Generator, z_range=(0.4, 0.7), tilt_deg=30.0, roll_deg=30.0):
    """A target pose in the camera frame: depth in z_range (m), tilt about an in-plane axis up
    to tilt_deg, roll about the target normal up to +-roll_deg, small lateral offset."""
    return sample_pose(rng, z_range, tilt_deg, roll_deg)


def pose_errors(est: Array, true: Array) -> tuple[float, float]:
    """Translation error (m) and rotation error angle (rad) of est against true (4x4)."""
    dt = float(np.linalg.norm(est[:3, 3] - true[:3, 3]))
    dr = float(np.linalg.norm(thetau_from_rotation(est[:3, :3].T @ true[:3, :3])))
    return dt, dr
