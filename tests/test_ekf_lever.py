"""Optional GNSS lever-arm states of the reference EKF (``EkfOptions.estimate_lever``).

A simulated 300 s car drive with turns and standstills (tactical IMU, 1 cm / 2 cm GNSS
position and velocity noise), antenna at (1.0, -0.5, -1.2) m; the filter starts from a
lever arm wrong by 0.3 m on every axis. Figures (seed 1; seeds 1-10 behave alike, the
final lever error within 2.2 sigma on every axis and the mean squared normalized error
0.7-1.2 per axis):

* 24 states, lever_std 0.3 m: the lever error is within 2 cm (sigma ~2.3 cm) horizontally
  after 10 s, 0.1 cm (sigma 1.3 cm) after 60 s; at the end (0.06, 0.42, 2.5) cm with sigma
  (0.51, 0.51, 3.55) cm (the vertical lever arm is weakly observable in a car: it needs
  roll and pitch motion). Horizontal position RMS after 100 s: 1.09 cm (RTS: 0.57 cm;
  21 states with the true lever arm: 0.98 cm).
* 21 states with the wrong lever arm: 0.43 m horizontal RMS, 70 + 57 GNSS position +
  velocity epochs rejected.
"""
from __future__ import annotations

import numpy as np
import pytest

from fusion import earth
from fusion.ekf import EkfOptions, InitialState, Measurements, run_ekf
from fusion.ekf.rts import rts_smooth
from fusion.io.navfile import write_std

DEG = np.pi / 180.0
TRUE_LEVER = np.array([1.0, -0.5, -1.2])
WRONG_LEVER = TRUE_LEVER + np.array([0.3, -0.3, 0.3])


@pytest.fixture(scope="module")
def drive():
    from fusion.simulate import simulate
    fl = simulate("car", grade="tactical", seed=1, duration=300.0, imu_rate=100.0, antlever=tuple(TRUE_LEVER),
                  gnss_pos_std=(0.01, 0.01, 0.02), gnss_vel_std=(0.01, 0.01, 0.02))
    m = fl.meta["error_model"]
    init = InitialState.from_truth(fl, [0.02, 0.02, 0.04], 0.05, np.array([0.1, 0.1, 0.5]) * DEG)
    return fl, init, m.to_noise(), Measurements.build(fl.gnss)


def _horizontal_rms(res, tr, after=100.0):
    k = np.searchsorted(tr.t, res.t - 1e-9)
    lat, lon, _, _, _ = res.nav()
    R_m, R_n = earth.radii(tr.lat[k])
    e = np.hypot((lat - tr.lat[k]) * R_m, (lon - tr.lon[k]) * R_n * np.cos(tr.lat[k]))
    return float(np.sqrt(np.mean(e[res.t - res.t[0] > after] ** 2)))


def test_lever_states_converge_and_fix_the_position(drive):
    fl, init, noise, meas = drive
    lever_in = WRONG_LEVER.copy()
    res = run_ekf(fl.imu, init, noise, meas, lever=lever_in, store_nodes=True,
                  options=EkfOptions(estimate_lever=True, lever_std=0.3))
    assert np.array_equal(lever_in, WRONG_LEVER)              # the caller's array is not touched
    assert res.cov_std.shape[1] == 24 and res.cov_x.shape[1] == 15 and res.meta["final_P"].shape == (24, 24)
    assert np.allclose(res.lever_std[0], 0.3, rtol=0.05)
    err, sig = res.lever[-1] - TRUE_LEVER, res.lever_std[-1]
    assert np.array_equal(res.lever[-1], res.meta["lever"])
    assert np.all(np.abs(err) < 3.0 * sig), (err, sig)        # consistent on every axis
    assert np.all(np.abs(err[:2]) < 0.05) and np.all(sig[:2] < 0.01)   # horizontal: cm level
    assert abs(err[2]) < 0.1 and sig[2] < 0.05                # vertical: weakly observable in a car
    assert sum(res.rejected.values()) == 0
    # the position: far better than with the wrong lever arm and no lever states
    wrong = run_ekf(fl.imu, init, noise, meas, lever=WRONG_LEVER, options=EkfOptions())
    assert wrong.cov_std.shape[1] == 21 and wrong.cov_x.shape[1] == 12 and wrong.lever is None
    e24, e21 = _horizontal_rms(res, fl.truth), _horizontal_rms(wrong, fl.truth)
    assert e21 > 0.2 and e24 < 0.03 and e24 < 0.1 * e21, (e24, e21)
    # the smoother handles the larger state: a random constant is smoothed to the final estimate
    sm = rts_smooth(res)
    assert sm.node_std.shape[1] == 24 and sm.node_x.shape[1] == 15
    assert np.allclose(sm.lever[0], res.lever[-1], atol=1e-6) and np.allclose(sm.lever_std[0], sig, rtol=1e-3)
    assert _horizontal_rms(sm, fl.truth) <= e24


def test_lever_random_walk_and_companion_file(drive, tmp_path):
    fl, init, noise, meas = drive
    o = EkfOptions.from_dict(dict(estimate_lever=True, lever_std=[0.3, 0.3, 0.5], lever_rw=1e-3))
    assert o.lever_std == (0.3, 0.3, 0.5)
    res = run_ekf(fl.imu, init, noise, meas, lever=WRONG_LEVER, options=o, t_end=float(fl.imu.t0) + 60.0)
    assert np.allclose(res.lever_std[0], (0.3, 0.3, 0.5), rtol=0.05)
    assert np.all(np.abs(res.lever[-1, :2] - TRUE_LEVER[:2]) < 3.0 * res.lever_std[-1, :2])
    path = tmp_path / "x_std.txt"
    write_std(path, res.cov_t, res.cov_std, res.cov_x, res.accepted, res.rejected)
    lines = open(path).read().splitlines()
    assert "lever_x[m]" in lines[0].split()                   # the first line names the columns
    rows = np.array([ln.split() for ln in lines[1:] if not ln.startswith("#")], float)
    assert rows.shape[1] == 40                                # 34 + lever (3) + its std (3)
    assert np.allclose(rows[-1, 34:37], res.lever[-1], atol=1e-6)
    assert np.allclose(rows[-1, 37:40], res.lever_std[-1], rtol=1e-5)
