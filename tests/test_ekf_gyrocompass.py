"""Gyrocompassing in the reference EKF: its heading *error* against the analytic limit set by
the drawn east gyro bias, ``-b_E / (W cos lat)`` (memo "Rotating spherical Earth"), as
tests/test_graph_gyrocompass.py does for the graph: the same tactical IMU (0.2 deg/h turn-on,
0.02 deg/h in-run, ARW 0.01 deg/sqrt(h)) at rest for 600 s, no GNSS, zero-velocity and
zero-rate updates only, heading started 5 deg off with a 30 deg sigma.

At rest the gyros cannot tell the east bias from a heading error (both tilt the measured
Earth rate the same way), so the filter, whose heading prior is far wider than the bias
bound, puts the measured east rate into heading: the error is ``-b_E / (W cos lat)`` and
the heading sigma ``sigma_bE / (W cos lat)``. The bias is modelled as what it is over an
alignment, a random constant (``corr_time = inf``); with the Gauss-Markov model of
``ImuErrorModel.to_noise`` (T = 1 h, the turn-on part folded into its initial sigma) the
modelled 15 % decay over 600 s separates a "decaying bias" from a constant heading error
that the truth does not have: measured in docs/ekf_notes.md.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fusion import earth
from fusion.attitude import wrap_angle
from fusion.ekf import EkfOptions, InitialState, run_ekf
from static_imu import EUL, H, LAT, LON, T_STATIC, static_imu


def _static_run(seed):
    imu, model, b_n = static_imu(seed)
    n = len(imu)
    ini = model.init_std()
    init = InitialState(1000.0, LAT, LON, H, np.zeros(3), EUL + np.radians([0.0, 0.0, 5.0]), np.full(3, 1.0),
                        np.full(3, 0.1), np.radians([1.0, 1.0, 30.0]), ini["gyro_bias"], ini["accel_bias"],
                        ini["gyro_scale"], ini["accel_scale"])
    noise = dataclasses.replace(model.to_noise(), corr_time=np.inf)
    r = run_ekf(imu, init, noise, options=EkfOptions(), static=np.ones(n, bool))
    return r, b_n, ini, noise


@pytest.mark.parametrize("seed", [1, 2])
def test_heading_error_is_the_gyrocompass_limit(seed):
    r, b_n, ini, noise = _static_run(seed)
    W = earth.OMEGA_E * np.cos(LAT)
    yaw_err = wrap_angle(r.nav()[4][-1, 2] - EUL[2])
    predicted = -b_n[1] / W                         # analytic gyrocompass error
    bound = float(np.mean(ini["gyro_bias"])) / W    # sigma_bE / (W cos lat): 0.89 deg
    # ARW over 600 s projected on heading (0.11 deg): the part the bias does not explain
    arw = float(np.mean(noise.arw)) / np.sqrt(T_STATIC) / W
    assert r.accepted["zaru"] > 5000 and r.n_rejected == 0
    # converged from 5 deg off to the bias-limited error, within 2.5 ARW sigmas of it
    # (measured on seeds 1-6: 0.5, 1.3, 0.0, 0.5, 0.9, 0.1 sigmas; the Gauss-Markov bias
    # model gives 2.3-4.2)
    assert abs(yaw_err - predicted) < 2.5 * arw, np.degrees([yaw_err, predicted, arw])
    # the heading sigma is the analytic bound (bias-limited), within 5 %
    sigma = float(r.cov_std[-1, 8])
    assert abs(sigma / bound - 1.0) < 0.05, np.degrees([sigma, bound])
    # levelled to the accelerometer-bias limit (bias / g), far better than heading
    tilt = np.abs(wrap_angle(r.nav()[4][-1, :2] - EUL[:2])).max()
    assert tilt < 3 * float(np.max(ini["accel_bias"])) / 9.79 < 0.2 * bound
