"""Gyrocompassing in the factor graph: a tactical-grade IMU at rest for 600 s, no GNSS,
zero-velocity and standstill (zero-rate) factors only, heading initialized 5 deg off with a
loose prior. The Earth rate makes the heading converge, to the analytic limit set by the
east gyro bias, ``-b_E / (W cos lat)`` (memo "Rotating spherical Earth"), and the graph's
heading sigma (marginals) to ``sigma_bE / (W cos lat)``."""
from types import SimpleNamespace

import gtsam
import numpy as np
import pytest

from fusion import earth
from fusion.graph import factors as F
from fusion.graph.smoother import GraphOptions, solve_graph
from fusion.types import Flight
from static_imu import EUL, H, LAT, LON, T_STATIC, static_imu


def _static_flight(seed):
    imu, model, b_n = static_imu(seed)
    t = imu.t
    fl = Flight(imu, None, zupt=np.array([[1000.0, t[-1]]]), meta=dict(antlever=np.zeros(3)))
    ini = model.init_std()
    cfg = SimpleNamespace(
        init_pos=np.array([LAT, LON, H]), init_vel=np.zeros(3), init_att=EUL + np.radians([0, 0, 5.0]),
        init_pos_std=np.full(3, 1.0), init_vel_std=np.full(3, 0.1), init_att_std=np.radians([1.0, 1.0, 30.0]),
        init_gyro_bias=np.zeros(3), init_accel_bias=np.zeros(3), init_gyro_bias_std=ini["gyro_bias"],
        init_accel_bias_std=ini["accel_bias"], noise=model.to_noise(), antlever=np.zeros(3),
        start_time=1000.0, end_time=np.inf, gravity_model="wgs84", earth_model="rotating")
    return fl, cfg, b_n, ini


@pytest.mark.parametrize("seed", [1, 2])
def test_heading_converges_to_the_gyrocompass_limit(seed):
    fl, cfg, b_n, ini = _static_flight(seed)
    traj = solve_graph(fl, cfg, GraphOptions(marginals=True), "batch")
    W = earth.OMEGA_E * np.cos(LAT)
    yaw_err = (traj.euler[-1, 2] - EUL[2] + np.pi) % (2 * np.pi) - np.pi
    predicted = -b_n[1] / W                               # analytic gyrocompass error
    bound = float(np.mean(ini["gyro_bias"])) / W           # sigma_bE / (W cos lat)
    sigma = float(traj.att_std[-1, 2])
    # ARW over 600 s, projected on heading: the part of the error the bias does not explain
    arw = float(np.mean(np.asarray(cfg.noise.arw))) / np.sqrt(T_STATIC) / W
    # started 5 deg off: converged to the bias-limited error, within 3 sigma of it
    assert abs(yaw_err - predicted) < 3 * arw + 0.1 * bound, np.degrees([yaw_err, predicted, arw, bound])
    assert abs(yaw_err) < 3 * bound
    # the heading sigma is the analytic bound (bias-limited), within 30 %
    assert abs(sigma / bound - 1.0) < 0.3, (np.degrees(sigma), np.degrees(bound))
    # levelled to the accelerometer-bias limit (bias / g), far better than heading
    tilt = np.abs(traj.euler[-1, :2] - EUL[:2]).max()
    assert tilt < 3 * float(np.max(ini["accel_bias"])) / 9.79 < 0.2 * bound


def test_frozen_attitude_zero_rate_factor_keeps_the_wrong_heading():
    """The old zero-rate factor (a bias prior projecting the Earth rate with the attitude at
    build time) freezes the initial heading error: why the estimators use the pose form."""
    fl, cfg, b_n, ini = _static_flight(1)
    traj = solve_graph(fl, cfg, GraphOptions(zero_rate="bias"), "batch")
    yaw_err = (traj.euler[-1, 2] - EUL[2] + np.pi) % (2 * np.pi) - np.pi
    good = solve_graph(fl, cfg, GraphOptions(), "batch")
    yaw_good = (good.euler[-1, 2] - EUL[2] + np.pi) % (2 * np.pi) - np.pi
    assert abs(yaw_err) > 2 * abs(yaw_good)


def test_zero_rate_attitude_factor_jacobians():
    R = gtsam.Rot3.RzRyRx(0.1, -0.2, 0.7)
    pose = gtsam.Pose3(R, earth.geodetic_to_ecef(LAT, LON, H))
    bg = np.array([1e-5, -2e-5, 3e-5])
    z = bg + R.matrix().T @ earth.W_IE_E
    f = F.zero_rate_attitude_factor(F.X(0), F.B(0), z, 1e-6)
    vals = gtsam.Values()
    vals.insert(F.X(0), pose)
    vals.insert(F.B(0), gtsam.imuBias.ConstantBias(np.zeros(3), bg))
    assert np.abs(f.unwhitenedError(vals)).max() < 1e-18
    # numerical Jacobians against the analytic ones
    lin = f.linearize(vals)
    A, _ = lin.jacobian()
    eps = 1e-6
    num = np.zeros((3, 12))
    for j in range(12):
        d = np.zeros(12)
        d[j] = eps
        v2 = gtsam.Values()
        v2.insert(F.X(0), pose.retract(d[:6]))
        v2.insert(F.B(0), gtsam.imuBias.ConstantBias(d[6:9], bg + d[9:]))
        num[:, j] = (f.unwhitenedError(v2) - f.unwhitenedError(vals)) / eps
    np.testing.assert_allclose(A * 1e-6, num, atol=1e-9)
