"""Velocity-matching transfer alignment (memo appendix A): the error-state EKF of
:mod:`fusion.ekf.filter` with a reference navigator's velocity as its only measurement.

It sits with the EKF rather than with the coarse alignments of :mod:`fusion.alignment`
(leveling, gyrocompassing, GNSS heading), which come before any estimator: this one is an
estimator run, the filter itself.
"""
from __future__ import annotations

import numpy as np

from fusion.ekf.filter import EkfOptions, Measurements, run_ekf
from fusion.types import ImuData


def transfer_alignment(imu: ImuData, init, noise, ref_t, ref_v_n, vel_std=0.05, options=None,
                       t_end: float = np.inf, lever=(0.0, 0.0, 0.0)):
    """Velocity-matching transfer alignment (memo appendix A): the EKF with the velocity of a
    reference navigator (``ref_t`` (K,), ``ref_v_n`` (K, 3) NED [m/s], noise ``vel_std``)
    as its only measurement, from the coarse state ``init``
    (:class:`~fusion.ekf.filter.InitialState`, with its uncertainty). Heading becomes observable
    with accelerations (memo eq. 3); tilts at once through gravity. Returns the
    :class:`~fusion.ekf.filter.EkfResult`.
    """
    ref_v_n = np.asarray(ref_v_n, float)
    std = np.broadcast_to(np.asarray(vel_std, float), ref_v_n.shape)
    meas = Measurements.build(velocities=(np.asarray(ref_t, float), ref_v_n, std))
    o = options or EkfOptions(zupt=False, zaru=False)
    return run_ekf(imu, init, noise, meas, lever=lever, options=o, t_end=t_end)
