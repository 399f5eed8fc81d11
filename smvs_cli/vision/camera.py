"""Camera intrinsics for vision: from our camera config or from an OpenCV calibration file.

``load_intrinsics(name_or_path)`` accepts a shipped camera name (``webcam``), one of our camera
YAML files, or an OpenCV calibration file (``cv2.FileStorage`` YAML starting ``%YAML:1.0``, or
XML) with ``camera_matrix`` (3x3) and ``distortion_coefficients`` (4, 5, 8, 12 or 14 values),
and ``image_width`` / ``image_height`` when present.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from ..config import CameraConfig, ConfigError, load_camera
from ..core.spatial import Array

__all__ = [
    "camera_matrix",
    "dist_coeffs",
    "has_distortion",
    "load_intrinsics",
    "load_opencv_calibration",
]

_DIST_LENGTHS = (4, 5, 8, 12, 14)


def camera_matrix(cam: CameraConfig) -> Array:
    """K, shape (3, 3), from the config's fx, fy, u0, v0 (no skew)."""
    return np.array(
        [[cam.fx_px, 0.0, cam.u0_px], [0.0, cam.fy_px, cam.v0_px], [0.0, 0.0, 1.0]], dtype=float
    )


def dist_coeffs(cam: CameraConfig) -> Array:
    """OpenCV distortion coefficients (k1, k2, p1, p2[, k3, ...]), shape (n,); zeros if none."""
    d = np.asarray(cam.distortion, dtype=float)
    return d if d.size else np.zeros(5)


def has_distortion(cam: CameraConfig) -> bool:
    return bool(np.any(np.asarray(cam.distortion, dtype=float) != 0.0))


def _is_opencv_file(path: Path) -> bool:
    if path.suffix.lower() == ".xml":
        return True
    try:
        head = path.read_bytes()[:4096]
    except OSError:
        return False
    return head.lstrip().startswith(b"%YAML") or b"<opencv_storage>" in head


def load_opencv_calibration(path: str | Path, name: str | None = None) -> CameraConfig:
    """Read an OpenCV calibration file (``cv2.FileStorage``) into a ``CameraConfig``."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such calibration file")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # OpenCV's parser errors surface as either
        cause = exc.__cause__ if isinstance(exc, SystemError) and exc.__cause__ else exc
        lines = [ln.strip() for ln in str(cause).splitlines() if ln.strip()]
        msg = lines[-1] if lines else "parse error"
        raise ConfigError(f"{path}: not a readable OpenCV calibration file ({msg})") from None
    try:
        if not fs.isOpened():
            raise ConfigError(f"{path}: not a readable OpenCV calibration file")
        K_node = fs.getNode("camera_matrix")
        if K_node.empty():
            raise ConfigError(f"{path}: camera_matrix: missing")
        K = K_node.mat()
        if K is None or K.shape != (3, 3):
            shape = "none" if K is None else "x".join(str(s) for s in K.shape)
            raise ConfigError(f"{path}: camera_matrix: expected a 3x3 matrix, got {shape}")
        d_node = fs.getNode("distortion_coefficients")
        if d_node.empty():
            dist = np.zeros(5)
        else:
            d = d_node.mat()
            if d is None or d.ndim != 2 or min(d.shape) != 1 or d.size not in _DIST_LENGTHS:
                shape = "none" if d is None else "x".join(str(s) for s in d.shape)
                raise ConfigError(
                    f"{path}: distortion_coefficients: expected a 1xN or Nx1 matrix with N in "
                    f"{_DIST_LENGTHS}, got {shape}"
                )
            dist = d.ravel().astype(float)
        w_node, h_node = fs.getNode("image_width"), fs.getNode("image_height")
        width = int(w_node.real()) if not w_node.empty() else round(2 * K[0, 2] + 1)
        height = int(h_node.real()) if not h_node.empty() else round(2 * K[1, 2] + 1)
    finally:
        fs.release()
    K = K.astype(float)
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ConfigError(f"{path}: camera_matrix: focal lengths must be finite and > 0")
    if abs(K[0, 1]) > 1e-9 or abs(K[1, 0]) > 1e-9 or abs(K[2, 0]) > 1e-9 or abs(K[2, 1]) > 1e-9:
        raise ConfigError(f"{path}: camera_matrix: skew / non-pinhole entries are not supported")
    if width <= 0 or height <= 0:
        raise ConfigError(f"{path}: image_width/image_height must be > 0")
    return CameraConfig(
        name=name or path.stem,
        fx_px=float(K[0, 0]),
        fy_px=float(K[1, 1]),
        u0_px=float(K[0, 2]),
        v0_px=float(K[1, 2]),
        width_px=width,
        height_px=height,
        distortion=tuple(float(v) for v in dist),
    )


def load_intrinsics(name_or_path: str | Path = "webcam") -> CameraConfig:
    """A shipped camera name, one of our camera YAML files, or an OpenCV calibration file."""
    p = Path(name_or_path)
    if p.suffix.lower() in (".xml", ".yml", ".yaml") and not p.is_file():
        raise ConfigError(f"{p}: no such camera or calibration file")
    if p.is_file() and _is_opencv_file(p):
        cfg = load_opencv_calibration(p)
    else:
        cfg = load_camera(name_or_path)
    if len(cfg.distortion) not in (0, *_DIST_LENGTHS):
        raise ConfigError(
            f"{name_or_path}: distortion: expected 0, 4, 5, 8, 12 or 14 values, "
            f"got {len(cfg.distortion)}"
        )
    return dataclasses.replace(cfg)
