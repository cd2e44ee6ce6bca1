"""The factor-graph estimators' entry (:func:`estimate`: ``(flight, init, config)`` in, a
:class:`~fusion.types.Trajectory` out) and ``fusion smooth`` / ``fusion online``.

The file-to-file job (:func:`fusion.pipeline.run`; :func:`fusion.pipeline.run_graph` keeps
the older signature) reads the config
(:func:`fusion.io.kfgins_yaml.load_config`: initial state and its std, IMU noise, lever arm,
gravity / Earth model, the OB_GINS outage keys ``isuseoutage``/``outagetime``/``outagelen``/
``outageperiod`` which drop the GNSS epochs in [T0 + kP, T0 + kP + L)), the IMU and GNSS
files, detects standstills (:mod:`fusion.standstill`: the IMU-variance detector,
confirmed by the GNSS speed) into ``flight.zupt``, runs :func:`estimate` and
writes the ``.nav`` at IMU rate with its ``_std.txt`` (:mod:`fusion.io.navfile`).

Estimators and output
---------------------
``batch`` (``fusion smooth``)
    Levenberg-Marquardt over the whole run: the smoothed trajectory.
``isam2`` (``fusion online``)
    one iSAM2 update per keyframe; the output is **causal**: the trajectory between keyframe
    k and k+1 is predicted from the estimate keyframe k had right after its own update (its
    first estimate), before any later measurement arrived.
``fixed_lag`` (``fusion online --lag SECONDS``)
    the incremental fixed-lag smoother (window ``lag`` s): same causal output, each
    keyframe's first estimate. The lag bounds the work and memory per update (older
    keyframes are marginalized); it changes the output only through the linearization
    of the marginalized past, not by smoothing it (the smoothed window values are not
    causal and are not written).

For the online estimators the per-update times are printed (mean, p50, p99, max [ms]).
With scale-factor states (``graph: scale_states``, by default on for the online estimators
when the config has scale sigmas) the last scale estimates are printed too; the trajectory
has them at every epoch (``gyro_scale``, ``accel_scale``).

Optional ``graph:`` section in the YAML: any :class:`~fusion.graph.GraphOptions` field
(e.g. ``keyframe_dt: 0.5``, ``robust: cauchy``, ``lag: 20``) and the standstill detector's
:class:`~fusion.standstill.StandstillOptions` fields (``standstill: false``,
``standstill_vmax: 0.3``, ...).
"""
from __future__ import annotations

import numpy as np

from fusion.config import build_options
from fusion.graph.smoother import ESTIMATORS, GraphOptions, GraphProblem, solve_graph
from fusion.standstill import StandstillOptions
from fusion.types import sensor_table


def options_from_dict(d: dict | None, **over):
    """(:class:`GraphOptions`, :class:`StandstillOptions`) from a ``graph:`` mapping
    (:func:`fusion.config.build_options`); a bad option raises
    :class:`~fusion.errors.OptionError` naming it."""
    return build_options((GraphOptions, StandstillOptions), d, "graph", **over)


def latency_stats(update_ms) -> dict:
    """mean, p50, p99, max of per-update times [ms]."""
    a = np.asarray(update_ms, float)
    if not len(a):
        return dict(mean=0.0, p50=0.0, p99=0.0, max=0.0)
    return dict(mean=float(a.mean()), p50=float(np.percentile(a, 50)), p99=float(np.percentile(a, 99)),
                max=float(a.max()))


def std_table(traj):
    """The ``_std.txt`` rows of a graph trajectory, one per keyframe segment: the
    sensor-error estimates (bias proper, and the scale factors with scale states) and the
    NED standard deviations where the run computed them (``marginals``); NaN for what the
    run did not estimate (:func:`fusion.io.navfile.sensor_table`). None without keyframes."""
    kf = traj.meta.get("keyframes")
    if kf is None or len(traj.t) == 0 or traj.gyro_bias is None:
        return None
    return sensor_table(traj, np.asarray(kf.t[:-1], float))


def estimate(flight, init, config, options: GraphOptions | None = None, estimator: str = "batch",
             consume: bool = False):
    """The factor graph on a prepared flight: ``estimator`` "batch", "isam2" or "fixed_lag"
    (:func:`fusion.graph.smoother.solve_graph` on a :class:`GraphProblem` started from ``init``,
    an :class:`~fusion.types.InitialState`), standstill factors on ``flight.zupt`` (the
    detector is not re-run here).

    Returns the :class:`~fusion.types.Trajectory`; ``meta["stats"]`` has the timings,
    ``update_ms`` and ``latency`` (online), ``meta["std_table"]`` the ``_std.txt`` rows.
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r}; choose one of {ESTIMATORS}")
    problem = GraphProblem(flight, config, options, estimator=estimator, init=init)
    traj = solve_graph(flight, config, options, estimator, problem=problem, consume=consume)
    st = traj.meta["stats"]
    if estimator != "batch":
        st["latency"] = latency_stats(st.get("update_ms", ()))
    traj.meta["std_table"] = std_table(traj)
    return traj


#: graph ``solve`` under the name the issue tracker asked for (the estimator entry)
solve = estimate
