"""Factors of the ECEF navigation graph, all built-in GTSAM (C++) factors.

Variables per keyframe: ``X(k)`` Pose3 ``(R_eb, p_e)`` of the IMU in ECEF, ``V(k)`` ECEF
velocity, ``B(k)`` IMU bias (accelerometer, gyro). GNSS velocity factors add two scalar
``C`` variables per epoch (see :func:`gnss_velocity_factors`). With scale-factor states
``S(k)`` (Vector6: accelerometer, gyro scale errors [-]) ``B(k)`` is the *effective* bias
of segment ``k`` (see :func:`effective_bias_between`).

* GNSS position with lever arm: ``GPSFactorArm``: ``p_e + R_eb l_b`` = antenna.
* GNSS velocity with lever arm: GTSAM 4.3 has no velocity factor, but its
  ``DopplerFactorArm`` is one along a line of sight: range rate ``g . v_ant`` with
  ``v_ant = v_e + R_eb (w_eb_b x l_b)`` and ``g = -e + (Sagnac term, ~2.4e-6)``. Three of
  them along the local north, east and down, a far "satellite" at rest, clock drift
  decoupled (``dt = 1e30``), and the measured Doppler set to ``-g . v_meas``, give the
  residuals ``g_k . (v_ant - v_meas) / sigma_k``: exactly the NED velocity measurement
  (the Sagnac term tilts each direction by ~2e-6 rad, immaterial). The body rate
  ``w_eb_b`` is a known input (measured gyro minus bias minus Earth rate).
* Zero velocity: ``PriorFactorVector`` on ``V``; standstill: ``BetweenFactorPose3`` with
  identity (a body at rest keeps ``R_eb`` and ``p_e``); zero angular rate:
  ``b_g + R_be w_ie = mean gyro`` on the pose and the bias (:func:`zero_rate_attitude_factor`,
  the estimators' choice), or a prior on the gyro bias alone with the Earth rate projected
  by a fixed attitude (:func:`zero_rate_factor`: it freezes the heading it was built with).
* Height: ``GPSFactorArm`` with a covariance tight along the local vertical and loose
  (1e4 m) horizontally.
* Priors on pose, velocity, bias with NED sigmas rotated into GTSAM's tangent spaces;
  bias random walk as ``BetweenFactorConstantBias``.
* Scale factors: the sensor reads ``y = (1 + s) x + b`` per axis (:mod:`fusion.sensors`),
  so over a segment with mean measured rates ``d`` (specific force, angular rate) the
  scale error acts as the bias change ``diag(d) s``. The IMU factor's bias is then the
  effective bias ``E = b + D s`` (``D = diag(d)``); the random walk of the bias proper
  ``b = E - D s`` is a linear factor on ``E_i, E_j, S_i, S_j``
  (:func:`effective_bias_between`), its prior one on ``E_0, S_0``
  (:func:`effective_bias_prior`), both exact ``JacobianFactor`` s held by a
  ``LinearContainerFactor`` (the variables are vector spaces); the scales themselves are a
  random walk ``BetweenFactorVector`` (:func:`scale_between`), or the EKF's first-order
  Gauss-Markov process ``S_j = phi S_i + w`` (:func:`scale_gauss_markov`, a linear factor).

:func:`robust` wraps a base noise model in an M-estimator (Huber by default).
"""
from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, C, S, V, X

from fusion import earth

__all__ = ["X", "V", "B", "C", "S", "robust", "ned_cov_to_ecef", "gnss_position_factor", "gnss_velocity_factors",
           "zero_velocity_factor", "standstill_pose_factor", "zero_rate_factor", "zero_rate_attitude_factor", "height_factor", "pose_prior",
           "velocity_prior", "bias_prior", "bias_between", "imu_factor", "weak_prior", "scale_prior", "scale_between",
           "effective_bias_prior", "effective_bias_between", "linear_factor", "scale_gauss_markov", "gauss_markov_step"]

GNSS_OMEGA = 7.2921151467e-5      # gnss::OMGE in GTSAM's GnssCommon
GNSS_C = 299792458.0              # gnss::C_LIGHT
LOS_RANGE = 2.0e7                 # distance of the pseudo-satellites [m]
CLOCK_DT = 1.0e30                 # epoch interval decoupling the clock drift [s]


