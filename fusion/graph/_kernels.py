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
from fusion.jitcache import njit

from fusion.earth_kernels import (GRAVITY_CODES, geodetic_sc, gravitation_array, gravitation_vector, lon_sc, rot_ne_sc,
                                  set_skew)

__all__ = ["GRAVITY_CODES", "tangent_preintegrate", "predict_segment_end", "dead_reckon", "gravitation",
           "gravitation_many", "stream_rates", "full_rate_output", "combine_pieces"]

_EPS = np.finfo(float).eps


# --- small 3x3 helpers ---------------------------------------------------------------
@njit(cache=True)
def _skew(v, out):
    """``out = [v x]``."""
    set_skew(out, 0, 0, v[0], v[1], v[2], 1.0)


@njit(cache=True)
def _mm3(A, B, out):
    """``out = A B`` (3x3)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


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
    KK = np.empty((3, 3))
    _mm3(K, K, KK)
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
    # pj, vj, Rj <- R0 dp, R0 dv, R0 Rd (the increments in the keyframe's frame)
    for i in range(3):
        pj[i] = R0[i, 0] * pp[0] + R0[i, 1] * pp[1] + R0[i, 2] * pp[2]
        vj[i] = R0[i, 0] * vv[0] + R0[i, 1] * vv[1] + R0[i, 2] * vv[2]
        for j in range(3):
            Rj[i, j] = R0[i, 0] * Rd[0, j] + R0[i, 1] * Rd[1, j] + R0[i, 2] * Rd[2, j]
    if not coriolis:
        t22 = 0.5 * T * T
        for i in range(3):
            pj[i] = p0[i] + pj[i] + v0[i] * T + g[i] * t22
            vj[i] = v0[i] + vj[i] + g[i] * T
        return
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
    pIx = p0[0] + vI0[0] * T + pj[0] + i2a * g[0] - i2b * g[1]
    pIy = p0[1] + vI0[1] * T + pj[1] + i2b * g[0] + i2a * g[1]
    pIz = p0[2] + vI0[2] * T + pj[2] + 0.5 * T * T * g[2]
    vIx = vI0[0] + vj[0] + i1a * g[0] - i1b * g[1]
    vIy = vI0[1] + vj[1] + i1b * g[0] + i1a * g[1]
    vIz = vI0[2] + vj[2] + T * g[2]
    pj[0] = c * pIx + s * pIy
    pj[1] = -s * pIx + c * pIy
    pj[2] = pIz
    vj[0] = c * vIx + s * vIy + W * pj[1]
    vj[1] = -s * vIx + c * vIy - W * pj[0]
    vj[2] = vIz
    for j in range(3):
        r0, r1 = Rj[0, j], Rj[1, j]
        Rj[0, j] = c * r0 + s * r1
        Rj[1, j] = -s * r0 + c * r1


@njit(cache=True)
def _predict_segment(R0, p0, v0, bias, acc, gyr, dt, i0, i1, g, W, coriolis, Rj, pj, vj):
    """:func:`predict_segment_end` into ``Rj, pj, vj`` (which may alias nothing of the
    inputs); ``W`` the Earth rate about the ECEF z axis. Returns the segment length."""
    th = np.zeros(3)
    pp = np.zeros(3)
    vv = np.zeros(3)
    R = np.empty((3, 3))
    trig = np.empty(3)
    _set_exp(th, R, trig)
    vI0 = np.empty(3)
    vI0[0] = v0[0] - W * p0[1]
    vI0[1] = v0[1] + W * p0[0]
    vI0[2] = v0[2]
    T = 0.0
    for k in range(i0, i1):
        _mean_step(th, pp, vv, acc[k, 0] - bias[0], acc[k, 1] - bias[1], acc[k, 2] - bias[2],
                   gyr[k, 0] - bias[3], gyr[k, 1] - bias[4], gyr[k, 2] - bias[5], dt[k], R, trig)
        T += dt[k]
    if i1 > i0:
        _predict_state(R0, p0, v0, vI0, R, pp, vv, T, g, W, coriolis, Rj, pj, vj)
    else:
        for i in range(3):
            pj[i] = p0[i]
            vj[i] = v0[i]
            for j in range(3):
                Rj[i, j] = R0[i, j]
    return T


@njit(cache=True)
def predict_segment_end(R0, p0, v0, bias, acc, gyr, dt, i0, i1, g, w_ie, coriolis):
    """The state ``(R, p, v)`` at the end of samples ``i0..i1-1`` predicted from the
    keyframe state ``R0, p0, v0`` with ``bias`` (accelerometer, gyro): the model of a
    GTSAM 4.3 IMU factor with ``n_gravity = g`` and, when ``coriolis``,
    ``omegaCoriolis = w_ie`` (rate about the ECEF z axis; see :func:`_predict_state`)."""
    Rj = np.empty((3, 3))
    pj = np.empty(3)
    vj = np.empty(3)
    _predict_segment(R0, p0, v0, bias, acc, gyr, dt, i0, i1, g, w_ie[2], coriolis, Rj, pj, vj)
    return Rj, pj, vj


@njit(cache=True)
def dead_reckon(R0, p0, v0, bias, kf_index, acc, gyr, dt, w_ie, coriolis, g_const,
                reset_p, reset_v, lever, gcode):
    """Chain the segment predictions from an initial state: the batch initial guess.

    Gravity per segment: the gravitation (model ``gcode``, see :data:`GRAVITY_CODES`) at
    the predicted midpoint ``p + v T / 2`` when ``coriolis`` (rotating Earth), else
    ``g_const``. At keyframe ``s`` a finite ``reset_p[s]`` (antenna ECEF position) replaces
    the position by ``reset_p - R l``; a finite ``reset_v[s]`` replaces the velocity.
    Returns keyframe R (S, 3, 3), p (S, 3), v (S, 3) and the gravity (S-1, 3) used.
    """
    S = kf_index.shape[0]
    Rs = np.empty((S, 3, 3))
    ps = np.empty((S, 3))
    vs = np.empty((S, 3))
    gs = np.zeros((max(S - 1, 0), 3))
    for i in range(3):
        ps[0, i] = p0[i]
        vs[0, i] = v0[i]
        for j in range(3):
            Rs[0, i, j] = R0[i, j]
    W = w_ie[2]
    for s in range(S):
        R, p, v = Rs[s], ps[s], vs[s]          # views: resets act on the stored state
        if not math.isnan(reset_p[s, 0]):
            for i in range(3):
                p[i] = reset_p[s, i] - (R[i, 0] * lever[0] + R[i, 1] * lever[1] + R[i, 2] * lever[2])
        if not math.isnan(reset_v[s, 0]):
            for i in range(3):
                v[i] = reset_v[s, i]
        if s == S - 1:
            break
        i0, i1 = kf_index[s], kf_index[s + 1]
        T = 0.0
        for k in range(i0, i1):
            T += dt[k]
        g = gs[s]
        if coriolis:
            g[0], g[1], g[2] = gravitation_vector(p[0] + 0.5 * T * v[0], p[1] + 0.5 * T * v[1],
                                                  p[2] + 0.5 * T * v[2], gcode)
        else:
            for i in range(3):
                g[i] = g_const[i]
        _predict_segment(R, p, v, bias, acc, gyr, dt, i0, i1, g, W, coriolis, Rs[s + 1], ps[s + 1], vs[s + 1])
    return Rs, ps, vs, gs


# --- gravity (per-segment calls) ----------------------------------------------------
def gravitation(p, code):
    """Gravitation ``G_e`` (3,) at the ECEF point ``p`` as ``earth.gravitation_ecef``
    (model by code, :data:`GRAVITY_CODES`): the segment's ``n_gravity``."""
    return np.array(gravitation_vector(float(p[0]), float(p[1]), float(p[2]), int(code)))


def gravitation_many(P, code):
    """:func:`gravitation` over (N, 3) points."""
    P = np.ascontiguousarray(P, float)
    out = np.empty_like(P)
    gravitation_array(P, int(code), out)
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
    Rne = np.empty((3, 3))
    Rnb = np.empty((3, 3))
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
            sl, cl, hh = geodetic_sc(pj[0], pj[1], pj[2])
            so, co = lon_sc(pj[0], pj[1])
            lat[o], lon[o], hgt[o] = math.atan2(sl, cl), math.atan2(pj[1], pj[0]), hh
            rot_ne_sc(sl, cl, so, co, Rne)
            _mm3(Rne, Rj, Rnb)
            for i in range(3):
                v_n[o, i] = Rne[i, 0] * vj[0] + Rne[i, 1] * vj[1] + Rne[i, 2] * vj[2]
            eul[o, 0] = math.atan2(Rnb[2, 1], Rnb[2, 2])
            eul[o, 1] = math.atan2(-Rnb[2, 0], math.hypot(Rnb[2, 1], Rnb[2, 2]))
            eul[o, 2] = math.atan2(Rnb[1, 0], Rnb[0, 0])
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
                for a in range(3):
                    for b in range(3):
                        R[a, b] = Rn[a, b]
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
