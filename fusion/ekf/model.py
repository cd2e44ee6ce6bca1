"""Error-state model of the reference Kalman filter (memo appendix A), ECEF error states.

The 21 error states (``estimate - truth``), all in the e-frame (ECEF) except the sensor
errors, which are per body axis::

    0:3  dp    position error [m]                      (e)
    3:6  dv    velocity error [m/s]                    (e)
    6:9  phi   attitude error, R_eb_hat = (I - [phi x]) R_eb   [rad]  (e)
    9:12 dbg   gyro bias error [rad/s]                 (b)
   12:15 dba   accelerometer bias error [m/s^2]        (b)
   15:18 dsg   gyro scale-factor error [-]             (b)
   18:21 dsa   accelerometer scale-factor error [-]    (b)
   21:24 dl    GNSS antenna lever-arm error [m]         (b)   optional (``estimate_lever``)

The state size is taken from ``P.shape[0]`` everywhere (21, or 24 with the lever-arm
states); the lever block is only touched when present, so the 21-state filter is unchanged.
The lever arm is a random constant (optionally a random walk of PSD ``qlev`` [m^2/s]); it
enters only the GNSS measurement models (:mod:`fusion.ekf.measurements`): the antenna position
``p + R_eb l`` gives ``d z / d l = R_ne R_eb`` and the antenna velocity
``v + R_eb (w_eb x l)`` gives ``R_ne R_eb [w_eb x]``.

Sensor model (memo appendix B): ``w_meas = (1 + s_g) w + b_g + n_g``, likewise for the
specific force; biases and scale factors are first-order Gauss-Markov processes
``x' = -x / T + w`` (PSD ``2 sigma^2 / T``). Compensated rates are
``w_hat = (w_meas - b_g_hat) / (1 + s_g_hat)``, so ``dw = w_hat - w = -dbg - diag(w) dsg + n``.

Linearized dynamics of the ECEF mechanization (``v' = R_eb f - 2 W_ie v + g(p)``,
``R_eb' = R_eb [w_ib x] - [w_ie x] R_eb``)::

    dp'  = dv
    dv'  = G dp - 2 [w_ie x] dv + [f_e x] phi - R_eb dba - R_eb diag(f_b) dsa + R_eb n_a
    phi' = -[w_ie x] phi + R_eb dbg + R_eb diag(w_b) dsg - R_eb n_g

with ``G = (g / r)(3 u u^T - I)`` the gravity gradient (``u`` the local up). The transition
matrix over a covariance step is ``Phi = I + F dt + (F dt)^2 / 2`` and the process noise
is trapezoidal, ``P+ = Phi (P + Qc dt / 2) Phi^T + Qc dt / 2`` (memo eq. A3'' with
``Q ~ N dt``). Updates are in Joseph form. All kernels are numba ``njit`` (``cache=True``).
"""
from __future__ import annotations

import math

import numpy as np
from fusion.jitcache import njit

from fusion.earth_kernels import quat_to_dcm, rot_ne, set_skew  # noqa: F401 (shared helpers, re-exported)

NX = 21                      # the base state; P.shape[0] is NX or NX + NL
IP, IV, IA, IBG, IBA, ISG, ISA = 0, 3, 6, 9, 12, 15, 18
IL, NL = 21, 3               # optional lever-arm block (present when P.shape[0] == NX + NL)

_JIT = dict(cache=True, nogil=True, error_model="numpy")


