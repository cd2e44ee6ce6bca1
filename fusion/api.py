"""The Python API for notebooks and scripts: one call per estimator, a
:class:`~fusion.types.Trajectory` (with its standard deviations) back, no files written.

>>> import fusion
>>> traj = fusion.smooth("data/px4_fixedwing/InputFilesPX4_flow.zip", grade="consumer")
>>> df = traj.to_dataframe()                                          # doctest: +SKIP

Every function takes a recorded log (PX4 ``.ulg``, ArduPilot ``.bin`` / ``.mat``,
InertialNav zip, ...) or a KF-GINS YAML config, like the ``fusion`` command. These names
are re-exported lazily from :mod:`fusion` (``import fusion`` stays light: nothing below is
imported until first used).
"""
from __future__ import annotations

from pathlib import Path

__all__ = ["navigate", "filter", "smooth", "online", "read_trajectory", "export", "write_report"]


def _is_config(source) -> bool:
    return Path(source).suffix.lower() in (".yaml", ".yml")


def _estimate(source, estimator: str, grade: str = "consumer", overrides=None, rts: bool = False, lag=None,
              marginals: bool = True, graph=None):
    """The one adapter to today's set-up (:func:`fusion.logsetup.setup_from_log` for a log,
    the config readers for a YAML) and estimators; returns a Trajectory with std where the
    estimator gives them."""
    import copy

    import numpy as np

    from fusion.errors import InputError
    from fusion.graph.run import load_flight, options_from_dict
    p = Path(source)
    if _is_config(p):
        if overrides:
            raise InputError("overrides act on logs only (edit the config's keys)", p)
        from fusion.io.kfgins_yaml import load_config
        cfg = load_config(p)
        _, so = options_from_dict(cfg.extra.get("sections", {}).get("graph", {}))
        flight, _ = load_flight(cfg, so)
        week = 0
    else:
        from fusion.logsetup import _gnss_in_window, setup_from_log
        flight, cfg = setup_from_log(p, grade, overrides, quiet=True)
        flight = copy.copy(flight)
        flight.gnss = _gnss_in_window(flight, cfg)
        week = int(flight.meta.get("gps_week", 0) or 0)
    if estimator == "navigate":
        from fusion import strapdown
        from fusion.types import ImuData
        imu = flight.imu
        imu = ImuData(imu.t, imu.dtheta - np.outer(imu.dt, cfg.init_gyro_bias), imu.dvel, None, imu.t0)
        imu = imu.slice(cfg.start_time, cfg.end_time)
        pos = cfg.init_pos
        traj = strapdown.navigate(imu, dict(t=cfg.start_time, lat=pos[0], lon=pos[1], h=pos[2], v_n=cfg.init_vel,
                                            euler=cfg.init_att), earth_model=cfg.earth_model,
                                  gravity_model=cfg.gravity_model)
    elif estimator == "filter":
        if _is_config(p):
            from fusion.ekf.filter import EkfOptions, InitialState, Measurements, run_ekf
            opts = EkfOptions.from_dict(cfg.extra.get("sections", {}).get("ekf", {}), gravity_model=cfg.gravity_model,
                                        earth_model=cfg.earth_model)
            res = run_ekf(flight.imu, InitialState.from_config(cfg), cfg.noise, Measurements.build(flight.gnss),
                          lever=cfg.antlever, options=opts, t_end=cfg.end_time, store_nodes=rts)
            if rts:
                from fusion.ekf.rts import smooth as rts_smooth
                res.smoothed = rts_smooth(res)
        else:
            from fusion.logsetup import run_ekf_on_log
            res, _ = run_ekf_on_log(flight, cfg, smooth=rts)
        traj = (res.smoothed if rts else res).trajectory(with_std=True)
        traj.meta.update(accepted=res.accepted, rejected=res.rejected)
    else:
        from fusion.graph.smoother import smooth as graph_smooth
        gopt = dict(cfg.extra.get("sections", {}).get("graph", {}))
        gopt.update(graph or {})
        if estimator == "smooth":
            est = "batch"
            gopt.setdefault("marginals", marginals)
        else:
            est = "isam2" if lag is None else "fixed_lag"
            gopt["output"] = "causal"
            if lag is not None:
                gopt["lag"] = float(lag)
        go, _ = options_from_dict(gopt)
        try:
            traj = graph_smooth(flight, cfg, go, estimator=est)
        except RuntimeError as e:            # GTSAM: marginals of a near-indeterminate graph
            if not go.marginals or "Indeterminate" not in str(e):
                raise
            import dataclasses
            import warnings
            msg = ("keyframe marginals failed (indeterminate linear system: a state the data do not "
                   "determine, e.g. the heading of a log without motion); the trajectory has no std")
            warnings.warn(msg, stacklevel=3)
            traj = graph_smooth(flight, cfg, dataclasses.replace(go, marginals=False), estimator=est)
            traj.meta.setdefault("warnings", []).append(msg)
    if week:
        traj.week = week
    traj.meta.setdefault("source", str(p))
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
    from fusion.io.i2nav import read_nav
    return read_nav(path)


def export(traj, fmt: str, out_path, rate=None):
    """Write ``traj`` as ``csv``, ``kml``, ``gpx`` or ``geojson`` (:mod:`fusion.io.export`)."""
    from fusion.io.export import export as _export
    return _export(traj, fmt, out_path, rate=rate)


def write_report(results, reference, out_dir, labels=None):
    """Figures and a summary of ``.nav`` results against a reference (``fusion report``;
    :func:`fusion.report.report`). Returns the summary dict.

    (Named ``write_report``: ``fusion.report`` is the module behind it.)
    """
    from fusion.report import report
    return report(list(results) if isinstance(results, (list, tuple)) else [results], reference, out_dir,
                  labels=labels, quiet=True)
