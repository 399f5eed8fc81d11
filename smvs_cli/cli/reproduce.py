"""``smvs reproduce``: the paper's simulated experiments, figures and claims."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from .common import err_console, progress_bar, user_errors, write_json


def reproduce_cmd(
    out: Annotated[Path, typer.Option(help="Output folder (bags/, figNN.png, claims).")] = Path(
        "reproduce"
    ),
    only: Annotated[
        str | None,
        typer.Option(help="Comma-separated figure ids to make, e.g. fig02,fig07 (default all)."),
    ] = None,
    summary_json: Annotated[
        str | None, typer.Option(help="Write the report (claims, wall time) as JSON, or -.")
    ] = None,
) -> None:
    """Run every simulated experiment of the paper (Fig 2-12), log each run to OUT/bags/,
    write the figures OUT/fig02.png ... OUT/fig12.png and the claims C1-C7 (OUT/claims.json,
    OUT/claims.md), all computed from the bags."""
    from ..analysis.reproduce import reproduce, select_figures

    with user_errors():
        select_figures(only)  # bad ids fail before any work
        prog = progress_bar(summary_json != "-")
        cmdline = shlex.join(["smvs", *sys.argv[1:]])
        if prog is not None:
            tasks: dict[str, Any] = {}

            def update(done: int, total: int, what: str) -> None:
                if what not in tasks:
                    tasks[what] = prog.add_task(what, total=total)
                prog.update(tasks[what], completed=done, total=total)

            with prog:
                rep = reproduce(out, only, progress=update, command_line=cmdline)
        else:
            rep = reproduce(out, only, command_line=cmdline)
    if summary_json is not None:
        write_json(rep, summary_json)
    if summary_json != "-":
        print_claims(rep)
    if not all(c["pass"] for c in rep["claims"]):
        err_console.print("[bold red]some claims failed[/] (see claims.md)")
        raise typer.Exit(code=1)


def print_claims(rep: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    tab = Table(title=f"claims (wall {rep['wall_s']:.1f} s)")
    for col in ("id", "paper", "threshold", "pass"):
        tab.add_column(col)
    for c in rep["claims"]:
        tab.add_row(c["id"], c["paper"], c["threshold"], "yes" if c["pass"] else "NO")
    con = Console()
    con.print(tab)
    for fid, p in rep["figures"].items():
        con.print(f"{fid}: {p}", highlight=False)
