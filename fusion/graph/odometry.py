"""Odometer speed and non-holonomic constraints as factors of the ECEF navigation graph.

At a keyframe with pose ``X`` = ``(R_eb, p_e)`` and ECEF velocity ``V``, the odometer point
moves in the vehicle frame at (:mod:`fusion.odometer`, eq. 1)

    v_v = R_vb (R_eb^T v_e + w_eb_b x l_b),      w_eb_b = w_ib_b - R_eb^T w_ie,

and the factor's residual is ``v_v[0] - speed`` (odometer) and / or ``v_v[1], v_v[2]``
(NHC). ``w_ib_b`` is a known input: the gyro of the IMU sample ending at the keyframe minus
the initial gyro-bias estimate (its error times the lever arm is below a few mm/s).

GTSAM 4.3 has no built-in factor of this form, so it is a Python ``gtsam.CustomFactor``
with analytic Jacobians; on GTSAM's right-perturbation tangents (``R Exp(theta)``,
``p + R dt``, ``v + dv``):

    d v_v / d theta = R_vb ([(R^T v) x] + [l x] [(R^T w_ie) x]),  d v_v / d t = 0,
    d v_v / d v = R_vb R^T.

Each callback costs a copy of the whole ``Values`` inside LM / iSAM2 (the known GTSAM
limitation): one factor per keyframe (1 Hz by default) keeps that affordable; the cost is
measured by ``scripts/odometer_outages.py``.
"""
from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import V, X

from fusion import earth
from fusion.graph.factors import cross_matrix

__all__ = ["vehicle_velocity_factor", "add_vehicle_velocity_factors", "odometer_at_keyframes", "keyframe_weights"]


def vehicle_velocity_factor(key_x, key_v, speed, w_ib_b, lever_b, R_vb, use_odo: bool, nhc: bool,
                            odo_std: float, nhc_std=(0.1, 0.1)):
    """The odometer (``use_odo``: ``speed`` [m/s], NaN: none) and / or NHC rows at one
    keyframe (see the module docstring); ``None`` when no row is left."""
    rows = ([0] if use_odo and np.isfinite(speed) else []) + ([1, 2] if nhc else [])
    if not rows:
        return None
    rows = np.array(rows)
    sig = np.r_[odo_std, np.asarray(nhc_std, float)][rows]
    w_ib = np.asarray(w_ib_b, float).copy()
    lev = np.asarray(lever_b, float).copy()
    Rvb = np.asarray(R_vb, float)[rows].copy()
    Lx = cross_matrix(lev)
    w_ie = np.asarray(earth.W_IE_E, float).copy()
    meas = np.r_[0.0 if not np.isfinite(speed) else float(speed), 0.0, 0.0][rows]

    def error(this, values, H):
        k = this.keys()
        R = values.atPose3(k[0]).rotation().matrix()
        v = values.atVector(k[1])
        vb = R.T @ v
        wie_b = R.T @ w_ie
        r = Rvb @ (vb + np.cross(w_ib - wie_b, lev)) - meas
        if H is not None:
            H[0] = np.hstack([Rvb @ (cross_matrix(vb) + Lx @ cross_matrix(wie_b)), np.zeros((len(rows), 3))])
            H[1] = Rvb @ R.T
        return r

    return gtsam.CustomFactor(gtsam.noiseModel.Diagonal.Sigmas(sig), [key_x, key_v], error)


def odometer_at_keyframes(imu, kf_t, window: float = 0.0):
    """The mean odometer reading of the IMU samples whose midpoints lie within ``window / 2``
    of each keyframe time (at least the sample whose interval holds it), NaN without an odometer.

    A centred mean is the speed at the keyframe to ``v'' window^2 / 24`` (1e-4 m/s for 0.1 s)
    with the reading noise divided by the square root of the sample count."""
    if imu.odometer is None:
        return np.full(len(kf_t), np.nan)
    t = np.asarray(imu.t, float)
    tm = t - 0.5 * imu.dt                     # a reading is its interval's mean: its midpoint
    kt = np.asarray(kf_t, float)
    odo = np.asarray(imu.odometer, float)
    i = np.clip(np.searchsorted(t, kt - 1e-9), 0, len(t) - 1)
    a = np.searchsorted(tm, kt - 0.5 * window + 1e-9)
    b = np.searchsorted(tm, kt + 0.5 * window + 1e-9)
    a, b = np.minimum(a, i), np.maximum(b, i + 1)
    c = np.concatenate([[0.0], np.cumsum(odo)])
    return (c[b] - c[a]) / (b - a)


def keyframe_weights(kf_t, dt: float) -> np.ndarray:
    """``sqrt(min(1, dt / T_k))``: the sigma factor of keyframe ``k`` whose factor stands for
    the ``T_k / dt`` EKF updates of its share ``T_k`` of time (half of each adjacent segment).

    The EKF's update every ``dt`` with variance ``std^2`` is a velocity measurement of noise
    density ``std^2 dt``; over ``T_k`` that is a variance ``std^2 dt / T_k``. One factor per
    keyframe at ``std`` would throw ``T_k / dt`` of that information away (measured on the
    ADIS16465 drive: 0.31 / 0.58 m at the outage ends against 0.23 / 0.51 m weighted)."""
    kt = np.asarray(kf_t, float)
    if len(kt) < 2:
        return np.ones(len(kt))
    seg = np.diff(kt)
    share = 0.5 * (np.r_[0.0, seg] + np.r_[seg, 0.0])
    return np.sqrt(np.minimum(1.0, dt / np.maximum(share, 1e-9)))


def add_vehicle_velocity_factors(problem, odo) -> int:
    """One odometer / NHC factor per keyframe of a
    :class:`~fusion.graph.smoother.GraphProblem` (into ``problem.extra_factors``), from the
    :class:`fusion.odometer.OdometerOptions` ``odo``: the wheel speed averaged over ``odo.dt``
    around the keyframe (:func:`odometer_at_keyframes`), the forward sigma
    ``sqrt(std^2 + (scale_std * speed)^2)`` and the NHC sigmas, each times
    :func:`keyframe_weights`. Returns the number of factors."""
    speed = odometer_at_keyframes(problem.flight.imu, problem.kf_t, odo.dt) / (1.0 + odo.scale)
    wk = keyframe_weights(problem.kf_t, odo.dt)
    bg = np.asarray(problem.bias0, float)[3:]
    R_vb = odo.R_vb
    n = 0
    for k in range(problem.K):
        i = max(int(problem.kf_index[k]) - 1, 0)
        s = speed[k]
        sd = float(np.sqrt(odo.std ** 2 + (odo.scale_std * (s if np.isfinite(s) else 0.0)) ** 2))
        f = vehicle_velocity_factor(X(k), V(k), s, problem.stream.gyr[i] - bg, odo.lever, R_vb, odo.use_odometer,
                                    odo.nhc, sd * wk[k], np.asarray(odo.nhc_std, float) * wk[k])
        if f is not None:
            problem.extra_factors.setdefault(k, []).append(f)
            n += 1
    return n
