"""The ``smvs`` command."""

from __future__ import annotations

import typer

from .. import __version__
from . import bag, hil, robot, target, vision
from .analyze import analyze_cmd
from .bench import bench_cmd
from .reproduce import reproduce_cmd
from .run import run_cmd
from .simulate import simulate_cmd

app = typer.Typer(
    name="smvs",
    help="Sliding-mode visual servoing experiment runner for the KUKA KR6 R900 sixx: "
    "simulate the paper's tasks, run in real time over KUKA RSI, log rosbags, analyze.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.command("simulate")(simulate_cmd)
app.command("bench")(bench_cmd)
app.add_typer(robot.app, name="robot")
app.add_typer(hil.app, name="hil")
app.add_typer(vision.app, name="vision")
app.add_typer(bag.app, name="bag")
app.add_typer(target.app, name="target")
app.command("analyze")(analyze_cmd)
app.command("reproduce")(reproduce_cmd)
app.command("run")(run_cmd)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"smvs {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version."
    ),
) -> None:
    """Sliding-mode visual servoing experiment runner."""


def main() -> None:
    app()
