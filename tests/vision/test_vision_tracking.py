"""Tracking the target on the Sec 11 circle, frame after frame at 100 ms, without full searches."""

from __future__ import annotations

import numpy as np
import pytest
from vision_helpers import pose_errors, random_pose

from smvs_cli.core.spatial import compact_to_matrix, inv_se3
from smvs_cli.core.trajectory import CircleTrajectory
from smvs_cli.vision.bench import BENCH_START_POSE
from smvs_cli.vision.render import RenderOptions
from smvs_cli.vision.sources import SyntheticSource
from smvs_cli.vision.tracking import TargetTracker


@pytest.mark.parametrize(
    ("omega", "alpha", "n_frames"),
    [(0.1, 1.0, 100), (0.5, 5.0, 21)],  # rad/s, rad/s^2: the paper's speeds, and 5 x them
)
def test_tracks_the_sec11_circle(cam, tgt, omega, alpha, n_frames) -> None:
    traj = CircleTrajectory(start_pose=BENCH_START_POSE, omega_rad_s=omega, alpha_rad_s2=alpha)
    # the camera is the frame F (static): target pose in the camera = the trajectory's pose
    src = SyntheticSource(
        cam,
        tgt,
        lambda t: np.eye(4),
        traj.pose,
        dt_s=0.1,
        n_frames=n_frames,
        options=RenderOptions(noise_sigma=2.0),
        seed=3,
    )
    tracker = TargetTracker(cam, tgt)
    moved = []
    for frame in src:
        T = src.cMo(frame.t_s)
        res = tracker.process(frame.image)
        assert res.ok, f"frame {frame.index}: {res.reason}"
        assert res.full_search == (frame.index == 0)
        dt, dr = pose_errors(res.cMo, T)
        assert dt < 1e-3 and dr < 2e-3  # m, rad
        moved.append(T[:3, 3])
    assert tracker.full_searches == 1
    path = np.linalg.norm(np.diff(np.array(moved), axis=0), axis=1).sum()
    assert path > 0.5 * traj.radius_m * traj.angle(0.1 * (n_frames - 1))  # m: it did move


def test_tracks_a_moving_camera_with_blur_and_brightness_change(cam, tgt) -> None:
    """The camera itself moves (up to ~0.1 m/s and ~0.2 rad/s) while the target is still; the
    optics blur and the exposure differs from the defaults."""
    F_M_O = compact_to_matrix([0.0, 0.0, 0.55, 0.15, -0.1, 0.05])

    def camera_pose(t: float) -> np.ndarray:
        s = np.sin
        return compact_to_matrix(
            [
                0.04 * s(2 * t),
                -0.03 * s(1.5 * t),
                0.05 * s(t),
                0.03 * s(1.7 * t),
                0.03 * s(1.3 * t),
                0.2 * s(t),
            ]
        )

    opts = RenderOptions(noise_sigma=2.0, blur_sigma_px=1.2, gain=0.8, offset=15.0)
    src = SyntheticSource(
        cam, tgt, camera_pose, lambda t: F_M_O, dt_s=0.1, n_frames=25, options=opts, seed=4
    )
    tracker = TargetTracker(cam, tgt)
    for frame in src:
        res = tracker.process(frame.image)
        assert res.ok, f"frame {frame.index}: {res.reason}"
        dt, dr = pose_errors(res.cMo, inv_se3(camera_pose(frame.t_s)) @ F_M_O)
        assert dt < 1e-3 and dr < 2e-3  # m, rad
    assert tracker.full_searches == 1


def test_synthetic_source_is_deterministic_and_timed(cam, tgt) -> None:
    rng = np.random.default_rng(2)
    T = random_pose(rng)
    mk = lambda: SyntheticSource(  # noqa: E731
        cam,
        tgt,
        lambda t: np.eye(4),
        lambda t: T,
        dt_s=0.1,
        t0_s=1.0,
        n_frames=3,
        options=RenderOptions(noise_sigma=2.0),
        seed=9,
    )
    a, b = list(mk()), list(mk())
    assert [f.t_s for f in a] == pytest.approx([1.0, 1.1, 1.2])
    assert all(np.array_equal(x.image, y.image) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0].image, a[1].image)  # fresh noise per frame
    s = mk()
    s.set_time(5.0)
    assert s.read().t_s == 5.0


def test_results_are_immutable(cam, tgt) -> None:
    from smvs_cli.vision.render import render_target

    res = TargetTracker(cam, tgt).process(
        render_target(cam, tgt, compact_to_matrix([0, 0, 0.5, 0, 0, 0]))
    )
    assert res.ok
    with pytest.raises(ValueError):
        res.cMo[0, 3] = 1.0
    with pytest.raises(ValueError):
        res.points_px[0, 0] = 1.0
