#!/usr/bin/env python3
"""Online estimators on the shared real logs, scored on GNSS they never saw.

For each log and outage pattern: the log is set up as ``fusion`` does it
(:func:`fusion.logsetup.setup_from_log`, from the log alone), then the GNSS fixes inside
the outages (:func:`fusion.metrics.outage_mask`) are removed from ``flight.gnss`` and the
estimators run on that copy:

* ``ekf``    the EKF forward (:func:`fusion.logsetup.run_ekf_on_log`),
* ``isam2``  iSAM2, causal output (each keyframe's estimate when it was newest, predicted
  through the IMU between keyframes),
* ``lag``    the fixed-lag smoother (``--lag``, 10 s), causal output,
* ``lagS``   the same run's smoothed output (each keyframe as it leaves the window),
* ``batch``  the batch smoother (all remaining fixes).

Score (a small private scorer; ``fusion validate`` is the official one): per outage, the
largest horizontal distance between the withheld fixes and the estimate at the antenna
(IMU position plus ``R_nb @ lever``, interpolated at the fix times); mean and max over the
outages; and the RMS horizontal residual on the fixes the estimator saw.

``--attitude`` (logs with a post-processed pose, comma2k19): instead, every estimator on the
log with all its GNSS, its roll / pitch / yaw error against the pose 3 s after the start
and the RMS over the log [deg] (the pose is the reference for attitude on that log, not for
position). ``--setup KEY=VALUE`` passes set-up knobs (e.g. ``--setup heading_window=3``).

Usage::

    python scripts/online_real.py [--logs px4,f450,...] [--est ekf,isam2,lag,lagS,batch]
        [--lag 10] [--pattern issue|30] [--set graph.KEY=VALUE ...] [--setup KEY=VALUE ...]
        [--attitude]
"""
from __future__ import annotations

import argparse
import copy
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fusion import earth  # noqa: E402
from fusion.attitude import euler_to_dcm  # noqa: E402
from fusion.metrics import outage_mask  # noqa: E402

D = "/work/shared/data"
#: name: (log path, set-up overrides, {pattern: (first outage [s from t_ref], length, period)},
#: t_ref: "start" = the log's first IMU time, or an absolute time)
LOGS = {
    "px4": (f"{D}/inertialnav/InputFilesPX4_flow.zip", {}, "start",
            {"issue": (30.0, 20.0, 40.0), "30": (30.0, 30.0, 50.0)}),
    "f450": (f"{D}/inertialnav/f450_glitch_log.zip", {"end_time": 117.0}, "start",
             {"issue": (30.0, 15.0, 35.0), "30": (30.0, 30.0, 45.0)}),
    "quad106": (f"{D}/inertialnav/quad106.zip", {}, "start",
                {"issue": (30.0, 20.0, 60.0), "30": (30.0, 30.0, 60.0)}),
    "testlog2": (f"{D}/inertialnav/TestLog2.mat", {}, 511420.0,
                 {"issue": (0.0, 20.0, 60.0), "30": (0.0, 30.0, 60.0)}),
    "comma": (f"{D}/comma2k19_example1/segment", {}, "start",
              {"issue": (15.0, 15.0, 30.0), "30": (15.0, 30.0, 45.0)}),
    # TestLog2's ~170 s on the ground before take-off: a still vehicle, GNSS noise only
    "still": (f"{D}/inertialnav/TestLog2.mat", {"end_time": 511395.0}, 511216.68,
              {"issue": (40.0, 15.0, 35.0), "30": (40.0, 30.0, 50.0)}),
}


def withhold(flight, cfg, pattern):
    """Copy of ``flight`` without the fixes of the outages; returns (flight, withheld GnssData,
    outage windows [(t_first_withheld, t_last_withheld)])."""
    t0, L, P = pattern
    g = flight.gnss
    m = outage_mask(g.t, t0, L, P)
    m &= (g.t > cfg.start_time) & (g.t <= cfg.end_time)
    fl = copy.copy(flight)
    fl.gnss = g.select(~m)
    out = g.select(m)
    k = np.floor((out.t - t0) / P + 1e-6).astype(int)
    wins = [(out.t[k == i].min(), out.t[k == i].max(), i) for i in np.unique(k)]
    return fl, out, wins, k


