"""The Python API for notebooks and scripts: one call per estimator, a
:class:`~fusion.types.Trajectory` (with its standard deviations) back, no files written.

>>> import fusion
>>> traj = fusion.smooth("data/px4_fixedwing/InputFilesPX4_flow.zip", grade="consumer")
>>> df = traj.to_dataframe()                                          # doctest: +SKIP

Every function takes a recorded log (PX4 ``.ulg``, ArduPilot ``.bin`` / ``.mat``,
InertialNav zip, ...) or a KF-GINS YAML config, like the ``fusion`` command. These names
are re-exported lazily from :mod:`fusion` (``import fusion`` stays light: nothing below is
imported until first used); the graph (GTSAM) and the report's and validation's figures
(matplotlib) are imported by the functions that use them.
"""
from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

from fusion.io.export import export as _export
from fusion.io.i2nav import read_nav
from fusion.pipeline import estimate, load

__all__ = ["navigate", "filter", "smooth", "online", "read_trajectory", "export", "write_report", "write_validation"]


def _estimate(source, estimator: str, grade: str = "consumer", overrides=None, rts: bool = False, lag=None,
              marginals: bool = True, graph=None):
    """The one adapter to the pipeline (:func:`fusion.pipeline.load`, then
    :func:`fusion.pipeline.estimate`); returns a Trajectory with std where the estimator
    gives them (the EKF's covariance; the batch graph's keyframe marginals)."""
    flight, init, cfg = load(Path(source), grade, overrides)
    if estimator == "navigate":
        traj = estimate("navigate", flight, init, cfg)
    elif estimator == "filter":
        res = estimate("filter_rts" if rts else "filter", flight, init, cfg).meta["ekf_result"]
        traj = (res.smoothed if rts else res).trajectory(with_std=True)
        traj.meta.update(accepted=res.accepted, rejected=res.rejected)
    else:
        from fusion.graph.smoother import GraphOptions
        go = dataclasses.replace(cfg.graph or GraphOptions(), **(graph or {}))
        name = "smooth" if estimator == "smooth" else ("isam2" if lag is None else "fixed_lag")
        if name == "smooth":
            go.marginals = marginals
        try:
            traj = estimate(name, flight, init, cfg, lag=lag, graph_options=go)
        except RuntimeError as e:            # GTSAM: marginals of a near-indeterminate graph
            if not go.marginals or "Indeterminate" not in str(e):
                raise
            msg = ("keyframe marginals failed (indeterminate linear system: a state the data do not "
                   "determine, e.g. the heading of a log without motion); the trajectory has no std")
            warnings.warn(msg, stacklevel=3)
            traj = estimate(name, flight, init, cfg, lag=lag, graph_options=dataclasses.replace(go, marginals=False))
            traj.meta.setdefault("warnings", []).append(msg)
    week = int(flight.meta.get("gps_week", 0) or 0)
    if week:
        traj.week = week
    traj.meta.setdefault("source", str(source))
    traj.meta["estimator"] = estimator + (" + RTS" if rts else "")
    traj.meta["setup"] = flight.meta.get("setup")
    traj.meta["gnss"] = flight.gnss
    return traj


def navigate(source, grade: str = "consumer", overrides=None):
    """Free-inertial navigation (strapdown, memo figs 5/7/9) from the aligned initial state.

    Parameters
    ----------
    source : str or Path
        A recorded log or a KF-GINS YAML config.
    grade : {"navigation", "tactical", "industrial", "consumer"}
        IMU noise preset for a log.
    overrides : dict, optional
        Set-up overrides for a log, as ``fusion ... --set KEY=VALUE`` (SI units).

    Returns
    -------
    Trajectory
        At IMU rate, no standard deviations (the strapdown propagates none).
    """
    return _estimate(source, "navigate", grade, overrides)