@njit(**_JIT)
def build_F(F, C, f_b, w_b, p, g_mag, omega, tau_g, tau_a, tau_sg, tau_sa):
    """Continuous error-dynamics matrix ``F`` (21x21, or 24x24 with the lever-arm block,
    whose rows stay zero: a random constant) at the nominal state.

    ``C`` is ``R_eb``, ``f_b``/``w_b`` the compensated mean specific force and rate over the
    step, ``p`` the ECEF position, ``g_mag`` the gravity magnitude there, ``omega`` the
    Earth rate (0 for a non-rotating Earth), ``tau_*`` the Gauss-Markov correlation times
    (``inf`` or ``<= 0`` gives a random constant).
    """
    F[:, :] = 0.0
    for i in range(3):
        F[IP + i, IV + i] = 1.0
    # gravity gradient G = g/r (3 u u^T - I), u ~ p / |p| (geocentric up; enough for G)
    r = math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
    k = g_mag / r
    for i in range(3):
        for j in range(3):
            F[IV + i, IP + j] = k * (3.0 * p[i] * p[j] / (r * r) - (1.0 if i == j else 0.0))
    # -2 [w_ie x] and -[w_ie x], w_ie = (0, 0, omega)
    F[IV + 0, IV + 1] = 2.0 * omega
    F[IV + 1, IV + 0] = -2.0 * omega
    F[IA + 0, IA + 1] = omega
    F[IA + 1, IA + 0] = -omega
    # [f_e x]
    fe0 = C[0, 0] * f_b[0] + C[0, 1] * f_b[1] + C[0, 2] * f_b[2]
    fe1 = C[1, 0] * f_b[0] + C[1, 1] * f_b[1] + C[1, 2] * f_b[2]
    fe2 = C[2, 0] * f_b[0] + C[2, 1] * f_b[1] + C[2, 2] * f_b[2]
    set_skew(F, IV, IA, fe0, fe1, fe2, 1.0)
    for i in range(3):
        for j in range(3):
            F[IV + i, IBA + j] = -C[i, j]
            F[IV + i, ISA + j] = -C[i, j] * f_b[j]
            F[IA + i, IBG + j] = C[i, j]
            F[IA + i, ISG + j] = C[i, j] * w_b[j]
    taus = (tau_g, tau_a, tau_sg, tau_sa)
    for blk in range(4):
        tau = taus[blk]
        if tau > 0.0 and tau < 1e300:
            for i in range(3):
                F[IBG + 3 * blk + i, IBG + 3 * blk + i] = -1.0 / tau


@njit(**_JIT)
def build_Qc(Qc, C, arw2, vrw2, qgm, qlev):
    """Continuous process-noise PSD (diagonal blocks): ``R_eb diag(vrw^2) R_eb^T`` on dv,
    ``R_eb diag(arw^2) R_eb^T`` on phi, ``qgm`` (12,) = ``2 sigma^2 / T`` on the
    Gauss-Markov sensor errors (memo appendix B) and, with the lever-arm block, ``qlev``
    [m^2/s] (random walk; 0: random constant) on each lever axis."""
    Qc[:, :] = 0.0
    for i in range(3):
        for j in range(3):
            sv = 0.0
            sa = 0.0
            for m in range(3):
                sv += C[i, m] * vrw2[m] * C[j, m]
                sa += C[i, m] * arw2[m] * C[j, m]
            Qc[IV + i, IV + j] = sv
            Qc[IA + i, IA + j] = sa
    for i in range(12):
        Qc[IBG + i, IBG + i] = qgm[i]
    for i in range(Qc.shape[0] - NX):
        Qc[IL + i, IL + i] = qlev


@njit(**_JIT)
def transition(F, dt, Phi, rows, cols, vals):
    """``Phi = I + F dt + (F dt)^2 / 2``; returns the number of nonzeros of ``Phi`` listed
    in ``rows, cols, vals`` (row-major), used for the sparse products."""
    n = F.shape[0]
    for i in range(n):
        for j in range(n):
            Phi[i, j] = F[i, j] * dt
        Phi[i, i] += 1.0
    h = 0.5 * dt * dt
    for i in range(n):
        for kk in range(n):
            a = F[i, kk]
            if a != 0.0:
                a *= h
                for j in range(n):
                    b = F[kk, j]
                    if b != 0.0:
                        Phi[i, j] += a * b
    nnz = 0
    for i in range(n):
        for j in range(n):
            if Phi[i, j] != 0.0:
                rows[nnz] = i
                cols[nnz] = j
                vals[nnz] = Phi[i, j]
                nnz += 1
    return nnz


