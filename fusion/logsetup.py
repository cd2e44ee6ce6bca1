"""Recorded logs without a YAML config: thin wrappers over :mod:`fusion.pipeline`, kept so
existing callers keep running (new code: :func:`fusion.pipeline.load` /
:func:`fusion.pipeline.estimate` / :func:`fusion.io.navfile.write_result`).

The set-up is split into stages of their own: GNSS preparation (:mod:`fusion.gnssprep`),
standstill detection (:func:`fusion.standstill.imu_gnss_intervals`), alignment
(:func:`fusion.alignment.align_log`); the module docstring of :mod:`fusion.pipeline`
describes how a log is set up.

* :func:`setup_from_log` ``(path, grade, overrides) -> (flight, config)``: ``config.init_*``
  hold the initial state (``InitialState.from_config(config)``), ``flight.heights`` the baro
  heights (also ``config.extra["heights"]`` for older callers), ``flight.zupt`` the
  standstills;
* :func:`run_ekf_on_log` ``(flight, config, smooth) -> (EkfResult, Trajectory)``;
* :func:`run_log` ``(path, estimator, out_path, ...)``: ``estimator`` one of
  :data:`ESTIMATORS` (``"online"`` is iSAM2, or the fixed-lag smoother with ``lag``).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from fusion import pipeline
from fusion.alignment import GYROCOMPASS_GRADES, heading_fit  # noqa: F401 (re-exported)
from fusion.gnssprep import latency_from_velocity
from fusion.pipeline import GRAPH_DEFAULTS, SETUP_DEFAULTS, load  # noqa: F401 (re-exported)
from fusion.standstill import flags_from_intervals, runs_to_intervals
from fusion.types import InitialState

DEG = np.pi / 180.0
ESTIMATORS = ("navigate", "filter", "smooth", "online")

#: the runs of true flags as (K, 2) intervals (:func:`fusion.standstill.runs_to_intervals`)
intervals = runs_to_intervals


def setup_from_log(path, grade: str = "consumer", overrides: dict | None = None, quiet: bool = False):
    """Read the log at ``path`` and set it up from the log alone: :func:`fusion.pipeline.load`.

    Returns ``(flight, config)``: ``flight.meta["warnings"]`` lists what the log lacks,
    ``flight.meta["setup"]`` how the start was found (static stretch, heading method, ...),
    ``flight.zupt`` the detected standstill intervals, ``flight.heights`` baro heights.
    """
    flight, _, cfg = load(path, grade, overrides)
    cfg.extra["heights"] = flight.heights
    return flight, cfg


def _flight_init(flight, cfg):
    if "input" not in flight.meta:          # a flight set up elsewhere: treat it as a log's
        flight.meta["input"] = "log"
    if flight.heights is None and cfg.extra.get("heights") is not None:
        flight.heights = cfg.extra["heights"]
    return InitialState.from_config(cfg)


def default_ekf_options(cfg):
    """EKF options of a log run (``cfg.ekf``, built by :func:`fusion.pipeline.load`)."""
    return cfg.ekf


def static_flags(flight, cfg):
    """Per-IMU-sample standstill flags from ``flight.zupt`` (the set-up's detector)."""
    return flags_from_intervals(flight.imu.t, flight.zupt)


def run_ekf_on_log(flight, cfg, smooth: bool = False):
    """The EKF (and RTS with ``smooth``) on a set-up log: ``(EkfResult, Trajectory)``."""
    traj = pipeline.estimate("filter_rts" if smooth else "filter", flight, _flight_init(flight, cfg), cfg)
    return traj.meta["ekf_result"], traj


def estimate_gnss_latency(flight, cfg, lags=np.arange(-0.1, 0.61, 0.02), min_speed: float = 3.0):
    """GNSS latency behind the IMU clock [s] from the log itself (an EKF + RTS on GNSS
    positions only, then :func:`fusion.gnssprep.latency_from_velocity`)."""
    g = flight.gnss
    if g is None or g.vel_n is None or len(g) < 50:
        return None
    f2 = dataclasses.replace(flight, gnss=dataclasses.replace(g, vel_n=None, vel_std=None))
    try:
        _, tr = run_ekf_on_log(f2, cfg, smooth=True)
    except Exception:                                    # noqa: BLE001 - a helper estimate only
        return None
    return latency_from_velocity(g, tr, lags, min_speed)


def run_log(path, estimator: str, out_path, grade: str = "consumer", overrides: dict | None = None,
            smooth: bool = False, lag: float | None = None, quiet: bool = False):
    """Set up from the log, run ``estimator``, write ``out_path`` (.nav) and its ``_std.txt``:
    :func:`fusion.pipeline.run`.

    estimator : ``"navigate"``, ``"filter"`` (RTS-smoothed with ``smooth``), ``"smooth"``
        (batch graph), ``"online"`` (iSAM2 with causal output, or fixed lag with ``lag`` [s]).
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r}; choose one of {ESTIMATORS}")
    name = {"navigate": "navigate", "filter": "filter_rts" if smooth else "filter", "smooth": "smooth",
            "online": "isam2" if lag is None else "fixed_lag"}[estimator]
    return pipeline.run(path, name, out_path, grade=grade, overrides=overrides, quiet=quiet, lag=lag)
