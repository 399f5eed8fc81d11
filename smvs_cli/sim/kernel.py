"""The simulator's step loop compiled with numba: scalar loops over fixed 4x4 and 6x6 sizes.

This is the fast path of :func:`smvs_cli.sim.simulate`; the numpy implementation in
``simulator.py`` (built from ``smvs_cli.core``) is the reference it is tested against.
The same maths as ``core``: standard-DH chain, flange Jacobian, PBVS features and L_s, the
Jacobian maps (all from one Jacobi SVD, so that singular J is handled as the maps define it),
the laws of conventions §4 and the exact hold-and-integrate plant.

Why numba: one step is ~150 small-matrix operations; as numpy calls each costs microseconds
of interpreter overhead (about 350 us a step), compiled it costs about 10 us.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..core.control import RANK_RTOL
from ..core.uncertainty import JE_PATTERN, SIGMA

# codes shared with simulator.py
MAP_PINV, MAP_TRANSPOSE, MAP_DLS, MAP_ADJSAT, MAP_SVD = 0, 1, 2, 3, 4
LAW_SMC, LAW_CVEL, LAW_CACC = 0, 1, 2


@njit(cache=True)
def _mm(A, B, out):
    """out = A B for square matrices of one size (4x4 transforms, 6x6 Jacobians)."""
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += A[i, k] * B[k, j]
            out[i, j] = s


@njit(cache=True)
def _link(C, theta, A):
    """A = Rz(theta) C."""
    c = math.cos(theta)
    s = math.sin(theta)
    for j in range(4):
        A[0, j] = c * C[0, j] - s * C[1, j]
        A[1, j] = s * C[0, j] + c * C[1, j]
        A[2, j] = C[2, j]
        A[3, j] = C[3, j]


@njit(cache=True)
def _flange(C, T0, off, q, out, A, tmp):
    """out = T0 A_1(q_1) ... A_6(q_6)."""
    out[:, :] = T0
    for i in range(6):
        _link(C[i], q[i] + off[i], A)
        _mm(out, A, tmp)
        out[:, :] = tmp


@njit(cache=True)
def _frames(C, T0, off, q, frames, A):
    frames[0, :, :] = T0
    for i in range(6):
        _link(C[i], q[i] + off[i], A)
        _mm(frames[i], A, frames[i + 1])


@njit(cache=True)
def _thetau(R, out):
    vx = 0.5 * (R[2, 1] - R[1, 2])
    vy = 0.5 * (R[0, 2] - R[2, 0])
    vz = 0.5 * (R[1, 0] - R[0, 1])
    s = math.sqrt(vx * vx + vy * vy + vz * vz)
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    th = math.atan2(s, c)
    if c < -0.99:
        # near pi: axis from the symmetric part, sign from the antisymmetric part
        ct = math.cos(th)
        best = 0
        bval = -1.0
        for i in range(3):
            d = R[i, i] - ct
            if d > bval:
                bval = d
                best = i
        u0 = 0.5 * (R[0, best] + R[best, 0]) - (ct if best == 0 else 0.0)
        u1 = 0.5 * (R[1, best] + R[best, 1]) - (ct if best == 1 else 0.0)
        u2 = 0.5 * (R[2, best] + R[best, 2]) - (ct if best == 2 else 0.0)
        n = math.sqrt(bval * (1.0 - ct))
        u0 /= n
        u1 /= n
        u2 /= n
        if u0 * vx + u1 * vy + u2 * vz < 0.0:
            u0, u1, u2 = -u0, -u1, -u2
        out[0] = th * u0
        out[1] = th * u1
        out[2] = th * u2
        return
    ratio = 1.0 + th * th / 6.0 if s < 1e-8 else th / s
    out[0] = vx * ratio
    out[1] = vy * ratio
    out[2] = vz * ratio


@njit(cache=True)
def _features(T_F_E, eMc, Tinv, s, X, tmp):
    """s of the camera pose T_F_E eMc against the desired pose (given as its inverse)."""
    _mm(T_F_E, eMc, tmp)
    _mm(Tinv, tmp, X)
    s[0] = X[0, 3]
    s[1] = X[1, 3]
    s[2] = X[2, 3]
    _thetau(X[:3, :3], s[3:])


@njit(cache=True)
def _s_at(C, T0, off, eMc, q, Tinv, s, w4a, w4b, w4c, w4d):
    _flange(C, T0, off, q, w4a, w4b, w4c)
    _features(w4a, eMc, Tinv, s, w4d, w4b)


@njit(cache=True)
def _l_thetau(tu, L):
    th = math.sqrt(tu[0] ** 2 + tu[1] ** 2 + tu[2] ** 2)
    if th < 1e-6:
        coef = 1.0 / 12.0 + th * th / 720.0
    else:
        sinc = math.sin(th) / th
        sh = math.sin(th / 2) / (th / 2)
        coef = (1.0 - sinc / (sh * sh)) / (th * th)
    K = np.zeros((3, 3))
    K[0, 1] = -tu[2]
    K[0, 2] = tu[1]
    K[1, 0] = tu[2]
    K[1, 2] = -tu[0]
    K[2, 0] = -tu[1]
    K[2, 1] = tu[0]
    for i in range(3):
        for j in range(3):
            kk = 0.0
            for m in range(3):
                kk += K[i, m] * K[m, j]
            L[i, j] = (1.0 if i == j else 0.0) + 0.5 * K[i, j] + coef * kk


@njit(cache=True)
def _flange_jacobian(frames, J):
    """eJe (6, 6) from DH frames 0..6 (7, 4, 4)."""
    pe = frames[6, :3, 3]
    R6 = frames[6, :3, :3]
    for i in range(6):
        z = frames[i, :3, 2]
        p = frames[i, :3, 3]
        dx = pe[0] - p[0]
        dy = pe[1] - p[1]
        dz = pe[2] - p[2]
        vx = z[1] * dz - z[2] * dy
        vy = z[2] * dx - z[0] * dz
        vz = z[0] * dy - z[1] * dx
        for r in range(3):
            J[r, i] = R6[0, r] * vx + R6[1, r] * vy + R6[2, r] * vz
            J[3 + r, i] = R6[0, r] * z[0] + R6[1, r] * z[1] + R6[2, r] * z[2]


@njit(cache=True)
def _svd6(A, U, S, V):
    """One-sided Jacobi SVD of a 6x6 matrix: A = U diag(S) V^T."""
    n = 6
    U[:, :] = A
    for i in range(n):
        for j in range(n):
            V[i, j] = 1.0 if i == j else 0.0
    for _sweep in range(80):
        rotated = False
        for p in range(n - 1):
            for r in range(p + 1, n):
                alpha = 0.0
                beta = 0.0
                gamma = 0.0
                for i in range(n):
                    alpha += U[i, p] * U[i, p]
                    beta += U[i, r] * U[i, r]
                    gamma += U[i, p] * U[i, r]
                if gamma == 0.0 or abs(gamma) <= 1e-15 * math.sqrt(alpha * beta):
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = (1.0 if zeta >= 0 else -1.0) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = c * t
                for i in range(n):
                    up = U[i, p]
                    ur = U[i, r]
                    U[i, p] = c * up - s * ur
                    U[i, r] = s * up + c * ur
                    vp = V[i, p]
                    vr = V[i, r]
                    V[i, p] = c * vp - s * vr
                    V[i, r] = s * vp + c * vr
        if not rotated:
            break
    for j in range(n):
        nrm = 0.0
        for i in range(n):
            nrm += U[i, j] * U[i, j]
        nrm = math.sqrt(nrm)
        S[j] = nrm
        if nrm > 0.0:
            for i in range(n):
                U[i, j] /= nrm


@njit(cache=True)
def _jacobian_map(J, kind, lam, eps, tol, M, U, S, V, w):
    if kind == MAP_TRANSPOSE:
        for i in range(6):
            for j in range(6):
                M[i, j] = J[j, i]
        return
    _svd6(J, U, S, V)
    smax = 0.0
    for i in range(6):
        smax = max(smax, S[i])
    if kind in (MAP_PINV, MAP_SVD):
        cut = (RANK_RTOL if kind == MAP_PINV else tol) * smax
        for i in range(6):
            w[i] = 1.0 / S[i] if S[i] > cut else 0.0
    elif kind == MAP_DLS:
        for i in range(6):
            w[i] = S[i] / (S[i] * S[i] + lam * lam)
    else:  # adjsat: J^T adj(J J^T) sat(det(J J^T)^-1, eps) = V diag(S_i prod_{j!=i} S_j^2) U^T sat
        # at numerical rank < 6 the zero singular values are exactly 0, so det = 0 and M = 0
        # (core.control.jacobian_map); det(J J^T) = det(J)^2 needs no sign
        cut = RANK_RTOL * smax
        for i in range(6):
            if S[i] <= cut:
                S[i] = 0.0
        det = 1.0
        for i in range(6):
            det *= S[i] * S[i]
        sat = eps if det == 0.0 else min(1.0 / det, eps)
        for i in range(6):
            prod = 1.0
            for j in range(6):
                if j != i:
                    prod *= S[j] * S[j]
            w[i] = S[i] * prod * sat
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += V[i, k] * w[k] * U[j, k]
            M[i, j] = acc


@njit(cache=True)
def _run_scenario(b, n, last, ts, h, kin, Tinv, laws, errs, maps, state, out):
    """Advance scenario b by ``n`` steps; see :func:`run_chunk`."""
    Ct, T0t, off, eMct, Cm, T0m, eMcm, cVem = kin
    order, level, law, c1, c2, smc_scale, ka, kj1, kj2 = laws
    ce, te, qe, je = errs
    mapk, lam, eps, tol = maps
    q, qd, qdd, xc = state
    out_q, out_qd, out_qdd, out_e, out_ed, out_edd, out_phi, out_u = out
    w4a = np.empty((4, 4))
    w4b = np.empty((4, 4))
    w4c = np.empty((4, 4))
    w4d = np.empty((4, 4))
    frames = np.empty((7, 4, 4))
    eJe = np.empty((6, 6))
    Ls = np.zeros((6, 6))
    J = np.empty((6, 6))
    tmp6 = np.empty((6, 6))
    M = np.empty((6, 6))
    U = np.empty((6, 6))
    V = np.empty((6, 6))
    S = np.empty(6)
    w = np.empty(6)
    qp = np.empty(6)
    s0 = np.empty(6)
    sp = np.empty(6)
    sm = np.empty(6)
    sa = np.empty(6)
    sb = np.empty(6)
    e = np.empty(6)
    ed = np.empty(6)
    edd = np.empty(6)
    phi = np.empty(6)
    v = np.empty(6)
    u = np.empty(6)
    dsdt = np.empty(6)
    ffa = np.empty(6)
    jd = np.empty(6)
    qm = np.empty(6)
    smod = np.empty(6)
    Lt = np.empty((3, 3))
    h2 = h * h
    Ctb, T0tb, offb, eMctb = Ct[b], T0t[b], off[b], eMct[b]
    Cmb, T0mb, eMcmb = Cm[b], T0m[b], eMcm[b]
    for j in range(n):
        T0i = Tinv[b, j, 0]
        Tpi = Tinv[b, j, 1]
        Tmi = Tinv[b, j, 2]
        # ---- measurement: exact e, ed, edd along the state polynomial
        _s_at(Ctb, T0tb, offb, eMctb, q[b], T0i, s0, w4a, w4b, w4c, w4d)
        for i in range(6):
            qp[i] = q[b, i] + qd[b, i] * h + 0.5 * qdd[b, i] * h2
        _s_at(Ctb, T0tb, offb, eMctb, qp, Tpi, sp, w4a, w4b, w4c, w4d)
        for i in range(6):
            qp[i] = q[b, i] - qd[b, i] * h + 0.5 * qdd[b, i] * h2
        _s_at(Ctb, T0tb, offb, eMctb, qp, Tmi, sm, w4a, w4b, w4c, w4d)
        for i in range(6):
            e[i] = s0[i]
            ed[i] = (sp[i] - sm[i]) / (2.0 * h)
            edd[i] = (sp[i] - 2.0 * s0[i] + sm[i]) / h2
            phi[i] = e[i] + c1[b] * ed[i] + c2[b] * edd[i]
        lw = law[b]
        if lw != LAW_SMC:
            # target motion at frozen q: C+- = s(q, t +- h)
            _s_at(Ctb, T0tb, offb, eMctb, q[b], Tpi, sp, w4a, w4b, w4c, w4d)
            _s_at(Ctb, T0tb, offb, eMctb, q[b], Tmi, sm, w4a, w4b, w4c, w4d)
            for i in range(6):
                dsdt[i] = (sp[i] - sm[i]) / (2.0 * h)
                ffa[i] = sp[i] - 2.0 * s0[i] + sm[i]  # h^2 C''
        if lw == LAW_CACC:
            # d(ed)/dt at frozen q, qd = 0.5 (A'' - B'' + C'')
            for i in range(6):
                qp[i] = q[b, i] + qd[b, i] * h
            _s_at(Ctb, T0tb, offb, eMctb, qp, Tpi, sa, w4a, w4b, w4c, w4d)
            _s_at(Ctb, T0tb, offb, eMctb, qp, T0i, sb, w4a, w4b, w4c, w4d)
            for i in range(6):
                ffa[i] += sa[i] - sb[i]
            for i in range(6):
                qp[i] = q[b, i] - qd[b, i] * h
            _s_at(Ctb, T0tb, offb, eMctb, qp, Tmi, sa, w4a, w4b, w4c, w4d)
            _s_at(Ctb, T0tb, offb, eMctb, qp, T0i, sb, w4a, w4b, w4c, w4d)
            for i in range(6):
                ffa[i] = 0.5 * (ffa[i] + sa[i] - sb[i]) / h2
        # ---- the controller's model: J_s = L_s cVe eJe at q + qe sigma
        for i in range(6):
            qm[i] = q[b, i] + qe[b] * SIGMA[i]
        _frames(Cmb, T0mb, offb, qm, frames, w4a)
        _flange_jacobian(frames, eJe)
        _features(frames[6], eMcmb, T0i, smod, w4d, w4b)
        for r in range(3):
            for c in range(3):
                Ls[r, c] = w4d[r, c]
        _l_thetau(smod[3:], Lt)
        for r in range(3):
            for c in range(3):
                Ls[3 + r, 3 + c] = Lt[r, c]
        _mm(cVem[b], eJe, tmp6)
        _mm(Ls, tmp6, J)
        if je[b] != 0.0:
            for r in range(6):
                for c in range(6):
                    J[r, c] += je[b] * JE_PATTERN[r, c] * abs(J[r, c])
        _jacobian_map(J, mapk[b], lam[b], eps[b], tol[b], M, U, S, V, w)
        # ---- the law
        if lw == LAW_SMC:
            for i in range(6):
                sg = 1.0 if phi[i] > 0 else (-1.0 if phi[i] < 0 else 0.0)
                v[i] = sg * smc_scale[b]
        elif lw == LAW_CVEL:
            for i in range(6):
                v[i] = e[i] / ka[b] + dsdt[i] + te[b] * SIGMA[i] * abs(dsdt[i])
        else:
            # J-dot qd of the model: 0.5 (A'' + B'' - C'') with the model kinematics
            for i in range(6):
                jd[i] = 0.0
            for sgn in (1.0, -1.0):
                for i in range(6):
                    qp[i] = qm[i] + sgn * qd[b, i] * h
                _s_at(Cmb, T0mb, offb, eMcmb, qp, Tpi if sgn > 0 else Tmi, sa,
                      w4a, w4b, w4c, w4d)  # fmt: skip
                _s_at(Cmb, T0mb, offb, eMcmb, qp, T0i, sb, w4a, w4b, w4c, w4d)
                _s_at(Cmb, T0mb, offb, eMcmb, qm, Tpi if sgn > 0 else Tmi, sp,
                      w4a, w4b, w4c, w4d)  # fmt: skip
                for i in range(6):
                    jd[i] += sa[i] + sb[i] - sp[i]
            for i in range(6):
                jd[i] = 0.5 * (jd[i] - 2.0 * smod[i]) / h2
                v[i] = (
                    e[i] / kj2[b]
                    + (kj1[b] / kj2[b]) * ed[i]
                    + jd[i]
                    + ffa[i]
                    + te[b] * SIGMA[i] * abs(ffa[i])
                )
        for i in range(6):
            acc = 0.0
            for k in range(6):
                acc += M[i, k] * v[k]
            u[i] = -acc
        for i in range(6):
            out_q[b, j, i] = q[b, i]
            out_qd[b, j, i] = qd[b, i]
            out_qdd[b, j, i] = qdd[b, i]
            out_e[b, j, i] = e[i]
            out_ed[b, j, i] = ed[i]
            out_edd[b, j, i] = edd[i]
            out_phi[b, j, i] = phi[i]
            out_u[b, j, i] = u[i]
        if j == last:
            break
        # ---- the plant: the command held over Ts; the robot executes its level's signal
        # with the error, executed = commanded + ce sigma |commanded|
        o = order[b]
        lv = level[b]
        for i in range(6):
            g = ce[b] * SIGMA[i]
            if lv < o:  # integrate the command to the robot's level first (Sec 3.3)
                a0 = xc[b, i]
                a1 = a0 + ts * u[i]
                xc[b, i] = a1
                v0 = a0 + g * abs(a0)
                v1 = a1 + g * abs(a1)
                if lv == 1:
                    q[b, i] += ts * 0.5 * (v0 + v1)
                    qdd[b, i] = (v1 - v0) / ts
                    qd[b, i] = v1
                else:
                    q[b, i] += ts * qd[b, i] + ts * ts * (v0 / 3.0 + v1 / 6.0)
                    qd[b, i] += ts * 0.5 * (v0 + v1)
                    qdd[b, i] = v1
                continue
            x = u[i] + g * abs(u[i])
            if o == 1:
                qdd[b, i] = (x - qd[b, i]) / ts
                qd[b, i] = x
                q[b, i] += ts * x
            elif o == 2:
                q[b, i] += ts * qd[b, i] + 0.5 * ts * ts * x
                qd[b, i] += ts * x
                qdd[b, i] = x
            else:
                q[b, i] += ts * qd[b, i] + 0.5 * ts * ts * qdd[b, i] + ts**3 / 6.0 * x
                qd[b, i] += ts * qdd[b, i] + 0.5 * ts * ts * x
                qdd[b, i] += ts * x


@njit(cache=True, nogil=True)
def run_chunk(b0, b1, n, last, ts, h, kin, Tinv, laws, errs, maps, state, out):
    """Advance scenarios b0 <= b < b1 by ``n`` steps (the last sample, index ``last``, is
    measured but not integrated). Runs without the GIL, so that threads can share a batch.

    kin: (Ct, T0t, off, eMct, Cm, T0m, eMcm, cVem), link constants, base poses, joint offsets
    and flange-to-camera poses of the true (t) and model (m) robots, and the model's cVe;
    Tinv: (B, n, 3, 4, 4) inverse desired camera poses at t, t + h, t - h;
    laws: (order, robot level, law code, c1, c2, smc_scale, ka, kj1, kj2);
    errs: (ce, te, qe, je);
    maps: (map code, dls lambda, adjsat epsilon, svd tol); state: (q, qd, qdd, xc), (B, 6),
    updated in place; out: the 8 recorded signals, (B, n, 6) each.
    """
    for b in range(b0, b1):
        _run_scenario(b, n, last, ts, h, kin, Tinv, laws, errs, maps, state, out)
