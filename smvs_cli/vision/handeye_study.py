"""Accuracy of ``solve_handeye`` on synthetic pairs at a known cMe (the numbers in the README).

    python -m smvs_cli.vision.handeye_study [--poses 20] [--seeds 20] [--sigma-mm 0.2]
        [--sigma-mrad 1] [--camera webcam]

Per seed: ``poses`` camera poses looking at a fixed target from 0.45-0.6 m, tilted 10-30 deg
about random axes and rolled +-40 deg; the joint positions by inverse kinematics of the KR6
(from the positioning task's start, within the joint limits); cMo with Gaussian noise per axis
(``sigma-mm`` on translation, ``sigma-mrad`` on rotation). Prints, per method, the median and
the worst error of cMe (translation mm, rotation mrad) over the seeds, with and without the
least-squares refinement.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from ..config import load_camera, load_robot
from ..core.robot import RobotModel, fk, fk_chain, flange_jacobian
from ..core.spatial import (
    Array,
    compact_to_matrix,
    homogeneous,
    inv_se3,
    rot_z,
    thetau_from_rotation,
    thetau_to_rotation,
)
from .handeye import METHODS, solve_handeye

__all__ = ["Q0", "ik", "pose_error", "synthetic_pairs"]

Q0 = np.array([0.0, -0.82, 0.79, -0.35, -1.57, -2.09])  # the positioning task's start
TILT_DEG = (15.0, 40.0)
ROLL_DEG = 90.0


def ik(robot: RobotModel, T: Array, q: Array) -> Array | None:
    """Joint positions reaching flange pose T (Gauss-Newton from q, steps <= 0.1 rad), or None
    if it does not converge within the joint limits."""
    e = np.ones(6)
    for _ in range(200):
        fr = fk_chain(robot, q)
        d = inv_se3(fr[6]) @ T
        e = np.concatenate([d[:3, 3], thetau_from_rotation(d[:3, :3])])
        if np.linalg.norm(e) < 1e-13:
            break
        dq = np.linalg.lstsq(flange_jacobian(fr), e, rcond=None)[0]
        q = q + dq * min(1.0, 0.1 / float(np.linalg.norm(dq)))
    ok = np.linalg.norm(e) < 1e-10 and np.all((q > robot.q_min_rad) & (q < robot.q_max_rad))
    return q if ok else None


def synthetic_pairs(
    robot: RobotModel,
    cMe: Array,
    n: int = 20,
    seed: int = 0,
    sigma_m: float = 0.2e-3,
    sigma_rad: float = 1e-3,
) -> tuple[Array, Array]:
    """(q (n, 6) rad, noisy cMo (n, 4, 4)): see the module docstring."""
    rng = np.random.default_rng(seed)
    eMc = inv_se3(cMe)
    F_M_O = fk(robot, Q0) @ eMc @ compact_to_matrix([0, 0, 0.5, 0, 0, 0])
    qs: list[Array] = []
    cMos: list[Array] = []
    while len(qs) < n:
        phi, tilt = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(TILT_DEG[0], TILT_DEG[1]))
        R = thetau_to_rotation(tilt * np.array([np.cos(phi), np.sin(phi), 0.0]))
        R = R @ rot_z(np.radians(rng.uniform(-ROLL_DEG, ROLL_DEG)))
        t = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(0.45, 0.6)])
        cMo = homogeneous(R, t)
        q = ik(robot, F_M_O @ inv_se3(cMo) @ cMe, Q0)
        if q is not None:
            qs.append(q)
            cMos.append(cMo)
    q, cMo = np.array(qs), np.array(cMos)
    noise = homogeneous(
        thetau_to_rotation(rng.normal(0, sigma_rad, (n, 3))), rng.normal(0, sigma_m, (n, 3))
    )
    return q, cMo @ noise


def pose_error(est: Array, true: Array) -> tuple[float, float]:
    """(translation mm, rotation mrad) of est^-1 true."""
    d = inv_se3(est) @ true
    return (
        float(np.linalg.norm(d[:3, 3]) * 1e3),
        float(np.linalg.norm(thetau_from_rotation(d[:3, :3])) * 1e3),
    )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=20)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--sigma-mm", type=float, default=0.2)
    ap.add_argument("--sigma-mrad", type=float, default=1.0)
    ap.add_argument("--camera", default="webcam")
    args = ap.parse_args(argv)
    robot = RobotModel.from_config(load_robot())
    cMe = compact_to_matrix(np.array(load_camera(args.camera).cMe))
    errs: dict[str, list[tuple[float, float, float, float]]] = {m: [] for m in METHODS}
    for seed in range(args.seeds):
        q, cMo = synthetic_pairs(
            robot, cMe, args.poses, seed, args.sigma_mm * 1e-3, args.sigma_mrad * 1e-3
        )
        E = fk(robot, q)
        for m in METHODS:
            res = solve_handeye(E, cMo, m)
            errs[m].append((*pose_error(res.cMe, cMe), *pose_error(res.cMe_opencv, cMe)))
    out = {}
    for m, rows in errs.items():
        a = np.array(rows)
        out[m] = {
            key: {"median": float(np.median(a[:, i])), "max": float(a[:, i].max())}
            for i, key in enumerate(("refined_mm", "refined_mrad", "opencv_mm", "opencv_mrad"))
        }
    print(json.dumps({"poses": args.poses, "seeds": args.seeds, "methods": out}, indent=1))


if __name__ == "__main__":
    main()
