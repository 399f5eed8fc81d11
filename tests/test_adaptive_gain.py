"""The adaptive switching gain of Plestan et al. 2010 (docs/beyond.md): a hand-integrated
scalar case, the floor, and the per-component SMC command."""

from __future__ import annotations

import numpy as np

from smvs_cli.core.control import adaptive_gain_step, smc_command, smc_command_gains


def test_scalar_case_integrated_by_hand() -> None:
    """phi constant: above epsilon K grows at kbar |phi| (linear), below it shrinks at the same
    rate until it is at or below mu, then grows by mu Ts a step (back above mu at once)."""
    kbar, eps, mu, ts = 100.0, 0.01, 0.05, 1e-3
    K = np.array([1.0])
    for _ in range(1000):  # 1 s at |phi| = 0.02 > eps: dK/dt = 100 * 0.02 = 2 /s
        K = adaptive_gain_step(K, np.array([-0.02]), ts, kbar, eps, mu)
    assert abs(K[0] - 3.0) < 1e-12  # gain units
    for _ in range(1000):  # 1 s at |phi| = 0.005 < eps: dK/dt = -0.5 /s
        K = adaptive_gain_step(K, np.array([0.005]), ts, kbar, eps, mu)
    assert abs(K[0] - 2.5) < 1e-12
    # phi = 0 gives dK/dt = 0 above mu (|phi| sign(-eps) = 0)
    K0 = K.copy()
    K = adaptive_gain_step(K, np.array([0.0]), ts, kbar, eps, mu)
    assert K[0] == K0[0]
    # at the floor: K <= mu grows by mu Ts whatever phi
    K = adaptive_gain_step(np.array([0.04]), np.array([1e-9]), ts, kbar, eps, mu)
    assert abs(K[0] - (0.04 + mu * ts)) < 1e-15


def test_components_adapt_independently() -> None:
    K = np.array([[1.0, 1.0, 1.0]])
    phi = np.array([[0.02, -0.005, 0.01]])  # above, below and at epsilon
    K1 = adaptive_gain_step(K, phi, 1e-3, 100.0, 0.01, 0.05)
    assert np.allclose(K1, [[1.002, 0.9995, 1.0]], atol=1e-15)


def test_per_component_command() -> None:
    """With K_i = u+ for all i the command is the fixed-gain SMC command; otherwise it is
    -k^-1 M diag(K) sign(phi), checked against the explicit product."""
    rng = np.random.default_rng(3)
    M = rng.normal(size=(2, 6, 8))
    phi = rng.normal(size=(2, 8))
    k = np.array([0.4, 2.0])
    same = smc_command_gains(M, phi, np.full((2, 8), 0.5), k)
    assert np.allclose(same, smc_command(M, phi, 0.5, k), atol=1e-14)
    K = rng.uniform(0.1, 1.0, size=(2, 8))
    u = smc_command_gains(M, phi, K, k)
    for b in range(2):
        oracle = -(M[b] @ np.diag(K[b]) @ np.sign(phi[b])) / k[b]
        assert np.allclose(u[b], oracle, atol=1e-14)
