"""``smvs robot``: the robot model and its forward kinematics."""

from __future__ import annotations

from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from ..config import load_robot
from ..core.robot import RobotModel, fk
from ..core.spatial import matrix_to_compact
from ..errors import InputError
from .checks import check_number, number
from .common import to_json, user_errors

app = typer.Typer(help="The KR6 R900 sixx model: forward kinematics and parameters.")


@app.command("fk")
def fk_cmd(
    q: Annotated[
        list[float],
        typer.Argument(
            help="Six joint angles A1..A6 (rad, or deg with --deg).", parser=number("Q")
        ),
    ],
    deg: Annotated[bool, typer.Option("--deg", help="Joint angles are in degrees.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    robot: Annotated[str, typer.Option(help="Robot config: shipped name or YAML path.")] = (
        "kr6r900sixx"
    ),
) -> None:
    """Flange pose F_M_E in frame F, compact notation [x y z alpha gamma theta] (m, rad).

    Negative angles need `--` before them: `smvs robot fk -- 0 -0.82 0.79 -0.35 -1.57 -2.09`.
    """
    with user_errors():
        if len(q) != 6:
            raise InputError(f"fk needs 6 joint angles, got {len(q)}")
        for i, v in enumerate(q):
            check_number(f"Q A{i + 1}", v, unit="deg" if deg else "rad")
        model = RobotModel.from_config(load_robot(robot))
        q_rad = np.deg2rad(q) if deg else np.asarray(q, dtype=float)
        pose = matrix_to_compact(fk(model, q_rad))
    if as_json:
        typer.echo(to_json({"q_rad": q_rad, "F_M_E": pose}))
    else:
        typer.echo(" ".join(f"{v:.4f}" for v in pose))


@app.command("info")
def info_cmd(
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    robot: Annotated[str, typer.Option(help="Robot config: shipped name or YAML path.")] = (
        "kr6r900sixx"
    ),
) -> None:
    """Print the model: DH table, joint offsets, base height and joint limits."""
    with user_errors():
        cfg = load_robot(robot)
    if as_json:
        import dataclasses

        typer.echo(to_json(dataclasses.asdict(cfg)))
        return
    out = Console()
    tab = Table(title=f"{cfg.name}: standard DH, theta_i = q_i + offset_i")
    for col in (
        "joint",
        "d (m)",
        "a (m)",
        "alpha (rad)",
        "offset (rad)",
        "q min (deg)",
        "q max (deg)",
        "qd max (deg/s)",
    ):
        tab.add_column(col, justify="right")
    lim = cfg.limits
    for i in range(6):
        tab.add_row(
            f"A{i + 1}",
            f"{cfg.dh.d_m[i]:.3f}",
            f"{cfg.dh.a_m[i]:.3f}",
            f"{cfg.dh.alpha_rad[i]:.4f}",
            f"{cfg.dh.offset_rad[i]:.4f}",
            f"{lim.q_min_deg[i]:.0f}",
            f"{lim.q_max_deg[i]:.0f}",
            f"{lim.qd_max_deg_s[i]:.0f}",
        )
    out.print(tab)
    out.print(f"base: frame F = DH frame 0 + Tz({cfg.base_height_m} m) (ceiling mount)")
