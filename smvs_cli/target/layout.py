"""What the page draws, in metres: the markers, where they sit on the screen, and the circle law.

The page's JavaScript gets these numbers from :func:`build_page_config`, which takes them from
the same configs the runner reads (the target config, the real-time config's ``circle``), so
the dots on the monitor move by the law of :class:`~smvs_cli.core.trajectory.CircleTrajectory`.
:func:`dot_positions_m` is that law in Python: the reference the browser tests compare with.

Screen coordinates: metres from the centre of the page's viewport, x to the right, y down. They
are the target's own x and y: the dot tracker's convention is the target upright facing the
camera, target x to the right in the image and y down, and a camera that faces the monitor
sees it unmirrored. The circle's direction is about the target's z axis, which points into
the screen (away from the camera): ``direction = -1`` ("clockwise" about z) therefore looks
counter-clockwise to a person facing the monitor.

Placement: a static target is centred. A moving one is placed so that the box its dots sweep
over ``[0, duration_s]`` is centred; with a screen config that box must fit the screen.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from ..config import ConfigError, TargetConfig
from ..core.trajectory import CircleTrajectory
from .screen import ScreenConfig

__all__ = [
    "CircleLaw",
    "PageConfig",
    "build_page_config",
    "circle_law",
    "dot_positions_m",
    "dot_positions_px",
]


class _CircleLike(Protocol):
    # read-only members: a frozen dataclass (the real-time config's CircleConfig) fits
    @property
    def radius_m(self) -> float: ...
    @property
    def omega_rad_s(self) -> float: ...
    @property
    def alpha_rad_s2(self) -> float: ...
    @property
    def direction(self) -> float: ...


@dataclasses.dataclass(frozen=True)
class CircleLaw:
    radius_m: float
    omega_rad_s: float
    alpha_rad_s2: float
    direction: float

    def trajectory(self) -> CircleTrajectory:
        """The runner's motion law with the target's own frame as start pose."""
        return CircleTrajectory(
            (0.0,) * 6, self.radius_m, self.omega_rad_s, self.alpha_rad_s2, self.direction
        )


def circle_law(c: _CircleLike, where: str = "circle") -> CircleLaw:
    """Check a real-time config's ``circle`` (any object with its four fields)."""
    law = CircleLaw(
        float(c.radius_m), float(c.omega_rad_s), float(c.alpha_rad_s2), float(c.direction)
    )
    for key in ("radius_m", "omega_rad_s", "alpha_rad_s2"):
        v = getattr(law, key)
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"{where}.{key}: must be > 0, got {v}")
    if law.direction not in (1.0, -1.0):
        raise ConfigError(f"{where}.direction: must be 1 or -1, got {law.direction}")
    return law


@dataclasses.dataclass(frozen=True)
class PageConfig:
    """Everything the page needs; ``to_json()`` is what its script receives."""

    task: str
    target_name: str
    points_m: tuple[tuple[float, float], ...]  # target x, y (m)
    dot_diameter_m: float
    origin_m: tuple[float, float]  # the target's origin at t = 0, from the viewport centre (m)
    circle: CircleLaw | None
    duration_s: float
    screen: ScreenConfig | None
    guess_width_mm: float  # the calibration bar's first guess: target.screen_size_m[0]
    calibrate: bool = False
    polarity: str = "dark"  # the target's: "light" draws light dots on a dark page

    @property
    def pitch_mm(self) -> tuple[float, float] | None:
        return None if self.screen is None else self.screen.pitch_mm

    def to_json(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "target_name": self.target_name,
            "points_m": [list(p) for p in self.points_m],
            "dot_diameter_m": self.dot_diameter_m,
            "origin_m": list(self.origin_m),
            "circle": None if self.circle is None else dataclasses.asdict(self.circle),
            "duration_s": self.duration_s,
            "pitch_mm": None if self.pitch_mm is None else list(self.pitch_mm),
            "screen_name": None if self.screen is None else self.screen.name,
            "screen_px": None
            if self.screen is None
            else [self.screen.width_px, self.screen.height_px],
            "guess_width_mm": self.guess_width_mm,
            "calibrate": self.calibrate or self.screen is None,
            "polarity": self.polarity,
        }


def _offsets_m(circle: CircleLaw | None, t: ArrayLike) -> np.ndarray:
    """(..., 2) displacement of the target from its t = 0 position (m)."""
    tt = np.asarray(t, dtype=float)
    if circle is None:
        return np.zeros((*tt.shape, 2))
    return circle.trajectory().pose(tt)[..., :2, 3]


def dot_positions_m(cfg: PageConfig, t: ArrayLike) -> np.ndarray:
    """(..., n, 2): the dots' centres at time ``t`` (s since the start), screen metres."""
    pts = np.asarray(cfg.points_m, dtype=float)
    off = _offsets_m(cfg.circle, t)
    return np.asarray(cfg.origin_m) + pts + off[..., None, :]


def dot_positions_px(
    cfg: PageConfig, t: ArrayLike, canvas_px: tuple[int, int], pitch_mm: tuple[float, float]
) -> np.ndarray:
    """(..., n, 2): the dots' centres in the image of a canvas of ``canvas_px`` device pixels,
    with pixel centres at integers (OpenCV's convention: the canvas centre is (w - 1) / 2)."""
    m = dot_positions_m(cfg, t)
    w, h = canvas_px
    centre = np.array([w / 2.0 - 0.5, h / 2.0 - 0.5])
    return centre + m * 1000.0 / np.asarray(pitch_mm)


def build_page_config(
    task: str,
    target: TargetConfig,
    circle: _CircleLike | None,
    duration_s: float,
    screen: ScreenConfig | None,
    calibrate: bool = False,
) -> PageConfig:
    """The page of ``task``: the target's dots, placed; the circle law when it moves."""
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ConfigError(f"duration_s: must be > 0, got {duration_s}")
    pts = tuple((float(p[0]), float(p[1])) for p in target.points_m)
    if any(p[2] != 0.0 for p in target.points_m):
        raise ConfigError(f"target {target.name!r}: a screen shows planar targets only (z = 0)")
    if not target.dot_diameter_m > 0:
        raise ConfigError(f"target {target.name!r}: dot_diameter_m must be > 0")
    law = None if circle is None else circle_law(circle)
    probe = PageConfig(task, target.name, pts, target.dot_diameter_m, (0.0, 0.0), law,
                       duration_s, screen, target.screen_size_m[0] * 1000.0)  # fmt: skip
    n = 1 if law is None else max(2001, int(duration_s * 100) + 1)
    tt = np.linspace(0.0, duration_s, n)
    centres = dot_positions_m(probe, tt).reshape(-1, 2)
    rad = 0.5 * target.dot_diameter_m
    lo, hi = centres.min(axis=0) - rad, centres.max(axis=0) + rad
    origin = -0.5 * (lo + hi)
    if screen is not None:
        span_mm = (hi - lo) * 1000.0
        if span_mm[0] > screen.width_mm or span_mm[1] > screen.height_mm:
            what = "dots" if law is None else f"dots' path over {duration_s:g} s"
            raise ConfigError(
                f"the {what} spans {span_mm[0]:.0f} x {span_mm[1]:.0f} mm, more than the "
                f"screen {screen.name!r} ({screen.width_mm:g} x {screen.height_mm:g} mm)"
            )
    return dataclasses.replace(
        probe,
        origin_m=(float(origin[0]), float(origin[1])),
        calibrate=calibrate,
        polarity=target.polarity,
    )
