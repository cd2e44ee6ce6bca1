"""Moving-start alignment (:func:`fusion.alignment.moving_alignment`) on a simulated car whose
device is mounted askew: the GNSS course is the car's, not the device's heading, and
leveling in motion takes the acceleration for a tilt; matching the GNSS to the integrated
specific force recovers the device's attitude, and its covariance says when yaw is not
observable.

The car: an Earth-fixed local-level frame at 45 deg latitude, course 30 deg, 12 m/s at the
start, a forward acceleration ``a0 + a1 sin(2 pi t / 3 s)``; the device is turned 12 deg in
yaw, 2 deg in roll and -3 deg in pitch against the car body. Exact specific force and rates
(Earth rate and Coriolis included, memo "Rotating spherical Earth"), 100 Hz increments,
10 Hz GNSS positions (no receiver velocity: the position-integration formula).
"""
from __future__ import annotations

import numpy as np
import pytest

from fusion import earth
from fusion.alignment import coarse_level, mean_rates, moving_alignment
from fusion.attitude import dcm_to_euler, dcm_to_rotvec, euler_to_dcm
from fusion.types import GnssData, ImuData

DEG = np.pi / 180.0
LAT0, LON0, H0 = 45 * DEG, 7 * DEG, 200.0
G = float(earth.normal_gravity(LAT0, H0))
COURSE = 30 * DEG
MOUNT = np.array([2.0, -3.0, 12.0]) * DEG          # device roll, pitch, yaw against the car body


