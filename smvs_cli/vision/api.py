"""What the ``smvs vision`` commands call: render a frame to a file, detect in files/streams."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..config import CameraConfig, load_target
from ..core.spatial import compact_to_matrix
from ..errors import InputError
from .camera import load_intrinsics
from .imageheader import image_size
from .render import RenderOptions, SyntheticCamera
from .sources import IMAGE_SUFFIXES, VIDEO_SUFFIXES, open_source
from .tracking import TargetTracker

__all__ = ["detect_sources", "render_to_file"]

MAX_POSE_M = 1e3  # a target farther than 1 km is not seen by any camera
MAX_ANGLE_RAD = 1e3


def render_to_file(
    target_pose: Sequence[float],
    out: str | Path,
    camera: str | Path = "webcam",
    target: str | Path = "screen_square",
    options: RenderOptions | None = None,
    seed: int | None = None,
) -> Path:
    """Render the target at ``target_pose`` (compact notation, target in camera frame, m/rad)
    and write it as an 8-bit grayscale image (format from the suffix of ``out``)."""
    import cv2

    if len(target_pose) != 6:
        raise InputError(
            f"--target-pose needs 6 values (x y z alpha gamma theta), got {len(target_pose)}"
        )
    for i, v in enumerate(target_pose):
        name, bound, unit = "XYZABC"[i], *((MAX_POSE_M, "m") if i < 3 else (MAX_ANGLE_RAD, "rad"))
        if not abs(v) <= bound:  # (also False for NaN)
            raise InputError(
                f"--target-pose {name}: must be a finite number within +-{bound:g} {unit}, got {v}"
            )
    cam = load_intrinsics(camera)
    tgt = load_target(target)
    img = SyntheticCamera(cam, tgt, options, seed).render(
        compact_to_matrix(np.asarray(target_pose))
    )
    out = Path(out)
    if out.suffix.lower() not in IMAGE_SUFFIXES:
        raise InputError(
            f"{out}: unknown image format {out.suffix!r} (use {', '.join(IMAGE_SUFFIXES)})"
        )
    if not out.parent.is_dir():
        raise OSError(f"{out.parent}: no such folder")
    try:
        ok = cv2.imwrite(str(out), img)
    except cv2.error as exc:
        raise OSError(
            f"{out}: cannot write the image ({str(exc).strip().splitlines()[-1]})"
        ) from None
    if not ok:
        raise OSError(f"{out}: cannot write the image")
    return out


def _image_files(spec: str | Path) -> list[Path]:
    """The image files a source spec names (as ``open_source`` reads them), [] otherwise."""
    s = str(spec)
    if s.startswith("webcam:") or s.isdigit():
        return []
    p = Path(spec)
    if p.is_dir():
        return sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
    if p.suffix.lower() in VIDEO_SUFFIXES or not p.is_file():
        return []
    return [p]


def check_image_headers(spec: str | Path, cam: CameraConfig) -> None:
    """Refuse, before anything is decoded, an image file whose header declares another size
    than the camera's (a small file can declare a huge image)."""
    for p in _image_files(spec):
        try:
            size = image_size(p)
        except OSError as exc:
            raise OSError(f"{p}: cannot read the image ({exc.strerror or exc})") from None
        if size is not None and size != (cam.width_px, cam.height_px):
            raise InputError(
                f"{p}: frame is {size[0]}x{size[1]} px (from its header), the camera config "
                f"says {cam.width_px}x{cam.height_px}"
            )


def detect_sources(
    sources: Sequence[str | Path],
    camera: str | Path = "webcam",
    target: str | Path = "screen_square",
    max_frames: int | None = None,
    max_reproj_px: float = 0.5,
) -> Iterator[dict[str, Any]]:
    """Per frame of each source: the dots, the pose, the reprojection error, ``ok``/``lost``.

    A source is an image file (one frame, detected afresh), a folder of images or a video file
    (tracked frame to frame) or ``webcam:N`` (tracked; ``max_frames`` frames, default 30).
    All sources are opened (and so checked) before the first frame is processed.
    """
    cam = load_intrinsics(camera)
    tgt = load_target(target)
    for s in sources:
        check_image_headers(s, cam)
    opened = []
    try:
        for s in sources:
            opened.append(open_source(s, cam))
        for s, src in zip(sources, opened, strict=True):
            tracker = TargetTracker(cam, tgt, max_reproj_px=max_reproj_px)
            limit = max_frames
            if limit is None and str(s).startswith("webcam:"):
                limit = 30
            for n, frame in enumerate(src):
                if limit is not None and n >= limit:
                    break
                res = tracker.process(frame.image)
                yield {"source": str(s), "frame": frame.index, "t_s": frame.t_s, **res.to_dict()}
    finally:
        for src in opened:
            src.close()
