"""A scenario: one task config resolved into the models the simulator needs.

Eye-to-hand (docs/beyond.md) is the eye-in-hand loop with the servoed frame renamed: the
target frame O on the flange takes the camera's place (``cMe_true`` is oMe = inv(eMo)), its
desired pose F_M_O*(t) the desired camera pose's (the eye-in-hand task's F_M_C*(t), so the
ideal robot makes the same motion), and the model's error in the fixed camera's pose F_M_C is
folded into the model robot's base, T_F_0' = F_M_C inv(F_M_C_model) T_F_0_model. The
simulator and its kernel then run it unchanged.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..config import (
    CameraConfig,
    ConfigError,
    TargetConfig,
    TaskConfig,
    load_camera,
    load_robot,
    load_target,
)
from ..core.control import LAWS, Gains, Law
from ..core.features import ibvs_points_desired
from ..core.robot import RobotModel, fk
from ..core.spatial import Array, compact_to_matrix, inv_se3
from ..core.trajectory import (
    CircleTrajectory,
    EllipseTrajectory,
    StaticTrajectory,
    Trajectory,
)
from ..core.uncertainty import perturb_cMe, perturb_dh
from ..core.vocab import Features, GainKind, Mount

__all__ = [
    "EYE_TO_HAND_VIEW",
    "KERNEL_BUILT",
    "Scenario",
    "build_scenario",
    "camera_poses",
    "desired_camera_pose",
    "make_trajectory",
]

# The default fixed camera of eye-to-hand, relative to the target's desired pose at t = 0:
# 0.5 m along its z axis, turned about x by pi so that its optical axis looks back at it.
EYE_TO_HAND_VIEW = (0.0, 0.0, 0.5, float(np.pi), 0.0, 0.0)

# What the compiled simulator runs: ``features: ibvs`` and ``switching_gain.kind: adaptive``
# are in core (the kernel's reference) but not yet in the kernel; False refuses them here.
KERNEL_BUILT = {Features.ibvs: True, GainKind.adaptive: True}


@dataclasses.dataclass(frozen=True, eq=False)
class Scenario:
    """Everything one simulated run needs; the plant is ``true_robot``, the controller
    believes ``model_robot`` and ``cMe_model``."""

    cfg: TaskConfig
    law: Law
    gains: Gains
    u_plus: float
    true_robot: RobotModel
    model_robot: RobotModel
    cMe_true: Array
    cMe_model: Array
    cstar_M_o: Array
    trajectory: Trajectory
    camera: CameraConfig
    target: TargetConfig
    # IBVS: the target's points in the desired camera frame, P* = c*M_o P_o (n, 3) (the
    # ``ibvs.points`` first ones); PBVS: all of the target's points, for reference.
    points_desired: Array | None = None
    # eye-to-hand: the fixed camera's true and model poses F_M_C (None eye-in-hand)
    F_M_C_true: Array | None = None
    F_M_C_model: Array | None = None

    @property
    def label(self) -> str:
        parts: list[str] = [self.law.name]
        if self.cfg.features != Features.pbvs:
            parts.append(f"{self.cfg.features}{self.cfg.ibvs.points}")
        if self.cfg.mount != Mount.eye_in_hand:
            parts.append(self.cfg.mount)
        if self.law.sliding:
            parts.append(self.cfg.jacobian)
        errs = self.cfg.errors.nonzero()
        if errs:
            parts.append(",".join(f"{k}={v:g}" for k, v in errs.items()))
        return " ".join(parts)


def make_trajectory(cfg: TaskConfig) -> Trajectory:
    tr = cfg.trajectory
    cstar_M_o = compact_to_matrix(np.asarray(cfg.cstar_M_o))
    if tr.kind == "static":
        if tr.pose is not None:
            return StaticTrajectory(tuple(tr.pose))
        assert tr.desired_camera_pose is not None
        from ..core.spatial import matrix_to_compact

        F_M_O = compact_to_matrix(np.asarray(tr.desired_camera_pose)) @ cstar_M_o
        return StaticTrajectory(tuple(float(x) for x in matrix_to_compact(F_M_O)))
    if tr.kind == "ellipse":
        return EllipseTrajectory()
    if tr.kind == "circle":
        if tr.start_pose is None:
            raise ConfigError("trajectory.start_pose: a circle needs its start pose")
        return CircleTrajectory(tuple(tr.start_pose), tr.radius_m, tr.omega_rad_s, tr.alpha_rad_s2)
    raise ConfigError(f"trajectory.kind: unknown {tr.kind!r}")  # validated earlier


def _refuse_unbuilt(cfg: TaskConfig) -> None:
    """The configs the schema accepts but the compiled simulator does not run yet."""
    if cfg.features == Features.ibvs and not KERNEL_BUILT[Features.ibvs]:
        raise ConfigError(
            "features: 'ibvs' is not in the compiled simulator yet (core has its maths, "
            "smvs_cli.core.features); use 'pbvs'"
        )
    if cfg.switching_gain.kind == GainKind.adaptive and not KERNEL_BUILT[GainKind.adaptive]:
        raise ConfigError(
            "switching_gain.kind: 'adaptive' is not in the compiled simulator yet (core has "
            "its maths, smvs_cli.core.control.adaptive_gain_step); use 'fixed'"
        )


def _eye_to_hand(
    cfg: TaskConfig, cMe: Array, trajectory: Trajectory, model: RobotModel
) -> tuple[Array, Array, Array, Array, RobotModel]:
    """(oMe true, oMe model, F_M_C true, F_M_C model, model robot with the camera's error
    folded into its base) of an eye-to-hand task. (62) perturbs both hand-eye transforms
    of this mount: the target's on the flange (oMe, in cMe's place) and the camera's in F
    (cM_F = inv(F_M_C), the camera's pose relative to the robot as cMe is)."""
    eth, err = cfg.eye_to_hand, cfg.errors
    eMo = inv_se3(cMe) if eth.target_on_flange is None else _pose(eth.target_on_flange)
    oMe = inv_se3(eMo)
    if eth.camera_pose is None:
        F_M_Ostar0 = trajectory.pose(np.array(0.0)) @ inv_se3(_pose(cfg.cstar_M_o))
        F_M_C = F_M_Ostar0 @ _pose(EYE_TO_HAND_VIEW)
    else:
        F_M_C = _pose(eth.camera_pose)
    if not (err.mde or err.mre):
        return oMe, oMe, F_M_C, F_M_C, model
    oMe_model = perturb_cMe(oMe, err.mde, err.mre)
    F_M_C_model = inv_se3(perturb_cMe(inv_se3(F_M_C), err.mde, err.mre))
    # the model's o*M_o = inv(cMo*) inv(F_M_C_model) F_M_E_model eMo_model, with cMo* (the
    # desired target pose, given in the camera frame) = inv(F_M_C) F_M_O*: the kernel's
    # inv(F_M_O*) F_M_E' eMo_model with F_M_E' = F_M_C inv(F_M_C_model) F_M_E_model
    base = F_M_C @ inv_se3(F_M_C_model) @ model.T_F_0
    return oMe, oMe_model, F_M_C, F_M_C_model, model.replace(T_F_0=base)


def _pose(p: object) -> Array:
    return compact_to_matrix(np.asarray(p, dtype=float))


def build_scenario(cfg: TaskConfig) -> Scenario:
    _refuse_unbuilt(cfg)
    robot = RobotModel.from_config(load_robot(cfg.robot))
    camera = load_camera(cfg.camera)
    target = load_target(cfg.target)
    err = cfg.errors
    cMe = compact_to_matrix(np.asarray(camera.cMe))
    g = cfg.gains
    law = LAWS[cfg.controller]
    if cfg.jacobian not in cfg.u_plus and law.sliding:
        raise ConfigError(f"u_plus: no switching gain for Jacobian map {cfg.jacobian!r}")
    cstar_M_o = compact_to_matrix(np.asarray(cfg.cstar_M_o))
    trajectory = make_trajectory(cfg)
    model_robot = perturb_dh(robot, err.dhe) if err.dhe else robot
    F_M_C_true = F_M_C_model = None
    if cfg.mount == Mount.eye_to_hand:
        cMe_true, cMe_model, F_M_C_true, F_M_C_model, model_robot = _eye_to_hand(
            cfg, cMe, trajectory, model_robot
        )
    else:
        cMe_true = cMe
        cMe_model = perturb_cMe(cMe, err.mde, err.mre) if (err.mde or err.mre) else cMe
    points = np.asarray(target.points_m, dtype=float)
    if cfg.features == Features.ibvs:
        points = points[: cfg.ibvs.points]
    return Scenario(
        cfg=cfg,
        law=law,
        gains=Gains(ka=g.ka, kj1=g.kj1_value, kj2=g.kj2),
        u_plus=float(cfg.u_plus.get(cfg.jacobian, 0.0)),
        true_robot=robot,
        model_robot=model_robot,
        cMe_true=cMe_true,
        cMe_model=cMe_model,
        cstar_M_o=cstar_M_o,
        trajectory=trajectory,
        camera=camera,
        target=target,
        points_desired=ibvs_points_desired(cstar_M_o, points),
        F_M_C_true=F_M_C_true,
        F_M_C_model=F_M_C_model,
    )


def desired_camera_pose(sc: Scenario, t: Array) -> tuple[Array, Array]:
    """F_M_C*(t) = F_M_O(t) (c*M_o)^-1 and its inverse, shape (..., 4, 4): the desired pose
    of the servoed frame, the camera's (eye-in-hand) or the flange-carried target's
    (eye-to-hand, F_M_O*(t), the same pose)."""
    F_M_Cstar = sc.trajectory.pose(t) @ inv_se3(sc.cstar_M_o)
    return F_M_Cstar, inv_se3(F_M_Cstar)


def camera_poses(sc: Scenario, q: Array) -> Array:
    """The true pose of the servoed frame at joint angles q (..., 6): (..., 4, 4), F_M_E
    (cMe)^-1 = F_M_C eye-in-hand, F_M_E eMo = F_M_O eye-to-hand."""
    return fk(sc.true_robot, q) @ inv_se3(sc.cMe_true)
