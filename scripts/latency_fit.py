#!/usr/bin/env python3
"""The GNSS latency of each shared log as the data arrive: the positions-only EKF + RTS on the
data up to ``t`` (causal at ``t``), then :func:`fusion.gnssprep.latency_regression` (latency and
its sigma) and the grid search of :func:`fusion.gnssprep.latency_from_velocity` (the set-up's),
for growing spans from the log's start; also the velocity-noise floor in motion
(:func:`fusion.gnssprep.velocity_noise` with ``min_speed``) against the one over all fixes.
``--positions``: also the positions' latency (:func:`fusion.gnssprep.position_latency_regression`
on an EKF + RTS on the GNSS velocities only, as :func:`fusion.live.latency_fit`).

Usage::

    python scripts/latency_fit.py [--logs px4,f450,quad106,testlog2] [--spans 30,60,90,120,180,240,300,400,600]
        [--positions]
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import warnings
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

import numpy as np  # noqa: E402


def main(argv=None):
    import online_real as R
    from fusion import gnssprep, pipeline
    from fusion.ekf.run import rts_config
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--logs", default="px4,f450,quad106,testlog2")
    ap.add_argument("--spans", default="30,60,90,120,180,240,300,400,600")
    ap.add_argument("--margin", type=float, default=10.0, help="regression: seconds kept off the smoother's ends")
    ap.add_argument("--window", type=float, default=5.0, help="regression: detrending window [s] (0: none)")
    ap.add_argument("--degree", type=int, default=1, help="regression: detrending degree")
    ap.add_argument("--positions", action="store_true", help="also the positions' latency")
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    for name in a.logs.split(","):
        path, ov, _, _ = R.LOGS[name]
        flight, init, cfg = pipeline.load(path, "consumer", {**ov, "gnss_latency": 0.0})
        g = flight.gnss
        t0 = float(flight.imu.t0)
        t_end = min(float(flight.imu.t[-1]), float(cfg.end_time))
        print(f"{name}: t_init {cfg.start_time - t0:.1f} s after the log's start, {t_end - t0:.0f} s of data")
        print(f"  {'span':>5s} {'grid':>6s} {'regression':>16s} {'n':>5s} {'exc':>6s}  "
              f"floor in motion / all fixes [m/s]")
        for span in [float(x) for x in a.spans.split(",")] + [np.inf]:
            te = min(t0 + span, t_end)
            if span != np.inf and t0 + span > t_end:
                continue
            c2 = dataclasses.replace(cfg, end_time=te)
            gw = gnssprep.in_window(g, -np.inf, te)
            f2 = dataclasses.replace(flight, gnss=dataclasses.replace(gw, vel_n=None, vel_std=None))
            try:
                tr = pipeline.estimate("filter_rts", f2, init, rts_config(c2))
            except Exception as err:  # noqa: BLE001
                print(f"  {te - t0:5.0f} EKF failed: {err}")
                continue
            grid = gnssprep.latency_from_velocity(gw, tr)
            fit = gnssprep.latency_regression(gw, tr, margin=a.margin, window=a.window or None, degree=a.degree)
            meta = {"gnss_std_source": "default"}
            fm = gnssprep.velocity_noise(gw, meta, min_speed=3.0)[1]
            fa = gnssprep.velocity_noise(gw, meta)[1]
            fs = "none" if fit is None else f"{fit.latency:7.3f} +- {fit.std:.3f}"
            if a.positions:
                from fusion.live import VELOCITY_ONLY_POS_STD
                fv = dataclasses.replace(flight, gnss=dataclasses.replace(
                    gw, pos_std=np.full_like(gw.pos_std, VELOCITY_ONLY_POS_STD)))
                trv = pipeline.estimate("filter_rts", fv, init, rts_config(c2))
                fp = gnssprep.position_latency_regression(gw, trv, margin=a.margin, window=a.window or 5.0,
                                                          degree=a.degree)
                fs += "  positions " + ("none" if fp is None else f"{fp.latency:.3f} +- {fp.std:.3f}")
            print(f"  {te - t0:5.0f} {'none' if grid is None else f'{grid:6.2f}':>6s} {fs:>16s} "
                  f"{0 if fit is None else fit.n:5d} {0 if fit is None else fit.excitation:6.2f}  "
                  f"{'none' if fm is None else np.array2string(fm, precision=2)} / "
                  f"{'none' if fa is None else np.array2string(fa, precision=2)}", flush=True)


if __name__ == "__main__":
    main()