@njit(**_JIT)
def propagate_cov(P, Qc, dt, rows, cols, vals, nnz, M, Out):
    """``P <- Phi (P + Qc dt/2) Phi^T + Qc dt/2`` with the sparse ``Phi`` (in place).

    ``M`` and ``Out`` are n x n work arrays (n = ``P.shape[0]``)."""
    n = P.shape[0]
    h = 0.5 * dt
    for i in range(n):
        for j in range(n):
            P[i, j] += h * Qc[i, j]
    # M = Phi P
    M[:, :] = 0.0
    for e in range(nnz):
        i, k, a = rows[e], cols[e], vals[e]
        for j in range(n):
            M[i, j] += a * P[k, j]
    # Out = M Phi^T : Out[i, j] = sum_k M[i, k] Phi[j, k]
    Out[:, :] = 0.0
    for e in range(nnz):
        j, k, a = rows[e], cols[e], vals[e]
        for i in range(n):
            Out[i, j] += M[i, k] * a
    for i in range(n):
        for j in range(i, n):
            s = 0.5 * (Out[i, j] + Out[j, i]) + h * Qc[i, j]
            P[i, j] = s
            P[j, i] = s


@njit(**_JIT)
def accumulate_phi(Pacc, rows, cols, vals, nnz, M):
    """``Pacc <- Phi Pacc`` (composite transition between smoother nodes)."""
    n = Pacc.shape[0]
    M[:, :] = 0.0
    for e in range(nnz):
        i, k, a = rows[e], cols[e], vals[e]
        for j in range(n):
            M[i, j] += a * Pacc[k, j]
    for i in range(n):
        for j in range(n):
            Pacc[i, j] = M[i, j]


@njit(**_JIT)
def small_inv(S, Si, m):
    """Inverse of the symmetric positive-definite ``S[:m, :m]`` (Gauss-Jordan, m <= 6);
    returns False when singular."""
    A = np.zeros((m, 2 * m))
    for i in range(m):
        for j in range(m):
            A[i, j] = S[i, j]
        A[i, m + i] = 1.0
    for c in range(m):
        piv = c
        best = abs(A[c, c])
        for r in range(c + 1, m):
            if abs(A[r, c]) > best:
                best = abs(A[r, c])
                piv = r
        if best == 0.0 or not np.isfinite(best):
            return False
        if piv != c:
            for j in range(2 * m):
                tmp = A[c, j]
                A[c, j] = A[piv, j]
                A[piv, j] = tmp
        d = 1.0 / A[c, c]
        for j in range(2 * m):
            A[c, j] *= d
        for r in range(m):
            if r != c:
                fct = A[r, c]
                if fct != 0.0:
                    for j in range(2 * m):
                        A[r, j] -= fct * A[c, j]
    for i in range(m):
        for j in range(m):
            Si[i, j] = A[i, m + j]
    return True


