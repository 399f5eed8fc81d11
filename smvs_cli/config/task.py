"""The simulated task's schema (``configs/tasks/*.yaml``, conventions §5, §6)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Annotated, Any

from ..core.vocab import (
    CeLevel,
    Depth,
    Features,
    GainKind,
    JacobianMap,
    LawName,
    Mount,
    Task,
    names,
)
from .files import load_yaml, resolve_config_path
from .schema import Key, Spec, from_mapping, nonempty, validate

__all__ = [
    "CE_LEVELS",
    "CONTROLLERS",
    "DEPTHS",
    "FEATURES",
    "GAIN_KINDS",
    "INITIAL_STATES",
    "JACOBIANS",
    "MOUNTS",
    "TASKS",
    "TRAJECTORIES",
    "ErrorsConfig",
    "EyeToHandConfig",
    "GainsConfig",
    "IbvsConfig",
    "JacobianParams",
    "Name",
    "Pose",
    "SwitchingGainConfig",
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
FEATURES = names(Features)
DEPTHS = names(Depth)
MOUNTS = names(Mount)
GAIN_KINDS = names(GainKind)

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
class IbvsConfig:
    """IBVS features (docs/beyond.md): the normalized image coordinates of the target's
    points. ``points``: 4 (8 features, J_s 8x6) or 3 (the first three of the target's points,
    6 features, square J_s). ``depth``: Z in L_s from the current pose estimate or the
    desired pose."""

    points: Annotated[int, Spec(choices=(4, 3), doc="points used (2 features each)")] = 4
    depth: Annotated[str, Spec(choices=DEPTHS, doc="Z of L_s")] = "current"


@dataclasses.dataclass(frozen=True)
class EyeToHandConfig:
    """A fixed camera observing a target carried by the flange (docs/beyond.md).

    ``camera_pose``: F_M_C of the fixed camera, compact notation; null: on the optical axis of
    the target's desired pose at t = 0, 0.5 m in front of it and looking back at it,
    F_M_O*(0) [0 0 0.5 pi 0 0]. ``target_on_flange``: eMo, compact notation; null: where the
    eye-in-hand camera is mounted, inv(cMe) of the camera config, so that the robot makes the
    eye-in-hand task's motion."""

    camera_pose: Pose | None = None
    target_on_flange: Pose | None = None


@dataclasses.dataclass(frozen=True)
class SwitchingGainConfig:
    """The switching gain u+ of the SMC laws (docs/beyond.md): ``fixed`` (the map's u_plus) or
    ``adaptive``, per component of phi after Plestan, Shtessel, Bregeault and Poznyak, "New
    methodologies for adaptive sliding mode control", Int. J. Control 83(9), 2010:
    dK_i/dt = kbar |phi_i| sign(|phi_i| - epsilon) while K_i > mu, else mu.

    Defaults for the tracking task (Ts = 1 ms, J^+, fixed u+ = 0.5 whose band is about
    Ts u+ = 5e-4 (41)), measured (docs/beyond.md): ``epsilon`` = 1e-4 asks for a band five
    times narrower; ``k0`` = 0.1 starts below the fixed u+ and lets the law raise K where a
    disturbance needs it; ``kbar`` = 100 (1/(s unit of phi)). In discrete time the band is
    about Ts K, so K must stay below about epsilon / Ts (0.1 here): above it |phi| > epsilon
    whatever K does, K grows, the band with it, and the gain runs away. A fast rate makes
    that happen in the reaching phase: kbar = 1e4 drives K to 1e7 and e to 3.5 within the
    10 s task, from any k0. With these defaults the ideal tracking band is 1.5e-4 (fixed:
    5.7e-4) and every case (b)-(f) keeps max ||e|| below 1.6e-4. ``mu`` = 0.01 keeps K
    positive (the law's floor).
    ``k0``: K(0), null: the map's u_plus (the fixed gain that satisfies (22))."""

    kind: Annotated[str, Spec(choices=GAIN_KINDS, doc="fixed or adaptive u+")] = "fixed"
    k0: Annotated[float | None, Spec(gt=0.0, doc="K(0); null: the map's u_plus")] = 0.1
    kbar: Annotated[float, Spec(gt=0.0, le=1e9, doc="adaptation rate of K")] = 100.0
    epsilon: Annotated[float, Spec(gt=0.0, le=1e3, doc="target band of |phi_i|")] = 1e-4
    mu: Annotated[float, Spec(gt=0.0, le=1e3, doc="floor of K")] = 0.01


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
    # Beyond the paper (docs/beyond.md); the defaults are the paper's PBVS eye-in-hand task
    # with a fixed u+.
    features: Annotated[str, Spec(choices=FEATURES, doc="visual features s")] = "pbvs"
    ibvs: IbvsConfig = dataclasses.field(default_factory=IbvsConfig)
    mount: Annotated[str, Spec(choices=MOUNTS, doc="where the camera is")] = "eye-in-hand"
    eye_to_hand: EyeToHandConfig = dataclasses.field(default_factory=EyeToHandConfig)
    switching_gain: SwitchingGainConfig = dataclasses.field(default_factory=SwitchingGainConfig)

    def relations(self, key: Key) -> None:
        steps = self.duration_s / self.ts_s
        if steps > 5e7:
            raise (key / "duration_s/ts_s").error(f"more than 5e7 steps ({steps:.3g})")
        if self.features == Features.ibvs and self.mount == Mount.eye_to_hand:
            raise (key / "features/mount").error(
                "ibvs with eye-to-hand is not built (eye-to-hand is PBVS only), "
                f"got features {self.features!r}, mount {self.mount!r}"
            )
        if (
            self.features == Features.ibvs
            and self.ibvs.points == 4
            and self.jacobian == JacobianMap.adjsat
        ):
            raise (key / "jacobian/ibvs.points").error(
                "adjsat (49) with 4 IBVS points (8 features) is M = 0 identically: J J^T is "
                "8x8 of rank <= 6, so det(J J^T) = 0 and adj(J J^T) = 0 (rank <= n - 2); "
                "use 3 points or another map, got jacobian 'adjsat', ibvs.points 4"
            )
        # imported here: core.control needs numpy, and the config schemas are read by the
        # target page's server, which starts without it (tests/test_target.py)
        from ..core.control import LAWS

        if self.switching_gain.kind == GainKind.adaptive and not LAWS[self.controller].sliding:
            raise (key / "switching_gain.kind/controller").error(
                "an adaptive switching gain needs a sliding-mode law, "
                f"got controller {self.controller!r}"
            )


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
