"""Synthetic calibration views: a chessboard or a symmetric circle grid seen by a camera with
OpenCV distortion, for testing ``smvs vision calibrate`` against a known K and distortion.

Rendering is by inverse mapping, like ``render.SyntheticCamera``: every pixel is sampled S x S
times (``supersample``, default 4), each sample back-projected through the lens (iterative
undistortion, once per camera) and intersected with the board plane; the pixel is the mean of
its samples (box-filter anti-aliasing). The board's inner corners (or circle centres) are at
(i s, j s, 0), i < cols, j < rows, s the square size (the circle spacing); a chessboard has
(cols + 1) x (rows + 1) squares and a white margin of one square around them.

    python -m smvs_cli.vision.boards --out views/ [--views 20] [--seed 0] [--circles]

writes the views as PNG files with ``truth.json`` (K, distortion, the board poses).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..config import CameraConfig
from ..core.spatial import Array, homogeneous, thetau_to_rotation
from ..errors import InputError
from .camera import (
    camera_matrix,
    dist_coeffs,
    has_distortion,
    is_fisheye,
    normalize_points,
    project_points,
)

__all__ = ["Board", "BoardRenderer", "random_board_poses"]


@dataclasses.dataclass(frozen=True)
class Board:
    """``cols`` x ``rows`` inner corners (circles), ``square_m`` apart."""

    cols: int = 9
    rows: int = 6
    square_m: float = 0.025
    circles: bool = False
    circle_radius: float = 0.3  # of the spacing

    def object_points(self) -> Array:
        """(rows * cols, 3) in OpenCV's detection order (row by row), m."""
        j, i = np.mgrid[0 : self.rows, 0 : self.cols]
        return np.stack([i.ravel(), j.ravel(), np.zeros(i.size)], axis=-1) * self.square_m

    def outline(self) -> Array:
        """(4, 3) corners of the board's white area, m."""
        s = self.square_m
        lo, hx, hy = -2 * s, (self.cols + 1) * s, (self.rows + 1) * s
        return np.array([[lo, lo, 0], [hx, lo, 0], [hx, hy, 0], [lo, hy, 0]], dtype=float)

    @property
    def centre(self) -> Array:
        return np.array([(self.cols - 1) / 2, (self.rows - 1) / 2, 0.0]) * self.square_m


class BoardRenderer:
    """8-bit views of ``board`` through ``camera``; ``render(cMb)``, cMb the board pose (4x4)."""

    def __init__(
        self,
        camera: CameraConfig,
        board: Board,
        supersample: int = 4,
        levels: tuple[float, float, float] = (225.0, 35.0, 110.0),  # white, black, background
    ) -> None:

        self.camera, self.board = camera, board
        self.K, self.dist = camera_matrix(camera), dist_coeffs(camera)
        self.fisheye = is_fisheye(camera)
        self.levels = levels
        w, h, s = camera.width_px, camera.height_px, supersample
        self.shape, self.s = (h, w), s
        o = (np.arange(s) + 0.5) / s - 0.5
        u = (np.arange(w)[:, None] + o[None, :]).ravel()  # (w s,)
        v = (np.arange(h)[:, None] + o[None, :]).ravel()  # (h s,)
        uu, vv = np.meshgrid(u, v)  # (h s, w s)
        if has_distortion(camera):
            pts = np.stack([uu.ravel(), vv.ravel()], axis=-1)
            und = normalize_points(pts, self.K, self.dist, self.fisheye).reshape((*uu.shape, 2))
            self._mx, self._my = und[..., 0], und[..., 1]
        else:
            self._mx = (uu - self.K[0, 2]) / self.K[0, 0]
            self._my = (vv - self.K[1, 2]) / self.K[1, 1]

    def render(self, cMb: Array, noise_sigma: float = 0.0, seed: int | None = None) -> NDArray:
        cMb = np.asarray(cMb, dtype=float)
        white, black, bg = self.levels
        b = self.board
        sq = b.square_m
        Hn = np.column_stack([cMb[:3, 0], cMb[:3, 1], cMb[:3, 3]])
        Hi = np.linalg.inv(Hn)
        qz = Hi[2, 0] * self._mx + Hi[2, 1] * self._my + Hi[2, 2]
        front = qz > 1e-12
        with np.errstate(divide="ignore", invalid="ignore"):
            x = (Hi[0, 0] * self._mx + Hi[0, 1] * self._my + Hi[0, 2]) / qz
            y = (Hi[1, 0] * self._mx + Hi[1, 1] * self._my + Hi[1, 2]) / qz
        lo, hx, hy = -2 * sq, (b.cols + 1) * sq, (b.rows + 1) * sq
        on_board = front & (x >= lo) & (x <= hx) & (y >= lo) & (y <= hy)
        img = np.full(x.shape, bg)
        img[on_board] = white
        if b.circles:
            gx = np.clip(np.rint(x / sq), 0, b.cols - 1)
            gy = np.clip(np.rint(y / sq), 0, b.rows - 1)
            r2 = (b.circle_radius * sq) ** 2
            dark = on_board & ((x - gx * sq) ** 2 + (y - gy * sq) ** 2 <= r2)
        else:
            in_sq = (x >= -sq) & (x < b.cols * sq) & (y >= -sq) & (y < b.rows * sq)
            fx, fy = np.floor(x / sq), np.floor(y / sq)
            dark = on_board & in_sq & ((fx + fy) % 2 == 0)
        img[dark] = black
        h, w = self.shape
        s = self.s
        img = img.reshape(h, s, w, s).mean(axis=(1, 3))
        if noise_sigma > 0:
            img = img + noise_sigma * np.random.default_rng(seed).standard_normal(img.shape)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    def project(self, cMb: Array, pts: Array) -> Array:
        """Image points (n, 2) px of board points ``pts`` (n, 3) at pose cMb."""
        import cv2

        rvec, _ = cv2.Rodrigues(np.asarray(cMb, dtype=float)[:3, :3])
        return project_points(pts, rvec, cMb[:3, 3], self.K, self.dist, self.fisheye)


