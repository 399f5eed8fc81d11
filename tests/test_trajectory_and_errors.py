import numpy as np

from smvs_cli.core.robot import RobotModel
from smvs_cli.core.spatial import matrix_to_compact
from smvs_cli.core.trajectory import CircleTrajectory, EllipseTrajectory
from smvs_cli.core.uncertainty import (
    JE_PATTERN,
    SIGMA,
    executed,
    perturb_cMe,
    perturb_dh,
    perturb_jacobian,
    perturb_q,
)


def test_ellipse_starts_at_rest_at_the_printed_pose():
    tr = EllipseTrajectory()
    p0 = tr.compact(0.0)
    np.testing.assert_allclose(p0, [0.652, 0, 0.13, np.pi, 0, np.pi / 2], atol=1e-12)
    h = 1e-4
    vel = (tr.compact(h) - tr.compact(-h)) / (2 * h)
    acc = (tr.compact(h) - 2 * p0 + tr.compact(-h)) / h**2
    np.testing.assert_allclose(vel, 0, atol=1e-7)  # m/s, rad/s
    np.testing.assert_allclose(acc, 0, atol=1e-5)  # m/s^2, rad/s^2


def test_circle_keeps_radius_and_follows_the_trapezoidal_speed():
    tr = CircleTrajectory((0.5, 0.1, 0.2, np.pi, 0.0, 0.3), 0.085, 0.1, 1.0)
    t = np.linspace(0, 20, 2001)
    P = tr.pose(t)[:, :3, 3]
    centre = P[0] - tr.pose(0.0)[:3, :3] @ np.array([0.085, 0, 0])
    np.testing.assert_allclose(np.linalg.norm(P - centre, axis=1), 0.085, atol=1e-12)  # m
    w = np.gradient(tr.angle(t), t)
    assert abs(w[5] - 0.05) < 1e-3  # rad/s at 0.05 s: accelerating at 1 rad/s^2
    np.testing.assert_allclose(w[200:-1], 0.1, atol=1e-9)  # rad/s, cruising
    R = tr.pose(t)[:, :3, :3]
    np.testing.assert_allclose(R, np.broadcast_to(tr.pose(0.0)[:3, :3], R.shape), atol=1e-15)


def test_error_patterns(robot):
    qd = np.array([1.0, -2.0, 3.0, -4.0, 5.0, -6.0])
    np.testing.assert_allclose(executed(qd, 0.2), qd + 0.2 * SIGMA * np.abs(qd))
    np.testing.assert_allclose(perturb_q(np.zeros(6), 0.175), 0.175 * SIGMA)
    m = perturb_dh(robot, 0.2)
    np.testing.assert_allclose(m.d_m, robot.d_m * (1 + 0.2 * np.array([-1, -1, 1, -1, 1, 1])))
    np.testing.assert_allclose(m.a_m, robot.a_m * (1 + 0.2 * np.array([-1, 1, -1, 1, -1, 1])))
    assert isinstance(m, RobotModel)
    c = matrix_to_compact(perturb_cMe(np.eye(4), 0.05, 0.35))
    np.testing.assert_allclose(c, [0.05, -0.05, 0.05, 0.35, -0.35, -0.35], atol=1e-12)
    J = np.ones((6, 6)) * -2.0
    np.testing.assert_allclose(perturb_jacobian(J, 0.3), J + 0.3 * JE_PATTERN * 2.0)


def test_circle_direction_mirrors_the_path_about_the_start_tangent():
    start = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    t = np.linspace(0.0, 5.0, 11)
    ccw = CircleTrajectory(start, 0.085, 0.1, 1.0, 1.0).pose(t)[:, :3, 3]
    cw = CircleTrajectory(start, 0.085, 0.1, 1.0, -1.0).pose(t)[:, :3, 3]
    np.testing.assert_allclose(cw[:, 0], ccw[:, 0], atol=1e-15)  # m
    np.testing.assert_allclose(cw[:, 1], -ccw[:, 1], atol=1e-15)  # m
    assert ccw[-1, 1] > 0 > cw[-1, 1]