def robust(base, kind: str | None = "huber", k: float = 1.345):
    """``base`` wrapped in an M-estimator (``huber``, ``cauchy``, ``tukey``); ``None`` keeps it."""
    if kind is None or kind == "none":
        return base
    est = {"huber": gtsam.noiseModel.mEstimator.Huber, "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
           "tukey": gtsam.noiseModel.mEstimator.Tukey}[kind].Create(k)
    return gtsam.noiseModel.Robust.Create(est, base)


def ned_cov_to_ecef(lat, lon, std_ned):
    """ECEF covariance of NED standard deviations at ``lat, lon``: ``R_en diag(s^2) R_ne``."""
    R_ne = earth.rot_ne(lat, lon)
    return R_ne.T @ np.diag(np.asarray(std_ned, float) ** 2) @ R_ne


def gnss_position_factor(key, p_ant_e, cov_e, lever_b, robust_kind=None, k=1.345):
    """Antenna position ``p_e + R_eb l_b`` = ``p_ant_e`` (ECEF), covariance ``cov_e``."""
    model = robust(gtsam.noiseModel.Gaussian.Covariance(np.asarray(cov_e, float)), robust_kind, k)
    return gtsam.GPSFactorArm(key, np.asarray(p_ant_e, float), np.asarray(lever_b, float), model)


def gnss_velocity_factors(key_x, key_v, epoch: int, v_ant_e, p_ant_e, lat, lon, std_ned, lever_b, w_eb_b,
                          robust_kind=None, k=1.345):
    """Antenna ECEF velocity ``v_e + R_eb (w_eb_b x l_b)`` = ``v_ant_e`` with NED sigmas.

    Returns (factors, clock_keys): three ``DopplerFactorArm`` along north, east, down and
    the priors holding this epoch's two decoupled clock variables ``C(2 epoch)``,
    ``C(2 epoch + 1)``; the caller inserts 0.0 for both clock keys.
    """
    R_ne = earth.rot_ne(lat, lon)
    p_ant_e = np.asarray(p_ant_e, float)
    v_ant_e = np.asarray(v_ant_e, float)
    kc0, kc1 = C(2 * epoch), C(2 * epoch + 1)
    kg = GNSS_OMEGA / GNSS_C
    out = []
    for axis in range(3):
        e = R_ne[axis]
        sat = p_ant_e + LOS_RANGE * e
        g = np.array([-kg * sat[1], kg * sat[0], 0.0]) - e
        model = robust(gtsam.noiseModel.Isotropic.Sigma(1, float(std_ned[axis])), robust_kind, k)
        out.append(gtsam.DopplerFactorArm(key_x, key_v, kc0, kc1, float(-g @ v_ant_e), 1.0, sat, np.zeros(3),
                                          p_ant_e, np.asarray(lever_b, float), np.asarray(w_eb_b, float),
                                          CLOCK_DT, 0.0, model))
    clock = gtsam.noiseModel.Isotropic.Sigma(1, 1.0)
    out.append(gtsam.PriorFactorDouble(kc0, 0.0, clock))
    out.append(gtsam.PriorFactorDouble(kc1, 0.0, clock))
    return out, (kc0, kc1)


def zero_velocity_factor(key_v, sigma: float = 0.01):
    """Zero ECEF velocity (ZUPT), sigma [m/s] per axis."""
    return gtsam.PriorFactorVector(key_v, np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, sigma))


def standstill_pose_factor(key_i, key_j, sigma_rot: float = 1e-5, sigma_pos: float = 1e-3):
    """A body at rest on the Earth keeps its ECEF pose: ``X(i)^-1 X(j) = I``."""
    sig = np.r_[np.full(3, sigma_rot), np.full(3, sigma_pos)]
    return gtsam.BetweenFactorPose3(key_i, key_j, gtsam.Pose3(), gtsam.noiseModel.Diagonal.Sigmas(sig, False))


def zero_rate_factor(key_b, mean_gyro, R_eb, sigma: float, accel_sigma: float = 10.0):
    """Zero angular rate at rest: gyro bias = mean gyro rate - Earth rate in body.

    ``R_eb`` is the (estimated) attitude; ``sigma`` [rad/s] on the gyro bias, the
    accelerometer part left free (``accel_sigma``).
    """
    bg = np.asarray(mean_gyro, float) - np.asarray(R_eb, float).T @ earth.W_IE_E
    prior = gtsam.imuBias.ConstantBias(np.zeros(3), bg)
    sig = np.r_[np.full(3, accel_sigma), np.full(3, sigma)]
    return gtsam.PriorFactorConstantBias(key_b, prior, gtsam.noiseModel.Diagonal.Sigmas(sig, False))


