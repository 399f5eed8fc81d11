"""``smvs bench``: benchmarks (never timed asserts in tests)."""

from __future__ import annotations

from typing import Annotated

import typer

from .common import user_errors, write_json


def bench_cmd(
    what: Annotated[str, typer.Argument(help="What to benchmark: sim.")] = "sim",
    duration: Annotated[float, typer.Option(help="Simulated seconds per run.")] = 10.0,
    ts: Annotated[float, typer.Option(help="Sampling time (s).")] = 1e-3,
    repeats: Annotated[int, typer.Option(help="Runs of each; medians are reported.")] = 3,
    summary_json: Annotated[str | None, typer.Option(help="JSON to FILE or - (stdout).")] = None,
) -> None:
    """Measure the simulator: single-scenario steps/s and 18-scenario batch scenario-steps/s,
    run alternately (side by side), medians over --repeats."""
    with user_errors():
        if what != "sim":
            raise ValueError(f"unknown benchmark {what!r} (available: sim)")
        if repeats < 1:
            raise ValueError(f"--repeats must be >= 1, got {repeats}")
        from ..sim.bench import bench_simulator

        res = bench_simulator(duration, ts, repeats)
    if summary_json is not None:
        write_json(res, summary_json)
    if summary_json != "-":
        typer.echo(
            f"single scenario: {res['single_steps_per_s_median']:.0f} steps/s (median of "
            f"{repeats}); batch of {res['batch_scenarios']}: "
            f"{res['batch_scenario_steps_per_s_median']:.0f} scenario-steps/s; "
            f"ratio {res['batch_over_single_ratio']:.1f}"
        )
