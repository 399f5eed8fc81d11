"""The maps, drawn from the table (``table.csv``), in the project's matplotlib style.

- ``robustness-AXIS.png``: max ||e|| against the axis' value, one line per controller and
  map (the paper's styles: continuous laws solid, J^+ dashed, J^T dotted); with other axes
  varied too (a grid or a random design), the worst row at each value.
- ``heatmap.png`` (two axes, a grid or random design): max ||e|| over the plane, one panel
  per controller and map.
- ``sliding-AXIS.png``: the phi band ratio ``phi_abs_max_sm / chattering_band`` of the
  sliding-mode laws against the axis, with the line at 1.5 above which sliding is lost (C5's
  factor on the J^+ band; the J^T band is wider, its ratio is above 1.5 without any error).
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..analysis.figures import _plt, _save

__all__ = ["LOSS_RATIO", "boundary", "draw_maps"]

LOSS_RATIO = 1.5  # phi band ratio above which sliding is lost
_STYLES = {"pinv": "--", "transpose": ":", "dls": "-.", "adjsat": (0, (5, 1)), "svd": "-"}


def _label(law: str, jac: str) -> str:
    return f"{law} {'J^+' if jac == 'pinv' else 'J^T' if jac == 'transpose' else jac}"


def _curves(
    rows: Sequence[dict[str, Any]], axis: str, metric: str
) -> dict[tuple[str, str], list[tuple[float, float]]]:
    """Per (controller, map): (axis value, worst metric at it), ascending in the value."""
    worst: dict[tuple[str, str], dict[float, float]] = defaultdict(dict)
    for r in rows:
        x, y = r.get(axis), r.get(metric)
        if not isinstance(x, int | float) or not isinstance(y, int | float):
            continue
        cur = worst[(r["controller"], r["jacobian"])]
        cur[float(x)] = max(cur.get(float(x), -math.inf), float(y))
    return {k: sorted(v.items()) for k, v in worst.items()}


def _line(ax: Any, key: tuple[str, str], pts: list[tuple[float, float]], i: int) -> None:
    law, jac = key
    ax.plot(
        [p[0] for p in pts], [p[1] for p in pts], marker=".", color=f"C{i % 10}",
        linestyle=_STYLES.get(jac, "-") if law.startswith("smc") else "-",
        label=_label(law, jac), linewidth=1.0,
    )  # fmt: skip


def boundary(rows: Sequence[dict[str, Any]], axis: str) -> dict[tuple[str, str], float | None]:
    """Per sliding-mode (controller, map): the smallest axis value whose worst phi band ratio
    is above :data:`LOSS_RATIO` (None: sliding kept over the whole axis)."""
    out: dict[tuple[str, str], float | None] = {}
    for key, pts in _curves(rows, axis, "phi_band_ratio").items():
        out[key] = next((x for x, y in pts if y > LOSS_RATIO), None)
    return out


def _with_axis(rows: Sequence[dict[str, Any]], axis: str) -> list[dict[str, Any]]:
    return [r for r in rows if r.get(axis) is not None]


def draw_maps(rows: Sequence[dict[str, Any]], axes: Sequence[str], out: Path) -> list[Path]:
    """Every map of the table ``rows`` over ``axes`` into ``out``; the files written."""
    plt = _plt()
    written: list[Path] = []
    for axis in axes:
        sub = _with_axis(rows, axis)
        for metric, stem, ylabel in (
            ("e_norm_max", "robustness", "max ||e||"),
            ("phi_band_ratio", "sliding", "phi band ratio"),
        ):
            curves = _curves(sub, axis, metric)
            if not curves:
                continue
            fig, ax = plt.subplots(figsize=(6.0, 3.6), layout="constrained")
            for i, (key, pts) in enumerate(sorted(curves.items())):
                _line(ax, key, pts, i)
            if metric == "phi_band_ratio":
                ax.axhline(LOSS_RATIO, color="k", linewidth=0.8, label="sliding lost above")
            else:
                ax.set_yscale("log")
            ax.set_xlabel(axis)
            ax.set_ylabel(ylabel)
            ax.legend(ncols=2)
            ax.set_title(f"{ylabel} against {axis}")
            written.append(_save(fig, out / f"{stem}-{axis}.png"))
    both = [r for r in rows if all(r.get(a) is not None for a in axes)]
    if len(axes) == 2 and both:  # (design: each has no row with both)
        written.append(_heatmap(plt, both, axes, out / "heatmap.png"))
    return written


def _heatmap(plt: Any, rows: Sequence[dict[str, Any]], axes: Sequence[str], path: Path) -> Path:
    import numpy as np

    a, b = axes
    keys = sorted({(r["controller"], r["jacobian"]) for r in rows})
    n = len(keys)
    cols = min(n, 4)
    fig, grid = plt.subplots(
        math.ceil(n / cols), cols, figsize=(3.0 * cols, 2.6 * math.ceil(n / cols)),
        layout="constrained", squeeze=False,
    )  # fmt: skip
    for ax, key in zip(grid.flat, keys, strict=False):
        sub = [r for r in rows if (r["controller"], r["jacobian"]) == key]
        x = np.array([float(r[a]) for r in sub])
        y = np.array([float(r[b]) for r in sub])
        z = np.array([float(r["e_norm_max"]) for r in sub])
        sc = ax.scatter(x, y, c=np.log10(np.maximum(z, 1e-12)), s=40, marker="s", cmap="viridis")
        fig.colorbar(sc, ax=ax, label="log10 max ||e||")
        ax.set_title(_label(*key))
        ax.set_xlabel(a)
        ax.set_ylabel(b)
    for ax in list(grid.flat)[n:]:
        ax.set_visible(False)
    return _save(fig, path)
