"""The reference error-state Kalman filter against memo phenomena, with numbers.

Static and turning IMUs are closed form: ``w_ib_b = R_be W_ie_e + w_nb_b`` and
``f_b = -R_be g_e`` (fusion.earth gravity), increments by Simpson's rule on the closed-form
rates; biases and white noise are added here.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from fusion import earth
from fusion.attitude import euler_to_dcm, wrap_angle
from fusion.config import ImuNoise
from fusion.alignment import static_alignment
from fusion.ekf import EkfOptions, InitialState, Measurements, run_ekf
from fusion.ekf.filter import chi2_quantile, detect_standstill, outage_keep
from fusion.types import GnssData, ImuData

DEG = np.pi / 180.0
DPH = DEG / 3600.0
MG = 9.80665e-3


def _pulse(u):
    """Normalized integral of a sin^4 pulse (C^3 smooth step 0 -> 1) and its derivative."""
    u = np.clip(u, 0.0, 1.0)
    P = u - 2.0 / (3.0 * np.pi) * np.sin(2 * np.pi * u) + 1.0 / (12.0 * np.pi) * np.sin(4 * np.pi * u)
    dP = 8.0 / 3.0 * np.sin(np.pi * u) ** 4
    return P, dP


def turning_imu(lat, lon, h, euler0, T, rate=50.0, turns=(), omega=earth.OMEGA_E, sub=4):
    """Exact increments of an IMU at rest at (lat, lon, h) that may turn in place about the
    local vertical: ``turns`` = [(t_start, duration, dyaw)], yaw(t) = yaw0 + sum dyaw P(u).

    Roll and pitch stay those of ``euler0``; the body rate of the yaw motion is
    ``R_bn (0, 0, yaw')``. Returns (ImuData, yaw(t) at the sample ends)."""
    n = int(round(T * rate))
    dt = 1.0 / rate
    p_e = earth.geodetic_to_ecef(lat, lon, h)
    R_ne = earth.rot_ne(lat, lon)
    g_n = R_ne @ earth.gravity_ecef(p_e)
    w_ie_n = R_ne @ np.array([0.0, 0.0, omega])
    m = n * sub
    tf = np.arange(m + 1) * (dt / sub)
    yaw = np.full(m + 1, euler0[2], float)
    ydot = np.zeros(m + 1)
    for t0, tau, dy in turns:
        P, dP = _pulse((tf - t0) / tau)
        yaw += dy * P
        ydot += dy * dP / tau
    R_nb = euler_to_dcm(np.full(m + 1, euler0[0]), np.full(m + 1, euler0[1]), yaw)
    R_bn = np.swapaxes(R_nb, 1, 2)
    w_in = w_ie_n[None, :] + np.stack([np.zeros(m + 1), np.zeros(m + 1), ydot], 1)   # w_ie + yaw rate, NED
    w_b = np.einsum("nij,nj->ni", R_bn, w_in)
    f_b = np.einsum("nij,j->ni", R_bn, -g_n)
    # Simpson over each interval of `sub` (even) fine steps
    wts = np.ones(sub + 1)
    wts[1:-1:2], wts[2:-1:2] = 4.0, 2.0
    idx = np.arange(n)[:, None] * sub + np.arange(sub + 1)[None, :]
    h_f = dt / sub
    dth = np.einsum("k,nka->na", wts, w_b[idx]) * h_f / 3.0
    dvl = np.einsum("k,nka->na", wts, f_b[idx]) * h_f / 3.0
    t = (np.arange(n) + 1.0) * dt
    return ImuData(t, dth, dvl, t0=0.0), yaw[sub::sub]


def corrupt(imu, bg=(0, 0, 0), ba=(0, 0, 0), arw=0.0, vrw=0.0, seed=0):
    rng = np.random.default_rng(seed)
    dt = imu.dt[:, None]
    n = len(imu)
    dth = imu.dtheta + np.asarray(bg) * dt + arw * np.sqrt(dt) * rng.standard_normal((n, 3))
    dvl = imu.dvel + np.asarray(ba) * dt + vrw * np.sqrt(dt) * rng.standard_normal((n, 3))
    return ImuData(imu.t, dth, dvl, t0=imu.t0)


def noise(arw, vrw, gb, ab, corr=np.inf):
    return ImuNoise(np.full(3, arw), np.full(3, vrw), np.full(3, gb), np.full(3, ab), np.zeros(3), np.zeros(3),
                    corr)


def init_state(lat, lon, h, euler, att_std, gb_std, ab_std, pos_std=0.1, vel_std=0.1):
    return InitialState(0.0, lat, lon, h, np.zeros(3), np.asarray(euler, float), np.full(3, pos_std),
                        np.full(3, vel_std), np.asarray(att_std, float), np.full(3, gb_std), np.full(3, ab_std),
                        np.full(3, 1e-12), np.full(3, 1e-12))


def att_error(res, yaw_true, euler0):
    _, _, _, _, eul = res.nav()
    err = eul.copy()
    err[:, 0] -= euler0[0]
    err[:, 1] -= euler0[1]
    err[:, 2] = wrap_angle(eul[:, 2] - yaw_true[-len(eul):])
    return err


# --- memo fig. 4: the tilt / accelerometer-bias correlation --------------------------------
@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_tilt_and_accel_bias_correlated_static_separated_by_180_turn(seed):
    """Static: f_x = db_x + g dtheta, the filter cannot split them (bias sigma stays > 80 %
    of its prior); after a 180 deg turn in place both are separated (bias error < 20 %),
    and the filter is consistent (error within 4 sigma) whatever the noise realization."""
    lat, lon, h = 45 * DEG, 7 * DEG, 200.0
    eul0 = np.array([0.0, 0.0, 10 * DEG])
    T1, Tturn, T2 = 200.0, 20.0, 200.0
    ab_std = 1 * MG
    ba_true = np.array([1.0, -0.7, 0.5]) * MG
    exact, yaw = turning_imu(lat, lon, h, eul0, T1 + Tturn + T2, turns=[(T1, Tturn, np.pi)])
    imu = corrupt(exact, bg=np.array([0.02, -0.03, 0.01]) * DPH, ba=ba_true, arw=0.01 * DEG / 60,
                  vrw=0.01 / 60, seed=seed)
    nz = noise(0.01 * DEG / 60, 0.01 / 60, 0.05 * DPH, ab_std)
    init = init_state(lat, lon, h, eul0 + np.array([0.3, -0.4, 0.5]) * DEG, np.array([1.0, 1.0, 2.0]) * DEG,
                      0.05 * DPH, ab_std)
    static = np.ones(len(imu), bool)
    static[(imu.t > T1 - 1) & (imu.t < T1 + Tturn + 2)] = False     # no ZUPT during the turn
    opt = EkfOptions(zaru=False, zupt_dvmax=1.0, cov_every=5)
    r = run_ekf(imu, init, nz, options=opt, static=static)
    i1 = np.searchsorted(r.cov_t, T1 - 1.5)
    sig_static = r.cov_std[i1, 12]                         # x accelerometer bias
    assert sig_static > 0.8 * ab_std, sig_static / ab_std
    # the leveling absorbed the bias: pitch error ~ +b_x / g (memo fig. 4)
    err = att_error(r, yaw, eul0)
    k1 = np.searchsorted(r.t, T1 - 1.5)
    # (measured 0.85, 1.10, 0.63, 1.38 x b/g: the tilt estimate's own noise is ~4e-5 rad)
    assert abs(err[k1, 1] - ba_true[0] / 9.806) < 0.45 * abs(ba_true[0] / 9.806)
    # after the turn: separated
    b_err = abs(r.cov_x[-1, 3] - ba_true[0])
    assert b_err < 0.2 * ab_std, b_err / ab_std
    assert r.cov_std[-1, 12] < 0.2 * ab_std
    assert np.all(np.abs(r.cov_x[-1, 3:6] - ba_true) < 4 * r.cov_std[-1, 12:15])
    assert np.max(np.abs(err[:, 2])) < 2 * DEG               # heading never ran away
    assert abs(err[-1, 1]) < 0.2 * ab_std / 9.806 + 2e-5


# --- memo "Rotating spherical Earth": gyrocompassing ----------------------------------------
@pytest.mark.parametrize("lat_deg", [0.0, 45.0, 70.0])
def test_gyrocompass_heading_sigma(lat_deg):
    """Steady heading sigma of a static ZUPT-only alignment = sigma(b_E) / (W cos lat)
    within 30 % (tactical IMU, 1 deg/h bias as a random constant); error within 3 sigma.
    Coarse (analytic gyrocompass over the first 60 s), then fine alignment by the filter."""
    lat, lon, h = lat_deg * DEG, -20 * DEG, 50.0
    eul0 = np.array([0.5 * DEG, -1.0 * DEG, 40 * DEG])
    gb = 1.0 * DPH                                          # sensors.preset("tactical") turn-on bias
    exact, yaw = turning_imu(lat, lon, h, eul0, 1200.0, rate=50.0)
    rng = np.random.default_rng(int(lat_deg) + 3)
    bg_true = rng.standard_normal(3) * gb
    imu = corrupt(exact, bg=bg_true, ba=rng.standard_normal(3) * 0.3 * MG, arw=0.07 * DEG / 60,
                  vrw=0.05 / 60, seed=int(lat_deg))
    nz = noise(0.07 * DEG / 60, 0.05 / 60, gb, 0.3 * MG)
    coarse = static_alignment(imu, 0.0, 60.0)
    init = init_state(lat, lon, h, coarse, np.array([1.0, 1.0, 40.0]) * DEG, gb, 0.3 * MG)
    opt = EkfOptions(zaru=False, zupt_dvmax=1.0, cov_every=5)
    r = run_ekf(imu, init, nz, options=opt, static=np.ones(len(imu), bool))
    limit = gb / (earth.OMEGA_E * math.cos(lat))
    sig = r.cov_std[-1, 8]
    assert 0.7 * limit < sig < 1.3 * limit, (sig / DEG, limit / DEG)
    err = att_error(r, yaw, eul0)[-1, 2]
    assert abs(err) < 3 * sig, (err / DEG, sig / DEG)


def test_heading_unobservable_static_on_nonrotating_earth():
    """Earth rate off in truth and filter: a static alignment levels but learns nothing
    about heading (its variance stays > 95 % of the prior)."""
    lat, lon, h = 30 * DEG, 100 * DEG, 0.0
    eul0 = np.array([1.0 * DEG, 2.0 * DEG, -60 * DEG])
    exact, yaw = turning_imu(lat, lon, h, eul0, 600.0, rate=50.0, omega=0.0)
    imu = corrupt(exact, bg=np.array([0.5, -0.5, 0.5]) * DPH, ba=np.array([0.2, 0.1, -0.3]) * MG,
                  arw=0.07 * DEG / 60, vrw=0.05 / 60, seed=5)
    nz = noise(0.07 * DEG / 60, 0.05 / 60, 1.0 * DPH, 0.3 * MG)
    att_std = np.array([0.5, 0.5, 10.0]) * DEG
    init = init_state(lat, lon, h, eul0 + np.array([0.1, 0.1, 2.0]) * DEG, att_std, 1.0 * DPH, 0.3 * MG)
    r = run_ekf(imu, init, nz, options=EkfOptions(zaru=False, zupt_dvmax=1.0, omega_e=0.0, cov_every=5),
                static=np.ones(len(imu), bool))
    assert r.accepted["zupt"] > 5000
    assert r.cov_std[-1, 8] ** 2 > 0.95 * att_std[2] ** 2
    assert r.cov_std[-1, 6] < 0.1 * att_std[0]            # but it levels
    err = att_error(r, yaw, eul0)
    # heading error left as it was, but for the vertical gyro bias it integrates (0.08 deg)
    assert abs(err[-1, 2] - 2.0 * DEG) < 0.15 * DEG


# --- measurements ------------------------------------------------------------------------
def _static_gnss(lat, lon, h, lever, euler, times, std=(0.02, 0.02, 0.04)):
    p_e = earth.geodetic_to_ecef(lat, lon, h)
    R_eb = earth.rot_ne(lat, lon).T @ euler_to_dcm(*euler)
    la, lo, hh = earth.ecef_to_geodetic(p_e + R_eb @ np.asarray(lever))
    m = len(times)
    return GnssData(np.asarray(times, float), np.full(m, la), np.full(m, lo), np.full(m, hh), np.tile(std, (m, 1)))


def test_gnss_between_imu_samples_lever_arm_and_gating():
    """GNSS epochs 7 ms after IMU samples (split increments), a lever arm, one 30 m outlier:
    the outlier is the only rejection and the state stays at the truth."""
    lat, lon, h = 40 * DEG, 116 * DEG, 60.0
    eul0 = np.array([2 * DEG, -3 * DEG, 130 * DEG])
    lever = np.array([0.5, -0.3, -1.2])
    exact, yaw = turning_imu(lat, lon, h, eul0, 120.0, rate=100.0)
    tg = np.arange(1.0, 120.0) + 0.007
    g = _static_gnss(lat, lon, h, lever, eul0, tg)
    g.h[50] += 30.0
    nz = noise(0.07 * DEG / 60, 0.05 / 60, 1.0 * DPH, 0.3 * MG)
    init = init_state(lat, lon, h + 0.5, eul0 + np.array([0.1, 0.1, 1.0]) * DEG, np.array([0.5, 0.5, 5.0]) * DEG,
                      1.0 * DPH, 0.3 * MG, pos_std=1.0)
    r = run_ekf(exact, init, nz, Measurements.build(g), lever=lever, options=EkfOptions(zupt=False, zaru=False))
    assert r.rejected["gnss_pos"] == 1 and r.accepted["gnss_pos"] == len(tg) - 1
    assert np.all(np.isin(np.round(tg, 6), np.round(r.cov_t, 6)))    # state propagated to each epoch
    lat_, lon_, h_, v_n, _ = r.nav()
    assert abs(h_[-1] - h) < 0.02 and abs(lat_[-1] - lat) * 6.4e6 < 0.02
    assert np.all(np.abs(v_n[-1]) < 0.01)


def test_gnss_velocity_with_lever_arm_turning():
    """A turn in place with an antenna 2 m ahead: the antenna moves at w x l; GNSS velocity
    updates with the lever-arm term keep the velocity at zero (no rejection)."""
    lat, lon, h = 10 * DEG, 20 * DEG, 0.0
    eul0 = np.array([0.0, 0.0, 0.0])
    lever = np.array([2.0, 0.0, 0.0])
    exact, yaw = turning_imu(lat, lon, h, eul0, 60.0, rate=100.0, turns=[(10.0, 20.0, np.pi / 2)])
    tg = np.arange(1.0, 60.0)
    yaw_g = np.interp(tg, exact.t, yaw)
    P, dP = _pulse((tg - 10.0) / 20.0)
    rate_z = (np.pi / 2) * dP / 20.0
    v_n = np.stack([-np.sin(yaw_g) * rate_z * 2.0, np.cos(yaw_g) * rate_z * 2.0, np.zeros_like(tg)], 1)
    g = GnssData(tg, np.full(len(tg), np.nan), np.full(len(tg), np.nan), np.full(len(tg), np.nan),
                 np.full((len(tg), 3), 0.02), v_n, np.full((len(tg), 3), 0.01))
    meas = Measurements.build(g)
    meas.pos_e[:] = np.nan            # velocity only
    nz = noise(0.07 * DEG / 60, 0.05 / 60, 1.0 * DPH, 0.3 * MG)
    init = init_state(lat, lon, h, eul0, np.array([0.2, 0.2, 1.0]) * DEG, 1.0 * DPH, 0.3 * MG)
    r = run_ekf(exact, init, nz, meas, lever=lever, options=EkfOptions(zupt=False, zaru=False, gate_prob=0.9999))
    assert r.accepted["gnss_vel"] == len(tg) and r.n_rejected == 0
    _, _, _, vn, _ = r.nav()
    assert np.max(np.abs(vn)) < 0.01


def test_standstill_detector_and_helpers():
    exact, _ = turning_imu(0.3, 0.2, 0.0, np.zeros(3), 60.0, rate=100.0, turns=[(20.0, 10.0, 1.0)])
    imu = corrupt(exact, arw=0.07 * DEG / 60, vrw=0.05 / 60, seed=2)
    flags = detect_standstill(imu, 1.0, 0.03, 1e-3)
    t = imu.t
    assert flags[(t > 2) & (t < 19.5)].all() and flags[(t > 32) & (t < 60)].all()
    assert not flags[(t > 22) & (t < 28)].any()
    assert abs(chi2_quantile(0.99, 3) - 11.344867) < 1e-5 and abs(chi2_quantile(0.95, 1) - 3.841459) < 1e-5
    keep = outage_keep(np.arange(100.0, 400.0), 150.0, 60.0, 150.0)
    assert not keep[50:110].any() and keep[110:200].all() and not keep[200:260].any() and keep[:50].all()


def test_zero_velocity_and_angular_rate_updates_converge_gyro_bias():
    """ZARU (zero rate w.r.t. the Earth) estimates the gyro biases directly at rest."""
    lat, lon, h = 45 * DEG, 0.0, 0.0
    eul0 = np.array([0.0, 0.0, 30 * DEG])
    exact, _ = turning_imu(lat, lon, h, eul0, 120.0, rate=100.0)
    bg = np.array([20.0, -15.0, 10.0]) * DPH
    imu = corrupt(exact, bg=bg, arw=0.15 * DEG / 60, vrw=0.1 / 60, seed=3)
    nz = noise(0.15 * DEG / 60, 0.1 / 60, 25 * DPH, 1 * MG)
    init = init_state(lat, lon, h, eul0, np.array([0.5, 0.5, 2.0]) * DEG, 25 * DPH, 1 * MG)
    r = run_ekf(imu, init, nz, options=EkfOptions(zaru=True))
    assert r.accepted["zaru"] > 900 and r.accepted["zupt"] > 900
    assert np.all(np.abs(r.cov_x[-1, :3] - bg) < 3 * r.cov_std[-1, 9:12] + 0.5 * DPH)
    assert np.all(r.cov_std[-1, 9:12] < 3 * DPH)


def test_height_update_stabilizes_vertical_channel():
    """Memo 'Nonrotating spherical Earth': the free vertical channel diverges (here driven
    by an uncompensated z-accelerometer bias); a barometric height update bounds it."""
    lat, lon, h = 20 * DEG, 30 * DEG, 500.0
    eul0 = np.zeros(3)
    exact, _ = turning_imu(lat, lon, h, eul0, 600.0, rate=50.0)
    imu = corrupt(exact, ba=np.array([0.0, 0.0, 0.5 * MG]), arw=0.07 * DEG / 60, vrw=0.05 / 60, seed=9)
    nz = noise(0.07 * DEG / 60, 0.05 / 60, 1 * DPH, 1 * MG)
    init = init_state(lat, lon, h, eul0, np.array([0.1, 0.1, 1.0]) * DEG, 1 * DPH, 1 * MG)
    opt = EkfOptions(zupt=False, zaru=False)
    free = run_ekf(imu, init, nz, options=opt)
    rng = np.random.default_rng(4)
    th = np.arange(1.0, 600.0)
    meas = Measurements.build(heights=(th, h + 0.5 * rng.standard_normal(len(th)), 0.5))
    aided = run_ekf(imu, init, nz, meas, options=opt)
    h_free = free.nav()[2]
    h_aid = aided.nav()[2]
    assert abs(h_free[-1] - h) > 50.0                 # 0.5 mg alone: ~90 m in 600 s, plus the divergence
    assert np.max(np.abs(h_aid[len(h_aid) // 10:] - h)) < 1.5
    assert aided.accepted["height"] == len(th) and aided.n_rejected == 0
    assert abs(aided.cov_x[-1, 5] - 0.5 * MG) < 3 * aided.cov_std[-1, 14]   # and the z bias is estimated
