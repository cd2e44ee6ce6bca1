"""Alignment: leveling (memo fig. 4), analytic gyrocompassing, in-motion heading, transfer
alignment by velocity matching (memo appendix A)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from fusion import earth
from fusion.alignment import (coarse_level, gyrocompass, gnss_velocity, heading_from_velocity, in_motion_heading,
                              static_alignment)
from fusion.attitude import euler_to_dcm, wrap_angle
from fusion.ekf import EkfOptions, InitialState
from fusion.ekf.transfer import transfer_alignment
from fusion.types import GnssData, ImuData

DEG = np.pi / 180.0
DPH = DEG / 3600.0
MG = 9.80665e-3


def static_rates(lat, lon, h, euler, omega=earth.OMEGA_E):
    """Exact static IMU: ``w_ib_b = R_be W_ie_e``, ``f_b = -R_be g_e``."""
    p_e = earth.geodetic_to_ecef(lat, lon, h)
    R_eb = earth.rot_ne(lat, lon).T @ euler_to_dcm(*euler)
    return R_eb.T @ earth.gravity_ecef(p_e) * -1.0, R_eb.T @ np.array([0.0, 0.0, omega])


@pytest.mark.parametrize("bias_mg", [0.5, 2.0, -5.0])
def test_leveling_error_equals_accel_bias_over_g(bias_mg):
    """f_x = db_x + g dtheta (memo fig. 4): the pitch error of coarse leveling is db_x / g (1 %)."""
    lat, lon, h = 35 * DEG, 139 * DEG, 40.0
    eul = np.array([1.5 * DEG, -2.0 * DEG, 77 * DEG])
    f, w = static_rates(lat, lon, h, eul)
    g = np.linalg.norm(f)
    b = bias_mg * MG
    roll, pitch = coarse_level(f + np.array([b, 0.0, 0.0]))
    assert abs(roll - eul[0]) < 1e-12                       # an x bias leaves roll alone
    assert abs((pitch - eul[1]) / (b / g) - 1.0) < 0.01
    # y bias: roll error -b_y / g (cos pitch)
    roll_y, _ = coarse_level(f + np.array([0.0, b, 0.0]))
    assert abs((roll_y - eul[0]) / (-b / (g * math.cos(eul[1]))) - 1.0) < 0.01


@pytest.mark.parametrize("lat_deg", [0.0, 45.0, 70.0])
def test_analytic_gyrocompass(lat_deg):
    """Exact rates give the attitude; an east gyro bias b_E gives a heading error of
    -b_E / (W cos lat) (memo 'Rotating spherical Earth')."""
    lat, lon = lat_deg * DEG, 10 * DEG
    eul = np.array([2 * DEG, -1 * DEG, -130 * DEG])
    f, w = static_rates(lat, lon, 0.0, eul)
    r, p, y = gyrocompass(f, w)
    assert np.allclose([r, p, wrap_angle(y - eul[2])], [eul[0], eul[1], 0.0], atol=1e-9)
    b_n = np.array([0.0, 0.01 * DPH, 0.0])                  # east bias, in NED
    b_b = euler_to_dcm(*eul).T @ b_n
    _, _, y2 = gyrocompass(f, w + b_b)
    expect = -b_n[1] / (earth.OMEGA_E * math.cos(lat))
    assert abs(wrap_angle(y2 - eul[2]) / expect - 1.0) < 0.02


def test_gyrocompass_needs_earth_rate():
    f, w = static_rates(0.5, 0.5, 0.0, np.zeros(3), omega=0.0)
    with pytest.raises(ValueError):
        gyrocompass(f, w)


def test_static_alignment_from_increments():
    lat, lon = 50 * DEG, 8 * DEG
    eul = np.array([0.3 * DEG, 0.8 * DEG, 200 * DEG - 2 * np.pi])
    f, w = static_rates(lat, lon, 100.0, eul)
    n, dt = 2000, 0.01
    imu = ImuData(np.arange(1, n + 1) * dt, np.tile(w * dt, (n, 1)), np.tile(f * dt, (n, 1)), t0=0.0)
    r, p, y = static_alignment(imu)
    assert np.allclose([r, p, wrap_angle(y - eul[2])], [eul[0], eul[1], 0.0], atol=1e-9)
    r2, p2, y2 = static_alignment(imu, heading=1.0)
    assert y2 == 1.0 and abs(r2 - eul[0]) < 1e-9


def test_in_motion_heading_from_gnss():
    t = np.arange(0.0, 20.0)
    speed = np.clip(t - 5.0, 0.0, None)             # starts at 5 s, 1 m/s^2
    course = 0.7
    lat0, lon0 = 30 * DEG, 114 * DEG
    R_m, R_n = earth.radii(lat0)
    dist = np.cumsum(np.concatenate([[0.0], 0.5 * (speed[1:] + speed[:-1])]))
    lat = lat0 + dist * math.cos(course) / R_m
    lon = lon0 + dist * math.sin(course) / (R_n * math.cos(lat0))
    g = GnssData(t, lat, lon, np.zeros_like(t), np.full((len(t), 3), 0.01))
    tv, v = gnss_velocity(g)
    assert np.allclose(np.hypot(v[:, 0], v[:, 1]), 0.5 * (speed[1:] + speed[:-1]), atol=1e-3)
    t_h, yaw = in_motion_heading(g, min_speed=3.0)
    assert abs(yaw - course) < 1e-4 and t_h > 5.0
    assert np.isnan(heading_from_velocity([[0.1, 0.1, 0.0]]))[0]


def test_transfer_alignment_velocity_matching():
    """Velocity matching against a reference (memo appendix A): tilts converge at once, the
    heading only once the vehicle accelerates (memo eq. 3): here a straight acceleration
    then a turn. A simulated car with a tactical IMU, 5 deg initial heading error."""
    from fusion.simulate import simulate
    fl = simulate("car", grade="tactical", seed=3, duration=120.0, imu_rate=100.0)
    tr = fl.truth
    init = InitialState(float(fl.imu.t0), tr.lat[0], tr.lon[0], tr.h[0], tr.vel_n[0],
                        tr.euler[0] + np.array([0.5, -0.5, 5.0]) * DEG, np.full(3, 1.0), np.full(3, 0.1),
                        np.array([1.0, 1.0, 10.0]) * DEG, np.full(3, 1 * DPH), np.full(3, 0.3 * MG),
                        np.full(3, 150e-6), np.full(3, 300e-6))
    nz = fl.meta["error_model"].to_noise()
    k = np.arange(9, len(tr.t), 10)                 # 10 Hz reference velocity
    res = transfer_alignment(fl.imu, init, nz, tr.t[k], tr.vel_n[k], vel_std=0.02,
                             options=EkfOptions(zupt=False, zaru=False))
    _, _, _, _, eul = res.nav()
    err = np.rad2deg(wrap_angle(eul - tr.euler[-len(eul):]))
    assert res.accepted["gnss_vel"] > 1000 and res.n_rejected == 0
    assert np.all(np.abs(err[-1, :2]) < 0.05)
    assert abs(err[-1, 2]) < 0.5 and abs(err[-1, 2]) < 3 * np.rad2deg(res.cov_std[-1, 8])
