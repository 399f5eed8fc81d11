"""Metrics of logged runs: the simulator's summary metrics (:mod:`smvs_cli.core.metrics`, one
implementation for both) computed from a bag's samples and recorded configuration. No IO.

Computed here from the logged samples (every ``record_interval_s``); the simulator's own
summary, computed at every step, travels in the bag's ``/smvs/run`` record and is reported
beside these where they differ in kind (wall time).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..core.control import COMMAND_KIND
from ..core.metrics import (
    METRIC_KEYS,
    ErrorExtrema,
    diff_norm,
    error_summary,
    errors_label,
    norm,
    path_deviation,
    reaching_index,
    sliding_band,
)
from ..core.spatial import Array

__all__ = [
    "METRIC_KEYS",
    "diff_norm",
    "norm",
    "path_deviation",
    "reaching_index",
    "run_metrics",
]


def run_metrics(
    t_s: Array,
    e: Array,
    phi: Array,
    qd: Array,
    camera_p_m: Array | None,
    config: Mapping[str, Any],
    recorded_summary: Mapping[str, Any] | None = None,
    pose_e: Array | None = None,
    gain: Array | None = None,
) -> dict[str, Any]:
    """The summary metrics of one run from its logged samples.

    ``config`` is the bag's recorded configuration (keys ``task``, ``law``, ``u_plus``);
    ``recorded_summary`` the simulator's summary, from which only the run's cost (steps,
    wall time) is taken.

    A run beyond the paper (``pose_e`` given: IBVS, eye-to-hand or an adaptive gain): ``e``,
    ``phi`` (N, nf) are the law's feature error and sliding variable, so ``e_norm_*`` are over
    the features (normalized image units for IBVS) and ``e_t_*``, ``e_r_*`` over the pose
    error ``pose_e`` (N, 6), as the simulator's summary has them; the keys ``features``,
    ``mount``, ``gain_kind``, ``n_features`` and ``gain_max_sm`` (the largest switching gain
    over the sliding phase, from ``gain`` (N, nf)) follow.
    """
    task = config.get("task", {})
    law = config.get("law", {})
    sliding = bool(law.get("sliding", False))
    ts = float(task.get("ts_s", np.nan))
    u_plus = float(config.get("u_plus", 0.0))
    t_s = np.asarray(t_s, dtype=float)
    e = np.asarray(e, dtype=float)
    acc = ErrorExtrema(np.array([sliding_band(ts, u_plus) if sliding else np.nan]))
    acc.update(e[None], np.asarray(phi, dtype=float)[None], np.asarray(qd, dtype=float)[None])
    reach = int(acc.reach[0])
    rec = recorded_summary or {}
    out = {
        "task": task.get("task"),
        "controller": law.get("name"),
        "jacobian": task.get("jacobian"),
        "command_kind": COMMAND_KIND.get(int(law.get("order", 0))),
        "ts": ts,
        "duration": float(t_s[-1] - t_s[0]),
        "steps": rec.get("steps"),
        "u_plus": u_plus if sliding else None,
        "errors": errors_label(task.get("errors", {})),
        **error_summary(
            acc,
            0,
            e[0],
            e[-1],
            ts * u_plus if sliding else None,
            float(t_s[reach] - t_s[0]) if reach >= 0 else None,
        ),
        "path_deviation_max_m": (
            path_deviation(camera_p_m) if camera_p_m is not None and len(camera_p_m) > 1 else None
        ),
        "wall_s": rec.get("wall_s"),
        "steps_per_s": rec.get("steps_per_s"),
        "sample_interval_s": float(np.median(np.diff(t_s))) if len(t_s) > 1 else None,
        "samples": len(t_s),
    }
    if pose_e is None:
        return out
    pe = np.asarray(pose_e, dtype=float)
    out.update(
        e_t_max_m=float(np.abs(pe[:, :3]).max()),
        e_r_max_rad=float(np.abs(pe[:, 3:]).max()),
        e_t_final_max_m=float(np.abs(pe[-1, :3]).max()),
        e_r_final_max_rad=float(np.abs(pe[-1, 3:]).max()),
    )
    g = np.zeros_like(e) if gain is None else np.asarray(gain, dtype=float)
    sg = task.get("switching_gain") or {}
    out.update(
        features=task.get("features", "pbvs"),
        mount=task.get("mount", "eye-in-hand"),
        gain_kind=sg.get("kind", "fixed"),
        n_features=int(e.shape[1]),
        gain_max_sm=float(g[reach:].max()) if sliding and reach >= 0 else None,
    )
    return out