def antenna_ne(traj, lever, t):
    """Antenna lat, lon [rad] of ``traj`` at times ``t`` (linear interpolation of lat, lon and
    of the NED lever arm)."""
    lat = np.interp(t, traj.t, traj.lat)
    lon = np.interp(t, traj.t, traj.lon)
    R = euler_to_dcm(*(np.interp(t, traj.t, np.unwrap(traj.euler[:, i])) for i in range(3)))
    l_n = R @ np.asarray(lever, float)
    Rm, Rn = earth.radii(lat)
    h = np.interp(t, traj.t, traj.h)
    return lat + l_n[:, 0] / (Rm + h), lon + l_n[:, 1] / ((Rn + h) * np.cos(lat)), h


def horizontal(traj, lever, g):
    """Horizontal distance [m] from the antenna of ``traj`` to each fix of ``g``."""
    inside = (g.t >= traj.t[0]) & (g.t <= traj.t[-1])
    d = np.full(len(g), np.nan)
    if not inside.any():
        return d
    lat, lon, h = antenna_ne(traj, lever, g.t[inside])
    Rm, Rn = earth.radii(g.lat[inside])
    dn = (lat - g.lat[inside]) * (Rm + g.h[inside])
    de = (lon - g.lon[inside]) * (Rn + g.h[inside]) * np.cos(g.lat[inside])
    d[inside] = np.hypot(dn, de)
    return d


def score(traj, lever, seen, out, k):
    dout = horizontal(traj, lever, out)
    per = np.array([np.nanmax(dout[k == i]) for i in np.unique(k) if np.isfinite(dout[k == i]).any()])
    ds = horizontal(traj, lever, seen)
    ds = ds[np.isfinite(ds)]
    return dict(mean=float(per.mean()), max=float(per.max()), per=per,
                rms_seen=float(np.sqrt(np.mean(ds ** 2))) if len(ds) else np.nan)


def run_graph(fl, cfg, estimator, lag, extra):
    from fusion.graph.run import options_from_dict
    from fusion.graph.smoother import solve_graph
    from fusion.gnssprep import in_window
    gopt = dict(cfg.extra.get("sections", {}).get("graph", {}))
    gopt.update(extra)
    if estimator != "batch":
        gopt.setdefault("output", "causal")
        gopt["lag"] = float(lag)
    f2 = copy.copy(fl)
    f2.gnss = in_window(fl.gnss, cfg.start_time, cfg.end_time)
    return solve_graph(f2, cfg, options_from_dict(gopt)[0], estimator=estimator)


def attitude_errors(traj, truth, t_start, at=3.0):
    """Roll / pitch / yaw error [deg] of ``traj`` against ``truth`` ``at`` s after ``t_start``
    and the RMS over the common span (yaw wrapped to +-180 deg)."""
    t = truth.t[(truth.t >= max(t_start, traj.t[0])) & (truth.t <= traj.t[-1])]
    est = np.stack([np.interp(t, traj.t, np.unwrap(traj.euler[:, i])) for i in range(3)], -1)
    ref = np.stack([np.interp(t, truth.t, np.unwrap(truth.euler[:, i])) for i in range(3)], -1)
    err = np.degrees((est - ref + np.pi) % (2 * np.pi) - np.pi)
    at_err = np.array([np.interp(t_start + at, t, err[:, i]) for i in range(3)])
    return at_err, np.sqrt(np.mean(err ** 2, 0))


def run_attitude(names, ests, lag, extra, setup):
    from fusion.logsetup import run_ekf_on_log, setup_from_log
    print(f"attitude against the log's reference [deg]; set-up {setup or '-'}, graph {extra or '-'}")
    print(f"{'log':9s} {'estimator':7s} {'roll+3s':>8s} {'pitch+3s':>8s} {'yaw+3s':>8s} "
          f"{'rollRMS':>8s} {'pitchRMS':>8s} {'yawRMS':>8s}")
    for name in names:
        path, ov, _, _ = LOGS[name]
        flight, cfg = setup_from_log(path, "consumer", {**ov, **setup}, quiet=True)
        if flight.truth is None:
            print(f"{name:9s} (no reference attitude)")
            continue
        st = flight.meta["setup"]
        print(f"{name:9s} reference: {flight.truth.meta.get('kind', 'the log reference (onboard: not truth)')}")
        print(f"{name:9s} set-up: heading {st.get('heading')}, initial attitude "
              f"{np.round(np.degrees(cfg.init_att), 2)} deg, sigma {np.round(np.degrees(cfg.init_att_std), 2)} deg")
        lag_run = None
        for e in ests:
            if e == "ekf":
                traj = run_ekf_on_log(flight, cfg)[1]
            elif e in ("lag", "lagS"):
                lag_run = lag_run or run_graph(flight, cfg, "fixed_lag", lag, extra)
                traj = lag_run if e == "lag" else lag_run.meta.get("smoothed")
            else:
                traj = run_graph(flight, cfg, e, lag, extra)
            a3, rms = attitude_errors(traj, flight.truth, cfg.start_time)
            print(f"{name:9s} {e:7s} " + " ".join(f"{x:8.2f}" for x in np.r_[a3, rms]), flush=True)


