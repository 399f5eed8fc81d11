import numpy as np
import pytest

from smvs_cli.core.control import (
    LAWS,
    Gains,
    adjugate,
    continuous_command,
    jacobian_map,
    sliding_variable,
    smc_command,
)

G = Gains(ka=0.4, kj1=3 * np.sqrt(0.4), kj2=0.4)


def random_J(rng, cond=10.0):
    U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    S = np.geomspace(1.0, 1.0 / cond, 6)
    return U @ np.diag(S) @ V.T


def test_pinv_and_svd_map_invert_a_regular_jacobian(rng):
    J = random_J(rng)
    for kind in ("pinv", "svd"):
        np.testing.assert_allclose(jacobian_map(J, kind) @ J, np.eye(6), atol=1e-10)


def test_transpose_map():
    J = np.arange(36.0).reshape(6, 6)
    np.testing.assert_array_equal(jacobian_map(J, "transpose"), J.T)


def _tikhonov(J, e, x, lam):
    """||J x - e||^2 + lam^2 ||x||^2, the cost damped least squares minimises."""
    return float(np.sum((J @ x - e) ** 2) + lam**2 * np.sum(x**2))


@pytest.mark.parametrize("cond", [10.0, 1e6])
def test_dls_map_minimises_the_damped_least_squares_cost(rng, cond):
    """Oracle: x = M e minimises ||J x - e||^2 + lam^2 ||x||^2 (Tikhonov): its gradient,
    taken by central differences, vanishes, and every step away costs more."""
    J = random_J(rng, cond)
    lam = 0.3
    M = jacobian_map(J, "dls", dls_lambda=lam)
    h = 1e-5
    for _ in range(10):
        e = rng.normal(size=6)
        x = M @ e
        grad = [
            (_tikhonov(J, e, x + h * d, lam) - _tikhonov(J, e, x - h * d, lam)) / (2 * h)
            for d in np.eye(6)
        ]
        np.testing.assert_allclose(grad, 0.0, atol=1e-8)  # cost per unit of x
        f0 = _tikhonov(J, e, x, lam)
        for d in rng.normal(size=(20, 6)) * 1e-3:
            assert _tikhonov(J, e, x + d, lam) > f0


def test_dls_map_has_the_tikhonov_filter_factors_of_numpys_svd(rng):
    """Oracle: with J = U diag(s) V^T from numpy's SVD, the damped inverse is
    V diag(s / (s^2 + lam^2)) U^T; as lam -> 0 it tends to the inverse."""
    J = random_J(rng, cond=100.0)
    U, sv, Vt = np.linalg.svd(J)
    for lam in (1e-3, 0.05, 0.3, 2.0):
        want = Vt.T @ np.diag(sv / (sv**2 + lam**2)) @ U.T
        np.testing.assert_allclose(jacobian_map(J, "dls", dls_lambda=lam), want, atol=1e-10)
    np.testing.assert_allclose(jacobian_map(J, "dls", dls_lambda=1e-9), np.linalg.inv(J), atol=1e-6)


def test_adjsat_equals_pinv_unsaturated_and_keeps_its_direction_saturated(rng):
    J = random_J(rng, cond=100.0)
    np.testing.assert_allclose(
        jacobian_map(J, "adjsat", adjsat_epsilon=1e30), np.linalg.inv(J), atol=1e-8
    )
    det = np.linalg.det(J @ J.T)
    eps = 0.01 / det  # saturates 1/det to 1 % of its value
    M = jacobian_map(J, "adjsat", adjsat_epsilon=eps)
    np.testing.assert_allclose(M, 0.01 * np.linalg.inv(J), rtol=1e-6)


def test_adjugate_of_singular_matrix(rng):
    A = rng.normal(size=(6, 6))
    A[:, 0] = A[:, 1]  # rank 5
    adj = adjugate(A)
    np.testing.assert_allclose(A @ adj, np.zeros((6, 6)), atol=1e-9)  # A adj(A) = det(A) I = 0
    B = rng.normal(size=(6, 6))
    np.testing.assert_allclose(adjugate(B), np.linalg.det(B) * np.linalg.inv(B), atol=1e-9)


def test_svd_map_truncates_small_singular_values(rng):
    U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    S = np.array([1, 1, 1, 1, 1, 1e-9])
    J = U @ np.diag(S) @ U.T
    M = jacobian_map(J, "svd", svd_tol=1e-6)
    assert np.linalg.norm(M, 2) == pytest.approx(1.0, rel=1e-9)  # not 1e9


def test_sliding_variables():
    e, ed, edd = np.full(6, 1.0), np.full(6, 2.0), np.full(6, 3.0)
    np.testing.assert_allclose(sliding_variable(0, e, ed, edd, G), e)
    np.testing.assert_allclose(sliding_variable(1, e, ed, edd, G), 1 + 0.4 * 2)
    np.testing.assert_allclose(sliding_variable(2, e, ed, edd, G), 1 + G.kj1 * 2 + 0.4 * 3)


def test_smc_command_with_identity_map_is_a_signed_constant():
    phi = np.array([0.3, -0.2, 0.0, 1e-9, -5.0, 2.0])
    u = smc_command(np.eye(6), phi, u_plus=0.5, k=G.ka)
    np.testing.assert_allclose(u, -np.sign(phi) * 0.5 / 0.4)


def test_smc_acc_drives_a_double_integrator_onto_the_surface():
    """e'' = qdd with J = I: phi = e + Ka ed reaches the band Ts u+ and stays there."""
    ts, up = 1e-3, 0.5
    e = np.array([0.01, -0.02, 0.0, 0.005, 0.0, -0.01])
    ed = np.zeros(6)
    phis = []
    for _ in range(5000):
        phi = sliding_variable(1, e, ed, ed, G)
        u = smc_command(np.eye(6), phi, up, G.ka)
        e = e + ts * ed + 0.5 * ts**2 * u
        ed = ed + ts * u
        phis.append(np.abs(phi).max())
    assert max(phis[-2000:]) <= 1.5 * ts * up  # inside the chattering band (41)


def test_continuous_laws_give_the_exponential_error_dynamics():
    e = np.array([0.1, 0, 0, 0, 0, -0.2])
    dsdt = np.array([0.0, 0.05, 0, 0, 0, 0])
    # cont-vel with M = I: qd = -(e/Ka + de/dt), so ed = qd + de/dt = -e/Ka
    qd = continuous_command("cont-vel", np.eye(6), e, np.zeros(6), G, dsdt)
    np.testing.assert_allclose(qd + dsdt, -e / G.ka)
    ed = np.full(6, 0.01)
    jd = np.full(6, 0.002)
    qdd = continuous_command("cont-acc", np.eye(6), e, ed, G, dsdt, jd)
    # edd = qdd + jd + d(ed)/dt  ->  e + Kj1 ed + Kj2 edd = 0
    np.testing.assert_allclose(e + G.kj1 * ed + G.kj2 * (qdd + jd + dsdt), 0, atol=1e-15)


def test_every_law_has_an_equivalent():
    for law in LAWS.values():
        assert law.equivalent in LAWS
