"""Synthetic camera: what a pinhole camera sees of the target screen, 8-bit grayscale.

The scene is a flat screen of ``screen_size_m`` centred on the target origin in the target's
z = 0 plane, light (``screen_level``), with dark dots (``dot_level``) of ``dot_diameter_m`` at
the target points, in front of a uniform background (``background_level``). A target of
``polarity: light`` swaps the two levels: light dots (``screen_level``) on a dark screen
(``dot_level``); ``dark`` and ``auto`` targets are drawn dark on light.

Rendering is by inverse mapping, exact for any pinhole camera with OpenCV distortion (or the
cv2.fisheye equidistant model, ``distortion_model: equidistant``): each pixel
centre is back-projected (undistorted when the camera has distortion) and intersected with the
target plane, so a dot is exactly the projected ellipse of a circle (no polygon approximation).
Pixels cut by an edge (found by a 3x3 morphological band) are anti-aliased by an S x S
supersampling of their area (``supersample``, default 8: coverage resolution 1/64 of a pixel).
Then optional blur (Gaussian, the optics), brightness change (gain, offset), pixel noise
(Gaussian, the sensor) and 8-bit rounding with saturation. Deterministic for a given seed.

Pixel convention (OpenCV's): pixel (u, v) = column u, row v; its centre has coordinates (u, v).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..config import CameraConfig, TargetConfig
from ..core.spatial import Array
from ..errors import InputError
from .camera import (
    camera_matrix,
    dist_coeffs,
    has_distortion,
    is_fisheye,
    normalize_points,
    project_points,
)

__all__ = [
    "MAX_BLUR_PX",
    "MAX_GAIN",
    "MAX_NOISE",
    "MAX_OFFSET",
    "RenderOptions",
    "SyntheticCamera",
    "render_target",
]

# bounds of the degradations: beyond them the image is saturated or flat anyway, and a blur
# sigma of 1e6 px asks OpenCV for a kernel it cannot allocate
MAX_BLUR_PX = 100.0
MAX_NOISE = 1e4
MAX_GAIN = 1e4
MAX_OFFSET = 1e4

Image = NDArray[np.uint8]


@dataclasses.dataclass(frozen=True)
class RenderOptions:
    """Grey levels (0..255), degradations and supersampling of the synthetic camera."""

    screen_level: float = 210.0
    dot_level: float = 40.0
    background_level: float = 70.0
    noise_sigma: float = 0.0  # grey levels, Gaussian, after blur and brightness
    blur_sigma_px: float = 0.0  # Gaussian optics blur, px
    gain: float = 1.0  # brightness change: I' = gain I + offset
    offset: float = 0.0
    supersample: int = 8  # S: edge pixels get S x S samples

    def __post_init__(self) -> None:
        for key, low, high in (
            ("screen_level", 0.0, 255.0),
            ("dot_level", 0.0, 255.0),
            ("background_level", 0.0, 255.0),
            ("noise_sigma", 0.0, MAX_NOISE),
            ("blur_sigma_px", 0.0, MAX_BLUR_PX),
            ("gain", -MAX_GAIN, MAX_GAIN),
            ("offset", -MAX_OFFSET, MAX_OFFSET),
        ):
            val = getattr(self, key)
            if not low <= val <= high:  # (also False for NaN)
                raise InputError(f"{key}: must be a finite number in {low:g}..{high:g}, got {val}")
        if not 1 <= self.supersample <= 32:
            raise InputError(f"supersample must be in 1..32, got {self.supersample}")


class SyntheticCamera:
    """Renders the target seen from the camera; ``render(cMo)`` with cMo the target pose in the
    camera frame (4x4). The pixel grid is precomputed once per camera."""

    def __init__(
        self,
        camera: CameraConfig,
        target: TargetConfig,
        options: RenderOptions | None = None,
        seed: int | None = None,
    ) -> None:
        self.camera = camera
        self.target = target
        self.options = options or RenderOptions()
        self.K = camera_matrix(camera)
        self.dist = dist_coeffs(camera)
        self._distorted = has_distortion(camera)
        self._fisheye = is_fisheye(camera)
        self.width, self.height = camera.width_px, camera.height_px
        if self.width <= 0 or self.height <= 0:
            raise InputError(f"camera resolution must be > 0, got {self.width}x{self.height}")
        self.rng = np.random.default_rng(seed)
        u, v = np.meshgrid(np.arange(self.width, dtype=float), np.arange(self.height, dtype=float))
        mx, my = self._normalize(u.ravel(), v.ravel())
        # float32 for the whole-frame pass (pixel-centre classification only); edge pixels are
        # supersampled in float64
        self._mx = mx.reshape(self.height, self.width).astype(np.float32)
        self._my = my.reshape(self.height, self.width).astype(np.float32)
        self._points = np.asarray(target.points_m, dtype=float).reshape(-1, 3)
        if np.any(np.abs(self._points[:, 2]) > 1e-12):
            raise InputError("the synthetic camera renders planar targets (points with z = 0)")
        self._radius = 0.5 * target.dot_diameter_m
        s = self.options.supersample
        o = (np.arange(s) + 0.5) / s - 0.5
        ou, ov = np.meshgrid(o, o)
        self._sub = np.stack([ou.ravel(), ov.ravel()], axis=-1)  # (S^2, 2) px offsets

    # ------------------------------------------------------------------ geometry

    def _normalize(self, u: Array, v: Array) -> tuple[Array, Array]:
        """Pixel coordinates -> undistorted normalized image coordinates (x/z, y/z)."""
        if not self._distorted:
            return (u - self.K[0, 2]) / self.K[0, 0], (v - self.K[1, 2]) / self.K[1, 1]
        und = normalize_points(np.stack([u, v], axis=-1), self.K, self.dist, self._fisheye)
        return und[:, 0], und[:, 1]

    @staticmethod
    def _plane(Hinv: Array, mx: Array, my: Array) -> tuple[Array, Array, Array]:
        """Target-plane (x, y) hit by the rays (mx, my, 1), and a mask of hits in front."""
        H = Hinv.astype(mx.dtype)
        qz = H[2, 0] * mx + H[2, 1] * my + H[2, 2]  # = 1 / depth of the hit
        front = qz > 1e-12
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            inv = 1.0 / qz
            inv[~front] = 0.0
            qx = (H[0, 0] * mx + H[0, 1] * my + H[0, 2]) * inv
            qy = (H[1, 0] * mx + H[1, 1] * my + H[1, 2]) * inv
        return qx, qy, front

    def _coverage(
        self,
        Hinv: Array,
        rows: Array,
        cols: Array,
        inside: Callable[[Array, Array, Array], NDArray[np.bool_]],
    ) -> Array:
        """Fraction of each pixel (rows[i], cols[i]) covered by ``inside``: S x S samples."""
        u = cols[:, None] + self._sub[None, :, 0]
        v = rows[:, None] + self._sub[None, :, 1]
        mx, my = self._normalize(u.ravel(), v.ravel())
        x, y, front = self._plane(Hinv, mx, my)
        return inside(x, y, front).reshape(u.shape).mean(axis=1)

    @staticmethod
    def _band(mask: NDArray[np.uint8]) -> NDArray[np.bool_]:
        """Pixels whose 3x3 neighbourhood is not uniform: every pixel an edge crosses."""
        import cv2

        k = np.ones((3, 3), np.uint8)
        return cv2.dilate(mask, k) != cv2.erode(mask, k)

    def _dot_roi(self, cMo: Array, center: Array) -> tuple[int, int, int, int] | None:
        """Pixel box (r0, r1, c0, c1) holding the projected dot, or None if not visible."""
        import cv2

        ang = np.linspace(0.0, 2 * np.pi, 24, endpoint=False)
        r = 1.25 * self._radius
        ring = center + np.stack([r * np.cos(ang), r * np.sin(ang), np.zeros_like(ang)], -1)
        P = ring @ cMo[:3, :3].T + cMo[:3, 3]
        if np.any(P[:, 2] <= 1e-6):
            return None
        rvec, _ = cv2.Rodrigues(cMo[:3, :3])
        uv = project_points(ring, rvec, cMo[:3, 3], self.K, self.dist, self._fisheye)
        if not np.all(np.isfinite(uv)):
            return None
        c0 = max(int(np.floor(uv[:, 0].min())) - 3, 0)
        c1 = min(int(np.ceil(uv[:, 0].max())) + 4, self.width)
        r0 = max(int(np.floor(uv[:, 1].min())) - 3, 0)
        r1 = min(int(np.ceil(uv[:, 1].max())) + 4, self.height)
        if c0 >= c1 or r0 >= r1:
            return None
        return r0, r1, c0, c1

    # ------------------------------------------------------------------ rendering

    def render_float(self, cMo: ArrayLike) -> Array:
        """Noise-free, blur-free scene radiance (grey levels, float), shape (height, width)."""
        import cv2

        cMo = np.asarray(cMo, dtype=float)
        if cMo.shape != (4, 4):
            raise InputError(f"cMo must be a 4x4 transform, got shape {cMo.shape}")
        opt = self.options
        screen_level, dot_level = opt.screen_level, opt.dot_level
        if self.target.polarity == "light":  # light dots on a dark screen
            screen_level, dot_level = dot_level, screen_level
        img = np.full((self.height, self.width), opt.background_level, dtype=float)
        Hn = np.column_stack([cMo[:3, 0], cMo[:3, 1], cMo[:3, 3]])
        if abs(np.linalg.det(Hn)) < 1e-12:  # the plane is seen edge-on: nothing visible
            return img
        Hinv = np.linalg.inv(Hn)
        x, y, front = self._plane(Hinv, self._mx, self._my)
        half_w, half_h = 0.5 * self.target.screen_size_m[0], 0.5 * self.target.screen_size_m[1]

        def in_screen(px: Array, py: Array, f: Array) -> NDArray[np.bool_]:
            return f & (np.abs(px) <= half_w) & (np.abs(py) <= half_h)

        scr = in_screen(x, y, front)
        img[scr] = screen_level
        band = self._band(scr.astype(np.uint8))
        rows, cols = np.nonzero(band)
        if rows.size:
            cov = self._coverage(Hinv, rows.astype(float), cols.astype(float), in_screen)
            img[rows, cols] = opt.background_level + (screen_level - opt.background_level) * cov
        r2 = self._radius**2
        for center in self._points:
            roi = self._dot_roi(cMo, center)
            if roi is None:
                continue
            r0, r1, c0, c1 = roi
            cx, cy = center[0], center[1]

            def in_dot(px: Array, py: Array, f: Array, cx: float = cx, cy: float = cy) -> Array:
                return f & ((px - cx) ** 2 + (py - cy) ** 2 <= r2)

            sub = img[r0:r1, c0:c1]
            inside = in_dot(x[r0:r1, c0:c1], y[r0:r1, c0:c1], front[r0:r1, c0:c1])
            cov = inside.astype(float)
            rr, cc = np.nonzero(self._band(inside.astype(np.uint8)))
            if rr.size:
                cov[rr, cc] = self._coverage(
                    Hinv, (rr + r0).astype(float), (cc + c0).astype(float), in_dot
                )
            sub *= 1.0 - cov
            sub += dot_level * cov
        if opt.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), opt.blur_sigma_px, borderType=cv2.BORDER_REPLICATE)
        return img

    def render(self, cMo: ArrayLike, rng: np.random.Generator | None = None) -> Image:
        """8-bit frame of the target at pose cMo (4x4, target in camera frame, m)."""
        opt = self.options
        img = self.render_float(cMo)
        if opt.gain != 1.0 or opt.offset != 0.0:
            img = opt.gain * img + opt.offset
        if opt.noise_sigma > 0:
            gen = self.rng if rng is None else rng
            img = img + opt.noise_sigma * gen.standard_normal(img.shape, dtype=np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def render_target(
    camera: CameraConfig,
    target: TargetConfig,
    cMo: ArrayLike,
    options: RenderOptions | None = None,
    seed: int | None = None,
) -> Image:
    """One frame: ``SyntheticCamera(camera, target, options, seed).render(cMo)``."""
    return SyntheticCamera(camera, target, options, seed).render(cMo)
