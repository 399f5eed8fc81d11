"""Control laws of conventions §4 and the Jacobian maps M of J_s. Batched over leading axes.

=========  ==================  ============================================================
name       commanded signal    law
=========  ==================  ============================================================
smc-vel    joint velocity      (27)/(28): qd_c = -M sign(e) u+
smc-acc    joint acceleration  (33)/(34): qdd_c = -Ka^-1 M sign(e + Ka ed) u+
smc-jerk   joint jerk          (39)/(40): qddd_c = -Kj2^-1 M sign(e + Kj1 ed + Kj2 edd) u+
cont-vel   joint velocity      (43): qd_c = -M (Ka^-1 e + de/dt)
cont-acc   joint acceleration  (46): qdd_c = -M (Kj2^-1 e + Kj2^-1 Kj1 ed + Jd qd + d(ed)/dt)
=========  ==================  ============================================================
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import InputError
from .spatial import Array
from .vocab import CeLevel, LawName

__all__ = [
    "LAWS",
    "RANK_RTOL",
    "Gains",
    "Law",
    "adaptive_gain_rate",
    "adaptive_gain_step",
    "adjugate",
    "continuous_command",
    "det_from_svd",
    "jacobian_map",
    "robot_level",
    "sliding_variable",
    "smc_command",
    "smc_command_gains",
]


@dataclasses.dataclass(frozen=True)
class Law:
    name: LawName
    order: int  # 1: velocity, 2: acceleration, 3: jerk (the commanded signal)
    sliding: bool  # discontinuous (SMC) or continuous
    surface_order: int  # order of the error dynamics phi: 0 (e), 1 (e + Ka ed), 2
    equivalent: LawName  # the law it is compared with


_L = LawName
LAWS: dict[str, Law] = {
    law.name: law
    for law in (
        Law(_L.smc_vel, 1, True, 0, _L.cont_vel),
        Law(_L.smc_acc, 2, True, 1, _L.cont_vel),
        Law(_L.smc_jerk, 3, True, 2, _L.cont_acc),
        Law(_L.cont_vel, 1, False, 1, _L.smc_acc),
        Law(_L.cont_acc, 2, False, 2, _L.smc_jerk),
    )
}
assert set(LAWS) == set(LawName), "every law of the vocabulary has its entry"

COMMAND_KIND = {1: "velocity", 2: "acceleration", 3: "jerk"}


def robot_level(law: Law, ce_level: str) -> int:
    """Order of the signal the robot's low-level controller executes (and where ``ce`` acts).

    ``command``: the law's own commanded signal. ``robot``: the signal of its velocity- or
    acceleration-controlled robot, (59) or (60): velocity for smc-vel, smc-acc and cont-vel,
    acceleration for smc-jerk and cont-acc. A lower level than the law's order means the
    commanded signal is integrated once before the robot (Sec 3.3).
    """
    if ce_level == CeLevel.command:
        return law.order
    return max(1, law.surface_order)


@dataclasses.dataclass(frozen=True)
class Gains:
    ka: float
    kj1: float
    kj2: float


def adjugate(A: Array) -> Array:
    """adj(A) for square matrices (..., n, n), through the SVD (well defined when singular)."""
    U, S, Vt = np.linalg.svd(A)
    n = S.shape[-1]
    # prod_{j != i} s_j, without dividing by s_i
    prods = np.empty_like(S)
    for i in range(n):
        prods[..., i] = np.prod(np.delete(S, i, axis=-1), axis=-1)
    sign = np.linalg.det(U) * np.linalg.det(Vt)
    V = np.swapaxes(Vt, -1, -2)
    return sign[..., None, None] * (V * prods[..., None, :]) @ np.swapaxes(U, -1, -2)


RANK_RTOL = 6 * float(np.finfo(float).eps)
"""Numerical rank of a 6x6 J: singular values at or below ``RANK_RTOL`` times the largest
count as zero (numpy.linalg.matrix_rank's tolerance, max(m, n) eps)."""


def _numerical_singular_values(sv: Array) -> Array:
    """Singular values (..., n) with those at or below RANK_RTOL times the largest set to
    exactly 0."""
    cut = RANK_RTOL * sv.max(axis=-1, keepdims=True)
    return np.where(sv > cut, sv, 0.0)


def det_from_svd(U: Array, S: Array, Vt: Array) -> Array:
    """det(J) of J = U diag(S) Vt: the product of the singular values times the sign of
    det(U Vt); exactly 0 at numerical rank < n (see :data:`RANK_RTOL`), never a rounding-noise
    value of either sign as an LU determinant of a singular matrix gives."""
    sign = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    return sign * np.prod(_numerical_singular_values(S), axis=-1)


def _adjsat(J: Array, epsilon: float) -> Array:
    """(49) from one SVD J = U diag(S) V^T: J^T adj(J J^T) = V diag(S_i prod_{j!=i} S_j^2) U^T
    (J J^T = U diag(S^2) U^T) and det(J J^T) = det(J)^2."""
    U, S, Vt = np.linalg.svd(J)
    Sn = _numerical_singular_values(S)
    det_jjt = det_from_svd(U, S, Vt) ** 2
    with np.errstate(divide="ignore"):
        inv_det = np.where(det_jjt != 0.0, 1.0 / np.where(det_jjt != 0.0, det_jjt, 1.0), np.inf)
    sat = np.clip(inv_det, -epsilon, epsilon)
    n = S.shape[-1]
    w = np.empty_like(Sn)
    for i in range(n):
        w[..., i] = Sn[..., i] * np.prod(np.delete(Sn, i, axis=-1) ** 2, axis=-1)
    V = np.swapaxes(Vt, -1, -2)
    return (V * (w * sat[..., None])[..., None, :]) @ np.swapaxes(U, -1, -2)


def jacobian_map(
    J: Array,
    kind: str,
    dls_lambda: float = 1e-3,
    adjsat_epsilon: float = 1e12,
    svd_tol: float = 1e-6,
) -> Array:
    """The matrix M that replaces J_s^+ in the laws, shape (..., 6, m) for J (..., m, 6)
    (m = 6: PBVS or 3-point IBVS; m = 8: 4-point IBVS, docs/beyond.md).

    ``pinv``: Moore-Penrose; ``transpose``: J^T; ``dls``: (48) J^T (J J^T + lambda^2 I)^-1;
    ``adjsat``: (49) J^T adj(J J^T) sat(det(J J^T)^-1, epsilon); ``svd``: truncated-SVD
    pseudoinverse, singular values below ``svd_tol`` times the largest set to zero.

    adj-sat (49) with J = U diag(S) V^T is M = V diag(S_i prod_{j!=i} S_j^2) U^T
    sat(1 / prod S_j^2, epsilon): J^+ where det(J J^T) >= 1/epsilon, epsilon det(J J^T) J^+
    below (same direction, shrunk). Near rank 5 it tends to the rank-one epsilon S_6
    (S_1 ... S_5)^2 v_6 u_6^T, which vanishes with S_6: **at rank 5 (and below) M = 0**,
    because adj(J J^T) then spans the left null space of J, which J^T maps to zero; the
    saturation only bounds 1/det. The law then commands nothing (zero joint velocity,
    acceleration or jerk). The rank is the numerical rank (:data:`RANK_RTOL`), so a
    rank-deficient J gives exactly 0, not a rounding-noise determinant's sign and size.

    A non-square J (m > 6) has J J^T (m x m) of rank <= 6 <= m - 2, so det(J J^T) = 0 and
    adj(J J^T) = 0: adj-sat is M = 0 identically there and is refused (InputError); the
    other maps are defined for any m.
    """
    if kind == "adjsat" and J.shape[-2] != J.shape[-1]:
        raise InputError(
            f"Jacobian map 'adjsat': J is {J.shape[-2]}x{J.shape[-1]}; for more features than "
            "joints J J^T has rank <= n - 2, so adj(J J^T) = 0 and (49) is M = 0 identically"
        )
    Jt = np.swapaxes(J, -1, -2)
    if kind == "transpose":
        return Jt
    if kind == "pinv":
        return np.linalg.pinv(J)
    if kind == "svd":
        return np.linalg.pinv(J, rcond=svd_tol)
    if kind == "dls":
        n = J.shape[-2]
        return Jt @ np.linalg.inv(J @ Jt + dls_lambda**2 * np.eye(n))
    if kind == "adjsat":
        return _adjsat(J, adjsat_epsilon)
    raise InputError(f"unknown Jacobian map {kind!r}")


def sliding_variable(surface_order: int, e: Array, ed: Array, edd: Array, g: Gains) -> Array:
    """phi: e (23), e + Ka ed (29), or e + Kj1 ed + Kj2 edd (35)."""
    if surface_order == 0:
        return e
    if surface_order == 1:
        return e + g.ka * ed
    return e + g.kj1 * ed + g.kj2 * edd


def smc_command(M: Array, phi: Array, u_plus: Array | float, k: Array | float) -> Array:
    """-k^-1 M sign(phi) u+ (k = 1, Ka or Kj2)."""
    scale = np.asarray(u_plus) / np.asarray(k)
    return -(M @ np.sign(phi)[..., None])[..., 0] * np.asarray(scale)[..., None]


def continuous_command(
    law: str,
    M: Array,
    e: Array,
    ed: Array,
    g: Gains,
    de_dt: Array,
    jdot_qd: Array | None = None,
) -> Array:
    """(43) for ``cont-vel`` (``de_dt``: de/dt at frozen q); (46) for ``cont-acc``
    (``de_dt``: d(ed)/dt at frozen q and qd, ``jdot_qd``: J-dot qd)."""
    if law == "cont-vel":
        rhs = e / g.ka + de_dt
    elif law == "cont-acc":
        if jdot_qd is None:
            raise InputError("cont-acc needs jdot_qd")
        rhs = e / g.kj2 + (g.kj1 / g.kj2) * ed + jdot_qd + de_dt
    else:
        raise InputError(f"not a continuous law: {law!r}")
    return -(M @ rhs[..., None])[..., 0]


def smc_command_gains(M: Array, phi: Array, K: Array, k: Array | float) -> Array:
    """-k^-1 M (K o sign(phi)): the SMC command with a gain K_i (..., m) per component of phi
    (the adaptive switching gain, docs/beyond.md); K_i = u+ for all i is :func:`smc_command`."""
    v = np.asarray(K) * np.sign(phi) / np.asarray(k)[..., None]
    return -(M @ v[..., None])[..., 0]


def adaptive_gain_rate(K: Array, phi: Array, kbar: float, epsilon: float, mu: float) -> Array:
    """dK_i/dt of Plestan, Shtessel, Bregeault and Poznyak, "New methodologies for adaptive
    sliding mode control", Int. J. Control 83(9), 2010 (the adaptation law with the floor
    mu): kbar |phi_i| sign(|phi_i| - epsilon) while K_i > mu, else mu. K, phi: (..., m)."""
    a = np.abs(phi)
    return np.where(mu < K, kbar * a * np.sign(a - epsilon), mu)


def adaptive_gain_step(
    K: Array, phi: Array, ts: float, kbar: float, epsilon: float, mu: float
) -> Array:
    """K_{k+1} = K_k + Ts dK/dt(K_k, phi_k): one explicit-Euler step of the law over the
    sampling time (the command of step k uses K_k)."""
    return K + ts * adaptive_gain_rate(K, phi, kbar, epsilon, mu)
