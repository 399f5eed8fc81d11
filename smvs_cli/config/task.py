"""The simulated task's schema (``configs/tasks/*.yaml``, conventions §5, §6)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Annotated, Any

from ..core.vocab import CeLevel, JacobianMap, LawName, Task, names
from .files import load_yaml, resolve_config_path
from .schema import Key, Spec, from_mapping, nonempty, validate

__all__ = [
    "CE_LEVELS",
    "CONTROLLERS",
    "INITIAL_STATES",
    "JACOBIANS",
    "TASKS",
    "TRAJECTORIES",
    "ErrorsConfig",
    "GainsConfig",
    "JacobianParams",
    "Name",
    "Pose",
    "TaskConfig",
    "TrajectoryConfig",
    "check_errors",
    "load_task",
    "replace_task",
    "validate_task",
]

# the choices, from the one vocabulary (smvs_cli/core/vocab.py)
CONTROLLERS = names(LawName)
JACOBIANS = names(JacobianMap)
TASKS = names(Task)
TRAJECTORIES = ("static", "ellipse", "circle")
CE_LEVELS = names(CeLevel)
INITIAL_STATES = ("rest", "sliding")

# ----------------------------------------------------------------------------- shared specs

NAME = Spec(doc="a shipped config's name or a path", check=nonempty)
# A pose in compact notation [x y z alpha gamma theta] (conventions §2): 1 km and 1000 rad
# bound anything a robot cell can mean and keep every product with it finite.
POSE = Spec(length=6, within=1e3, unit="(m, rad)", doc="compact notation")
JOINTS_RAD = Spec(length=6, within=2 * math.pi, unit="rad", doc="A1..A6")
# The circle of Sec 11 (also the real-time config's circle): radius, trapezoidal angular speed.
# A target on a circle of 100 m, turning at 100 rad/s or accelerating at 1e4 rad/s^2, is out
# of every camera's view within one sampling time: these bounds only refuse typos.
CIRCLE_RADIUS = Spec(gt=0.0, le=100.0, unit="m", doc="radius of the circle")
CIRCLE_OMEGA = Spec(gt=0.0, le=100.0, unit="rad/s", doc="top angular speed")
CIRCLE_ALPHA = Spec(gt=0.0, le=1e4, unit="rad/s^2", doc="angular acceleration to the top")
# Modeling errors (conventions §6). The relative ones, ce (59)/(60), te (61), dhe (63) and je
# (65), scale a quantity by 1 + x p_i with every pattern entry p_i = +-1 (SIGMA, the DH and J
# patterns). -1 < x < 10 is the range the CLI has always accepted (--error): at x = -1 the
# factor vanishes on the axes with p_i = +1, and 10 (1000 %) is far beyond any model error;
# between 1 and 10 the quantity changes sign on the axes with p_i = -1 (a stress case, not
# a calibration error). The paper uses 0.1..0.4.
RELATIVE_ERROR = Spec(gt=-1.0, lt=10.0, doc="relative error, 1 = 100 %")


Pose = Annotated[tuple[float, ...], POSE]
Name = Annotated[str, NAME]
RelativeError = Annotated[float, RELATIVE_ERROR]


@dataclasses.dataclass(frozen=True)
class TrajectoryConfig:
    """Target motion. ``kind``: static | ellipse | circle."""

    kind: Annotated[str, Spec(choices=TRAJECTORIES)] = "static"
    # static: either the object pose F_M_O, or the desired camera pose F_M_C* (then
    # F_M_O = F_M_C* cstar_M_o). Compact notation.
    pose: Pose | None = None
    desired_camera_pose: Pose | None = None
    # circle (Sec 11): radius, trapezoidal angular speed profile.
    radius_m: Annotated[float, CIRCLE_RADIUS] = 0.085
    omega_rad_s: Annotated[float, CIRCLE_OMEGA] = 0.1
    alpha_rad_s2: Annotated[float, CIRCLE_ALPHA] = 1.0
    # circle: the object pose at t = 0 (compact notation); the circle lies in its xy plane.
    start_pose: Pose | None = None

    def relations(self, key: Key) -> None:
        if self.kind == "static" and (self.pose is None) == (self.desired_camera_pose is None):
            raise key.error("a static target needs exactly one of 'pose' or 'desired_camera_pose'")


@dataclasses.dataclass(frozen=True)
class GainsConfig:
    ka: Annotated[float, Spec(gt=0.0, unit="1/s", doc="Ka of (29), (33)/(34)")]
    kj2: Annotated[float, Spec(gt=0.0, unit="1/s^2", doc="Kj2 = Ka Kj of (35)")]
    kj1: Annotated[float | None, Spec(gt=0.0, unit="1/s", doc="Kj1; null: 3 sqrt(Kj2)")] = None

    @property
    def kj1_value(self) -> float:
        return 3.0 * math.sqrt(self.kj2) if self.kj1 is None else self.kj1


@dataclasses.dataclass(frozen=True)
class JacobianParams:
    dls_lambda: Annotated[float, Spec(ge=0.0, doc="damping of (48); 0: plain pinv")] = 1e-3
    adjsat_epsilon: Annotated[float, Spec(gt=0.0, doc="saturation of 1/det in (49)")] = 1e12
    # numpy's rcond: singular values below svd_tol times the largest are dropped; at 1 and
    # above every one would be, leaving no map at all
    svd_tol: Annotated[float, Spec(ge=0.0, lt=1.0, doc="relative cut of the SVD")] = 1e-6


@dataclasses.dataclass(frozen=True)
class ErrorsConfig:
    """Modeling errors of Sec 10.3 (conventions §6). All zero: the ideal case."""

    ce: RelativeError = 0.0
    te: RelativeError = 0.0
    # mde: the KR6 R900 reaches 0.9 m; a camera more than 1 m from where the controller
    # believes it is not a hand-eye error but another mount (the paper uses 0.02..0.05 m)
    mde: Annotated[float, Spec(within=1.0, unit="m", doc="camera offset error (62)")] = 0.0
    # mre, qe: angles; beyond +-pi they alias a smaller error (mre enters as Euler angles of
    # cMe, qe as joint offsets; both through sines and cosines only)
    mre: Annotated[float, Spec(within=math.pi, unit="rad", doc="camera rotation (62)")] = 0.0
    dhe: RelativeError = 0.0
    qe: Annotated[float, Spec(within=math.pi, unit="rad", doc="joint offset error (64)")] = 0.0
    je: RelativeError = 0.0

    def nonzero(self) -> dict[str, float]:
        return {k: v for k, v in dataclasses.asdict(self).items() if v != 0.0}


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    task: Annotated[str, Spec(choices=TASKS)]
    robot: Name
    camera: Name
    target: Name
    ts_s: Annotated[float, Spec(gt=0.0, unit="s", doc="sampling time")]
    duration_s: Annotated[float, Spec(gt=0.0, unit="s")]
    q0_rad: Annotated[tuple[float, ...], JOINTS_RAD]
    cstar_M_o: Pose
    trajectory: TrajectoryConfig
    gains: GainsConfig
    u_plus: Annotated[dict[str, float], Spec(keys=JACOBIANS, gt=0.0, doc="u+ per map")]
    controller: Annotated[str, Spec(choices=CONTROLLERS)] = "smc-acc"
    jacobian: Annotated[str, Spec(choices=JACOBIANS)] = "pinv"
    jacobian_params: JacobianParams = dataclasses.field(default_factory=JacobianParams)
    refine_q0: Annotated[bool, Spec(doc="Newton steps on q0 so that e(0) = 0")] = False
    initial_state: Annotated[str, Spec(choices=INITIAL_STATES)] = "rest"
    errors: ErrorsConfig = dataclasses.field(default_factory=ErrorsConfig)
    # Where the low-level error ce acts: "robot" (default) on the signal the robot executes,
    # joint velocity (59) for smc-acc/cont-vel/smc-vel, joint acceleration (60) for
    # smc-jerk/cont-acc; "command": on each law's own commanded signal (conventions §6).
    ce_level: Annotated[str, Spec(choices=CE_LEVELS)] = "robot"

    def relations(self, key: Key) -> None:
        steps = self.duration_s / self.ts_s
        if steps > 5e7:
            raise (key / "duration_s/ts_s").error(f"more than 5e7 steps ({steps:.3g})")


def check_errors(errors: ErrorsConfig, where: str) -> ErrorsConfig:
    """The modeling errors' ranges; ``where`` names them in messages (``--error``)."""
    return validate(errors, where)


def validate_task(cfg: TaskConfig, where: str) -> TaskConfig:
    """Check every value of a task config built in code (``where`` prefixes messages)."""
    return validate(cfg, where)


def load_task(name_or_path: str | Path) -> TaskConfig:
    """Load a task config by shipped name (``tracking``) or path, and validate it."""
    path = resolve_config_path(name_or_path, "tasks")
    return from_mapping(TaskConfig, load_yaml(path), f"{path}:")


def replace_task(cfg: TaskConfig, **changes: Any) -> TaskConfig:
    """A copy of ``cfg`` with ``changes``, validated again."""
    return validate_task(dataclasses.replace(cfg, **changes), "option")
