"""``fusion smooth`` / ``fusion online``: the factor graph from a KF-GINS config.

:func:`run_graph` mirrors :func:`fusion.ekf.run.run_filter`: it reads the config
(:func:`fusion.io.kfgins_yaml.load_config`: initial state and its std, IMU noise, lever arm,
gravity / Earth model, the OB_GINS outage keys ``isuseoutage``/``outagetime``/``outagelen``/
``outageperiod`` which drop the GNSS epochs in [T0 + kP, T0 + kP + L)), the IMU and GNSS
files, detects standstills (:mod:`fusion.graph.standstill`: the EKF's IMU-variance detector,
confirmed by the GNSS speed) into ``flight.zupt``, runs :func:`fusion.graph.smooth` and
writes the ``.nav`` at IMU rate.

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
:class:`~fusion.graph.standstill.StandstillOptions` fields (``standstill: false``,
``standstill_vmax: 0.3``, ...).
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from fusion.errors import OptionError, section_error

from fusion.graph.smoother import GraphOptions
from fusion.graph.standstill import StandstillOptions


def options_from_dict(d: dict | None, **over):
    """(:class:`GraphOptions`, :class:`StandstillOptions`) from a ``graph:`` mapping; a bad
    option raises :class:`~fusion.errors.OptionError` naming it."""
    go, so = GraphOptions(**over), StandstillOptions()
    sn = StandstillOptions.names()
    for k, v in (d or {}).items():
        o = so if k in sn else go
        if not hasattr(o, k):
            raise OptionError(k, "unknown graph option")
        cur = getattr(o, k)
        try:
            if cur is None and v is not None:       # an optional option: its annotated type
                ann = str(type(o).__dataclass_fields__[k].type)
                kind = next((t for t in ("bool", "int", "float") if ann.startswith(t)), None)
                if kind == "bool" and not isinstance(v, (bool, int)):
                    raise ValueError
                val = {"bool": bool, "int": int, "float": float}.get(kind, lambda x: x)(v)
            elif v is None or cur is None or isinstance(v, dict):
                val = v
            elif isinstance(cur, bool):
                if not isinstance(v, (bool, int)):
                    raise ValueError
                val = bool(v)
            elif isinstance(cur, tuple):
                val = tuple(float(x) for x in v)
            elif isinstance(cur, (int, float)):
                val = type(cur)(v)
            else:
                val = v
        except (TypeError, ValueError):
            want = type(o).__dataclass_fields__[k].type if cur is None else f"{type(cur).__name__} like {cur!r}"
            raise OptionError(k, f"expected {want}, got {v!r}") from None
        setattr(o, k, val)
    return go, so


def latency_stats(update_ms) -> dict:
    """mean, p50, p99, max of per-update times [ms]."""
    a = np.asarray(update_ms, float)
    if not len(a):
        return dict(mean=0.0, p50=0.0, p99=0.0, max=0.0)
    return dict(mean=float(a.mean()), p50=float(np.percentile(a, 50)), p99=float(np.percentile(a, 99)),
                max=float(a.max()))


def load_flight(cfg, standstill: StandstillOptions | None = None):
    """IMU, GNSS (outages dropped), standstill intervals of a config: (Flight, dropped epochs)."""
    from fusion.graph.standstill import standstill_intervals
    from fusion.pipeline import read_inputs
    from fusion.types import Flight

    imu, gnss, n_out = read_inputs(cfg)
    t1 = cfg.end_time if np.isfinite(cfg.end_time) and cfg.end_time > 0 else np.inf
    zupt = standstill_intervals(imu, cfg.noise, gnss, standstill, t_start=cfg.start_time, t_end=t1,
                                lat=float(np.asarray(cfg.init_pos, float)[0]),
                                gyro_bias_std=np.maximum(np.max(cfg.noise.gb_std), np.max(cfg.init_gyro_bias_std)))
    fl = Flight(imu, gnss, zupt=zupt, meta=dict(antlever=np.asarray(cfg.antlever, float), source=str(cfg.source)))
    return fl, n_out


def write_companion(out_path, traj):
    """``OUT_std.txt`` beside the ``.nav`` in the EKF's layout (:func:`fusion.ekf.run.write_std`),
    one row per keyframe segment: the sensor-error estimates (bias proper, and the scale
    factors with scale states) and the NED standard deviations where the run computed them
    (``marginals``); NaN for what the run did not estimate. ``fusion report`` reads it."""
    from fusion.ekf.run import std_path, write_std
    kf = traj.meta.get("keyframes")
    if kf is None or len(traj.t) == 0 or traj.gyro_bias is None:
        return None
    idx = np.clip(np.searchsorted(traj.t, np.asarray(kf.t[:-1], float), side="right"), 0, len(traj.t) - 1)
    idx = np.unique(idx)
    K = len(idx)
    none = np.full((len(traj.t), 3), np.nan)          # no scale states: no estimate
    gs = traj.gyro_scale if traj.gyro_scale is not None else none
    sa = traj.accel_scale if traj.accel_scale is not None else none
    x = np.column_stack([traj.gyro_bias[idx], traj.accel_bias[idx], gs[idx], sa[idx]])
    std = np.full((K, 21), np.nan)
    for j, a in enumerate((traj.pos_std, traj.vel_std, traj.att_std)):
        if a is not None:
            std[:, 3 * j:3 * j + 3] = np.asarray(a)[idx]
    path = std_path(out_path)
    write_std(path, traj.t[idx], std, x, {}, {})
    return path


def run_graph(config_path, out_path, estimator: str = "batch", lag: float | None = None, quiet: bool = False,
              options: GraphOptions | None = None):
    """Run the factor graph on a KF-GINS-style config and write ``out_path`` (.nav, IMU rate).

    ``estimator``: "batch", "isam2" or "fixed_lag" (``lag`` [s] overrides the config's
    ``graph: lag``). Online estimators write the causal output (see the module docstring).
    ``options`` replaces the config's ``graph:`` section (standstill settings still from it).

    Returns the written :class:`~fusion.types.Trajectory`; ``meta["stats"]`` has the
    timings, ``update_ms`` (per-update times, online) and ``latency`` (their statistics).
    """
    t_wall = time.perf_counter()
    from fusion.graph.smoother import ESTIMATORS, release_heap, smooth
    from fusion.io.i2nav import write_nav
    from fusion.io.kfgins_yaml import load_config

    if estimator not in ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r}; choose one of {ESTIMATORS}")
    cfg = load_config(config_path)
    try:
        go, so = options_from_dict(cfg.extra.get("sections", {}).get("graph", {}))
    except OptionError as err:
        raise section_error(err, cfg, "graph") from None
    if options is not None:
        go = options
    go = dataclasses.replace(go)
    if lag is not None:
        go.lag = float(lag)
    if estimator != "batch":
        go.output = "causal"
    flight, n_out = load_flight(cfg, so)
    if estimator == "batch":   # gross GNSS outliers removed first (fusion.gnss_screen): the batch has no gating
        from fusion.gnss_screen import screen_gnss
        flight.gnss = screen_gnss(flight.gnss, flight.imu, lever=cfg.antlever, quiet=quiet).gnss
    traj = smooth(flight, cfg, go, estimator, consume=True)
    st = traj.meta["stats"]
    st["gnss_outage_epochs"] = n_out
    st["standstills"] = zs = flight.zupt
    del flight                      # the IMU data is not needed for writing: lower peak memory
    release_heap()
    if estimator != "batch":
        st["latency"] = latency_stats(st.get("update_ms", ()))
    write_nav(out_path, traj)
    write_companion(out_path, traj)
    wall = time.perf_counter() - t_wall
    st["t_wall"] = wall
    if not quiet:
        n = len(traj.t)
        name = {"batch": "batch smoother", "isam2": "iSAM2 (causal)",
                "fixed_lag": f"fixed-lag {go.lag:g} s (causal)"}[estimator]
        msg = (f"{name}: {n} IMU samples, {st['keyframes']} keyframes in {wall:.2f} s ({n / wall:,.0f} samples/s)"
               + (f"; {len(zs)} standstills ({float(np.sum(zs[:, 1] - zs[:, 0])):.0f} s)" if len(zs) else "")
               + (f"; {n_out} GNSS epochs dropped (outages)" if n_out else "")
               + (f"; recoveries {len(st['recoveries'])}" if st.get("recoveries") else ""))
        if estimator != "batch":
            la = st["latency"]
            msg += (f"\n  update latency [ms]: mean {la['mean']:.3f}, p50 {la['p50']:.3f}, p99 {la['p99']:.3f}, "
                    f"max {la['max']:.3f}")
        if traj.gyro_scale is not None and len(traj.t):
            f = lambda a: " ".join(f"{x * 1e6:.0f}" for x in a)  # noqa: E731
            msg += (f"\n  scale factors at the end [ppm]: accel {f(traj.accel_scale[-1])}, "
                    f"gyro {f(traj.gyro_scale[-1])}")
        print(msg + f" -> {out_path}")
    return traj
