"""The scenarios of a sweep: the design's points (a grid, one axis at a time, or seeded
uniform draws) times the controllers times the maps, in a fixed order, cut into chunks."""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..config import ConfigError, TaskConfig, validate
from ..core.uncertainty import ERROR_KEYS
from .spec import MAX_SCENARIOS, AxisConfig, SweepSpec

__all__ = ["Scenario", "apply_point", "axis_values", "chunks", "points", "scenarios"]


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One row of the table: its index, law, map, the axes' values and its task config."""

    index: int
    controller: str
    jacobian: str
    point: tuple[tuple[str, float], ...]
    cfg: TaskConfig


def axis_values(ax: AxisConfig) -> tuple[float, ...]:
    """A grid axis' values (``values``, or ``num`` evenly spaced from low to high)."""
    if ax.values is not None:
        return ax.values
    assert ax.low is not None and ax.high is not None and ax.num is not None
    if ax.num == 1:
        return (ax.low,)
    return tuple(float(v) for v in np.linspace(ax.low, ax.high, ax.num))


def points(spec: SweepSpec) -> list[dict[str, float]]:
    """The design's points, each a mapping axis -> value, in the spec's axis order.

    grid: the Cartesian product; each: one axis at a time (the others at the task's own
    value), its first value shared once; random: ``samples`` uniform draws from
    ``numpy.random.default_rng(seed)``, one row of draws per point."""
    names = list(spec.axes)
    if spec.design == "random":
        assert spec.samples is not None
        rng = np.random.default_rng(spec.seed)
        lo = np.array([spec.axes[n].bounds[0] for n in names])
        hi = np.array([spec.axes[n].bounds[1] for n in names])
        draws = rng.uniform(lo, hi, size=(spec.samples, len(names)))
        return [{n: float(v) for n, v in zip(names, row, strict=True)} for row in draws]
    values = {n: axis_values(spec.axes[n]) for n in names}
    if spec.design == "each":
        return [{n: v} for n in names for v in values[n]]
    return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*values.values())]


def apply_point(cfg: TaskConfig, spec: SweepSpec, point: dict[str, float]) -> TaskConfig:
    """``cfg`` with the point's values (errors, ts_s, ka, u_plus_scale)."""
    errors = {k: v for k, v in point.items() if k in ERROR_KEYS}
    changes: dict[str, Any] = {}
    if errors:
        changes["errors"] = dataclasses.replace(cfg.errors, **errors)
    if "ts_s" in point:
        changes["ts_s"] = point["ts_s"]
    if "ka" in point:
        changes["gains"] = dataclasses.replace(cfg.gains, ka=point["ka"])
    if "u_plus_scale" in point:
        changes["u_plus"] = {m: u * point["u_plus_scale"] for m, u in cfg.u_plus.items()}
    if spec.duration_s is not None:
        changes["duration_s"] = spec.duration_s
    return dataclasses.replace(cfg, **changes)


def check_axes(spec: SweepSpec, cfg: TaskConfig, where: str) -> None:
    """Every axis' ends make a valid task (the ranges of conventions §6, the step count):
    refused before any work, naming ``where axes.NAME``."""
    base = apply_point(cfg, spec, {})
    try:
        validate(base, "")
    except ConfigError as exc:
        raise ConfigError(f"{where} duration_s: {exc}") from None
    for name, ax in spec.axes.items():
        for v in ax.bounds:
            if name in ("ts_s", "u_plus_scale") and not v > 0:
                raise ConfigError(f"{where} axes.{name}: must be > 0, got {v:g}")
            try:
                validate(apply_point(cfg, spec, {name: v}), "")
            except ConfigError as exc:
                raise ConfigError(f"{where} axes.{name}: value {v:g}: {exc}") from None


def scenarios(spec: SweepSpec, cfg: TaskConfig, where: str = "sweep:") -> list[Scenario]:
    """Every scenario: for each point, each controller, each map (that order)."""
    check_axes(spec, cfg, where)
    pts = points(spec)
    n = len(pts) * len(spec.controllers) * len(spec.jacobians)
    if n > MAX_SCENARIOS:
        raise ConfigError(f"{where} axes: {n} scenarios, more than {MAX_SCENARIOS}")
    out: list[Scenario] = []
    for pt in pts:
        base = apply_point(cfg, spec, pt)
        for law in spec.controllers:
            for jac in spec.jacobians:
                row_cfg = dataclasses.replace(base, controller=law, jacobian=jac)
                out.append(Scenario(len(out), law, jac, tuple(pt.items()), row_cfg))
    return out


def chunks(scs: Sequence[Scenario], size: int) -> list[list[Scenario]]:
    """Consecutive runs of ``size`` scenarios (the last one shorter)."""
    return [list(scs[i : i + size]) for i in range(0, len(scs), size)]
