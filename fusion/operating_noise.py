"""White-noise densities of a log's IMU in operation, from its own samples.

A grade preset's data-sheet noise (consumer: ARW 0.5 deg/sqrt(h), VRW 0.15 m/s/sqrt(h))
is the sensor at rest on a bench. Mounted on a vehicle with motors and propellers the
samples carry vibration that, at the log's sample rate, is white noise to the estimators:
on the shared flights the gyro density is up to 27 times the preset's and the
accelerometer's up to 7 times (docs/online_real.md). An estimator told the bench figure trusts its IMU that
much too far: the EKF's forward error in the outages, the RTS between fixes and the graph's
IMU factors all suffer.

For white noise of density ``N`` sampled as mean rates over ``dt``, each sample has
variance ``N^2 / dt`` and the difference of two successive samples ``2 N^2 / dt``; the
signal itself changes little from one sample to the next (a rate change ``w' dt``), so

    N = sigma(diff) sqrt(dt / 2),   sigma = 1.4826 median |diff - median diff|

(the median absolute deviation: robust to the log's spikes and manoeuvres). Applied as a
floor under the preset's densities, per axis; the at-rest detectors keep the preset's
(:func:`fusion.standstill.imu_still_intervals`: vibration is what they must not see).
"""
from __future__ import annotations

import dataclasses

import numpy as np

MAD_TO_SIGMA = 1.4826


def successive_difference_density(rates, dt) -> np.ndarray:
    """(3,) white-noise density ``sigma(diff) sqrt(dt / 2)`` of the rate samples
    ``rates`` (n, 3) taken every ``dt`` [s] (median step), by the MAD of successive
    differences. Units: those of ``rates`` times sqrt(s)."""
    r = np.asarray(rates, float)
    if len(r) < 3:
        return np.zeros(3)
    d = np.diff(r, axis=0)
    sig = MAD_TO_SIGMA * np.median(np.abs(d - np.median(d, axis=0)), axis=0)
    return sig * np.sqrt(float(dt) / 2.0)


def operating_noise(imu, t_start: float = -np.inf, t_end: float = np.inf) -> dict:
    """ARW [rad/sqrt(s)] and VRW [m/s/sqrt(s)] (3,) of ``imu`` (an ImuData of increments)
    inside ``[t_start, t_end]``: :func:`successive_difference_density` of the angular
    rates and specific forces."""
    t = np.asarray(imu.t, float)
    sel = (t >= t_start) & (t <= t_end)
    dt = np.asarray(imu.dt, float)[sel]
    if sel.sum() < 3:
        return dict(arw=np.zeros(3), vrw=np.zeros(3))
    h = float(np.median(dt))
    w = np.asarray(imu.dtheta, float)[sel] / dt[:, None]
    a = np.asarray(imu.dvel, float)[sel] / dt[:, None]
    return dict(arw=successive_difference_density(w, h), vrw=successive_difference_density(a, h))


def floored(noise, measured: dict):
    """``noise`` (:class:`fusion.config.ImuNoise`) with ``arw`` / ``vrw`` raised per axis to
    the ``measured`` densities (:func:`operating_noise`); the rest unchanged."""
    arw = np.maximum(np.broadcast_to(np.asarray(noise.arw, float), (3,)), measured["arw"])
    vrw = np.maximum(np.broadcast_to(np.asarray(noise.vrw, float), (3,)), measured["vrw"])
    return dataclasses.replace(noise, arw=arw, vrw=vrw)