def cross_matrix(a):
    """``[a x]`` of one 3-vector (scalar build: the per-call cost inside ``CustomFactor``
    callbacks; :func:`fusion.attitude.skew` is the vectorised one)."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def zero_rate_attitude_factor(key_x, key_b, mean_gyro, sigma: float):
    """Zero angular rate at rest with the attitude as a variable (gyrocompassing).

    Residual ``b_g + R_eb^T w_ie - mean_gyro`` [rad/s] on ``X`` (Pose3) and ``B``: the
    Earth rate is projected with the *estimated* attitude, so the factor pulls the heading
    towards north instead of freezing the heading it was built with (a Python
    ``CustomFactor``; Jacobians ``[(R^T w_ie)x, 0]`` on the pose tangent (rotation first,
    body frame) and ``[0, I]`` on the bias).
    """
    z = np.asarray(mean_gyro, float).copy()
    w = np.asarray(earth.W_IE_E, float).copy()
    zero3 = np.zeros((3, 3))
    eye3 = np.eye(3)

    def error(this, values, H):
        kx, kb = this.keys()[0], this.keys()[1]
        R = values.atPose3(kx).rotation().matrix()
        bg = values.atConstantBias(kb).gyroscope()
        wb = R.T @ w
        if H is not None:
            H[0] = np.hstack([cross_matrix(wb), zero3])
            H[1] = np.hstack([zero3, eye3])
        return bg + wb - z

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(3, float(sigma)), [key_x, key_b], error)


def height_factor(key_x, lat, lon, h, sigma: float, lever_b=None, horizontal_sigma: float = 1e4,
                  robust_kind=None, k: float = 1.345):
    """Ellipsoidal height ``h`` [m] of the point ``p_e + R_eb l_b`` (IMU when no lever arm).

    A position factor at ``(lat, lon, h)`` whose covariance is ``sigma^2`` along the local
    vertical and ``horizontal_sigma^2`` across it; take ``lat, lon`` from the current
    horizontal estimate (curvature error ``d^2 / 2R`` for a horizontal offset ``d``).
    """
    p = earth.geodetic_to_ecef(lat, lon, h)
    cov = ned_cov_to_ecef(lat, lon, (horizontal_sigma, horizontal_sigma, sigma))
    lever = np.zeros(3) if lever_b is None else np.asarray(lever_b, float)
    return gtsam.GPSFactorArm(key_x, p, lever, robust(gtsam.noiseModel.Gaussian.Covariance(cov), robust_kind, k))


def pose_prior(key, pose: gtsam.Pose3, lat, lon, att_std_ned, pos_std_ned):
    """Prior on ``X``: attitude error sigmas about NED axes [rad], position NED [m].

    GTSAM's Pose3 tangent is body-frame ``[rotation, translation]``: both blocks are
    rotated by ``R_bn``.
    """
    R_bn = pose.rotation().matrix().T @ earth.rot_ne(lat, lon).T
    cov = np.zeros((6, 6))
    cov[:3, :3] = R_bn @ np.diag(np.asarray(att_std_ned, float) ** 2) @ R_bn.T
    cov[3:, 3:] = R_bn @ np.diag(np.asarray(pos_std_ned, float) ** 2) @ R_bn.T
    return gtsam.PriorFactorPose3(key, pose, gtsam.noiseModel.Gaussian.Covariance(cov))


def velocity_prior(key, v_e, lat, lon, std_ned):
    """Prior on ``V`` (ECEF) with NED sigmas."""
    return gtsam.PriorFactorVector(key, np.asarray(v_e, float),
                                   gtsam.noiseModel.Gaussian.Covariance(ned_cov_to_ecef(lat, lon, std_ned)))


def bias_prior(key, bias6, std6):
    """Prior on ``B``: (accelerometer, gyro) values and sigmas."""
    b = np.asarray(bias6, float)
    return gtsam.PriorFactorConstantBias(key, gtsam.imuBias.ConstantBias(b[:3], b[3:]),
                                         gtsam.noiseModel.Diagonal.Sigmas(np.asarray(std6, float), False))


def bias_between(key_i, key_j, sigmas6):
    """Bias random walk between keyframes (sigmas of the change, accelerometer then gyro)."""
    return gtsam.BetweenFactorConstantBias(key_i, key_j, gtsam.imuBias.ConstantBias(),
                                           gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas6, float), False))


def imu_factor(k_from: int, k_to: int, pim):
    """``ImuFactor`` between keyframes ``k_from`` and ``k_to`` with the bias of ``k_from``."""
    return gtsam.ImuFactor(X(k_from), V(k_from), X(k_to), V(k_to), B(k_from), pim)


def weak_prior(key, values: gtsam.Values, sigma: float = 1e3):
    """A weak prior holding ``key`` at its value in ``values`` (recovery of an
    indeterminant system). Picks the factor type from the key's symbol."""
    ch = chr(gtsam.Symbol(key).chr())
    if ch == "x":
        return gtsam.PriorFactorPose3(key, values.atPose3(key), gtsam.noiseModel.Isotropic.Sigma(6, sigma))
    if ch == "v":
        return gtsam.PriorFactorVector(key, values.atVector(key), gtsam.noiseModel.Isotropic.Sigma(3, sigma))
    if ch == "b":
        return gtsam.PriorFactorConstantBias(key, values.atConstantBias(key), gtsam.noiseModel.Isotropic.Sigma(6, sigma))
    if ch == "s":
        v = values.atVector(key)
        return gtsam.PriorFactorVector(key, v, gtsam.noiseModel.Isotropic.Sigma(len(v), sigma))
    if ch == "c":
        return gtsam.PriorFactorDouble(key, values.atDouble(key), gtsam.noiseModel.Isotropic.Sigma(1, sigma))
    raise KeyError(f"no weak prior for key {gtsam.DefaultKeyFormatter(key)}")


