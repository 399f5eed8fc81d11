"""Metrics of logged runs: pure numpy on arrays, no IO.

The names match ``smvs simulate``'s summary. Computed here from the logged samples (every
``record_interval_s``); the simulator's own summary, computed at every step, travels in the
bag's ``/smvs/run`` record and is reported beside these where they differ in kind (wall time).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..core.metrics import path_deviation
from ..core.spatial import Array

__all__ = [
    "METRIC_KEYS",
    "diff_norm",
    "norm",
    "path_deviation",
    "reaching_index",
    "run_metrics",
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

COMMAND_KIND = {1: "velocity", 2: "acceleration", 3: "jerk"}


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


def reaching_index(phi: Array, ts_s: float, u_plus: float) -> int | None:
    """First sample where every |phi_i| is inside 2 Ts u+ (the simulator's rule), or None."""
    inside = np.abs(np.asarray(phi)).max(axis=1) <= 2.0 * ts_s * u_plus
    hit = np.flatnonzero(inside)
    return int(hit[0]) if hit.size else None


def run_metrics(
    t_s: Array,
    e: Array,
    phi: Array,
    qd: Array,
    camera_p_m: Array | None,
    config: Mapping[str, Any],
    recorded_summary: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The summary metrics of one run from its logged samples.

    ``config`` is the bag's recorded configuration (keys ``task``, ``law``, ``u_plus``);
    ``recorded_summary`` the simulator's summary, from which only the run's cost (steps,
    wall time) is taken.
    """
    task = config.get("task", {})
    law = config.get("law", {})
    sliding = bool(law.get("sliding", False))
    ts = float(task.get("ts_s", np.nan))
    u_plus = float(config.get("u_plus", 0.0))
    t_s = np.asarray(t_s, dtype=float)
    e = np.asarray(e, dtype=float)
    phi = np.asarray(phi, dtype=float)
    en = norm(e)
    reach = reaching_index(phi, ts, u_plus) if sliding else None
    errs = {k: v for k, v in task.get("errors", {}).items() if v}
    rec = recorded_summary or {}
    return {
        "task": task.get("task"),
        "controller": law.get("name"),
        "jacobian": task.get("jacobian"),
        "command_kind": COMMAND_KIND.get(int(law.get("order", 0))),
        "ts": ts,
        "duration": float(t_s[-1] - t_s[0]),
        "steps": rec.get("steps"),
        "u_plus": u_plus if sliding else None,
        "errors": ",".join(f"{k}={v:g}" for k, v in errs.items()) or None,
        "e_norm_initial": float(en[0]),
        "e_norm_max": float(en.max()),
        "e_norm_final": float(en[-1]),
        "e_t_max_m": float(np.abs(e[:, :3]).max()),
        "e_r_max_rad": float(np.abs(e[:, 3:]).max()),
        "e_t_final_max_m": float(np.abs(e[-1, :3]).max()),
        "e_r_final_max_rad": float(np.abs(e[-1, 3:]).max()),
        "chattering_band": ts * u_plus if sliding else None,
        "reaching_time_s": float(t_s[reach] - t_s[0]) if reach is not None else None,
        "phi_abs_max_sm": float(np.abs(phi[reach:]).max()) if reach is not None else None,
        "qd_abs_max": float(np.abs(np.asarray(qd)).max()),
        "path_deviation_max_m": (
            path_deviation(camera_p_m) if camera_p_m is not None and len(camera_p_m) > 1 else None
        ),
        "wall_s": rec.get("wall_s"),
        "steps_per_s": rec.get("steps_per_s"),
        "sample_interval_s": float(np.median(np.diff(t_s))) if len(t_s) > 1 else None,
        "samples": len(t_s),
    }
