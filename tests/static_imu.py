"""The static tactical IMU of the gyrocompass tests (EKF and graph): at rest at 30.5 N for
600 s at 100 Hz, with a better-than-stock gyro (0.2 deg/h turn-on, 0.02 deg/h in-run, ARW
0.01 deg/sqrt(h)): the gyrocompass bias bound, 0.9 deg, is then well below a 5 deg initial
heading error and the ARW part (0.1 deg over 600 s); with the stock 1 deg/h it is 4.6 deg."""
from __future__ import annotations

import numpy as np

from fusion import earth
from fusion.attitude import euler_to_dcm
from fusion.sensors import corrupt, preset
from fusion.types import ImuData

LAT, LON, H = np.radians(30.5), np.radians(114.4), 20.0
RATE, T_STATIC = 100.0, 600.0
EUL = np.radians([1.0, -2.0, 60.0])
GYRO = dict(gyro_bias=0.2, gyro_bias_instability=0.02, arw=0.01)
T0 = 1000.0


def static_imu(seed):
    """``(imu, model, b_n)``: the increments of the IMU at rest (exact Earth rate and normal
    gravity, incl. centrifugal, through the preset's errors), the error model, and the drawn
    gyro bias in NED (mean over the run)."""
    n = int(T_STATIC * RATE)
    dt = 1.0 / RATE
    R_ne = earth.rot_ne(LAT, LON)
    R_nb = euler_to_dcm(*EUL)
    w_b = R_nb.T @ R_ne @ earth.W_IE_E
    f_b = -(R_nb.T @ R_ne @ earth.gravity_ecef(earth.geodetic_to_ecef(LAT, LON, H), "wgs84"))
    t = T0 + dt * np.arange(1, n + 1)
    model = preset("tactical", **GYRO)
    dth, dv, err = corrupt(np.tile(w_b * dt, (n, 1)), np.tile(f_b * dt, (n, 1)), dt, model, rng=seed)
    return ImuData(t, dth, dv, t0=T0), model, R_nb @ err["gyro_bias"].mean(0)