def _car(T=4.0, a0=1.2, a1=0.6, rate=100, sub=20, gnss_rate=10, pos_noise=0.0, accel_bias=(0, 0, 0), seed=1,
         vel_noise=None):
    """IMU increments and GNSS fixes of the askew device; returns (imu, gnss, R_nb(0)). With
    ``vel_noise`` [m/s] the fixes carry the receiver's velocity (a Doppler velocity: the true
    one plus independent white noise of that sigma per axis and epoch)."""
    R_nc = euler_to_dcm(0.0, 0.0, COURSE)                      # car body to nav (level road)
    R_cb = euler_to_dcm(*MOUNT)                                # device to car
    R_nb = R_nc @ R_cb
    w_ie = earth.earth_rate_n(LAT0)
    fwd = R_nc[:, 0]
    h = 1.0 / (rate * sub)
    ts = np.arange(0, T + 1e-12, h)
    acc = a0 + a1 * np.sin(2 * np.pi * ts / 3.0)
    speed = 12.0 + a0 * ts + a1 * 3.0 / (2 * np.pi) * (1 - np.cos(2 * np.pi * ts / 3.0))
    dist = 12.0 * ts + a0 * ts ** 2 / 2 + a1 * 3.0 / (2 * np.pi) * (ts - 3.0 / (2 * np.pi) * np.sin(2 * np.pi * ts / 3.0))
    v_n = speed[:, None] * fwd
    a_n = acc[:, None] * fwd
    # Earth-fixed frame: p'' = f_n + g - 2 w_ie x v (the frame does not turn with the car);
    # the body keeps its attitude in it, so the gyros read the Earth rate only
    f_n = a_n - np.array([0.0, 0.0, G]) + 2 * np.cross(w_ie, v_n)
    f_b = f_n @ R_nb + np.asarray(accel_bias, float)
    w_b = R_nb.T @ w_ie
    # increments over each IMU interval: the sub-steps summed (midpoint rule)
    n = len(ts) // sub
    fm = 0.5 * (f_b[1:] + f_b[:-1])[: n * sub].reshape(n, sub, 3).sum(1) * h
    t_imu = ts[sub::sub][:n]
    imu = ImuData(t_imu, np.tile(w_b / rate, (n, 1)), fm, None, 0.0)
    k = np.arange(0, len(ts), rate * sub // gnss_rate)
    p = dist[k, None] * fwd
    rng = np.random.default_rng(seed)
    p = p + pos_noise * rng.standard_normal(p.shape)
    Rm, Rn = earth.radii(LAT0)
    lat = LAT0 + p[:, 0] / (Rm + H0)
    lon = LON0 + p[:, 1] / ((Rn + H0) * np.cos(LAT0))
    vel = vel_std = None
    if vel_noise is not None:
        vel = v_n[k] + vel_noise * rng.standard_normal((len(k), 3))
        vel_std = np.full((len(k), 3), max(vel_noise, 1e-3))
    gnss = GnssData(ts[k], lat, lon, H0 - p[:, 2], np.full((len(k), 3), max(pos_noise, 0.01)), vel, vel_std)
    return imu, gnss, R_nb


def _err(euler, R_nb):
    return (np.asarray(euler) - np.array(dcm_to_euler(R_nb)) + np.pi) % (2 * np.pi) - np.pi


def test_askew_device_attitude_from_exact_data():
    # exact data: the integration formulas hold to the first order of the Earth rate over
    # 4 s (w_ie tau ~ 3e-4 rad squared is nothing): the mounting is recovered to 0.02 deg,
    # where the GNSS course is 12 deg off (the mount yaw) and leveling is off in pitch by
    # atan(a / g) (a = 1.2 m/s^2 at the start: 7 deg)
    imu, gnss, R_nb = _car()
    ma = moving_alignment(imu, gnss, 0.0, 4.0, accel_bias_std=1e-4)
    assert ma.domain == "position"
    assert np.abs(_err(ma.euler, R_nb)).max() < 0.02 * DEG, np.degrees(_err(ma.euler, R_nb))
    true = np.array(dcm_to_euler(R_nb))
    assert abs(COURSE - true[2]) > 11.9 * DEG                       # the course is not the heading
    lv = coarse_level(mean_rates(imu, 0.0, 1.0)[0])
    assert abs(lv[1] - true[1]) > 5 * DEG                           # leveling in motion is off


def test_accelerometer_bias_tilts_the_alignment_by_b_over_g():
    # a constant body bias b looks like gravity tilted by b / g (the memo's leveling
    # relation holds in motion too): Wahba alone (no bias state) puts the device's roll off
    # by -b_y / g and its pitch by +b_x / g (body axes), yaw untouched to first order; with
    # the bias prior the covariance covers the tilt
    b = np.array([0.05, -0.08, 0.0])
    imu, gnss, R_nb = _car(accel_bias=b)
    ma = moving_alignment(imu, gnss, 0.0, 4.0, accel_bias_std=1e-4)
    d = -np.array(dcm_to_euler(ma.R_nb.T @ R_nb))          # the error in the device's axes
    pred = np.array([-b[1] / G, b[0] / G])
    assert np.allclose(d[:2], pred, atol=0.02 * DEG), (np.degrees(d), np.degrees(pred))
    assert abs(d[2]) < 0.1 * DEG, np.degrees(d)
    ma = moving_alignment(imu, gnss, 0.0, 4.0, accel_bias_std=0.1)
    d = -np.array(dcm_to_euler(ma.R_nb.T @ R_nb))
    assert np.all(np.abs(d) < 3 * ma.att_std), (np.degrees(d), np.degrees(ma.att_std))


def test_yaw_sigma_honest_with_noisy_fixes_and_without_excitation():
    # 5 cm GNSS position noise: the error is inside three reported sigmas; a constant
    # acceleration (a1 = 0) leaves the rotation about the specific force free (yaw = -g / a
    # x roll): the reported yaw sigma grows by more than 10x, and the covariance's long axis
    # is the specific-force direction (a fwd - g down, 5.7 deg from the vertical for 1.2 m/s^2)
    # with the two rotations normal to it still at a degree
    errs, stds = [], []
    for seed in range(4):
        imu, gnss, R_nb = _car(pos_noise=0.05, seed=seed)
        ma = moving_alignment(imu, gnss, 0.0, 4.0)
        errs.append(_err(ma.euler, R_nb))
        stds.append(ma.att_std)
    errs, stds = np.array(errs), np.array(stds)
    assert np.all(np.abs(errs) < 3 * stds), (np.degrees(errs), np.degrees(stds))
    imu, gnss, R_nb = _car(a1=0.0, pos_noise=0.05)
    flat = moving_alignment(imu, gnss, 0.0, 4.0)
    assert flat.att_std[2] > 10 * stds[:, 2].mean(), (np.degrees(flat.att_std), np.degrees(stds.mean(0)))
    lam, vec = np.linalg.eigh(flat.cov)
    f_n = np.r_[1.2 * np.cos(COURSE), 1.2 * np.sin(COURSE), -G]
    assert abs(vec[:, 2] @ f_n) / np.linalg.norm(f_n) > 0.999
    assert np.sqrt(lam[1]) < 1.5 * DEG, np.degrees(np.sqrt(lam))


def test_doppler_velocity_alignment_meets_its_sigma():
    # receiver (Doppler) velocities, 0.05 m/s of white noise per axis and 10 Hz epoch, over
    # 3 s (the velocity-integration formula, no position): with corr_time the epoch interval
    # (independent epochs) the covariance is the errors' own: over 60 cars the mean NEES of
    # the nav-frame rotation error is 3 (chi-square, 3 dof: 3 +- 0.65 at two of its sampling
    # sigmas) and the yaw sigma a few degrees (2.4), where the same noise taken as correlated
    # over 1 s claims sqrt(10) more
    nees, s = [], []
    for seed in range(60):
        imu, gnss, R_nb = _car(T=3.0, vel_noise=0.05, seed=seed)
        ma = moving_alignment(imu, gnss, 0.0, 3.0, corr_time=0.1, accel_bias_std=1e-3)
        assert ma.domain == "velocity"
        d = dcm_to_rotvec(ma.R_nb @ R_nb.T)
        nees.append(d @ np.linalg.solve(ma.cov, d))
        s.append(ma.att_std)
    assert 2.35 < np.mean(nees) < 3.65, np.mean(nees)
    assert np.median(np.array(s)[:, 2]) < 4 * DEG, np.degrees(np.median(np.array(s), 0))
    coarse = moving_alignment(imu, gnss, 0.0, 3.0, corr_time=1.0, accel_bias_std=1e-3)
    assert coarse.att_std[2] == pytest.approx(np.sqrt(10) * ma.att_std[2], rel=0.05)