@njit(**_JIT)
def kalman_update(P, H, z, Rm, m, gate, dx, work):
    """One Joseph-form update (memo eqs. A8', A9') with chi-square gating.

    ``H`` (m x n, n = ``P.shape[0]``), innovation ``z = predicted - measured = H dx + noise`` (m,), ``Rm``
    (m x m) its noise covariance. When ``z^T S^-1 z > gate`` (``gate <= 0``: no gating)
    the measurement is rejected and nothing changes. On acceptance ``P`` is replaced by
    ``(I - K H) P (I - K H)^T + K R K^T`` and ``dx += K z`` (the error estimate to be fed
    back). Returns the normalized innovation squared (negative when rejected).
    ``work`` is a (3, n, n) scratch array.
    """
    n = P.shape[0]
    PHt = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            s = 0.0
            for k in range(n):
                s += P[i, k] * H[j, k]
            PHt[i, j] = s
    S = np.zeros((m, m))
    for i in range(m):
        for j in range(m):
            s = Rm[i, j]
            for k in range(n):
                s += H[i, k] * PHt[k, j]
            S[i, j] = s
    Si = np.zeros((m, m))
    if not small_inv(S, Si, m):
        return -1.0
    d2 = 0.0
    for i in range(m):
        for j in range(m):
            d2 += z[i] * Si[i, j] * z[j]
    if gate > 0.0 and d2 > gate:
        return -d2 - 1e-300
    K = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            s = 0.0
            for k in range(m):
                s += PHt[i, k] * Si[k, j]
            K[i, j] = s
    for i in range(n):
        s = 0.0
        for j in range(m):
            s += K[i, j] * z[j]
        dx[i] += s
    # Joseph form
    A = work[0]
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(m):
                s += K[i, k] * H[k, j]
            A[i, j] = (1.0 if i == j else 0.0) - s
    B = work[1]
    # B = A P (A has the identity plus a rank-m term: full product)
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += A[i, k] * P[k, j]
            B[i, j] = s
    KR = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            s = 0.0
            for k in range(m):
                s += K[i, k] * Rm[k, j]
            KR[i, j] = s
    for i in range(n):
        for j in range(i, n):
            s = 0.0
            for k in range(n):
                s += B[i, k] * A[j, k]
            for k in range(m):
                s += KR[i, k] * K[j, k]
            P[i, j] = s
            P[j, i] = s
    return d2


@njit(**_JIT)
def correct_attitude(q, x, y, z, out):
    """``out = q(phi) q`` normalized: the quaternion ``q_eb`` with the estimated attitude
    error ``phi = (x, y, z)`` removed (``R_eb <- exp([phi x]) R_eb``); ``out`` may be ``q``."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-8:
        c = 1.0 - a2 / 8.0
        s = 0.5 - a2 / 48.0
    else:
        a = math.sqrt(a2)
        c = math.cos(0.5 * a)
        s = math.sin(0.5 * a) / a
    r0, r1, r2, r3 = c, s * x, s * y, s * z
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    n0 = r0 * q0 - r1 * q1 - r2 * q2 - r3 * q3
    n1 = r0 * q1 + r1 * q0 + r2 * q3 - r3 * q2
    n2 = r0 * q2 - r1 * q3 + r2 * q0 + r3 * q1
    n3 = r0 * q3 + r1 * q2 - r2 * q1 + r3 * q0
    nn = 1.0 / math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
    out[0], out[1], out[2], out[3] = n0 * nn, n1 * nn, n2 * nn, n3 * nn


@njit(**_JIT)
def apply_correction(dx, p, v, q, bg, ba, sg, sa, lever):
    """Closed-loop feedback: subtract the estimated errors from the nominal state.

    ``p -= dp``, ``v -= dv``, ``R_eb <- exp([phi x]) R_eb`` (quaternion ``q(phi) q``),
    sensor errors ``-=``, and with the lever-arm block (``dx`` of 24) ``lever -= dl`` (the
    lever arm the GNSS measurement models use); then ``dx`` is zeroed."""
    for i in range(3):
        p[i] -= dx[IP + i]
        v[i] -= dx[IV + i]
        bg[i] -= dx[IBG + i]
        ba[i] -= dx[IBA + i]
        sg[i] -= dx[ISG + i]
        sa[i] -= dx[ISA + i]
    correct_attitude(q, dx[IA], dx[IA + 1], dx[IA + 2], q)
    for i in range(dx.shape[0] - NX):
        lever[i] -= dx[IL + i]
    for i in range(dx.shape[0]):
        dx[i] = 0.0


@njit(**_JIT)
def ned_std(P, Rne, out):
    """Standard deviations (n = ``P.shape[0]``: 21, or 24): position, velocity, attitude
    rotated to NED, the sensor errors (and the body-frame lever arm) as they are."""
    for blk in range(3):
        o = 3 * blk
        for i in range(3):
            s = 0.0
            for a in range(3):
                for b in range(3):
                    s += Rne[i, a] * P[o + a, o + b] * Rne[i, b]
            out[o + i] = math.sqrt(max(s, 0.0))
    for i in range(9, P.shape[0]):
        out[i] = math.sqrt(max(P[i, i], 0.0))
