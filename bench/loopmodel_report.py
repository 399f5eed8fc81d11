"""Print the loop model's verdicts at the tracking task's q(0) (docs/realtime-loop.md).

PYTHONPATH=. python bench/loopmodel_report.py
"""

from __future__ import annotations

import numpy as np

from smvs_cli.config import load_camera, load_robot
from smvs_cli.config.rsi import load_rsi
from smvs_cli.core.features import interaction_matrix
from smvs_cli.core.loopmodel import (
    ESTIMATES,
    LoopParams,
    closed_loop_matrix,
    simulate,
    spectral_radius,
)
from smvs_cli.core.robot import RobotModel, fk_chain, flange_jacobian
from smvs_cli.core.spatial import compact_to_matrix, twist_transform
from smvs_cli.core.uncertainty import perturb_jacobian


def _modes(A: np.ndarray, ts: float) -> tuple[float, float, float]:
    """(spectral radius, largest |lambda| of an oscillatory mode, its period in s)."""
    lam = np.linalg.eigvals(A)
    osc = lam[np.abs(np.angle(lam)) > 2 * np.pi / 50]  # period under 5 s
    z = osc[np.argmax(np.abs(osc))]
    return float(np.abs(lam).max()), float(abs(z)), 2 * np.pi * ts / abs(float(np.angle(z)))


def main() -> None:
    robot = RobotModel.from_config(load_robot())
    cam = load_camera("webcam")
    q0 = np.asarray(load_rsi("default").emulator.q0_rad)
    cVe = twist_transform(compact_to_matrix(np.asarray(cam.cMe)))
    J = interaction_matrix(np.zeros(6), np.eye(4)) @ cVe @ flange_jacobian(fk_chain(robot, q0))
    Jw = perturb_jacobian(J, 0.3)
    M = np.linalg.pinv(Jw)
    mismatch = float(np.abs(np.linalg.eigvals(M @ (Jw - J))).max())
    print("max |eig J_w^+ (J_w - J)|", round(mismatch, 3))
    print("eig J_w^+ J", np.round(np.linalg.eigvals(M @ J), 3))
    print("\nsense_delay_s  je   estimate    rho     |osc|   period_s")
    for d in (0.0, 0.01, 0.018, 0.03):
        for je in (0.0, 0.1, 0.2, 0.3):
            for est in ESTIMATES:
                p = LoopParams(sense_delay=d)
                rho, mag, per = _modes(closed_loop_matrix(J, perturb_jacobian(J, je), p, est), p.ts)
                print(f"{d:13.3f}  {je:.1f}  {est:10s}  {rho:.4f}  {mag:.4f}  {per:.2f}")
    p = LoopParams()
    jes = np.linspace(0.0, 0.3, 301)
    rho = [
        spectral_radius(closed_loop_matrix(J, perturb_jacobian(J, je), p, "current")) for je in jes
    ]
    cross = jes[np.argmax(np.array(rho) > 1.0)]
    print(f"\ncurrent estimate, default params: rho crosses 1 at je = {cross:.3f}")
    vmax, amax = 0.1 * robot.qd_max_rad_s, 0.25 * robot.qdd_max_rad_s2
    for est in ESTIMATES:
        t, _q, v = simulate(J, Jw, p, est, np.full(6, 1e-3), 300, amax, vmax)
        last = t > t[-1] - 3.0
        a6 = v[last, 5]
        zc = t[last][1:][np.sign(a6[1:]) != np.sign(a6[:-1])]
        per = 2 * float(np.mean(np.diff(zc))) if len(zc) > 2 else float("nan")
        print(
            f"simulate {est:10s} je 0.3, 30 s from 1 mrad: max|qd| last 3 s "
            f"{np.abs(v[last]).max(axis=0).round(3)} rad/s, A6 period {per:.2f} s"
        )


if __name__ == "__main__":
    main()
