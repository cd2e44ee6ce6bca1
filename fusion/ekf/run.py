"""``fusion filter CONFIG.yaml --out OUT.nav [--smooth]``: the EKF from a KF-GINS config.

:func:`estimate` is the EKF's estimator entry (``(flight, init, config)`` of
:func:`fusion.pipeline.load` in, the :class:`~fusion.ekf.filter.EkfResult` out);
the file-to-file job is :func:`fusion.pipeline.run` (``"filter"`` / ``"filter_rts"``;
:func:`fusion.pipeline.run_filter` keeps the older signature). This module imports nothing
from the pipeline or ``io`` (the layers of ARCHITECTURE.md).

Outputs
-------
``OUT.nav``
    the trajectory at IMU rate (RTS-smoothed with ``smooth``), KF-GINS ``.nav`` format.
``OUT_std.txt`` (next to it, ``OUT`` without its suffix; :mod:`fusion.io.navfile`)
    one line per covariance step (forward; at most ``std_rate`` [Hz], default 10) or
    smoother node (smoothed): NED std, sensor-error estimates and their std, and a last
    comment line with the accepted / rejected measurement counts.

The config's ``odometer`` (:class:`fusion.odometer.OdometerOptions`, from its ``odometer:`` /
``nhc:`` sections) goes to :func:`~fusion.ekf.filter.run_ekf`.

Optional ``ekf:`` section in the YAML: any :class:`~fusion.ekf.filter.EkfOptions` field
(e.g. ``zupt: false``, ``cov_every: 20``, ``gate_prob: 0``, ``estimate_lever: true`` with
``lever_std: 0.3``: the config's ``antlever`` is then the initial lever-arm estimate).
"""
from __future__ import annotations

import dataclasses
import copy

import numpy as np

from fusion.ekf.filter import EkfOptions, Measurements, run_ekf
from fusion.ekf.ieks import ieks_smooth
from fusion.ekf.rts import rts_smooth
from fusion.gnssprep import in_window
from fusion.standstill import flags_from_intervals



def ekf_measurements(flight, config):
    """The EKF's measurements: GNSS in the window (outages already dropped), and the baro
    heights with the GNSS vertical sigma widened (``meta["gnss_down_std_with_heights"]``)."""
    if flight.meta.get("input") == "log":
        g = in_window(flight.gnss, config.start_time, config.end_time)
    else:
        g = flight.gnss
    heights = flight.heights
    if heights is not None and g is not None:
        ps = np.array(g.pos_std, float)
        ps[:, 2] = np.maximum(ps[:, 2], flight.meta.get("gnss_down_std_with_heights", 0.0))
        g = dataclasses.replace(g, pos_std=ps)
    return Measurements.build(g, heights=heights)


def rts_config(config):
    """``config`` with the plain RTS smoother (``ekf: smoother_iterations`` 0), for helper
    estimates (GNSS latency calibration) that must not change with the smoother option."""
    if config.ekf is None or not config.ekf.smoother_iterations:
        return config
    c = copy.copy(config)
    c.ekf = dataclasses.replace(config.ekf, smoother_iterations=0)
    return c


def estimate(flight, init, config, smooth: bool = False):
    """The EKF (and RTS with ``smooth``; the iterated smoother of :mod:`fusion.ekf.ieks`
    with ``ekf: smoother_iterations`` > 0) on a prepared flight: the
    :class:`~fusion.ekf.filter.EkfResult` (``.smoothed`` set with ``smooth``).

    Standstills come from the flight's intervals, as per-sample flags: a log's
    ``flight.zupt`` (the set-up's detector: still IMU and slow GNSS), a config's
    ``flight.still`` (the IMU-only detector at the ``ekf: standstill_*`` settings, outages
    included: the filter's own gates decide, :mod:`fusion.standstill`). A flight without
    them (built by hand) gets the same detector inside :func:`run_ekf`."""
    opts = config.ekf if config.ekf is not None else EkfOptions(gravity_model=config.gravity_model,
                                                                earth_model=config.earth_model)
    static = None
    if opts.zupt and flight.meta.get("input") == "log":
        static = flags_from_intervals(flight.imu.t, flight.zupt)
    elif opts.zupt and flight.still is not None:
        static = flags_from_intervals(flight.imu.t, flight.still)
    meas = ekf_measurements(flight, config)
    res = run_ekf(flight.imu, init, config.noise, meas, lever=config.antlever,
                  options=opts, t_end=config.end_time, store_nodes=smooth, static=static,
                  odometer=getattr(config, "odometer", None))
    res.meta["gnss_outage_epochs"] = flight.meta.get("gnss_outage_epochs", 0)
    res.smoothed = rts_smooth(res) if smooth else None
    if smooth and opts.smoother_iterations:
        res.smoothed = ieks_smooth(res, flight.imu, init, config.noise, meas, lever=config.antlever, options=opts,
                                   static=static, t_end=config.end_time, iterations=int(opts.smoother_iterations),
                                   odometer=getattr(config, "odometer", None), robust_k=opts.smoother_robust_k)
    return res

