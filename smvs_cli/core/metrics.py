"""The summary metrics of a run, one implementation for the simulator and the bag analysis.

Pure numpy on arrays, no IO. The simulator feeds :class:`ErrorExtrema` every step, a block at a
time; the bag analysis feeds it the logged samples in one block. Both then build the same keys
with :func:`error_summary`, in the order of :data:`METRIC_KEYS` (the key order of
``smvs simulate``'s summary).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .spatial import Array

__all__ = [
    "METRIC_KEYS",
    "ErrorExtrema",
    "diff_norm",
    "error_summary",
    "errors_label",
    "first_inside",
    "norm",
    "path_deviation",
    "reaching_index",
    "sliding_band",
]

METRIC_KEYS = (
    "task",
    "controller",
    "jacobian",
    "command_kind",
    "ts",
    "duration",
    "steps",
    "u_plus",
    "errors",
    "e_norm_initial",
    "e_norm_max",
    "e_norm_final",
    "e_t_max_m",
    "e_r_max_rad",
    "e_t_final_max_m",
    "e_r_final_max_rad",
    "chattering_band",
    "reaching_time_s",
    "phi_abs_max_sm",
    "qd_abs_max",
    "path_deviation_max_m",
    "wall_s",
    "steps_per_s",
)


def norm(x: Array) -> Array:
    """Euclidean norm over the last axis."""
    x = np.asarray(x, dtype=float)
    return np.sqrt(np.einsum("...i,...i->...", x, x))


def diff_norm(t_a: Array, a: Array, t_b: Array, b: Array) -> tuple[Array, Array]:
    """||a(t) - b(t)|| on the common time grid; b is linearly interpolated onto a's instants
    when the grids differ. Returns (t, norm), over the overlap of both time spans."""
    t_a, t_b = np.asarray(t_a, dtype=float), np.asarray(t_b, dtype=float)
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if t_a.shape == t_b.shape and np.allclose(t_a, t_b, rtol=0.0, atol=1e-9):
        return t_a, norm(a - b)
    keep = (t_a >= t_b[0]) & (t_a <= t_b[-1])
    t = t_a[keep]
    bi = np.stack([np.interp(t, t_b, b[:, i]) for i in range(b.shape[1])], axis=1)
    return t, norm(a[keep] - bi)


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


def sliding_band(ts_s: Array | float, u_plus: Array | float) -> Array:
    """The band 2 Ts u+ that counts as "in sliding mode" for every |phi_i| (twice the
    chattering band Ts u+ of (41))."""
    return 2.0 * np.asarray(ts_s, dtype=float) * np.asarray(u_plus, dtype=float)


def first_inside(phi_abs: Array, band: float) -> int | None:
    """Index of the first sample of ``phi_abs`` (N,), the largest |phi_i| of each sample,
    that is inside ``band``; None if there is none."""
    hit = np.flatnonzero(np.asarray(phi_abs) <= band)
    return int(hit[0]) if hit.size else None


def reaching_index(phi: Array, ts_s: float, u_plus: float) -> int | None:
    """First sample where every |phi_i| is inside 2 Ts u+, or None. ``phi``: (N, 6)."""
    return first_inside(np.abs(np.asarray(phi)).max(axis=1), float(sliding_band(ts_s, u_plus)))


def errors_label(errors: Mapping[str, float]) -> str | None:
    """``ce=0.2,qe=0.1`` for the nonzero modeling errors (conventions §6), or None."""
    return ",".join(f"{k}={v:g}" for k, v in errors.items() if v) or None


class ErrorExtrema:
    """Running extrema of B runs over blocks of consecutive samples.

    ``band`` (B,): the sliding band of each run (:func:`sliding_band`; NaN or 0 where the run
    never counts as sliding); ``qd_limit`` (B, 6): joint speed limits for
    ``qd_ratio_max`` (optional). After the updates: ``e_norm_max``, ``e_t_max``, ``e_r_max``,
    ``qd_abs_max``, ``qd_ratio_max`` (B,); ``reach`` (B,) the index of the first sample with
    every |phi_i| inside the band (-1: none yet); ``phi_sm_max`` (B,) the largest |phi_i| from
    that sample on.
    """

    def __init__(self, band: Array, qd_limit: Array | None = None) -> None:
        self.band = np.asarray(band, dtype=float)
        B = self.band.shape[0]
        self.qd_limit = None if qd_limit is None else np.asarray(qd_limit, dtype=float)
        self.samples = 0
        self.e_norm_max = np.zeros(B)
        self.e_t_max = np.zeros(B)
        self.e_r_max = np.zeros(B)
        self.qd_abs_max = np.zeros(B)
        self.qd_ratio_max = np.zeros(B)
        self.reach = np.full(B, -1)
        self.phi_sm_max = np.zeros(B)

    def update(self, e: Array, phi: Array, qd: Array | None) -> None:
        """The next block of samples: e, phi, qd (B, n, 6) (``qd`` None: leave its extrema)."""
        k0 = self.samples
        n = e.shape[1]
        if n == 0:
            return
        en = np.sqrt(np.einsum("bki,bki->bk", e, e))
        np.maximum(self.e_norm_max, en.max(axis=1), out=self.e_norm_max)
        np.maximum(self.e_t_max, np.abs(e[..., :3]).max(axis=(1, 2)), out=self.e_t_max)
        np.maximum(self.e_r_max, np.abs(e[..., 3:]).max(axis=(1, 2)), out=self.e_r_max)
        if qd is not None:
            qdb = np.abs(qd)
            np.maximum(self.qd_abs_max, qdb.max(axis=(1, 2)), out=self.qd_abs_max)
            if self.qd_limit is not None:
                ratio = (qdb / self.qd_limit[:, None]).max(axis=(1, 2))
                np.maximum(self.qd_ratio_max, ratio, out=self.qd_ratio_max)
        pa = np.abs(phi).max(axis=2)  # (B, n)
        for b in range(len(self.band)):
            if self.reach[b] < 0:
                hit = first_inside(pa[b], self.band[b])
                if hit is not None:
                    self.reach[b] = k0 + hit
                    self.phi_sm_max[b] = max(self.phi_sm_max[b], pa[b, hit:].max())
            else:
                self.phi_sm_max[b] = max(self.phi_sm_max[b], pa[b].max())
        self.samples = k0 + n


def error_summary(
    acc: ErrorExtrema,
    b: int,
    e_first: Array,
    e_last: Array,
    chattering_band: float | None,
    reaching_time_s: float | None,
) -> dict[str, float | None]:
    """The error and sliding keys of a summary (``e_norm_initial`` .. ``qd_abs_max``) for run
    ``b`` of ``acc``. ``e_first``, ``e_last`` (6,): the first and last error;
    ``chattering_band`` None for a continuous law; ``reaching_time_s``: the time of sample
    ``acc.reach[b]`` from the start (None: not reached, or not a sliding-mode law)."""
    e_first = np.asarray(e_first, dtype=float)
    e_last = np.asarray(e_last, dtype=float)
    reached = chattering_band is not None and reaching_time_s is not None
    return {
        "e_norm_initial": float(np.linalg.norm(e_first)),
        "e_norm_max": float(acc.e_norm_max[b]),
        "e_norm_final": float(np.linalg.norm(e_last)),
        "e_t_max_m": float(acc.e_t_max[b]),
        "e_r_max_rad": float(acc.e_r_max[b]),
        "e_t_final_max_m": float(np.abs(e_last[:3]).max()),
        "e_r_final_max_rad": float(np.abs(e_last[3:]).max()),
        "chattering_band": chattering_band,
        "reaching_time_s": reaching_time_s if reached else None,
        "phi_abs_max_sm": float(acc.phi_sm_max[b]) if reached else None,
        "qd_abs_max": float(acc.qd_abs_max[b]),
    }
