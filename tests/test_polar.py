"""Navigation across the pole (memo: an ECEF mechanization has no polar singularity):
the reference EKF and the factor graph, both ECEF, fly a tactical-grade IMU with GNSS
straight over the North Pole and keep the same accuracy there as away from it, while
longitude and heading swing through 180 degrees."""
import numpy as np
import pytest

from fusion import earth
from fusion.ekf.filter import EkfOptions, InitialState, Measurements, run_ekf
from fusion.graph.smoother import GraphOptions, solve_graph
from fusion.simulate import polar_crossing, simulate
from fusion.simulate.dataset import flight_config

D2R = np.pi / 180


@pytest.fixture(scope="module")
def polar():
    kin = polar_crossing(distance=80e3, speed=200.0, height=2000.0, lon0=30 * D2R, roll_amp=10 * D2R)
    f = simulate(kin, grade="tactical", seed=5, imu_rate=100.0, gnss_rate=1.0)
    return f, flight_config(f), kin


def _horizontal_error(traj, f):
    tt = f.truth
    idx = np.searchsorted(tt.t, traj.t - 1e-9)
    p_t = earth.geodetic_to_ecef(tt.lat[idx], tt.lon[idx], tt.h[idx])
    p_e = earth.geodetic_to_ecef(traj.lat, traj.lon, traj.h)
    d_ned = np.einsum("nij,nj->ni", earth.rot_ne(tt.lat[idx], tt.lon[idx]), p_e - p_t)
    return np.hypot(d_ned[:, 0], d_ned[:, 1]), idx


def _check(traj, f, kin, limit):
    err, idx = _horizontal_error(traj, f)
    assert np.all(np.isfinite(err))
    assert np.max(f.truth.lat[idx]) > 89.99 * D2R                  # flew over the pole
    t = traj.t - f.imu.t0
    near = np.abs(t - kin.t_pole) < 20.0                           # within 4 km of the pole
    far = (t > 60.0) & (np.abs(t - kin.t_pole) > 60.0)
    rms_near, rms_far = np.sqrt(np.mean(err[near] ** 2)), np.sqrt(np.mean(err[far] ** 2))
    # the pole is an ordinary place: error there as away from it (tolerance: sampling)
    assert rms_near < limit and rms_far < limit, (rms_near, rms_far)
    assert rms_near < 1.5 * rms_far, (rms_near, rms_far)        # measured 0.87 (graph), 0.92 (EKF)
    # far side: longitude lon0 + 180 deg, heading south
    assert abs(np.angle(np.exp(1j * (traj.lon[-1] - 30 * D2R - np.pi)))) < 1e-4
    assert abs(abs(traj.euler[-1, 2]) - np.pi) < 0.01
    return rms_near, rms_far


def test_graph_batch_across_the_pole(polar):
    f, cfg, kin = polar
    traj = solve_graph(f, cfg, GraphOptions(), "batch")
    gnss_std = float(np.asarray(f.gnss.pos_std)[0, 0])
    _check(traj, f, kin, 0.6 * gnss_std)


def test_ekf_across_the_pole(polar):
    f, cfg, kin = polar
    r = run_ekf(f.imu, InitialState.from_config(cfg), cfg.noise, Measurements.build(f.gnss), lever=cfg.antlever,
                options=EkfOptions(zupt=False, zaru=False))
    traj = r.trajectory(with_std=False)
    gnss_std = float(np.asarray(f.gnss.pos_std)[0, 0])
    _check(traj, f, kin, 1.0 * gnss_std)
