"""Pure geometric measures of a run, shared by the simulator and the bag analysis."""

from __future__ import annotations

import numpy as np

from .spatial import Array

__all__ = ["path_deviation"]


def path_deviation(p: Array) -> float:
    """Largest distance (m) of the points p (N, 3) from the segment p[0] -> p[-1]."""
    p = np.asarray(p, dtype=float)
    a, b = p[0], p[-1]
    ab = b - a
    L2 = float(ab @ ab)
    if L2 == 0.0:
        return float(np.linalg.norm(p - a, axis=1).max())
    lam = np.clip((p - a) @ ab / L2, 0.0, 1.0)
    return float(np.linalg.norm(p - (a + lam[:, None] * ab), axis=1).max())
