#!/usr/bin/env python3
"""One model difference at a time between the EKF (+ IEKS) and the batch graph on the F450.

Runs :func:`fusion.validate.validate` on the F450 log before its glitch (``end_time``
117 s) with the 20 s / 30 s outages from 75 s (the rows of ``scripts/validate_all.py``),
estimators batch and EKF + smoother (``ekf.smoother_iterations``, default 5), once per
variant: a variant is a set of ``--set`` overrides that switches one difference between the
two models (``graph.*`` on the graph side, ``ekf.*`` / set-up keys on the EKF side).
Prints the largest in-outage horizontal error [m] of both per outage length.

Usage::

    python scripts/f450_gap.py [--variants NAME ...] [--lengths 20 30] [--iterations 5]
        [--out /tmp/f450gap]

``--list`` prints the variants and their overrides.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
LOG = Path("/work/shared/data/inertialnav/f450_glitch_log.zip")
BASE = {"end_time": 117.0}

#: name -> (what it switches, overrides)
VARIANTS = {
    "base": ("the defaults", {}),
    "g_no_scale_noise": ("graph: scale sigmas not counted as IMU white noise", {"graph.scale_noise": False}),
    "g_scale_states": ("graph: scale-factor states in place of the scale noise",
                       {"graph.scale_noise": False, "graph.scale_states": True}),
    "g_huber3": ("graph: Huber k = 3 (the IEKS's)", {"graph.robust_k": 3.0}),
    "g_no_robust": ("graph: no robust kernel", {"graph.robust": None}),
    "g_no_heights": ("graph: no barometric height factors", {"graph.use_heights": False}),
    "g_no_gnss_vel": ("graph: no GNSS velocity factors", {"graph.use_gnss_velocity": False}),
    "g_no_standstill": ("graph: no standstill pose factors", {"graph.standstill_sigmas": None}),
    "g_no_refine_gravity": ("graph: gravity not re-centred", {"graph.refine_gravity": False}),
    # EKF side (the noise keys act on both: read the EKF column; the graph adds its scale noise)
    "operating_noise": ("both: IMU noise floored at the log's in-operation noise", {"operating_noise": True}),
    "vrw_hover_scale": ("both: VRW = the graph's 1 % scale noise at 1 g over 1 s keyframes (5.9 m/s/sqrt(h))",
                        {"imunoise.vrw": 5.9}),
    "arw_rate_scale": ("both: ARW = 1 % scale noise at 0.15 rad/s over 1 s (5 deg/sqrt(h))", {"imunoise.arw": 5.0}),
    "arw_graph_median": ("both: ARW = the graph's median gyro scale noise in flight (2.5 deg/sqrt(h))",
                         {"imunoise.arw": 2.5}),
    "operating_no_scale_noise": ("both: in-operation noise floor; graph without its scale noise",
                                 {"operating_noise": True, "graph.scale_noise": False}),
    "ekf_no_gate": ("EKF: no chi-square gate", {"ekf.gate_prob": 0.0}),
}


def run(variant, lengths, iterations, out):
    desc, over = VARIANTS[variant]
    res = {}
    from fusion.validate import validate
    for L in lengths:
        d = out / f"{variant}_{L:g}s"
        t = time.perf_counter()
        s = validate(LOG, d, outage=(75.0, L, L + 20.0), estimators=["batch", "rts"],
                     overrides={**BASE, "ekf.smoother_iterations": iterations, **over}, quiet=True, figure=False)
        R = {r["name"]: r["max_horizontal"]["max"] for r in s["results"]}
        res[L] = (R.get("batch"), R.get("rts"))
        print(f"  {variant} {L:g} s: batch {res[L][0]:.2f}  EKF+smoother {res[L][1]:.2f}  "
              f"[{time.perf_counter() - t:.0f} s]", flush=True)
    return res


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--lengths", nargs="+", type=float, default=[20.0, 30.0])
    ap.add_argument("--iterations", type=int, default=5)
    ap.add_argument("--out", default="/tmp/f450gap")
    ap.add_argument("--list", action="store_true")
    a = ap.parse_args()
    if a.list:
        for k, (d, o) in VARIANTS.items():
            print(f"{k}: {d} {json.dumps(o)}")
        return
    out = Path(a.out)
    rows = {v: run(v, a.lengths, a.iterations, out) for v in a.variants}
    print("\n| variant | overrides | " + " | ".join(f"batch {L:g} s | EKF+IEKS {L:g} s" for L in a.lengths) + " |")
    print("|---|---|" + "---|---|" * len(a.lengths))
    for v, r in rows.items():
        print(f"| {v} | `{json.dumps(VARIANTS[v][1])}` | "
              + " | ".join(f"{r[L][0]:.2f} | {r[L][1]:.2f}" for L in a.lengths) + " |")


if __name__ == "__main__":
    main()
