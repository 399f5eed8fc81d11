"""Simulator benchmark: single-scenario steps/s and batch scenario-steps/s, side by side."""

from __future__ import annotations

import dataclasses
import math
import statistics

from ..config import ErrorsConfig, TaskConfig, load_task, replace_task
from ..errors import InputError
from ..experiments import paper
from .simulator import simulate

__all__ = ["SimBench", "bench_simulator", "error_case_batch"]


@dataclasses.dataclass(frozen=True)
class SimBench:
    """``smvs bench sim``: the task, sampling time ``ts`` (s), simulated ``duration`` (s) and
    steps per run, the repeats; the single run's steps/s (median and each run), the batch's
    scenario count, its scenario-steps/s (median and each run), the same scenarios run one
    after another (each alone, sum of steps over sum of walls; median and each run), batch
    over single and batch over one-after-another (the ratios of the medians); then the
    single run of each variant of the loop (:data:`VARIANTS`: PBVS with the fixed and the
    adaptive gain, IBVS with 4 and 3 points), run alternately with the others, its steps/s
    (median and each run) and its median over PBVS fixed's."""

    task: str
    ts: float
    duration: float
    steps: int
    repeats: int
    single_steps_per_s_median: float
    single_steps_per_s_runs: tuple[float, ...]
    batch_scenarios: int
    batch_scenario_steps_per_s_median: float
    batch_scenario_steps_per_s_runs: tuple[float, ...]
    sequential_scenario_steps_per_s_median: float
    sequential_scenario_steps_per_s_runs: tuple[float, ...]
    batch_over_single_ratio: float
    batch_over_sequential_ratio: float
    variants: tuple[str, ...] = ()
    variant_steps_per_s_median: tuple[float, ...] = ()
    variant_steps_per_s_runs: tuple[tuple[float, ...], ...] = ()
    variant_over_pbvs_fixed_ratio: tuple[float, ...] = ()


VARIANTS = ("pbvs-fixed", "pbvs-adaptive", "ibvs-4", "ibvs-3")


def variant_config(base: TaskConfig, name: str) -> TaskConfig:
    """The tracking run (smc-acc, J^+) of variant ``name`` (:data:`VARIANTS`); the adaptive
    gain with the task's parameters (the shipped ones: docs/beyond.md, section 3)."""
    cfg = dataclasses.replace(base, controller="smc-acc", jacobian="pinv")
    if name == "pbvs-adaptive":
        sg = dataclasses.replace(cfg.switching_gain, kind="adaptive")
        return replace_task(cfg, switching_gain=sg)
    if name.startswith("ibvs-"):
        ibvs = dataclasses.replace(cfg.ibvs, points=int(name[5:]))
        return replace_task(cfg, features="ibvs", ibvs=ibvs)
    return cfg


def error_case_batch(base: TaskConfig, order: str = "acc") -> list[TaskConfig]:
    """The 18 scenarios of Fig 10 (acc) or Fig 11 (jerk): 6 cases x {SMC J+, SMC J^T, cont},
    the cases of ``data/reference/paper_claims.yaml`` in its order (conventions §6)."""
    smc, cont = ("smc-acc", "cont-vel") if order == "acc" else ("smc-jerk", "cont-acc")
    out = []
    for errs in paper().error_cases.values():
        e = ErrorsConfig(**errs)
        for ctl, jac in ((smc, "pinv"), (smc, "transpose"), (cont, "pinv")):
            out.append(replace_task(base, controller=ctl, jacobian=jac, errors=e))
    return out


def bench_simulator(duration_s: float = 10.0, ts_s: float = 1e-3, repeats: int = 3) -> SimBench:
    """Median over ``repeats`` of: one tracking run (smc-acc, pinv), the 18-scenario batch and
    the same 18 scenarios run one at a time, run alternately so that all see the same machine
    load."""
    if not (math.isfinite(ts_s) and ts_s > 0 and math.isfinite(duration_s)):
        raise InputError(f"ts_s and duration_s must be finite, ts_s > 0; got {ts_s}, {duration_s}")
    if duration_s < ts_s:
        raise InputError(f"duration_s {duration_s} s is shorter than one sampling time {ts_s} s")
    if repeats < 1:
        raise InputError(f"repeats must be >= 1, got {repeats}")
    base = replace_task(load_task("tracking"), duration_s=duration_s, ts_s=ts_s)
    single_cfg = variant_config(base, VARIANTS[0])  # PBVS, fixed gain: the single run
    batch = error_case_batch(base)
    variant_cfgs = [variant_config(base, v) for v in VARIANTS[1:]]
    single, multi, seq = [], [], []
    others: list[list[float]] = [[] for _ in variant_cfgs]
    for _ in range(repeats):
        r = simulate([single_cfg])
        single.append(r.steps / r.wall_s)
        rb = simulate(batch)
        multi.append(rb.steps * len(batch) / rb.wall_s)
        runs = [simulate([c]) for c in batch]
        seq.append(sum(x.steps for x in runs) / sum(x.wall_s for x in runs))
        for vals, cfg in zip(others, variant_cfgs, strict=True):
            rv = simulate([cfg])
            vals.append(rv.steps / rv.wall_s)
    var = [single, *others]  # the first variant is the single run, not measured twice
    v_med = [statistics.median(v) for v in var]
    s_med = statistics.median(single)
    m_med = statistics.median(multi)
    q_med = statistics.median(seq)
    return SimBench(
        task="tracking",
        ts=ts_s,
        duration=duration_s,
        steps=round(duration_s / ts_s),
        repeats=repeats,
        single_steps_per_s_median=s_med,
        single_steps_per_s_runs=tuple(single),
        batch_scenarios=len(batch),
        batch_scenario_steps_per_s_median=m_med,
        batch_scenario_steps_per_s_runs=tuple(multi),
        sequential_scenario_steps_per_s_median=q_med,
        sequential_scenario_steps_per_s_runs=tuple(seq),
        batch_over_single_ratio=m_med / s_med,
        batch_over_sequential_ratio=m_med / q_med,
        variants=VARIANTS,
        variant_steps_per_s_median=tuple(v_med),
        variant_steps_per_s_runs=tuple(tuple(v) for v in var),
        variant_over_pbvs_fixed_ratio=tuple(v / v_med[0] for v in v_med),
    )
