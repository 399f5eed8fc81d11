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
    "BEYOND_KEYS",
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

# The simulator's keys beyond the paper's (docs/beyond.md), after METRIC_KEYS: the loop
# (features, mount), the switching gain's kind, the number of features (6 PBVS, 8 or 6 IBVS),
# the RMS step-to-step change of the command over the sliding phase (the command's unit) and
# the largest switching gain over it.
BEYOND_KEYS = ("features", "mount", "gain_kind", "n_features", "command_ripple", "gain_max_sm")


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
    that sample on; when the updates give them, ``gain_sm_max`` (B,) the largest switching
    gain from that sample on and :meth:`command_ripple` (the RMS step-to-step change of the
    command over the same samples).

    ``e_t_max`` and ``e_r_max`` are over the pose error (``pose`` of :meth:`update`, e itself
    when it is not given: PBVS), ``e_norm_max`` over the feature error e.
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
        self.gain_sm_max = np.zeros(B)
        self.ripple_ss = np.zeros(B)  # sum of ||u_k - u_{k-1}||^2 over the sliding phase
        self.ripple_n = np.zeros(B, dtype=np.int64)  # and its number of terms
        self._u_last: Array | None = None  # the last command of the previous block (B, m)

    def update(
        self,
        e: Array,
        phi: Array,
        qd: Array | None,
        pose: Array | None = None,
        gain: Array | None = None,
        command: Array | None = None,
    ) -> None:
        """The next block of samples: e, phi (B, n, nf), qd (B, n, 6) (``qd`` None: leave its
        extrema); ``pose`` (B, n, 6) the pose error (t, theta-u; None: e); ``gain`` (B, n, nf)
        the switching gain and ``command`` (B, n, 6) the commanded signal, for
        ``gain_sm_max`` and :meth:`command_ripple` (None: leave them)."""
        k0 = self.samples
        n = e.shape[1]
        if n == 0:
            return
        en = np.sqrt(np.einsum("bki,bki->bk", e, e))
        np.maximum(self.e_norm_max, en.max(axis=1), out=self.e_norm_max)
        p = e if pose is None else pose
        np.maximum(self.e_t_max, np.abs(p[..., :3]).max(axis=(1, 2)), out=self.e_t_max)
        np.maximum(self.e_r_max, np.abs(p[..., 3:]).max(axis=(1, 2)), out=self.e_r_max)
        du2 = None
        if command is not None:
            # ||u_k - u_{k-1}||^2 of the block's samples (NaN for the run's first sample)
            prev = np.full_like(command[:, :1], np.nan) if self._u_last is None else self._u_last
            du = np.diff(np.concatenate([prev, command], axis=1), axis=1)
            du2 = np.einsum("bki,bki->bk", du, du)
            self._u_last = command[:, -1:].copy()
        ga = None if gain is None else np.asarray(gain).max(axis=2)  # (B, n)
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
                if hit is None:
                    continue
                self.reach[b] = k0 + hit
                first, dfirst = hit, hit + 1  # a change counts from the sample after reach
            else:
                first = dfirst = 0
            self.phi_sm_max[b] = max(self.phi_sm_max[b], pa[b, first:].max())
            if ga is not None:
                self.gain_sm_max[b] = max(self.gain_sm_max[b], ga[b, first:].max())
            if du2 is not None and dfirst < n:
                self.ripple_ss[b] += du2[b, dfirst:].sum()
                self.ripple_n[b] += n - dfirst
        self.samples = k0 + n

    def command_ripple(self, b: int) -> float | None:
        """The RMS of ||u_k - u_{k-1}|| over the sliding phase of run ``b`` (the pairs of
        samples from the reaching sample on), in the command's unit; None before two such
        samples (or without ``command`` updates)."""
        if self.ripple_n[b] == 0:
            return None
        return float(np.sqrt(self.ripple_ss[b] / self.ripple_n[b]))


def error_summary(
    acc: ErrorExtrema,
    b: int,
    e_first: Array,
    e_last: Array,
    chattering_band: float | None,
    reaching_time_s: float | None,
    pose_last: Array | None = None,
) -> dict[str, float | None]:
    """The error and sliding keys of a summary (``e_norm_initial`` .. ``qd_abs_max``) for run
    ``b`` of ``acc``. ``e_first``, ``e_last`` (nf,): the first and last feature error;
    ``pose_last`` (6,): the last pose error (t, theta-u), for ``e_t_final_max_m`` and
    ``e_r_final_max_rad`` (None: e_last, PBVS);
    ``chattering_band`` None for a continuous law; ``reaching_time_s``: the time of sample
    ``acc.reach[b]`` from the start (None: not reached, or not a sliding-mode law)."""
    e_first = np.asarray(e_first, dtype=float)
    e_last = np.asarray(e_last, dtype=float)
    p_last = e_last if pose_last is None else np.asarray(pose_last, dtype=float)
    reached = chattering_band is not None and reaching_time_s is not None
    return {
        "e_norm_initial": float(np.linalg.norm(e_first)),
        "e_norm_max": float(acc.e_norm_max[b]),
        "e_norm_final": float(np.linalg.norm(e_last)),
        "e_t_max_m": float(acc.e_t_max[b]),
        "e_r_max_rad": float(acc.e_r_max[b]),
        "e_t_final_max_m": float(np.abs(p_last[:3]).max()),
        "e_r_final_max_rad": float(np.abs(p_last[3:]).max()),
        "chattering_band": chattering_band,
        "reaching_time_s": reaching_time_s if reached else None,
        "phi_abs_max_sm": float(acc.phi_sm_max[b]) if reached else None,
        "qd_abs_max": float(acc.qd_abs_max[b]),
    }
