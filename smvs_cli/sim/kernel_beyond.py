"""Compiled stages of the models beyond the paper (docs/beyond.md): the IBVS error and its
point interaction matrix, and one step of the adaptive switching gain.

Like the stages of :mod:`smvs_cli.sim.kernel` they are njit functions on preallocated
arrays, callable from Python, inlined into the step loop, and held to
:mod:`smvs_cli.core` and to independent oracles by ``tests/test_kernel_beyond.py``.

The IBVS stages take what the PBVS stage computes, the relative pose X = c*M_c of the
camera in its desired frame, and the target's points given in the desired camera frame
(P*, constant over a run: the desired pose of the target in the camera is fixed), so that
the loop's measurement and model stages carry over: the points in the camera frame are
P = R^T (P* - t) with X = [R t; 0 1].
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, inline="always")
def _ibvs_error(X, Pstar, npt, e, Pc):
    """e (2 npt,) = s - s*: the normalized image coordinates (x, y) = (X/Z, Y/Z) of the
    points seen from the camera at X = c*M_c, minus those seen from C* (the points P*,
    (npt, 3), in C*). ``Pc`` (npt, 3) receives the points in the camera frame C."""
    for k in range(npt):
        dx = Pstar[k, 0] - X[0, 3]
        dy = Pstar[k, 1] - X[1, 3]
        dz = Pstar[k, 2] - X[2, 3]
        px = X[0, 0] * dx + X[1, 0] * dy + X[2, 0] * dz
        py = X[0, 1] * dx + X[1, 1] * dy + X[2, 1] * dz
        pz = X[0, 2] * dx + X[1, 2] * dy + X[2, 2] * dz
        Pc[k, 0] = px
        Pc[k, 1] = py
        Pc[k, 2] = pz
        e[2 * k] = px / pz - Pstar[k, 0] / Pstar[k, 2]
        e[2 * k + 1] = py / pz - Pstar[k, 1] / Pstar[k, 2]


@njit(cache=True, inline="always")
def _ibvs_interaction(Pc, Pstar, npt, desired_depth, L):
    """L (2 npt, 6): ds/dt = L v_c for points fixed in the scene, v_c = (v, omega) the
    camera's twist in C; per point, at (x, y) = its current image coordinates and depth Z,
    [[-1/Z, 0, x/Z, x y, -(1 + x^2), y], [0, -1/Z, y/Z, 1 + y^2, -x y, -x]]. ``Z`` is the
    point's current depth (``Pc``), or its desired depth (``P*``) when ``desired_depth``."""
    for k in range(npt):
        z = Pc[k, 2]
        x = Pc[k, 0] / z
        y = Pc[k, 1] / z
        if desired_depth:
            z = Pstar[k, 2]
        r = 2 * k
        L[r, 0] = -1.0 / z
        L[r, 1] = 0.0
        L[r, 2] = x / z
        L[r, 3] = x * y
        L[r, 4] = -(1.0 + x * x)
        L[r, 5] = y
        L[r + 1, 0] = 0.0
        L[r + 1, 1] = -1.0 / z
        L[r + 1, 2] = y / z
        L[r + 1, 3] = 1.0 + y * y
        L[r + 1, 4] = -x * y
        L[r + 1, 5] = -x


@njit(cache=True, inline="always")
def _adaptive_gain(K, phi, nf, ts, kbar, epsilon, mu):
    """One explicit Euler step of Plestan et al. (2010), per component of phi:
    dK_i/dt = kbar |phi_i| sign(|phi_i| - epsilon) while K_i > mu, and mu once K_i <= mu
    (which keeps the gain positive). Updates K (nf,) in place."""
    for i in range(nf):
        if K[i] > mu:
            a = abs(phi[i])
            sg = 1.0 if a > epsilon else (-1.0 if a < epsilon else 0.0)
            K[i] += ts * kbar * a * sg
        else:
            K[i] += ts * mu