def random_board_poses(
    renderer: BoardRenderer,
    n: int,
    seed: int = 0,
    depth_m: tuple[float, float] = (0.32, 0.5),
    tilt_deg: tuple[float, float] = (15.0, 45.0),
    margin_px: float = 8.0,
) -> list[Array]:
    """``n`` board poses cMb: depth, tilt about a random in-plane axis and roll uniform, the
    board anywhere in the image with its whole white area at least ``margin_px`` inside."""
    rng = np.random.default_rng(seed)
    b, cam = renderer.board, renderer.camera
    out: list[Array] = []
    for _ in range(200 * n):
        if len(out) == n:
            break
        z = rng.uniform(*depth_m)
        phi = rng.uniform(0, 2 * np.pi)
        tilt = math.radians(rng.uniform(*tilt_deg))
        roll = math.radians(rng.uniform(-25.0, 25.0))
        axis = np.array([math.cos(phi), math.sin(phi), 0.0])
        R = thetau_to_rotation(tilt * axis) @ thetau_to_rotation(np.array([0.0, 0.0, roll]))
        u = rng.uniform(0.2, 0.8) * cam.width_px
        v = rng.uniform(0.2, 0.8) * cam.height_px
        ray = np.array([(u - cam.u0_px) / cam.fx_px, (v - cam.v0_px) / cam.fy_px, 1.0])
        t = z * ray - R @ b.centre
        cMb = homogeneous(R, t)
        corners = b.outline() @ R.T + t
        if np.any(corners[:, 2] < 0.1):
            continue
        uv = renderer.project(cMb, b.outline())
        if (
            uv[:, 0].min() < margin_px
            or uv[:, 1].min() < margin_px
            or uv[:, 0].max() > cam.width_px - 1 - margin_px
            or uv[:, 1].max() > cam.height_px - 1 - margin_px
        ):
            continue
        out.append(cMb)
    if len(out) < n:
        raise InputError(f"could not place {n} boards in the image (placed {len(out)})")
    return out


def main(argv: list[str] | None = None) -> None:
    import cv2

    from .camera import load_intrinsics

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="output folder (must not exist)")
    ap.add_argument("--views", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--camera", default="webcam")
    ap.add_argument("--distortion", type=float, nargs=5, default=[-0.25, 0.08, 0.001, -0.0005, 0])
    ap.add_argument("--pattern", default="9x6")
    ap.add_argument("--square-mm", type=float, default=25.0)
    ap.add_argument("--circles", action="store_true")
    ap.add_argument("--noise", type=float, default=1.0, help="pixel noise sigma, grey levels")
    args = ap.parse_args(argv)
    cols, rows = (int(v) for v in args.pattern.lower().split("x"))
    cam = dataclasses.replace(load_intrinsics(args.camera), distortion=tuple(args.distortion))
    board = Board(cols, rows, args.square_mm / 1000.0, args.circles)
    rnd = BoardRenderer(cam, board)
    poses = random_board_poses(rnd, args.views, args.seed)
    args.out.mkdir(parents=True, exist_ok=False)
    for k, cMb in enumerate(poses):
        cv2.imwrite(str(args.out / f"view_{k:02d}.png"), rnd.render(cMb, args.noise, args.seed + k))
    truth = {
        "K": camera_matrix(cam).tolist(),
        "distortion": list(cam.distortion),
        "image_size": [cam.width_px, cam.height_px],
        "board": dataclasses.asdict(board),
        "cMb": [p.tolist() for p in poses],
    }
    (args.out / "truth.json").write_text(json.dumps(truth, indent=1) + "\n")
    print(args.out)


if __name__ == "__main__":
    main()
