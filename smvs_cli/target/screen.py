"""The monitor that shows the target: its size in mm and in px, hence the pixel pitch.

``load_screen(name_or_path)`` reads ``configs/screen/NAME.yaml`` (or a YAML file); unknown keys
are rejected like every other config. Pixels must be square to within ``SQUARE_TOLERANCE``: a
mismatch of the two pitches means a typo (swapped width and height, inches for mm).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ..config import ConfigError, from_mapping, load_yaml, resolve_config_path

__all__ = ["SQUARE_TOLERANCE", "ScreenConfig", "load_screen"]

SQUARE_TOLERANCE = 0.02  # relative difference of the x and y pixel pitches


@dataclasses.dataclass(frozen=True)
class ScreenConfig:
    name: str
    width_mm: float
    height_mm: float
    width_px: int
    height_px: int

    @property
    def pitch_mm(self) -> tuple[float, float]:
        """(x, y) size of one device pixel, mm."""
        return (self.width_mm / self.width_px, self.height_mm / self.height_px)


def validate_screen(cfg: ScreenConfig, where: str) -> ScreenConfig:
    for key in ("width_mm", "height_mm", "width_px", "height_px"):
        if not getattr(cfg, key) > 0:
            raise ConfigError(f"{where} {key}: must be > 0, got {getattr(cfg, key)}")
    px, py = cfg.pitch_mm
    if abs(px / py - 1.0) > SQUARE_TOLERANCE:
        raise ConfigError(
            f"{where} pixels are not square: {px:.4f} mm/px across, {py:.4f} mm/px down "
            "(check width_mm/height_mm against width_px/height_px)"
        )
    return cfg


def load_screen(name_or_path: str | Path) -> ScreenConfig:
    """A shipped screen config by name (``monitor_24in``) or a YAML path, validated."""
    path = resolve_config_path(name_or_path, "screen")
    cfg = from_mapping(ScreenConfig, load_yaml(path), f"{path}:")
    return validate_screen(cfg, f"{path}:")
