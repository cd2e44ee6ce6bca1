"""Numba kernels of the graph package: GTSAM's tangent-space preintegration replicated
sample by sample, the rotating-Earth prediction of a keyframe state at every IMU epoch,
the dead-reckoning pass that seeds the batch solve, and the NED output conversions.

The formulas follow GTSAM 4.3 ``TangentPreintegration::UpdatePreintegrated``,
``PreintegratedImuMeasurements::integrateMeasurement`` and the exact rotating-frame
prediction GTSAM 4.3 makes with ``omegaCoriolis`` (measured: it integrates in the
inertial frame that coincides with ECEF at the keyframe); the tests compare them with
GTSAM itself.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from fusion import earth

_EPS = np.finfo(float).eps
_GM = earth.GM
_A = earth.A
_J = np.array(earth.J_ZONAL)


# --- small 3x3 helpers ---------------------------------------------------------------
@njit(cache=True)
def _skew(v, out):
    out[0, 0] = 0.0
    out[0, 1] = -v[2]
    out[0, 2] = v[1]
    out[1, 0] = v[2]
    out[1, 1] = 0.0
    out[1, 2] = -v[0]
    out[2, 0] = -v[1]
    out[2, 1] = v[0]
    out[2, 2] = 0.0


@njit(cache=True)
def _dexp(theta, R, D, K):
    """GTSAM ``so3::DexpFunctor``: ``R = Exp(theta)``, ``D = dexp(theta)`` (right Jacobian).

    Returns (near_zero, a, b, sin_t, omc, theta2) and fills ``K`` (unit-axis skew).
    """
    theta2 = theta[0] * theta[0] + theta[1] * theta[1] + theta[2] * theta[2]
    W = np.empty((3, 3))
    _skew(theta, W)
    if theta2 <= _EPS:
        for i in range(3):
            for j in range(3):
                e = 1.0 if i == j else 0.0
                R[i, j] = e + W[i, j]
                D[i, j] = e - 0.5 * W[i, j]
                K[i, j] = 0.0
        return True, 0.0, 0.0, 0.0, 0.0, theta2
    th = math.sqrt(theta2)
    sin_t = math.sin(th)
    s2 = math.sin(th / 2.0)
    omc = 2.0 * s2 * s2
    for i in range(3):
        for j in range(3):
            K[i, j] = W[i, j] / th
    KK = K @ K
    a = omc / th
    b = 1.0 - sin_t / th
    for i in range(3):
        for j in range(3):
            e = 1.0 if i == j else 0.0
            R[i, j] = e + sin_t * K[i, j] + omc * KK[i, j]
            D[i, j] = e - a * K[i, j] + b * KK[i, j]
    return False, a, b, sin_t, omc, theta2


@njit(cache=True)
def _inv3(M, out):
    c00 = M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1]
    c01 = M[1, 2] * M[2, 0] - M[1, 0] * M[2, 2]
    c02 = M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]
    det = M[0, 0] * c00 + M[0, 1] * c01 + M[0, 2] * c02
    out[0, 0] = c00 / det
    out[1, 0] = c01 / det
    out[2, 0] = c02 / det
    out[0, 1] = (M[0, 2] * M[2, 1] - M[0, 1] * M[2, 2]) / det
    out[1, 1] = (M[0, 0] * M[2, 2] - M[0, 2] * M[2, 0]) / det
    out[2, 1] = (M[0, 1] * M[2, 0] - M[0, 0] * M[2, 1]) / det
    out[0, 2] = (M[0, 1] * M[1, 2] - M[0, 2] * M[1, 1]) / det
    out[1, 2] = (M[0, 2] * M[1, 0] - M[0, 0] * M[1, 2]) / det
    out[2, 2] = (M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]) / det


# --- GTSAM tangent preintegration, full (mean, bias Jacobians, covariance) ------------
@njit(cache=True)
def _mm3(A, B, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True)
def tangent_preintegrate(acc, gyr, dt, bias_acc, bias_gyr, acc_cov, gyr_cov, int_cov):
    """Replicate ``PreintegratedImuMeasurements::integrateMeasurement`` over samples.

    Parameters
    ----------
    acc, gyr : (N, 3) measured specific force [m/s^2] and rate [rad/s] per sample;
    dt : (N,) sample lengths [s]; bias_acc, bias_gyr : (3,) the bias estimate ``biasHat``;
    acc_cov, gyr_cov, int_cov : (3, 3) continuous-time noise densities (GTSAM params).

    Returns
    -------
    deltaTij, preintegrated (9,) [theta, p, v], H_biasAcc (9, 3), H_biasOmega (9, 3),
    preintMeasCov (9, 9) -- the members of GTSAM's ``TangentPreintegration``.
    """
    zeta = np.zeros(9)
    Ha = np.zeros((9, 3))
    Hw = np.zeros((9, 3))
    P = np.zeros((9, 9))
    T = 0.0
    R = np.empty((3, 3))
    D = np.empty((3, 3))
    K = np.empty((3, 3))
    invD = np.empty((3, 3))
    A = np.zeros((9, 9))
    Bm = np.zeros((9, 3))
    Cm = np.zeros((9, 3))
    AP = np.empty((9, 9))
    T9 = np.empty((9, 3))
    Q3 = np.empty((9, 3))
    sa = np.empty((3, 3))
    sc = np.empty((3, 3))
    skv = np.empty((3, 3))
    Dd = np.empty((3, 3))
    M1 = np.empty((3, 3))
    tmp = np.empty((3, 3))
    aHt = np.empty((3, 3))
    th = np.empty(3)
    a_b = np.empty(3)
    w_b = np.empty(3)
    c = np.empty(3)
    Kv = np.empty(3)
    Mv = np.empty(3)
    for i in range(9):
        A[i, i] = 1.0
    for k in range(acc.shape[0]):
        h = dt[k]
        for i in range(3):
            a_b[i] = acc[k, i] - bias_acc[i]
            w_b[i] = gyr[k, i] - bias_gyr[i]
            th[i] = zeta[i]
        near, ca, cb, sin_t, omc, theta2 = _dexp(th, R, D, K)
        _inv3(D, invD)
        for i in range(3):
            c[i] = invD[i, 0] * w_b[0] + invD[i, 1] * w_b[1] + invD[i, 2] * w_b[2]
        # D_dexpv_omega: derivative of dexp(theta) c with respect to theta (applyDexp H1)
        _skew(c, sc)
        if near:
            for i in range(3):
                for j in range(3):
                    Dd[i, j] = 0.5 * sc[i, j]
        else:
            thn = math.sqrt(theta2)
            for i in range(3):
                Kv[i] = K[i, 0] * c[0] + K[i, 1] * c[1] + K[i, 2] * c[2]
            Da = (sin_t - 2.0 * ca) / theta2
            Db = (omc - 3.0 * cb) / theta2
            for i in range(3):
                Mv[i] = Db * (K[i, 0] * Kv[0] + K[i, 1] * Kv[1] + K[i, 2] * Kv[2]) - Da * Kv[i]
            for i in range(3):
                Kv[i] *= cb / thn
            _skew(Kv, skv)
            for i in range(3):
                for j in range(3):
                    M1[i, j] = (ca if i == j else 0.0) - cb * K[i, j]
                    sc[i, j] /= thn
            _mm3(M1, sc, tmp)
            for i in range(3):
                for j in range(3):
                    Dd[i, j] = Mv[i] * th[j] - skv[i, j] + tmp[i, j]
        _mm3(invD, Dd, tmp)             # w_tangent_H_theta = -invD Dd
        # a_nav_H_theta = R [-a]x dexp
        _skew(a_b, sa)
        _mm3(R, sa, M1)
        _mm3(M1, D, aHt)
        dt22 = 0.5 * h * h
        for i in range(3):
            for j in range(3):
                A[i, j] = (1.0 if i == j else 0.0) - tmp[i, j] * h
                A[3 + i, j] = -aHt[i, j] * dt22
                A[6 + i, j] = -aHt[i, j] * h
                Bm[3 + i, j] = R[i, j] * dt22
                Bm[6 + i, j] = R[i, j] * h
                Cm[i, j] = invD[i, j] * h
            A[3 + i, 6 + i] = h
        # mean
        T += h
        for i in range(3):
            an = R[i, 0] * a_b[0] + R[i, 1] * a_b[1] + R[i, 2] * a_b[2]
            zeta[i] = th[i] + c[i] * h
            zeta[3 + i] += zeta[6 + i] * h + an * dt22
            Mv[i] = an
        for i in range(3):
            zeta[6 + i] += Mv[i] * h
        # bias Jacobians: H = A H - B, A H - C
        for Hm, Gm in ((Ha, Bm), (Hw, Cm)):
            for i in range(9):
                for j in range(3):
                    s = 0.0
                    for l in range(9):
                        s += A[i, l] * Hm[l, j]
                    T9[i, j] = s - Gm[i, j]
            for i in range(9):
                for j in range(3):
                    Hm[i, j] = T9[i, j]
        # covariance: A P A^T + B (Qa/h) B^T + C (Qw/h) C^T (+ int_cov h on p)
        for i in range(9):
            for j in range(9):
                s = 0.0
                for l in range(9):
                    s += A[i, l] * P[l, j]
                AP[i, j] = s
        for i in range(9):
            for j in range(9):
                s = 0.0
                for l in range(9):
                    s += AP[i, l] * A[j, l]
                P[i, j] = s
        for Gm, Qm in ((Bm, acc_cov), (Cm, gyr_cov)):
            for i in range(9):
                for j in range(3):
                    Q3[i, j] = (Gm[i, 0] * Qm[0, j] + Gm[i, 1] * Qm[1, j] + Gm[i, 2] * Qm[2, j]) / h
            for i in range(9):
                for j in range(9):
                    P[i, j] += Q3[i, 0] * Gm[j, 0] + Q3[i, 1] * Gm[j, 1] + Q3[i, 2] * Gm[j, 2]
        for i in range(3):
            for j in range(3):
                P[3 + i, 3 + j] += int_cov[i, j] * h
    return T, zeta, Ha, Hw, P


# --- mean preintegration and rotating-Earth prediction (output, dead reckoning) -------
@njit(cache=True)
def _set_exp(th, R, trig):
    """``R = Exp(theta)`` (GTSAM ``ExpmapFunctor``) and ``trig = (|theta|, sin, cos)``."""
    t0, t1, t2 = th[0], th[1], th[2]
    theta2 = t0 * t0 + t1 * t1 + t2 * t2
    if theta2 <= _EPS:
        R[0, 0] = 1.0
        R[0, 1] = -t2
        R[0, 2] = t1
        R[1, 0] = t2
        R[1, 1] = 1.0
        R[1, 2] = -t0
        R[2, 0] = -t1
        R[2, 1] = t0
        R[2, 2] = 1.0
        trig[0] = math.sqrt(theta2)
        trig[1] = 0.0
        trig[2] = 1.0
        return
    thn = math.sqrt(theta2)
    s = math.sin(thn)
    c = math.cos(thn)
    omc = s * s / (1.0 + c)                 # 1 - cos, without cancellation
    kx, ky, kz = t0 / thn, t1 / thn, t2 / thn
    R[0, 0] = 1.0 + omc * (kx * kx - 1.0)
    R[0, 1] = -s * kz + omc * kx * ky
    R[0, 2] = s * ky + omc * kx * kz
    R[1, 0] = s * kz + omc * kx * ky
    R[1, 1] = 1.0 + omc * (ky * ky - 1.0)
    R[1, 2] = -s * kx + omc * ky * kz
    R[2, 0] = -s * ky + omc * kx * kz
    R[2, 1] = s * kx + omc * ky * kz
    R[2, 2] = 1.0 + omc * (kz * kz - 1.0)
    trig[0] = thn
    trig[1] = s
    trig[2] = c


@njit(cache=True)
def _mean_step(th, pp, vv, ax, ay, az, wx, wy, wz, h, R, trig):
    """One sample of GTSAM's tangent preintegration, mean only, allocation free.

    ``theta += dexp(theta)^-1 w h``, ``p += v h + R a h^2/2``, ``v += R a h`` with
    ``R = Exp(theta)`` before the step (GTSAM ``UpdatePreintegrated``). On entry ``R`` and
    ``trig`` belong to the current ``theta`` (:func:`_set_exp`); on exit to the new one.
    """
    t0, t1, t2 = th[0], th[1], th[2]
    thn = trig[0]
    xw0 = t1 * wz - t2 * wy
    xw1 = t2 * wx - t0 * wz
    xw2 = t0 * wy - t1 * wx
    if thn * thn <= _EPS:
        cx = wx + 0.5 * xw0
        cy = wy + 0.5 * xw1
        cz = wz + 0.5 * xw2
    else:
        # dexp^-1 = I + W/2 + (1/theta^2 - (1 + cos)/(2 theta sin)) W^2
        cc = 1.0 / (thn * thn) - (1.0 + trig[2]) / (2.0 * thn * trig[1])
        cx = wx + 0.5 * xw0 + cc * (t1 * xw2 - t2 * xw1)
        cy = wy + 0.5 * xw1 + cc * (t2 * xw0 - t0 * xw2)
        cz = wz + 0.5 * xw2 + cc * (t0 * xw1 - t1 * xw0)
    anx = R[0, 0] * ax + R[0, 1] * ay + R[0, 2] * az
    any_ = R[1, 0] * ax + R[1, 1] * ay + R[1, 2] * az
    anz = R[2, 0] * ax + R[2, 1] * ay + R[2, 2] * az
    d22 = 0.5 * h * h
    th[0] = t0 + cx * h
    th[1] = t1 + cy * h
    th[2] = t2 + cz * h
    pp[0] += vv[0] * h + anx * d22
    pp[1] += vv[1] * h + any_ * d22
    pp[2] += vv[2] * h + anz * d22
    vv[0] += anx * h
    vv[1] += any_ * h
    vv[2] += anz * h
    _set_exp(th, R, trig)


@njit(cache=True)
def _predict_state(R0, p0, v0, vI0, Rd, pp, vv, T, g, W, coriolis, Rj, pj, vj):
    """Keyframe state + preintegrated mean (``Rd = Exp(theta)``, ``pp``, ``vv``) -> state
    at ``T`` (GTSAM 4.3 predict).

    Rotating Earth (``W`` = rate about the z axis): exact in the inertial frame that
    coincides with ECEF at the keyframe, gravity constant in ECEF:
    ``p_I = p0 + vI0 T + R0 dp + I2 g``, ``v_I = vI0 + R0 dv + I1 g``, then
    ``p = E^T p_I``, ``v = E^T v_I - w x p``, ``R = E^T R0 Exp(theta)`` with
    ``E = Rz(W T)``, ``I1 = int E``, ``I2 = int int E``. Otherwise ``correctPIM`` + retract.
    """
    dpx = R0[0, 0] * pp[0] + R0[0, 1] * pp[1] + R0[0, 2] * pp[2]
    dpy = R0[1, 0] * pp[0] + R0[1, 1] * pp[1] + R0[1, 2] * pp[2]
    dpz = R0[2, 0] * pp[0] + R0[2, 1] * pp[1] + R0[2, 2] * pp[2]
    dvx = R0[0, 0] * vv[0] + R0[0, 1] * vv[1] + R0[0, 2] * vv[2]
    dvy = R0[1, 0] * vv[0] + R0[1, 1] * vv[1] + R0[1, 2] * vv[2]
    dvz = R0[2, 0] * vv[0] + R0[2, 1] * vv[1] + R0[2, 2] * vv[2]
    if coriolis:
        x = W * T
        if abs(x) < 1e-3:                   # series, exact to 1e-19 here
            x2 = x * x
            s = x * (1.0 - x2 / 6.0 * (1.0 - x2 / 20.0))
            omc = 0.5 * x2 * (1.0 - x2 / 12.0 * (1.0 - x2 / 30.0))
            xms = x * x2 / 6.0 * (1.0 - x2 / 20.0 * (1.0 - x2 / 42.0))    # x - sin x
        else:
            s = math.sin(x)
            omc = 1.0 - math.cos(x)
            xms = x - s
        c = 1.0 - omc
        # E = Rz(WT) = [[c, -s, 0], [s, c, 0], [0, 0, 1]] maps ECEF(T) to inertial
        i1a, i1b = s / W, omc / W                        # I1 = [[i1a, -i1b, 0], [i1b, i1a, 0], [0, 0, T]]
        i2a, i2b = omc / (W * W), xms / (W * W)          # I2 = [[i2a, -i2b, 0], [i2b, i2a, 0], [0, 0, T^2/2]]
        pIx = p0[0] + vI0[0] * T + dpx + i2a * g[0] - i2b * g[1]
        pIy = p0[1] + vI0[1] * T + dpy + i2b * g[0] + i2a * g[1]
        pIz = p0[2] + vI0[2] * T + dpz + 0.5 * T * T * g[2]
        vIx = vI0[0] + dvx + i1a * g[0] - i1b * g[1]
        vIy = vI0[1] + dvy + i1b * g[0] + i1a * g[1]
        vIz = vI0[2] + dvz + T * g[2]
        pj[0] = c * pIx + s * pIy
        pj[1] = -s * pIx + c * pIy
        pj[2] = pIz
        vj[0] = c * vIx + s * vIy + W * pj[1]
        vj[1] = -s * vIx + c * vIy - W * pj[0]
        vj[2] = vIz
        for j in range(3):
            r0 = R0[0, 0] * Rd[0, j] + R0[0, 1] * Rd[1, j] + R0[0, 2] * Rd[2, j]
            r1 = R0[1, 0] * Rd[0, j] + R0[1, 1] * Rd[1, j] + R0[1, 2] * Rd[2, j]
            r2 = R0[2, 0] * Rd[0, j] + R0[2, 1] * Rd[1, j] + R0[2, 2] * Rd[2, j]
            Rj[0, j] = c * r0 + s * r1
            Rj[1, j] = -s * r0 + c * r1
            Rj[2, j] = r2
    else:
        t22 = 0.5 * T * T
        pj[0] = p0[0] + dpx + v0[0] * T + g[0] * t22
        pj[1] = p0[1] + dpy + v0[1] * T + g[1] * t22
        pj[2] = p0[2] + dpz + v0[2] * T + g[2] * t22
        vj[0] = v0[0] + dvx + g[0] * T
        vj[1] = v0[1] + dvy + g[1] * T
        vj[2] = v0[2] + dvz + g[2] * T
        for i in range(3):
            for j in range(3):
                Rj[i, j] = R0[i, 0] * Rd[0, j] + R0[i, 1] * Rd[1, j] + R0[i, 2] * Rd[2, j]


@njit(cache=True)
def predict_segment_end(R0, p0, v0, bias, acc, gyr, dt, i0, i1, g, w_ie, coriolis):
    """The state ``(R, p, v)`` at the end of samples ``i0..i1-1`` predicted from the
    keyframe state ``R0, p0, v0`` with ``bias`` (accelerometer, gyro): the model of a
    GTSAM 4.3 IMU factor with ``n_gravity = g`` and, when ``coriolis``,
    ``omegaCoriolis = w_ie`` (rate about the ECEF z axis; see :func:`_predict_state`)."""
    th = np.zeros(3)
    pp = np.zeros(3)
    vv = np.zeros(3)
    R = np.eye(3)
    trig = np.array([0.0, 0.0, 1.0])
    Rj = R0.copy()
    pj = p0.copy()
    vj = v0.copy()
    W = w_ie[2]
    vI0 = np.array([v0[0] - W * p0[1], v0[1] + W * p0[0], v0[2]])
    T = 0.0
    for k in range(i0, i1):
        _mean_step(th, pp, vv, acc[k, 0] - bias[0], acc[k, 1] - bias[1], acc[k, 2] - bias[2],
                   gyr[k, 0] - bias[3], gyr[k, 1] - bias[4], gyr[k, 2] - bias[5], dt[k], R, trig)
        T += dt[k]
    if i1 > i0:
        _predict_state(R0, p0, v0, vI0, R, pp, vv, T, g, W, coriolis, Rj, pj, vj)
    return Rj, pj, vj


@njit(cache=True)
def gravitation_zonal(p):
    """Gravitation of the J2..J8 normal potential at ECEF ``p`` (port of ``earth.gravitation_zonal``)."""
    r = math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
    rh0, rh1, rh2 = p[0] / r, p[1] / r, p[2] / r
    u = rh2
    gu0, gu1, gu2 = -u * rh0 / r, -u * rh1 / r, (1.0 - u * rh2) / r
    c0 = -_GM / (r * r)
    a0, a1, a2 = c0 * rh0, c0 * rh1, c0 * rh2
    u2 = u * u
    for n in range(1, 5):
        if n == 1:
            P, dP = (3 * u2 - 1) / 2, 3 * u
        elif n == 2:
            P, dP = (35 * u2 * u2 - 30 * u2 + 3) / 8, (140 * u2 * u - 60 * u) / 8
        elif n == 3:
            P = (231 * u2 ** 3 - 315 * u2 * u2 + 105 * u2 - 5) / 16
            dP = (1386 * u2 * u2 * u - 1260 * u2 * u + 210 * u) / 16
        else:
            P = (6435 * u2 ** 4 - 12012 * u2 ** 3 + 6930 * u2 * u2 - 1260 * u2 + 35) / 128
            dP = (51480 * u2 ** 3 * u - 72072 * u2 * u2 * u + 27720 * u2 * u - 2520 * u) / 128
        k = 2 * n + 1
        c = _GM * _J[n - 1] * _A ** (2 * n)
        f1 = -k * r ** (-k - 1) * P
        f2 = r ** (-k) * dP
        a0 -= c * (f1 * rh0 + f2 * gu0)
        a1 -= c * (f1 * rh1 + f2 * gu1)
        a2 -= c * (f1 * rh2 + f2 * gu2)
    out = np.empty(3)
    out[0], out[1], out[2] = a0, a1, a2
    return out


@njit(cache=True)
def dead_reckon(R0, p0, v0, bias, kf_index, acc, gyr, dt, w_ie, coriolis, g_const,
                reset_p, reset_v, lever, gcode):
    """Chain the segment predictions from an initial state: the batch initial guess.

    Gravity per segment: the gravitation (model ``gcode``, see :data:`GRAVITY_CODES`) at
    the predicted midpoint when ``coriolis`` (rotating Earth), else ``g_const``. At keyframe ``s`` a finite
    ``reset_p[s]`` (antenna ECEF position) replaces the position by
    ``reset_p - R l``; a finite ``reset_v[s]`` replaces the velocity.
    Returns keyframe R (S, 3, 3), p (S, 3), v (S, 3) and the gravity (S-1, 3) used.
    """
    S = kf_index.shape[0]
    Rs = np.empty((S, 3, 3))
    ps = np.empty((S, 3))
    vs = np.empty((S, 3))
    gs = np.zeros((max(S - 1, 0), 3))
    R = R0.copy()
    p = p0.copy()
    v = v0.copy()
    for s in range(S):
        if not math.isnan(reset_p[s, 0]):
            p = reset_p[s] - R @ lever
        if not math.isnan(reset_v[s, 0]):
            v = reset_v[s].copy()
        Rs[s] = R
        ps[s] = p
        vs[s] = v
        if s == S - 1:
            break
        i0, i1 = kf_index[s], kf_index[s + 1]
        T = 0.0
        for k in range(i0, i1):
            T += dt[k]
        if coriolis:
            g = gravitation(p + 0.5 * T * v, gcode)
        else:
            g = g_const.copy()
        gs[s] = g
        R, p, v = predict_segment_end(R, p, v, bias, acc, gyr, dt, i0, i1, g, w_ie, coriolis)
    return Rs, ps, vs, gs


# --- gravity (ports of fusion.earth, for per-segment calls without numpy overhead) ----
GRAVITY_CODES = {"wgs84": 0, "grs80": 1, "zonal": 2}
_E2 = earth.E2
_F = earth.F
_GE = earth.GAMMA_E
_SK = earth.SOMIGLIANA_K
_MR = earth.M_RATIO
_W2 = earth.OMEGA_E ** 2


@njit(cache=True)
def gravitation(p, code):
    """Gravitation ``G_e`` at ECEF ``p`` as ``earth.gravitation_ecef`` (model by code)."""
    if code == 2:
        return gravitation_zonal(p)
    lat, lon, h = _geodetic_fast(p[0], p[1], p[2])
    s2 = math.sin(lat) ** 2
    if code == 1:
        s4 = s2 * s2
        g0 = 9.7803267715 * (1 + 0.0052790414 * s2 + 0.0000232718 * s4 + 0.0000001262 * s2 * s4
                             + 0.0000000007 * s4 * s4)
        g = g0 - (3.0877e-6 - 4.3e-9 * s2) * h + 0.72e-12 * h * h
    else:
        g0 = _GE * (1.0 + _SK * s2) / math.sqrt(1.0 - _E2 * s2)
        g = g0 * (1.0 - 2.0 / _A * (1.0 + _F + _MR - 2.0 * _F * s2) * h + 3.0 * h * h / _A ** 2)
    cl, sl = math.cos(lat), math.sin(lat)
    co, so = math.cos(lon), math.sin(lon)
    out = np.empty(3)
    out[0] = -g * cl * co - _W2 * p[0]
    out[1] = -g * cl * so - _W2 * p[1]
    out[2] = -g * sl
    return out


@njit(cache=True)
def gravitation_many(P, code):
    out = np.empty_like(P)
    for k in range(P.shape[0]):
        out[k] = gravitation(P[k], code)
    return out


# --- stream preparation and fused full-rate output ------------------------------------
@njit(cache=True)
def stream_rates(dtheta, dvel, dt0, src, compensate):
    """Rates of the (split) samples ``src``: ``(dvel, dtheta) / dt`` of the original
    sample, after the two-sample coning/sculling compensation when ``compensate``."""
    n = dtheta.shape[0]
    dth_c = np.empty((n, 3))
    dv_c = np.empty((n, 3))
    for k in range(n):
        t0, t1, t2 = dtheta[k, 0], dtheta[k, 1], dtheta[k, 2]
        v0, v1, v2 = dvel[k, 0], dvel[k, 1], dvel[k, 2]
        if compensate:
            if k > 0:
                p0, p1, p2 = dtheta[k - 1, 0], dtheta[k - 1, 1], dtheta[k - 1, 2]
                q0, q1, q2 = dvel[k - 1, 0], dvel[k - 1, 1], dvel[k - 1, 2]
            else:
                p0 = p1 = p2 = q0 = q1 = q2 = 0.0
            # dv + dth x dv / 2 + (dth_p x dv + dv_p x dth) / 12
            c0 = 0.5 * (t1 * v2 - t2 * v1) + ((p1 * v2 - p2 * v1) + (q1 * t2 - q2 * t1)) / 12.0
            c1 = 0.5 * (t2 * v0 - t0 * v2) + ((p2 * v0 - p0 * v2) + (q2 * t0 - q0 * t2)) / 12.0
            c2 = 0.5 * (t0 * v1 - t1 * v0) + ((p0 * v1 - p1 * v0) + (q0 * t1 - q1 * t0)) / 12.0
            dv_c[k, 0], dv_c[k, 1], dv_c[k, 2] = v0 + c0, v1 + c1, v2 + c2
            # dth + dth_p x dth / 12
            dth_c[k, 0] = t0 + (p1 * t2 - p2 * t1) / 12.0
            dth_c[k, 1] = t1 + (p2 * t0 - p0 * t2) / 12.0
            dth_c[k, 2] = t2 + (p0 * t1 - p1 * t0) / 12.0
        else:
            dth_c[k, 0], dth_c[k, 1], dth_c[k, 2] = t0, t1, t2
            dv_c[k, 0], dv_c[k, 1], dv_c[k, 2] = v0, v1, v2
    m = src.shape[0]
    acc = np.empty((m, 3))
    gyr = np.empty((m, 3))
    for i in range(m):
        j = src[i]
        r = 1.0 / dt0[j]
        for c in range(3):
            acc[i, c] = dv_c[j, c] * r
            gyr[i, c] = dth_c[j, c] * r
    return dth_c, dv_c, acc, gyr


@njit(cache=True)
def _geodetic_trig(x, y, z):
    """Heikkinen's closed-form ECEF -> geodetic (WGS84), no iteration: ``lat, lon, h`` and
    ``sin lat, cos lat, sin lon, cos lon`` (from the same intermediates, no extra trig)."""
    a, e2 = _A, _E2
    b2 = a * a * (1.0 - e2)
    ep2 = (a * a - b2) / b2
    p2 = x * x + y * y
    p = math.sqrt(p2)
    z2 = z * z
    F = 54.0 * b2 * z2
    G = p2 + (1.0 - e2) * z2 - e2 * (a * a - b2)
    c = e2 * e2 * F * p2 / (G * G * G)
    s = (1.0 + c + math.sqrt(c * c + 2.0 * c)) ** (1.0 / 3.0)
    k = s + 1.0 + 1.0 / s
    P = F / (3.0 * k * k * G * G)
    Q = math.sqrt(1.0 + 2.0 * e2 * e2 * P)
    r0 = -(P * e2 * p) / (1.0 + Q) + math.sqrt(max(0.5 * a * a * (1.0 + 1.0 / Q)
                                                   - P * (1.0 - e2) * z2 / (Q * (1.0 + Q)) - 0.5 * P * p2, 0.0))
    u = p - e2 * r0
    U = math.sqrt(u * u + z2)
    V = math.sqrt(u * u + (1.0 - e2) * z2)
    z0 = b2 * z / (a * V)
    h = U * (1.0 - b2 / (a * V))
    num = z + ep2 * z0
    lat = math.atan2(num, p)
    lon = math.atan2(y, x)
    r = math.sqrt(num * num + p2)
    if p > 0.0:
        so, co = y / p, x / p
    else:
        so, co = 0.0, 1.0
    return lat, lon, h, num / r, p / r, so, co


@njit(cache=True)
def _geodetic_fast(x, y, z):
    lat, lon, h, _, _, _, _ = _geodetic_trig(x, y, z)
    return lat, lon, h


def full_rate_output(kf_R, kf_p, kf_v, kf_bias, kf_scale, kf_index, grav, acc, gyr, dt, is_end, w_ie, coriolis,
                     threads: int = 2):
    """Every output epoch (``is_end``) predicted from its keyframe, converted on the fly to
    geodetic position, NED velocity and roll/pitch/yaw; also the keyframe index of each.

    Each sample of segment ``s`` is compensated as ``y (1 - s_s) - b_s`` with the keyframe's
    bias ``kf_bias[s]`` and scale errors ``kf_scale[s]`` (K, 6; accelerometer then gyro;
    zeros: bias only), the first-order inverse of ``y = (1 + s) x + b``.

    Segments are independent given their keyframe states: ``threads`` Python threads run
    the (GIL-free) kernel on contiguous runs of segments, each writing its own rows.
    """
    import threading
    kf_index = np.asarray(kf_index, np.int64)
    S = kf_index.shape[0] - 1
    ends = np.concatenate([[0], np.cumsum(is_end, dtype=np.int64)])
    o_seg = ends[kf_index]                       # first output row of each segment
    n_out = int(o_seg[-1] - o_seg[0]) if S > 0 else 0
    o_seg = o_seg - o_seg[0]
    lat, lon, hgt = np.empty(n_out), np.empty(n_out), np.empty(n_out)
    v_n, eul, seg = np.empty((n_out, 3)), np.empty((n_out, 3)), np.empty(n_out, np.int64)
    args = (kf_R, kf_p, kf_v, kf_bias, np.ascontiguousarray(kf_scale, float), kf_index, grav, acc, gyr, dt, is_end, np.asarray(w_ie, float),
            bool(coriolis), lat, lon, hgt, v_n, eul, seg)
    # split where the output rows are halved
    cuts = np.searchsorted(o_seg[:-1], np.linspace(0, n_out, max(int(threads), 1) + 1)[1:-1]) if S else []
    bounds = [0, *[int(c) for c in cuts], S]
    runs = [(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
    if len(runs) <= 1:
        _output_segments(0, S, 0, *args)
    else:
        ts = [threading.Thread(target=_output_segments, args=(a, b, int(o_seg[a]), *args)) for a, b in runs[1:]]
        for t in ts:
            t.start()
        _output_segments(runs[0][0], runs[0][1], 0, *args)
        for t in ts:
            t.join()
    return lat, lon, hgt, v_n, eul, seg


@njit(cache=True, nogil=True)
def _output_segments(s0, s1, o0, kf_R, kf_p, kf_v, kf_bias, kf_scale, kf_index, grav, acc, gyr, dt, is_end, w_ie, coriolis,
                     lat, lon, hgt, v_n, eul, seg):
    """Rows of segments ``s0..s1-1`` (first row ``o0``) of :func:`full_rate_output`."""
    th = np.empty(3)
    pp = np.empty(3)
    vv = np.empty(3)
    R = np.empty((3, 3))
    trig = np.empty(3)
    Rj = np.empty((3, 3))
    pj = np.empty(3)
    vj = np.empty(3)
    vI0 = np.empty(3)
    W = w_ie[2]
    o = o0
    for s in range(s0, s1):
        R0 = kf_R[s]
        p0 = kf_p[s]
        v0 = kf_v[s]
        ba = kf_bias[s, :3]
        bw = kf_bias[s, 3:]
        ka0, ka1, ka2 = 1.0 - kf_scale[s, 0], 1.0 - kf_scale[s, 1], 1.0 - kf_scale[s, 2]
        kw0, kw1, kw2 = 1.0 - kf_scale[s, 3], 1.0 - kf_scale[s, 4], 1.0 - kf_scale[s, 5]
        g = grav[s]
        vI0[0] = v0[0] - W * p0[1]
        vI0[1] = v0[1] + W * p0[0]
        vI0[2] = v0[2]
        for i in range(3):
            th[i] = 0.0
            pp[i] = 0.0
            vv[i] = 0.0
        _set_exp(th, R, trig)
        T = 0.0
        for k in range(kf_index[s], kf_index[s + 1]):
            h = dt[k]
            _mean_step(th, pp, vv, ka0 * acc[k, 0] - ba[0], ka1 * acc[k, 1] - ba[1], ka2 * acc[k, 2] - ba[2],
                       kw0 * gyr[k, 0] - bw[0], kw1 * gyr[k, 1] - bw[1], kw2 * gyr[k, 2] - bw[2], h, R, trig)
            T += h
            if not is_end[k]:
                continue
            _predict_state(R0, p0, v0, vI0, R, pp, vv, T, g, W, coriolis, Rj, pj, vj)
            la, lo, hh, sl, cl, so, co = _geodetic_trig(pj[0], pj[1], pj[2])
            lat[o], lon[o], hgt[o] = la, lo, hh
            n0, n1, n2 = -sl * co, -sl * so, cl
            e0, e1 = -so, co
            d0, d1, d2 = -cl * co, -cl * so, -sl
            v_n[o, 0] = n0 * vj[0] + n1 * vj[1] + n2 * vj[2]
            v_n[o, 1] = e0 * vj[0] + e1 * vj[1]
            v_n[o, 2] = d0 * vj[0] + d1 * vj[1] + d2 * vj[2]
            r00 = n0 * Rj[0, 0] + n1 * Rj[1, 0] + n2 * Rj[2, 0]
            r10 = e0 * Rj[0, 0] + e1 * Rj[1, 0]
            r20 = d0 * Rj[0, 0] + d1 * Rj[1, 0] + d2 * Rj[2, 0]
            r21 = d0 * Rj[0, 1] + d1 * Rj[1, 1] + d2 * Rj[2, 1]
            r22 = d0 * Rj[0, 2] + d1 * Rj[1, 2] + d2 * Rj[2, 2]
            eul[o, 0] = math.atan2(r21, r22)
            eul[o, 1] = math.atan2(-r20, math.hypot(r21, r22))
            eul[o, 2] = math.atan2(r10, r00)
            seg[o] = s
            o += 1


@njit(cache=True)
def combine_pieces(acc, gyr, dt, kf_index, n):
    """Merge the stream pieces of each segment in groups of ``n`` for GTSAM.

    Each group becomes one constant-rate step: rotation ``Log(Exp(th_1) ... Exp(th_m))``
    and velocity increment ``sum_j R_{j-1} dv_j`` (``R_{j-1}`` the rotation from the group
    start to piece ``j``'s start), both exact compositions of the (already coning/sculling
    compensated) piece increments, so GTSAM's step ``v += R a dt`` keeps the velocity
    exact. Only the position inside a group is approximated: GTSAM takes the group's
    velocity increment as linear in time, an error ``~ h^2 da / 4`` per segment for a
    specific-force change ``da`` over it (h the sample interval; 6e-5 m for 10 m/s^2 at
    200 Hz, n = 2). Groups never cross a keyframe.

    Returns ``acc, gyr, dt`` of the merged steps and their keyframe index.
    """
    K = kf_index.shape[0]
    m = 0
    for s in range(K - 1):
        L = kf_index[s + 1] - kf_index[s]
        m += (L + n - 1) // n
    oa = np.empty((m, 3))
    og = np.empty((m, 3))
    od = np.empty(m)
    oki = np.empty(K, np.int64)
    R = np.empty((3, 3))
    Rs = np.empty((3, 3))
    Rn = np.empty((3, 3))
    th = np.empty(3)
    trig = np.empty(3)
    o = 0
    for s in range(K - 1):
        oki[s] = o
        i = kf_index[s]
        i1 = kf_index[s + 1]
        while i < i1:
            j1 = min(i + n, i1)
            for a in range(3):
                for b in range(3):
                    R[a, b] = 1.0 if a == b else 0.0
            dv0 = dv1 = dv2 = 0.0
            T = 0.0
            for j in range(i, j1):
                h = dt[j]
                x0, x1, x2 = acc[j, 0] * h, acc[j, 1] * h, acc[j, 2] * h
                dv0 += R[0, 0] * x0 + R[0, 1] * x1 + R[0, 2] * x2
                dv1 += R[1, 0] * x0 + R[1, 1] * x1 + R[1, 2] * x2
                dv2 += R[2, 0] * x0 + R[2, 1] * x1 + R[2, 2] * x2
                th[0], th[1], th[2] = gyr[j, 0] * h, gyr[j, 1] * h, gyr[j, 2] * h
                _set_exp(th, Rs, trig)
                _mm3(R, Rs, Rn)
                R[:, :] = Rn
                T += h
            # Log(R): angle from atan2(|vee(R - R^T)| / 2, (tr R - 1) / 2), well conditioned
            # for small angles (the group rotation is never near pi)
            u0 = 0.5 * (R[2, 1] - R[1, 2])
            u1 = 0.5 * (R[0, 2] - R[2, 0])
            u2 = 0.5 * (R[1, 0] - R[0, 1])
            sa = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
            ang = math.atan2(sa, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0))
            f = 1.0 + ang * ang / 6.0 if sa < 1e-6 else ang / sa
            w0, w1, w2 = f * u0, f * u1, f * u2
            r = 1.0 / T
            oa[o, 0], oa[o, 1], oa[o, 2] = dv0 * r, dv1 * r, dv2 * r
            og[o, 0], og[o, 1], og[o, 2] = w0 * r, w1 * r, w2 * r
            od[o] = T
            o += 1
            i = j1
    oki[K - 1] = o
    return oa, og, od, oki
