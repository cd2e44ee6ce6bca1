#!/usr/bin/env python3
"""The live estimator on the shared real logs, against ``fusion online FILE``, scored on GNSS
neither saw (the outage patterns and the scorer of ``scripts/online_real.py``).

* ``lag``  ``fusion online FILE --lag 10`` as it is: the log set up on the whole flight
  (alignment, GNSS latency from an EKF + RTS over the whole log, standstill intervals,
  ``relinearize_threshold: auto`` from all fixes), the fixes of the outages then removed;
* ``live`` the live estimator (:mod:`fusion.live`) fed the log record by record with those
  fixes already missing, as a stream would deliver it: set-up on the first ``--setup``
  seconds (latency, velocity noise and relinearization threshold frozen from them), causal
  zero-velocity candidates, standstill intervals from the set-up window only; the GNSS
  latency (and velocity-noise floor) re-estimated over the run with ``--refit latency``
  (``all``; ``fusion.live.LATENCY_REFIT_SPANS``).

Per log: mean and max over the outages of the largest horizontal error at the withheld
fixes, RMS on the fixes seen, wall time.

Usage::

    python scripts/live_real.py [--logs px4,f450,...] [--lag 10] [--setup 30] [--pattern issue|30] [--refit latency|none|all]
"""
from __future__ import annotations

import argparse
import copy
import os
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

import numpy as np  # noqa: E402


def live_run(path, ov, t_ref, pattern, lag, setup, refit="none"):
    """The live estimator on the log with the outage fixes removed before it sees them."""
    from fusion import gnssprep
    from fusion.io.detect import read_log
    from fusion.live import LiveEstimator
    from fusion.live_sources import log_meta, run_flight
    from fusion.metrics import outage_mask
    fl = read_log(path)
    fl.gnss, _ = gnssprep.undelay(fl.gnss, fl.meta)
    t0, L, P = pattern
    fl.gnss = fl.gnss.select(~outage_mask(fl.gnss.t, t_ref + t0, L, P))
    if "end_time" in ov:
        fl = copy.copy(fl)
        fl.imu = fl.imu.slice(-np.inf, float(ov["end_time"]))
        fl.gnss = fl.gnss.select(fl.gnss.t <= float(ov["end_time"]))
    live = LiveEstimator(str(path), lag=lag, setup_seconds=setup, emit=lambda r: None, sigmas=False)
    live.refit_latency = refit in ("latency", "all", "floor")     # floor: latency fits gated off
    live.refit_vel_floor = refit in ("all", "floor")
    live.meta = log_meta(fl)
    run_flight(fl, live)
    return live.close(), live


def _floors(live) -> str:
    """The GNSS velocity-noise floors of a live run: set-up -> last re-estimate [m/s]."""
    f = [np.array2string(v, precision=2) for _, v in live.vel_floor_log]
    return " -> ".join(f[:1] + f[-1:] if len(f) > 1 else f) or "none"


def main(argv=None):
    import online_real as R
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--logs", default="px4")
    ap.add_argument("--lag", type=float, default=10.0)
    ap.add_argument("--setup", type=float, default=30.0, help="live set-up window [s]")
    ap.add_argument("--pattern", default="issue")
    ap.add_argument("--refit", choices=["none", "latency", "all"], default="latency",
                    help="live: re-estimate over the run (fusion.live.LATENCY_REFIT_SPANS) the GNSS latency, or "
                         "the latency and the velocity-noise floor, or none (default latency, as the live estimator)")
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    from fusion import pipeline
    print(f"pattern {a.pattern}, lag {a.lag:g} s, live set-up {a.setup:g} s")
    print(f"{'log':9s} {'run':5s} {'n':>3s} {'mean':>8s} {'max':>8s} {'rms_seen':>9s} {'wall':>6s}  notes")
    for name in a.logs.split(","):
        path, ov, tref, pats = R.LOGS[name]
        flight, init, cfg = pipeline.load(path, "consumer", dict(ov))
        t_ref = float(flight.imu.t0) if tref == "start" else float(tref)
        t0, L, P = pats[a.pattern]
        fl, out, wins, k = R.withhold(flight, cfg, (t_ref + t0, L, P))
        seen = fl.gnss.select((fl.gnss.t > cfg.start_time) & (fl.gnss.t <= cfg.end_time))
        lever = np.asarray(cfg.antlever, float)
        t = time.perf_counter()
        traj = pipeline.estimate("fixed_lag", fl, init, cfg, lag=a.lag)       # = fusion online FILE --lag
        s = R.score(traj, lever, seen, out, k)
        info = flight.meta.get("setup", {})
        print(f"{name:9s} {'lag':5s} {len(s['per']):3d} {s['mean']:8.2f} {s['max']:8.2f} {s['rms_seen']:9.2f} "
              f"{time.perf_counter() - t:6.1f}  t_init {cfg.start_time:.2f}, latency "
              f"{(info.get('gnss_delay') or {}).get('pos', 0.0):.3f} s", flush=True)
        t = time.perf_counter()
        traj, live = live_run(path, ov, t_ref, (t0, L, P), a.lag, a.setup, a.refit)
        s = R.score(traj, lever, seen, out, k)
        lat = ", ".join(f"{x:.3f} s from {t - live.imu_t0:.0f} s" for t, x in live.latency_log)
        print(f"{name:9s} {'live':5s} {len(s['per']):3d} {s['mean']:8.2f} {s['max']:8.2f} {s['rms_seen']:9.2f} "
              f"{time.perf_counter() - t:6.1f}  t_init {live.config.start_time:.2f}, latency {lat}, vel floor "
              f"{_floors(live)}, "
              f"resets {len(traj.meta['stats'].get('resets', []))}", flush=True)


if __name__ == "__main__":
    main()
