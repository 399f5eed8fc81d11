"""``smvs bench sweep``: scenario-steps/s of the local engine and of a two-worker Dask
LocalCluster on the same small sweep, run alternately (side by side), and the overhead per
chunk (the same sweep with one step per scenario). Medians over the repeats; no timed asserts
anywhere."""

from __future__ import annotations

import dataclasses
import statistics
import tempfile
import time
from pathlib import Path

from ..config import load_task
from .design import scenarios
from .engine import prepare_out, run_chunk, run_sweep
from .spec import AxisConfig, SweepSpec, fingerprint

__all__ = ["SweepBench", "bench_spec", "bench_sweep"]

WORKERS = 2


@dataclasses.dataclass(frozen=True)
class SweepBench:
    scenarios: int
    chunks: int
    chunk_size: int
    scenario_steps: int
    repeats: int
    workers: int
    # the chunks' simulation alone (run_chunk: no table, no engine), summed over the chunks
    simulate_only_s_median: float
    local_s_median: float
    local_scenario_steps_per_s_median: float
    dask_s_median: float | None
    dask_scenario_steps_per_s_median: float | None
    # wall per chunk of the same sweep with one step per scenario: what a chunk costs beyond
    # its steps (the batch's set-up, the summary, the CSV file; for Dask also serialization,
    # scheduling and the round trip to the workers)
    local_overhead_per_chunk_s_median: float
    dask_overhead_per_chunk_s_median: float | None
    dask_over_local_ratio: float | None
    cluster_start_s: float | None


def bench_spec(duration: float) -> SweepSpec:
    """The benchmark's sweep: tracking, smc-acc and cont-vel with J^+ and J^T, ce over four
    values: 16 scenarios in 4 chunks (the sampling time: the task's, set by the caller)."""
    return SweepSpec(
        task="tracking",
        controllers=("smc-acc", "cont-vel"),
        jacobians=("pinv", "transpose"),
        axes={"ce": AxisConfig(values=(0.0, 0.1, 0.2, 0.3))},
        duration_s=duration,
        chunk_size=4,
    )


def bench_sweep(duration: float, ts: float, repeats: int, dask: bool = True) -> SweepBench:
    spec = bench_spec(duration)
    cfg = dataclasses.replace(load_task(spec.task), ts_s=ts)
    scs = scenarios(spec, cfg, "bench:")
    fp = fingerprint(spec, cfg)
    one = dataclasses.replace(spec, duration_s=ts)  # one step per scenario
    scs1 = scenarios(one, cfg, "bench:")
    fp1 = fingerprint(one, cfg)
    n_chunks = -(-len(scs) // spec.chunk_size)
    steps = sum(round(s.cfg.duration_s / s.cfg.ts_s) for s in scs)
    run_chunk([scs[0].cfg])  # the kernel compiled (or loaded) before any timing
    sim_t: list[float] = []
    loc_t: list[float] = []
    dask_t: list[float] = []
    over: dict[str, list[float]] = {"local": [], "dask": []}
    cluster = client_addr = None
    start_s = None
    if dask:
        from dask.distributed import LocalCluster

        t0 = time.perf_counter()
        cluster = LocalCluster(
            n_workers=WORKERS, threads_per_worker=1, processes=True, dashboard_address=":0"
        )
        start_s = time.perf_counter() - t0
        client_addr = cluster.scheduler_address
    try:
        with tempfile.TemporaryDirectory() as d:
            for r in range(repeats):
                t0 = time.perf_counter()
                for i in range(0, len(scs), spec.chunk_size):
                    run_chunk([s.cfg for s in scs[i : i + spec.chunk_size]])
                sim_t.append(time.perf_counter() - t0)
                for name, sched, times in (("local", None, loc_t), ("dask", client_addr, dask_t)):
                    if name == "dask" and sched is None:
                        continue
                    plan = prepare_out(
                        Path(d) / f"{name}-{r}", "bench", fp, scs, spec.chunk_size, ["ce"], False
                    )
                    times.append(run_sweep(plan, sched).wall_s)
                    plan = prepare_out(
                        Path(d) / f"{name}-{r}-one", "bench", fp1, scs1, spec.chunk_size, ["ce"],
                        False,
                    )  # fmt: skip
                    over[name].append(run_sweep(plan, sched).wall_s / n_chunks)
    finally:
        if cluster is not None:
            cluster.close()
    sim = statistics.median(sim_t)
    loc = statistics.median(loc_t)
    dk = statistics.median(dask_t) if dask_t else None
    return SweepBench(
        scenarios=len(scs),
        chunks=n_chunks,
        chunk_size=spec.chunk_size,
        scenario_steps=steps,
        repeats=repeats,
        workers=WORKERS,
        simulate_only_s_median=sim,
        local_s_median=loc,
        local_scenario_steps_per_s_median=statistics.median(steps / t for t in loc_t),
        dask_s_median=dk,
        dask_scenario_steps_per_s_median=(
            statistics.median(steps / t for t in dask_t) if dask_t else None
        ),
        local_overhead_per_chunk_s_median=statistics.median(over["local"]),
        dask_overhead_per_chunk_s_median=statistics.median(over["dask"]) if dask_t else None,
        dask_over_local_ratio=loc / dk if dk else None,
        cluster_start_s=start_s,
    )
