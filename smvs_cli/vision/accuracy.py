"""Pose accuracy on rendered frames: the distribution of translation and rotation errors.

    python -m smvs_cli.vision.accuracy [--poses N] [--seed S] [--noise SIGMA] [--no-correction]
        [--gain G] [--offset O] [--blur SIGMA_PX] [--background LEVEL] [--distortion K1 K2 P1 P2 K3]

Poses of the target in the camera frame: depth uniform in 0.4..0.7 m, a tilt uniform in 0..30 deg
about a random axis in the target plane, a roll uniform in +-30 deg about the target normal, a
lateral offset up to +-0.03 m (scaled by depth / 0.5 m). Each frame is rendered with pixel noise
and measured by a fresh ``TargetTracker`` (a first detection: full search, cold pose).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from typing import Any

import numpy as np

from ..config import CameraConfig, TargetConfig, load_target
from ..core.spatial import Array, homogeneous, thetau_from_rotation, thetau_to_rotation
from .camera import load_intrinsics
from .render import RenderOptions, SyntheticCamera
from .tracking import TargetTracker

__all__ = ["accuracy_study", "sample_pose"]


def sample_pose(
    rng: np.random.Generator,
    z_range_m: tuple[float, float] = (0.4, 0.7),
    tilt_deg: float = 30.0,
    roll_deg: float = 30.0,
) -> Array:
    """A random target pose in the camera frame (4x4), as described in the module docstring."""
    z = rng.uniform(*z_range_m)
    tilt = np.radians(rng.uniform(0.0, tilt_deg))
    phi = rng.uniform(0.0, 2 * np.pi)
    roll = np.radians(rng.uniform(-roll_deg, roll_deg))
    R = thetau_to_rotation(tilt * np.array([np.cos(phi), np.sin(phi), 0.0])) @ thetau_to_rotation(
        np.array([0.0, 0.0, roll])
    )
    xy = rng.uniform(-0.03, 0.03, 2) * z / 0.5
    return homogeneous(R, [xy[0], xy[1], z])


def _dist(a: Array) -> dict[str, float]:
    if a.size == 0:
        return {"median": float("nan"), "p95": float("nan"), "max": float("nan")}
    return {
        "median": float(np.median(a)),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
    }


def _cut_by_border(tr: TargetTracker, T: Array, camera: CameraConfig, target: TargetConfig) -> bool:
    """Whether some dot of the target at T reaches within 1 px of the image border."""
    uv = tr.pose.project(T)
    depth = (np.asarray(target.points_m) @ T[:3, :3].T + T[:3, 3])[:, 2]
    r = 0.5 * target.dot_diameter_m * max(camera.fx_px, camera.fy_px) / depth * 1.2 + 1.0
    w, h = camera.width_px - 1, camera.height_px - 1
    inside = (uv[:, 0] - r >= 0) & (uv[:, 0] + r <= w) & (uv[:, 1] - r >= 0) & (uv[:, 1] + r <= h)
    return not bool(inside.all())


def accuracy_study(
    camera: CameraConfig,
    target: TargetConfig,
    n_poses: int = 300,
    noise_sigma: float = 2.0,
    seed: int = 0,
    correct_ellipse_bias: bool = True,
    options: RenderOptions | None = None,
) -> dict[str, Any]:
    """Errors of the estimated pose against the rendered one over ``n_poses`` seeded poses.

    ``options`` (default: noise ``noise_sigma`` only) sets the rendering degradations (its own
    noise_sigma then counts). Returns translation errors in mm and rotation errors (angle of
    R_est^T R_true) in mrad: median, p95 and max, overall and per 0.1 m depth bin, and the
    numbers of lost frames: with a dot cut by the image border (a correct loss) and with the
    target wholly in view.
    """
    rng = np.random.default_rng(seed)
    opts = options or RenderOptions(noise_sigma=noise_sigma)
    cam = SyntheticCamera(camera, target, opts, seed=seed + 1)
    rows = []
    lost = out_of_view = 0
    for _ in range(n_poses):
        T = sample_pose(rng)
        tr = TargetTracker(camera, target)
        tr.pose.correct_ellipse_bias = correct_ellipse_bias
        res = tr.process(cam.render(T))
        if not res.ok or res.cMo is None:
            if _cut_by_border(tr, T, camera, target):
                out_of_view += 1  # a correct loss: a dot is not wholly in the image
            else:
                lost += 1
            continue
        dt = np.linalg.norm(res.cMo[:3, 3] - T[:3, 3]) * 1e3  # mm
        dr = np.linalg.norm(thetau_from_rotation(res.cMo[:3, :3].T @ T[:3, :3])) * 1e3  # mrad
        rows.append((T[2, 3], dt, dr))
    a = np.array(rows).reshape(-1, 3)
    bins = {}
    for lo in (0.4, 0.5, 0.6):
        sel = a[(a[:, 0] >= lo) & (a[:, 0] < lo + 0.1)]
        bins[f"{lo:.1f}-{lo + 0.1:.1f} m"] = {
            "n": int(sel.shape[0]),
            "translation_mm": _dist(sel[:, 1]),
            "rotation_mrad": _dist(sel[:, 2]),
        }
    return {
        "poses": n_poses,
        "lost_in_view": lost,
        "lost_out_of_view": out_of_view,
        "render": dataclasses.asdict(opts),
        "distortion": list(camera.distortion),
        "seed": seed,
        "ellipse_correction": correct_ellipse_bias,
        "translation_mm": _dist(a[:, 1]),
        "rotation_mrad": _dist(a[:, 2]),
        "by_depth": bins,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m smvs_cli.vision.accuracy", description=__doc__)
    ap.add_argument("--poses", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise", type=float, default=2.0, help="pixel noise sigma, grey levels")
    ap.add_argument("--camera", default="webcam")
    ap.add_argument("--target", default="screen_square")
    ap.add_argument("--no-correction", action="store_true", help="no ellipse-centre correction")
    ap.add_argument("--gain", type=float, default=1.0)
    ap.add_argument("--offset", type=float, default=0.0)
    ap.add_argument("--blur", type=float, default=0.0, help="Gaussian blur sigma, px")
    ap.add_argument("--background", type=float, default=70.0, help="grey level off the screen")
    ap.add_argument("--distortion", type=float, nargs=5, default=None, metavar="D")
    args = ap.parse_args(argv)
    camera = load_intrinsics(args.camera)
    if args.distortion is not None:
        camera = dataclasses.replace(camera, distortion=tuple(args.distortion))
    opts = RenderOptions(
        noise_sigma=args.noise,
        gain=args.gain,
        offset=args.offset,
        blur_sigma_px=args.blur,
        background_level=args.background,
    )
    out = accuracy_study(
        camera,
        load_target(args.target),
        args.poses,
        args.noise,
        args.seed,
        not args.no_correction,
        opts,
    )
    sys.stdout.write(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
