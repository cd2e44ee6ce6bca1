"""Factors of the ECEF graph: errors against their definitions, Jacobians against finite
differences on GTSAM's own retractions, and a robust GNSS velocity factor shrugging off a
50 m/s glitch."""
import gtsam
import numpy as np
import pytest

from fusion import earth
from fusion.graph import factors as F
from fusion.graph.factors import B, V, X

LAT, LON, H = 0.6, 0.2, 100.0
LEVER = np.array([1.0, 0.5, -1.2])


def _state():
    p = earth.geodetic_to_ecef(LAT, LON, H)
    R = gtsam.Rot3(earth.rot_ne(LAT, LON).T @ gtsam.Rot3.Ypr(0.4, 0.1, -0.2).matrix())
    return gtsam.Pose3(R, p), np.array([10.0, -20.0, 3.0])


def _values(pose, vel, extra=None):
    vals = gtsam.Values()
    vals.insert(X(0), pose)
    vals.insert(V(0), vel)
    for k, v in (extra or {}).items():
        vals.insert(k, v)
    return vals


def _dim(key):
    return {"x": 6, "v": 3, "b": 6, "c": 1}[chr(gtsam.Symbol(key).chr())]


def _delta(values, key, d):
    delta = gtsam.VectorValues()
    for k in values.keys():
        delta.insert(k, d if k == key else np.zeros(_dim(k)))
    return delta


def numerical_jacobian(factor, values, eps=1e-4):
    """Central differences of the whitened error over each key's tangent space
    (through ``Values.retract``, GTSAM's own charts)."""
    cols = []
    for key in factor.keys():
        n = _dim(key)
        for i in range(n):
            d = np.zeros(n)
            d[i] = eps
            ep = factor.whitenedError(values.retract(_delta(values, key, d)))
            em = factor.whitenedError(values.retract(_delta(values, key, -d)))
            cols.append((ep - em) / (2 * eps))
    return np.column_stack(cols), factor.whitenedError(values)


def check_jacobian(factor, values, tol=1e-5):
    A, b = factor.linearize(values).jacobian()
    An, e0 = numerical_jacobian(factor, values)
    np.testing.assert_allclose(-b, e0, atol=1e-12)
    scale = max(np.abs(An).max(), 1.0)
    assert np.abs(A - An).max() < tol * scale, np.abs(A - An).max()


def test_gnss_position_factor_with_lever_arm():
    pose, vel = _state()
    p_ant = pose.translation() + pose.rotation().matrix() @ LEVER
    cov = F.ned_cov_to_ecef(LAT, LON, (0.02, 0.03, 0.05))
    f = F.gnss_position_factor(X(0), p_ant + np.array([0.1, -0.2, 0.3]), cov, LEVER)
    vals = _values(pose, vel)
    np.testing.assert_allclose(f.unwhitenedError(vals), -np.array([0.1, -0.2, 0.3]), atol=1e-9)
    check_jacobian(f, vals)


def test_gnss_velocity_factors_are_a_ned_velocity_measurement():
    pose, vel = _state()
    R = pose.rotation().matrix()
    w = np.array([0.1, -0.2, 0.3])
    v_ant = vel + R @ np.cross(w, LEVER)
    std = np.array([0.05, 0.06, 0.1])
    p_ant = pose.translation() + R @ LEVER
    dv_ned = np.array([0.3, -0.2, 0.1])
    v_meas = v_ant + earth.rot_ne(LAT, LON).T @ dv_ned
    fs, ck = F.gnss_velocity_factors(X(0), V(0), 0, v_meas, p_ant, LAT, LON, std, LEVER, w)
    vals = _values(pose, vel, {ck[0]: 0.0, ck[1]: 0.0})
    e = np.array([f.unwhitenedError(vals)[0] for f in fs[:3]])
    # residual g . (v_ant - v_meas) = -e_ned . dv (+ the ~2e-6 Sagnac tilt)
    np.testing.assert_allclose(e, dv_ned, rtol=1e-5, atol=1e-9)
    w_err = np.array([f.whitenedError(vals)[0] for f in fs[:3]])
    np.testing.assert_allclose(w_err, dv_ned / std, rtol=1e-5)
    for f in fs[:3]:
        check_jacobian(f, vals)
    # at the truth the residuals vanish
    fs0, _ = F.gnss_velocity_factors(X(0), V(0), 0, v_ant, p_ant, LAT, LON, std, LEVER, w)
    assert max(abs(f.unwhitenedError(vals)[0]) for f in fs0[:3]) < 1e-9


