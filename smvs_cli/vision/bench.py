"""Vision benchmark: per-frame time of detection, tracking and pose on rendered frames.

Frames: the Sec 11 camera (``webcam`` config, 640x480) looking at the screen target moving on the
Sec 11 circle (radius 0.085 m, trapezoidal angular speed up to 0.1 rad/s at 1 rad/s^2) 0.5 m in
front, pixel noise sigma 2 grey levels, one frame per 100 ms. Timed stages:

- ``full_detection``: the dot search over the whole frame (the tracker reset before each frame);
- ``tracking_detection``: the dots in their tracking windows;
- ``pose``: pose estimation from the tracked dots, warm-started;
- ``tracking_total``: ``TargetTracker.process`` in tracking mode: dots + pose + checks;
- ``full_total``: ``TargetTracker.process`` on a first detection (full search + cold pose).

Per stage: median, p99, mean, fps (1 / mean) over all samples, and the median of the best pass
(the machine is shared; other processes inflate some passes).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from ..config import CameraConfig, TargetConfig
from ..core.trajectory import CircleTrajectory
from ..errors import InputError
from .render import RenderOptions, SyntheticCamera
from .tracking import TargetTracker

__all__ = [
    "BENCH_START_POSE",
    "StageTimes",
    "VisionBench",
    "bench_frames",
    "bench_vision",
]

# target pose in the camera frame at t = 0 (compact, m / rad): 0.5 m ahead, placed so that the
# first 10 s of the circle stay in the 640x480 image
BENCH_START_POSE = (0.02, -0.035, 0.5, 0.0, 0.0, 0.0)


def bench_frames(
    camera: CameraConfig, target: TargetConfig, n_frames: int, seed: int = 0
) -> list[np.ndarray]:
    """Rendered frames of the target on the Sec 11 circle, 100 ms apart, noise sigma 2."""
    traj = CircleTrajectory(start_pose=BENCH_START_POSE)
    cam = SyntheticCamera(camera, target, RenderOptions(noise_sigma=2.0), seed=seed)
    times = np.arange(n_frames) * 0.1
    return [cam.render(traj.pose(t)) for t in times]


@dataclasses.dataclass(frozen=True)
class StageTimes:
    """One stage's time per frame (ms): median, median of the best pass, p99, mean; ``fps``
    (1 / mean, frames/s) and ``n``, the samples."""

    median_ms: float
    best_pass_median_ms: float
    p99_ms: float
    mean_ms: float
    fps: float
    n: int


@dataclasses.dataclass(frozen=True)
class VisionBench:
    """``smvs vision bench``: the ``frame`` size (``WIDTHxHEIGHT`` px), the ``frames`` and
    ``repeats``, the full searches the tracking passes needed after their first frame, and
    each stage's times (module docstring: the stages, in this order)."""

    frame: str
    frames: int
    repeats: int
    full_searches_after_first_frame: int
    stages: dict[str, StageTimes]


def _stats(samples_s: list[float], repeats: int) -> StageTimes:
    a = np.asarray(samples_s) * 1e3
    passes = np.array_split(a, repeats)  # the samples of each pass, in order
    return StageTimes(
        median_ms=float(np.median(a)),
        # the least-disturbed pass: a shared machine's load inflates the others
        best_pass_median_ms=float(min(np.median(p) for p in passes if p.size)),
        p99_ms=float(np.percentile(a, 99)),
        mean_ms=float(a.mean()),
        fps=float(1e3 / a.mean()),
        n=int(a.size),
    )


def bench_vision(
    camera: CameraConfig,
    target: TargetConfig,
    n_frames: int = 100,
    repeats: int = 5,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> VisionBench:
    """Time the stages over ``n_frames`` rendered frames, ``repeats`` passes each."""
    if n_frames < 2 or repeats < 1:
        raise InputError("the bench needs >= 2 frames and >= 1 repeat")
    frames = bench_frames(camera, target, n_frames, seed)
    clock = time.perf_counter
    out: dict[str, list[float]] = {
        k: []
        for k in ("full_detection", "full_total", "tracking_detection", "pose", "tracking_total")
    }
    total_steps = 2 * repeats
    step = 0
    searches_before = 0
    tr = TargetTracker(camera, target)
    for _ in range(repeats):
        for f in frames:  # cold: full search every frame
            tr.reset()
            t0 = clock()
            det = tr.dots.update(f)
            out["full_detection"].append(clock() - t0)
            if not det.ok:
                raise InputError(f"bench frame not detected: {det.reason}")
            tr.reset()
            t0 = clock()
            res = tr.process(f)
            out["full_total"].append(clock() - t0)
            if not res.ok:
                raise InputError(f"bench frame lost: {res.reason}")
        step += 1
        if progress:
            progress(step, total_steps)
        tr.reset()
        res = tr.process(frames[0])
        prev = tr.pose.estimate(res.points_px) if res.points_px is not None else None
        for f in frames[1:]:  # warm: tracking
            t0 = clock()
            det = tr.dots.update(f)
            t1 = clock()
            if not det.ok or det.points is None:
                raise InputError(f"bench tracking lost: {det.reason}")
            pose = tr.pose.estimate(det.points, previous=prev)
            t2 = clock()
            prev = pose
            out["tracking_detection"].append(t1 - t0)
            out["pose"].append(t2 - t1)
        tr.reset()
        tr.process(frames[0])
        searches_before = tr.full_searches
        for f in frames[1:]:
            t0 = clock()
            res = tr.process(f)
            out["tracking_total"].append(clock() - t0)
            if not res.ok:
                raise InputError(f"bench tracking lost: {res.reason}")
        step += 1
        if progress:
            progress(step, total_steps)
    return VisionBench(
        frame=f"{camera.width_px}x{camera.height_px}",
        frames=n_frames,
        repeats=repeats,
        full_searches_after_first_frame=tr.full_searches - searches_before,
        stages={k: _stats(v, repeats) for k, v in out.items()},
    )