def filter(source, grade: str = "consumer", overrides=None, rts: bool = True):  # noqa: A001 (fusion.filter)
    """The 21-state error-state Kalman filter (memo appendix A), RTS-smoothed by default.

    Parameters
    ----------
    source, grade, overrides
        As in :func:`navigate`.
    rts : bool
        Add the Rauch-Tung-Striebel backward pass (``False``: the causal forward filter).

    Returns
    -------
    Trajectory
        At IMU rate with ``pos_std`` [m], ``vel_std`` [m/s], ``att_std`` [rad] and the sensor
        errors (gyro / accelerometer bias and scale factors); ``meta["accepted"]`` and
        ``meta["rejected"]`` count the measurement updates.
    """
    return _estimate(source, "filter", grade, overrides, rts=rts)


def smooth(source, grade: str = "consumer", overrides=None, marginals: bool = True, graph=None):
    """The batch factor-graph smoother (GTSAM Levenberg-Marquardt, rotating-Earth preintegration).

    Parameters
    ----------
    source, grade, overrides
        As in :func:`navigate`.
    marginals : bool
        Compute the keyframe standard deviations (``pos_std``, ``vel_std``, ``att_std``).
    graph : dict, optional
        :class:`fusion.graph.GraphOptions` fields, e.g. ``{"keyframe_dt": 0.5}``.

    Returns
    -------
    Trajectory
        At IMU rate, with the sensor-error estimates and (``marginals``) standard deviations.
    """
    return _estimate(source, "smooth", grade, overrides, marginals=marginals, graph=graph)


def online(source, grade: str = "consumer", overrides=None, lag=10.0, graph=None):
    """Causal factor-graph navigation: iSAM2 (``lag=None``) or the fixed-lag smoother.

    Parameters
    ----------
    source, grade, overrides, graph
        As in :func:`smooth`.
    lag : float or None
        Fixed-lag window [s]; ``None`` for iSAM2 over the whole run.

    Returns
    -------
    Trajectory
        Each keyframe's first estimate propagated to IMU rate (what a real-time system had);
        ``meta["stats"]`` has the per-update latencies.
    """
    return _estimate(source, "online", grade, overrides, lag=lag, graph=graph)


def read_trajectory(path):
    """A ``.nav`` file (KF-GINS / OB_GINS / fusion output) as a :class:`~fusion.types.Trajectory`."""
    return read_nav(path)


def export(traj, fmt: str, out_path, rate=None):
    """Write ``traj`` as ``csv``, ``kml``, ``gpx`` or ``geojson`` (:mod:`fusion.io.export`)."""
    return _export(traj, fmt, out_path, rate=rate)


def write_report(results, reference, out_dir, labels=None):
    """Figures and a summary of ``.nav`` results against a reference (``fusion report``;
    :func:`fusion.report.report`). Returns the summary dict.

    (Named ``write_report``: ``fusion.report`` is the module behind it.)
    """
    from fusion.report import report
    return report(list(results) if isinstance(results, (list, tuple)) else [results], reference, out_dir,
                  labels=labels, quiet=True)


def write_validation(source, out_dir, outage=None, estimators=None, grade: str = "consumer", overrides=None,
                     lag: float = 10.0):
    """Score estimators on GNSS withheld in outages (``fusion validate``;
    :func:`fusion.validate.validate`): writes ``validate.md`` / ``.json`` / ``.png`` into
    ``out_dir`` and returns the summary dict, with the estimates (``summary["estimates"]``:
    name -> Trajectory) and the withheld fixes (``summary["withheld"]``).

    Parameters
    ----------
    source : a recorded log or a KF-GINS YAML config.
    outage : ``(T0, LEN, PERIOD)`` [s], T0 from the start of the data; default by grade.
    estimators : names of :data:`fusion.validate.ESTIMATORS` (default: batch, EKF + RTS, EKF
        forward, fixed lag).

    (Named ``write_validation``: ``fusion.validate`` is the module behind it.)
    """
    from fusion.validate import DEFAULT_ESTIMATORS, validate
    return validate(source, out_dir, outage=outage, estimators=estimators or DEFAULT_ESTIMATORS, grade=grade,
                    overrides=overrides, lag=lag, quiet=True, keep_estimates=True)