def test_zero_velocity_standstill_and_zero_rate_factors():
    pose, vel = _state()
    vals = _values(pose, vel)
    f = F.zero_velocity_factor(V(0), 0.01)
    np.testing.assert_allclose(f.unwhitenedError(vals), vel)
    check_jacobian(f, vals)
    # standstill: identity between two poses
    vals.insert(X(1), pose.retract(np.array([1e-4, 0, 0, 0.01, 0, 0])))
    f = F.standstill_pose_factor(X(0), X(1))
    np.testing.assert_allclose(f.unwhitenedError(vals), [1e-4, 0, 0, 0.01, 0, 0], atol=1e-8)
    check_jacobian(f, vals)
    # zero rate: gyro bias = mean rate - Earth rate in body
    R = pose.rotation().matrix()
    bg = np.array([1e-4, -2e-4, 3e-4])
    mean_gyro = bg + R.T @ earth.W_IE_E
    f = F.zero_rate_factor(B(0), mean_gyro, R, 1e-5)
    vals.insert(B(0), gtsam.imuBias.ConstantBias(np.zeros(3), bg))
    assert np.abs(f.unwhitenedError(vals)).max() < 1e-15
    check_jacobian(f, vals)


def test_height_factor():
    pose, vel = _state()
    vals = _values(pose, vel)
    f = F.height_factor(X(0), LAT, LON, H - 0.5, 0.1, horizontal_sigma=1e4)
    # whitened error: 0.5 m up off a 0.1 m sigma -> 5 sigma
    assert abs(np.linalg.norm(f.whitenedError(vals)) - 5.0) < 1e-6
    # horizontal displacements are (nearly) free
    R_en = earth.rot_ne(LAT, LON).T
    moved = gtsam.Values()
    moved.insert(X(0), gtsam.Pose3(pose.rotation(), pose.translation() + R_en @ [20.0, -10.0, 0.0]))
    moved.insert(V(0), vel)
    assert abs(np.linalg.norm(f.whitenedError(moved)) - 5.0) < 1e-3
    check_jacobian(f, vals)


def test_priors_use_ned_sigmas():
    pose, vel = _state()
    vals = _values(pose, vel)
    f = F.pose_prior(X(0), pose, LAT, LON, (0.01, 0.02, 0.1), (1.0, 2.0, 3.0))
    # a 2 m east offset is 1 sigma
    R_en = earth.rot_ne(LAT, LON).T
    moved = gtsam.Values()
    moved.insert(X(0), gtsam.Pose3(pose.rotation(), pose.translation() + R_en @ [0.0, 2.0, 0.0]))
    assert abs(np.linalg.norm(f.whitenedError(moved)) - 1.0) < 1e-9
    # a 0.1 rad yaw error (about NED down) is 1 sigma
    Rn = gtsam.Rot3.Rz(0.1).matrix()
    yawed = gtsam.Values()
    yawed.insert(X(0), gtsam.Pose3(gtsam.Rot3(R_en @ Rn @ R_en.T @ pose.rotation().matrix()), pose.translation()))
    assert abs(np.linalg.norm(f.whitenedError(yawed)) - 1.0) < 1e-6
    fv = F.velocity_prior(V(0), vel + R_en @ [0.0, 0.0, 0.5], LAT, LON, (0.1, 0.1, 0.5))
    assert abs(np.linalg.norm(fv.whitenedError(vals)) - 1.0) < 1e-9
    check_jacobian(f, vals)


@pytest.mark.parametrize("robust_kind", ["huber", None])
def test_robust_velocity_factor_ignores_a_50mps_glitch(robust_kind):
    # one ECEF velocity, ten GNSS velocity epochs of sigma 0.05 m/s, one 50 m/s off
    pose, v_true = _state()
    R = pose.rotation().matrix()
    p_ant = pose.translation() + R @ LEVER
    rng = np.random.default_rng(1)
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose3(X(0), pose, gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    vals = _values(pose, np.zeros(3))
    std = np.full(3, 0.05)
    R_en = earth.rot_ne(LAT, LON).T
    for j in range(10):
        v = v_true + R_en @ (rng.normal(size=3) * std)
        if j == 4:
            v = v + R_en @ np.array([50.0, 0.0, 0.0])
        fs, ck = F.gnss_velocity_factors(X(0), V(0), j, v, p_ant, LAT, LON, std, LEVER, np.zeros(3), robust_kind)
        for f in fs:
            graph.add(f)
        for c in ck:
            vals.insert(c, 0.0)
    res = gtsam.LevenbergMarquardtOptimizer(graph, vals).optimize()
    err = np.linalg.norm(res.atVector(V(0)) - v_true)
    if robust_kind:
        assert err < 0.05, err
    else:
        assert err > 4.0, err            # the plain factor follows the glitch by 50/10 m/s


def test_weak_prior_types():
    pose, vel = _state()
    vals = _values(pose, vel, {B(0): gtsam.imuBias.ConstantBias(), F.C(0): 0.0})
    for key in (X(0), V(0), B(0), F.C(0)):
        assert F.weak_prior(key, vals).error(vals) == pytest.approx(0.0)
