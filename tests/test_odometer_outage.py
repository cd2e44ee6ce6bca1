"""Odometer + NHC through a 60 s GNSS outage on the simulated car (industrial IMU, wheel
speed with a 0.1 % scale error and 2 cm/s noise, 0.87 m lever arm), in the EKF and in the
graph's causal fixed-lag estimate.

Physics of the bound. The drive aligns at rest for 30 s, has GNSS for 20 s of driving, then
none from 50 to 110 s. Free-inertial, the horizontal error grows like ``1/2 da t^2`` with
``da`` the residual specific-force error (accelerometer bias, 1 mg turn-on ~ 0.01 m/s^2,
and ``g x`` the tilt a 25 deg/h gyro bias builds, ``g b_g t^3 / 6``): 20 s of aided driving
separate little of it, so tens of metres at 60 s (``1/2 0.01 60^2 = 18 m`` from the
accelerometer alone). Aided by the wheel speed and the NHC the velocity error stays at the
noise level and the position error grows only with the distance ``d`` (~900 m): the
unmodelled scale error ``k d = 1e-3 x 900 m = 0.9 m`` along track plus the heading error
(~1 mrad) times ``d`` across: about 1-2 m. The ratio is therefore about 1/10 or smaller,
and "at most 1/5" holds with margin (measured on seeds 1-3: EKF 0.017 / 0.11 / 0.016,
fixed lag 0.028 / 0.12 / 0.026; scripts/odometer_outages.py prints more seeds).
"""
import numpy as np
import pytest

from fusion import earth
from fusion.ekf.run import estimate as ekf_estimate
from fusion.graph.run import estimate as graph_estimate
from fusion.graph.smoother import GraphOptions
from fusion.odometer import OdometerOptions
from fusion.simulate import flight_config, simulate
from fusion.types import InitialState

OUTAGE = (50.0, 110.0)


@pytest.fixture(scope="module")
def drive():
    f = simulate("car", grade="industrial", seed=1, duration=115.0, outages=[OUTAGE], odometer=True)
    f.meta["input"] = "config"
    cfg = flight_config(f)
    return f, cfg, InitialState.from_config(cfg)


def horizontal_error(f, traj, t):
    i = int(np.searchsorted(traj.t, t - 1e-6))
    j = int(np.searchsorted(f.truth.t, traj.t[i] - 1e-6))
    d = earth.rot_ne(f.truth.lat[j], f.truth.lon[j]) @ (
        earth.geodetic_to_ecef(traj.lat[i], traj.lon[i], traj.h[i])
        - earth.geodetic_to_ecef(f.truth.lat[j], f.truth.lon[j], f.truth.h[j]))
    return float(np.hypot(d[0], d[1]))


def odometer_options(f):
    sim = f.meta["odometer"]
    return OdometerOptions(lever=sim["lever"], std=0.05, scale_std=1e-3)


def _end_errors(f, cfg, run):
    t_end = f.meta["sow0"] + OUTAGE[1] - 0.5          # the last IMU sample before GNSS returns
    out = []
    for odo in (None, odometer_options(f)):
        cfg.odometer = odo
        out.append(horizontal_error(f, run(cfg), t_end))
    cfg.odometer = None
    return out


def test_ekf_odometer_nhc_outage(drive):
    f, cfg, init = drive
    free, aided = _end_errors(f, cfg, lambda c: ekf_estimate(f, init, c).trajectory())
    assert free > 10.0                       # the free-inertial drift the physics predicts (tens of m)
    assert aided < 3.0                       # k d + heading x d ~ 1-2 m
    assert aided <= free / 5.0


def test_graph_odometer_nhc_outage(drive):
    f, cfg, init = drive
    opts = GraphOptions(output="causal")
    free, aided = _end_errors(f, cfg, lambda c: graph_estimate(f, init, c, options=opts, estimator="fixed_lag"))
    assert free > 10.0
    assert aided < 3.0
    assert aided <= free / 5.0


def test_simulated_wheel_speed(drive):
    """The wheel reads (1 + k) times the forward speed of its point (eq. 1), which in a
    0.2 rad/s turn differs from the IMU's speed by ``r * 0.8 m``, plus 2 cm/s noise."""
    f, _, _ = drive
    exact = f.meta["odometer_exact"]
    res = f.imu.odometer - 1.001 * exact
    moving = exact > 0.1
    assert np.std(res[moving]) == pytest.approx(0.02, rel=0.05)
    assert np.all(f.imu.odometer[exact == 0.0] == 0.0)
    speed = np.linalg.norm(f.truth.vel_n, axis=1)
    assert 0.1 < np.max(np.abs(exact - speed)) < 0.2