# --- scale-factor states ------------------------------------------------------------------
def _diag_sigmas(std):
    """A diagonal model kept diagonal however small or mixed the sigmas (``smart=False``:
    GTSAM's default turns tiny sigmas into a ``Constrained`` model)."""
    return gtsam.noiseModel.Diagonal.Sigmas(np.asarray(std, float), False)


def scale_prior(key_s, scale6, std6):
    """Prior on the scale errors ``S`` (accelerometer, gyro) [-]."""
    return gtsam.PriorFactorVector(key_s, np.asarray(scale6, float), _diag_sigmas(std6))


def scale_between(key_i, key_j, sigmas6):
    """Scale-factor random walk ``S_j - S_i ~ N(0, diag(sigmas6^2))``."""
    return gtsam.BetweenFactorVector(key_i, key_j, np.zeros(6), _diag_sigmas(sigmas6))


def gauss_markov_step(sigma, tau, dt, floor_psd: float = 0.0):
    """Exact discrete step of the first-order Gauss-Markov process ``x' = -x / tau + eta``
    (stationary sigma ``sigma``) over ``dt``: ``x_j = phi x_i + w`` with
    ``phi = exp(-dt / tau)`` and ``var(w) = sigma^2 (1 - phi^2)`` (memo appendix B; the EKF's
    model, :mod:`fusion.ekf.model`). ``tau`` infinite or <= 0: a random constant
    (``phi = 1``). The noise variance is floored at ``floor_psd * dt`` (a zero variance would
    be a hard constraint). Returns ``(phi, std)``, arrays shaped as ``sigma``."""
    sigma = np.asarray(sigma, float)
    dt = float(dt)
    if np.isfinite(tau) and tau > 0:
        phi = np.full_like(sigma, np.exp(-dt / float(tau)))
        var = sigma ** 2 * -np.expm1(-2.0 * dt / float(tau))
    else:
        phi, var = np.ones_like(sigma), np.zeros_like(sigma)
    return phi, np.sqrt(np.maximum(var, floor_psd * dt))


def scale_gauss_markov(key_i, key_j, phi6, sigmas6):
    """First-order Gauss-Markov step of the scale errors (:func:`gauss_markov_step`):
    residual ``(S_j - diag(phi6) S_i) / sigmas6``, an exact ``JacobianFactor`` (vector-space
    variables) held by a ``LinearContainerFactor`` (:func:`linear_factor`)."""
    w = 1.0 / np.asarray(sigmas6, float)
    jac = gtsam.JacobianFactor(key_i, -np.diag(w * np.asarray(phi6, float)), key_j, np.diag(w), _ZERO6, _UNIT6)
    return linear_factor(jac)


