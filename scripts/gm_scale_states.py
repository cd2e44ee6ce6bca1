#!/usr/bin/env python3
"""The scale-factor estimates of the graph's Gauss-Markov scale states on one withheld-GNSS
case, next to the EKF + RTS's, in units of their prior sigma.

Runs the log as ``fusion validate`` loads it (consumer grade, GNSS withheld in the outages),
the batch smoother with ``graph.scale_states=true graph.scale_model=gauss_markov`` (plus
``--graph K=V``) and the EKF + RTS, and prints at each outage start and at the end: the
accelerometer and gyro scale estimates [%] of both and the largest horizontal error inside
each outage.

Usage::

    python scripts/gm_scale_states.py LOG --outage T0 LEN PERIOD [--set K=V ...] [--graph K=V ...]
"""
import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import outage_tools as OT  # noqa: E402
from fusion import validate as V  # noqa: E402
from fusion.pipeline import estimate  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log")
    ap.add_argument("--outage", nargs=3, type=float, required=True)
    ap.add_argument("--set", nargs="*", default=[])
    ap.add_argument("--graph", nargs="*", default=[])
    a = ap.parse_args()
    flight, cfg, plan, fl, held = OT.load_case(a.log, OT.kv(a.set), a.outage)
    go = dataclasses.replace(cfg.graph, scale_states=True, scale_model="gauss_markov", **OT.kv(a.graph))
    runs = {}
    runs["batch GM"] = estimate("smooth", fl, plan["init"], cfg, graph_options=go)
    runs["EKF + RTS"] = estimate("filter_rts", fl, plan["init"], cfg)
    sig = np.r_[np.broadcast_to(cfg.noise.as_std, (3,)), np.broadcast_to(cfg.noise.gs_std, (3,))]
    sc = {n: V.score(tr, fl.gnss, held, plan, cfg.antlever) for n, tr in runs.items()}
    starts = [plan["t0"] - plan.get("latency", 0.0) + o["start"] - (plan["t0"] - plan["t_data0"])
              for o in sc["batch GM"]["per_outage"]]
    print(f"prior sigma: accel {sig[:3] * 100} %, gyro {sig[3:] * 100} %")
    for name, tr in runs.items():
        if tr.accel_scale is None:
            print(f"{name}: no scale estimates")
            continue
        s = np.c_[tr.accel_scale, tr.gyro_scale]
        for t in list(starts) + [float(tr.t[-1])]:
            i = max(int(np.searchsorted(tr.t, t)) - 1, 0)
            print(f"{name:10s} t={tr.t[i] - plan['t_data0']:7.1f} s  accel {np.round(s[i, :3] * 100, 3)} %  "
                  f"gyro {np.round(s[i, 3:] * 100, 3)} %  ({np.round(s[i] / sig, 2)} sigma)")
        print(f"{name}: largest in-outage error per outage " + " ".join(
            f"{o['max_horizontal']:.2f}" for o in sc[name]["per_outage"]) + " m")


if __name__ == "__main__":
    main()
