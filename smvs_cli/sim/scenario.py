"""A scenario: one task config resolved into the models the simulator needs."""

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
from ..core.robot import RobotModel, fk
from ..core.spatial import Array, compact_to_matrix, inv_se3
from ..core.trajectory import (
    CircleTrajectory,
    EllipseTrajectory,
    StaticTrajectory,
    Trajectory,
)
from ..core.uncertainty import perturb_cMe, perturb_dh

__all__ = ["Scenario", "build_scenario", "camera_poses", "desired_camera_pose", "make_trajectory"]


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

    @property
    def label(self) -> str:
        parts: list[str] = [self.law.name]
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


def build_scenario(cfg: TaskConfig) -> Scenario:
    robot = RobotModel.from_config(load_robot(cfg.robot))
    camera = load_camera(cfg.camera)
    target = load_target(cfg.target)
    err = cfg.errors
    cMe = compact_to_matrix(np.asarray(camera.cMe))
    g = cfg.gains
    law = LAWS[cfg.controller]
    if cfg.jacobian not in cfg.u_plus and law.sliding:
        raise ConfigError(f"u_plus: no switching gain for Jacobian map {cfg.jacobian!r}")
    return Scenario(
        cfg=cfg,
        law=law,
        gains=Gains(ka=g.ka, kj1=g.kj1_value, kj2=g.kj2),
        u_plus=float(cfg.u_plus.get(cfg.jacobian, 0.0)),
        true_robot=robot,
        model_robot=perturb_dh(robot, err.dhe) if err.dhe else robot,
        cMe_true=cMe,
        cMe_model=perturb_cMe(cMe, err.mde, err.mre) if (err.mde or err.mre) else cMe,
        cstar_M_o=compact_to_matrix(np.asarray(cfg.cstar_M_o)),
        trajectory=make_trajectory(cfg),
        camera=camera,
        target=target,
    )


def desired_camera_pose(sc: Scenario, t: Array) -> tuple[Array, Array]:
    """F_M_C*(t) = F_M_O(t) (c*M_o)^-1 and its inverse, shape (..., 4, 4)."""
    F_M_Cstar = sc.trajectory.pose(t) @ inv_se3(sc.cstar_M_o)
    return F_M_Cstar, inv_se3(F_M_Cstar)


def camera_poses(sc: Scenario, q: Array) -> Array:
    """The true camera pose F_M_C = F_M_E (cMe)^-1 at joint angles q (..., 6): (..., 4, 4)."""
    return fk(sc.true_robot, q) @ inv_se3(sc.cMe_true)