_ZERO_VALUES = gtsam.Values()      # zero biases / scales, shared: each factor copies its own keys


def _zero_point(keys) -> gtsam.Values:
    """Zero values of bias (``b``) and scale (``s``) keys: the linearization point of the
    linear factors below, so that their ``A x - b`` is in absolute values. One shared
    ``Values`` grows by the keys not yet in it (``LinearContainerFactor`` copies only its
    own keys; a ``ConstantBias`` insert costs ~25 us, twice per keyframe otherwise)."""
    for key in keys:
        if not _ZERO_VALUES.exists(key):
            if chr(gtsam.Symbol(key).chr()) == "b":
                _ZERO_VALUES.insert(key, gtsam.imuBias.ConstantBias())
            else:
                _ZERO_VALUES.insert(key, np.zeros(6))
    return _ZERO_VALUES


def linear_factor(jacobian: gtsam.JacobianFactor):
    """A ``JacobianFactor`` in absolute coordinates of vector-space variables as a nonlinear
    factor: ``LinearContainerFactor`` linearized at zero. GTSAM evaluates it at ``x`` as
    ``A (x - 0) - b`` (``linearize`` recomputes ``b`` from the offset to the linearization
    point), so it is exact at any values."""
    return gtsam.LinearContainerFactor(jacobian, _zero_point(jacobian.keys()))


def effective_bias_prior(key_b, key_s, D6, bias6, std6):
    """Prior on the bias proper ``E_0 - diag(D6) S_0 = bias6`` (sigmas ``std6``), with
    ``E_0`` the effective bias ``B(0)`` and ``D6`` segment 0's mean measured specific force
    and angular rate."""
    w = 1.0 / np.asarray(std6, float)
    jac = gtsam.JacobianFactor(key_b, np.diag(w), key_s, -np.diag(w * np.asarray(D6, float)),
                               w * np.asarray(bias6, float), gtsam.noiseModel.Unit.Create(6))
    return linear_factor(jac)


def effective_bias_between(kb_i, kb_j, ks_i, ks_j, D6_i, D6_j, sigmas6):
    """Random walk of the bias proper between keyframes, in effective biases and scales.

    Residual ``[(E_j - D_j S_j) - (E_i - D_i S_i)] / sigma`` on ``B(i), B(j), S(i), S(j)``
    (``D = diag`` of the segment's mean measured specific force and angular rate), the
    ``BetweenFactorConstantBias`` of the bias ``b = E - D S``. Within one scale block
    (``ks_i == ks_j``) it is ``[(E_j - E_i) - (D_j - D_i) S] / sigma`` on three keys, built
    directly. Across blocks: the wrapper builds ``JacobianFactor`` s of at most three keys,
    so the four-key one is made exactly by eliminating an auxiliary variable ``W`` held by
    a hard constraint ``W = D_j S_j - D_i S_i`` (GTSAM's constrained QR), then whitened.
    """
    w = 1.0 / np.asarray(sigmas6, float)
    D6_i, D6_j = np.asarray(D6_i, float), np.asarray(D6_j, float)
    if ks_i == ks_j:
        jac = gtsam.JacobianFactor(kb_i, -np.diag(w), kb_j, np.diag(w), ks_i, -np.diag(w * (D6_j - D6_i)),
                                   _ZERO6, _UNIT6)
        return linear_factor(jac)
    W = np.diag(w)
    g = gtsam.GaussianFactorGraph()
    g.add(gtsam.JacobianFactor(kb_i, -W, kb_j, W, _KW, -W, _ZERO6, _UNIT6))
    g.add(gtsam.JacobianFactor(_KW, _EYE6, ks_i, np.diag(D6_i), ks_j, -np.diag(D6_j), _ZERO6, _HARD6))
    _, rest = g.eliminatePartialSequential(_ORDER_W, gtsam.EliminateQR)
    return linear_factor(gtsam.JacobianFactor(rest.at(0)).whiten())


_KW = gtsam.symbol("w", 0)          # the auxiliary variable of effective_bias_between
_ORDER_W = gtsam.Ordering()
_ORDER_W.push_back(_KW)
_EYE6, _ZERO6 = np.eye(6), np.zeros(6)
_UNIT6 = gtsam.noiseModel.Unit.Create(6)
_HARD6 = gtsam.noiseModel.Constrained.All(6)
