import cv2
import numpy as np
import pytest

from smvs_cli.core.features import interaction_matrix, pbvs_features
from smvs_cli.core.spatial import (
    compact_to_matrix,
    inv_se3,
    l_thetau,
    matrix_to_compact,
    rot_x,
    rot_y,
    rot_z,
    thetau_from_rotation,
    thetau_to_rotation,
    twist_transform,
)


def random_thetau(rng, n, theta_max=np.pi):
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u * rng.uniform(0, theta_max, size=(n, 1))


def test_compact_notation_is_trans_rx_ry_rz(rng):
    p = rng.uniform(-1.2, 1.2, size=6)
    T = compact_to_matrix(p)
    expected = rot_x(p[3]) @ rot_y(p[4]) @ rot_z(p[5])
    np.testing.assert_allclose(T[:3, :3], expected, atol=1e-15)
    np.testing.assert_allclose(T[:3, 3], p[:3])
    np.testing.assert_allclose(matrix_to_compact(T), p, atol=1e-12)  # m, rad


def test_inverse_of_rigid_transform(rng):
    T = compact_to_matrix(rng.uniform(-2, 2, size=(10, 6)))
    np.testing.assert_allclose(inv_se3(T) @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-12)


@pytest.mark.parametrize("theta_max", [1e-9, 1e-4, 1.0, np.pi - 1e-3])
def test_thetau_round_trip(rng, theta_max):
    tu = random_thetau(rng, 200, theta_max)
    back = thetau_from_rotation(thetau_to_rotation(tu))
    np.testing.assert_allclose(back, tu, atol=1e-9)  # rad


def test_thetau_near_pi_has_the_right_axis(rng):
    tu = random_thetau(rng, 50, 1.0)
    tu = tu / np.linalg.norm(tu, axis=1, keepdims=True) * (np.pi - 1e-7)
    back = thetau_from_rotation(thetau_to_rotation(tu))
    np.testing.assert_allclose(back, tu, atol=1e-6)  # rad


def test_l_thetau_against_numerical_derivative(rng):
    # d(theta u)/dt = L_thetau w for R(t) = R0 exp([w t]x), w in the moving frame
    dt = 1e-7
    for tu in random_thetau(rng, 30, 3.0):
        w = rng.normal(size=3)
        R0 = thetau_to_rotation(tu)
        R1 = R0 @ thetau_to_rotation(w * dt)
        num = (thetau_from_rotation(R1) - thetau_from_rotation(R0)) / dt
        np.testing.assert_allclose(l_thetau(tu) @ w, num, atol=1e-5)  # rad/s


def test_interaction_matrix_against_numerical_derivative(rng):
    """ds/dt = L_s v_c for a camera moving with twist v_c expressed in C."""
    dt = 1e-7
    for _ in range(20):
        F_M_Cstar = compact_to_matrix(rng.uniform(-1, 1, size=6))
        F_M_C = compact_to_matrix(rng.uniform(-1, 1, size=6))
        v = rng.normal(size=6)
        s0, X = pbvs_features(F_M_C, F_M_Cstar)
        step = np.eye(4)
        step[:3, :3] = thetau_to_rotation(v[3:] * dt)
        step[:3, 3] = v[:3] * dt
        s1, _ = pbvs_features(F_M_C @ step, F_M_Cstar)
        np.testing.assert_allclose(interaction_matrix(s0, X) @ v, (s1 - s0) / dt, atol=2e-5)


def _rotation_about(w, angle):
    """cv2.Rodrigues: the rotation by ``angle`` (rad) about the unit axis ``w`` (an independent
    closed form, not this package's theta-u)."""
    R, _ = cv2.Rodrigues(np.asarray(w, dtype=float).reshape(3, 1) * angle)
    return R


def test_twist_transform_gives_the_velocities_of_the_points_of_a_rigid_body(rng):
    """Oracle: a rigid body moves so that, in frame b, it turns at w_b (rad/s) about b's
    origin while that point moves at v_b (m/s); the twist (v_b, w_b) in b. Seen from frame a
    (aMb fixed), a point of the body at x_a moves at v_a + w_a x x_a for the twist in a; that
    velocity is taken by central differences of the transformed positions."""
    h = 1e-6  # s
    for _ in range(20):
        aMb = compact_to_matrix(rng.uniform(-1, 1, size=6))
        tw_b = rng.normal(size=6)
        v_b, w_b = tw_b[:3], tw_b[3:]
        speed = np.linalg.norm(w_b)
        body_b = rng.uniform(-1, 1, size=(8, 3))  # points of the body in b at t = 0 (m)

        def in_a(t, aMb=aMb, v_b=v_b, w_b=w_b, speed=speed, body_b=body_b):
            x_b = body_b @ _rotation_about(w_b / speed, speed * t).T + v_b * t
            return x_b @ aMb[:3, :3].T + aMb[:3, 3]

        vel_num = (in_a(h) - in_a(-h)) / (2 * h)  # m/s
        tw_a = twist_transform(aMb) @ tw_b
        vel = tw_a[:3] + np.cross(tw_a[3:], in_a(0.0))
        np.testing.assert_allclose(vel, vel_num, atol=1e-7)  # m/s
        # the angular velocity: the body's rotation over 0.1 s seen in a, a constant rate (the
        # rotation vector of R_a(t) is w_a t while |w_a| t < pi)
        t = 0.1  # s
        Ra = aMb[:3, :3] @ _rotation_about(w_b / speed, speed * t) @ aMb[:3, :3].T
        w_num = cv2.Rodrigues(Ra)[0].ravel() / t
        np.testing.assert_allclose(tw_a[3:], w_num, atol=1e-9)  # rad/s


def test_twist_transform_batches(rng):
    aMb = compact_to_matrix(rng.uniform(-1, 1, size=(5, 6)))
    V = twist_transform(aMb)
    assert V.shape == (5, 6, 6)
    for i in range(5):
        np.testing.assert_array_equal(V[i], twist_transform(aMb[i]))