def _value(s):
    for f in (int, float):
        try:
            return f(s)
        except ValueError:
            pass
    return {"true": True, "false": False, "none": None}.get(s.lower(), s)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--logs", default="px4,f450,quad106,testlog2,comma,still")
    ap.add_argument("--est", default="ekf,isam2,lag,lagS,batch")
    ap.add_argument("--lag", type=float, default=10.0)
    ap.add_argument("--pattern", default="issue", help="issue (the issue's outages) or 30 (30 s outages)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="graph option for the graph runs, e.g. --set scale_states=true")
    ap.add_argument("--setup", action="append", default=[], metavar="KEY=VALUE",
                    help="set-up knob for every run, e.g. --setup heading_window=3")
    ap.add_argument("--per", action="store_true", help="also print the per-outage errors")
    ap.add_argument("--attitude", action="store_true",
                    help="attitude errors against the log's post-processed pose (comma2k19) instead")
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    extra = {}
    for s in a.set:
        k, v = s.split("=", 1)
        extra[k.removeprefix("graph.")] = _value(v)
    setup = {k: _value(v) for k, v in (s.split("=", 1) for s in a.setup)}
    if a.attitude:
        return run_attitude(a.logs.split(","), a.est.split(","), a.lag, extra, setup)
    from fusion.logsetup import run_ekf_on_log, setup_from_log
    ests = a.est.split(",")
    print(f"pattern {a.pattern}, lag {a.lag:g} s, graph overrides {extra or '-'}")
    print(f"{'log':9s} {'estimator':7s} {'n':>3s} {'mean':>8s} {'max':>8s} {'rms_seen':>9s} {'wall':>6s}")
    for name in a.logs.split(","):
        path, ov, tref, pats = LOGS[name]
        flight, cfg = setup_from_log(path, "consumer", {**ov, **setup}, quiet=True)
        t_ref = float(flight.imu.t0) if tref == "start" else float(tref)
        t0, L, P = pats[a.pattern]
        fl, out, wins, k = withhold(flight, cfg, (t_ref + t0, L, P))
        seen = fl.gnss.select((fl.gnss.t > cfg.start_time) & (fl.gnss.t <= cfg.end_time))
        lever = np.asarray(cfg.antlever, float)
        lag_run = None
        for e in ests:
            t = time.perf_counter()
            if e == "ekf":
                _, traj = run_ekf_on_log(fl, cfg)
            elif e == "isam2":
                traj = run_graph(fl, cfg, "isam2", a.lag, extra)
            elif e == "lag":
                traj = lag_run = run_graph(fl, cfg, "fixed_lag", a.lag, extra)
            elif e == "lagS":
                if lag_run is None:
                    lag_run = run_graph(fl, cfg, "fixed_lag", a.lag, extra)
                traj = lag_run.meta.get("smoothed")
                if traj is None:
                    print(f"{name:9s} {e:7s}   (no smoothed output)")
                    continue
            elif e == "batch":
                traj = run_graph(fl, cfg, "batch", a.lag, extra)
            else:
                raise SystemExit(f"unknown estimator {e}")
            wall = time.perf_counter() - t
            s = score(traj, lever, seen, out, k)
            print(f"{name:9s} {e:7s} {len(s['per']):3d} {s['mean']:8.2f} {s['max']:8.2f} {s['rms_seen']:9.2f} "
                  f"{wall:6.1f}", flush=True)
            if a.per:
                print("           per outage:", " ".join(f"{x:.1f}" for x in s["per"]))


if __name__ == "__main__":
    main()
