#!/usr/bin/env python3
"""Withheld-GNSS table of every shared real log (``fusion validate`` on each; issue 9 §4).

For each log and outage setting, :func:`fusion.validate.validate` withholds the GNSS
(position and velocity) in the outages, runs the batch smoother, EKF + RTS, EKF forward,
fixed lag 10 s (causal, and its smoothed second output: each keyframe as it left the window)
and iSAM2 (causal), and scores them on the withheld fixes: the
largest horizontal distance inside each outage, mean / max over the outages. Then the
issue's targets are checked per row: online (fixed lag and iSAM2) <= EKF forward, batch <=
1/4 EKF forward, EKF + RTS <= 1.5 x batch, fixed lag smoothed <= 1/2 its causal output
(issue 13 section 1; on the mean and on the max), and nothing
diverges (a run diverges when it is still more than 10 m from the fixes 10 s after GNSS
returns, or its largest in-outage error is more than 3 x the EKF forward's).

Usage::

    python scripts/validate_all.py [--logs px4 f450 quad106 testlog2 comma] [--lengths 20 30]
        [--out out/validate_all] [--table-only] [--set KEY=VALUE ...] [--smooth-iterations N]
        [--estimators batch rts ekf fixed_lag fixed_lag_smoothed isam2] [--lag 10]

Each run writes ``OUT/<log>_<L>s/validate.{md,json,png}``; ``--table-only`` prints the
table from those files without running anything; ``--set`` adds overrides (``fusion validate --set`` names,
values as JSON or text) to every run; ``--smooth-iterations N``
replaces the EKF + RTS row's RTS by the iterated smoother (``ekf.smoother_iterations=N``,
:mod:`fusion.ekf.ieks`; the column is then headed "EKF + IEKS" and the smoother's CPU time
printed). Outages (T0 from the start of the data):
PX4 fixed wing, quad106: from 30 s; F450 (before its GNSS glitch: ``end_time`` 117 s): the
issue's 15 s every 35 s from 30 s, and the 20 s / 30 s outages from 75 s (its heading fit
needs motion, which begins at 65 s: earlier outages would be skipped and a 20 s outage from
110 s never ends before 117 s);
TestLog2: from 200 s (its flight begins after ~170 s on the ground; outages starting before
the alignment ends are skipped by ``fusion validate``); comma2k19 (a 60 s segment): from
20 s. Period = L + 20 s (20 s of GNSS between outages); the F450 also gets the issue's
15 s every 35 s.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SHARED = Path("/work/shared/data")

LOGS = {
    "px4": dict(label="PX4 fixed wing", path=ROOT / "data/px4_fixedwing/InputFilesPX4_flow.zip", t0=30.0),
    "f450": dict(label="F450 before the glitch (< 117 s)", path=SHARED / "inertialnav/f450_glitch_log.zip",
                 t0=75.0, set={"end_time": 117.0}, extra=[(30.0, 15.0, 35.0)]),
    "quad106": dict(label="quad106", path=SHARED / "inertialnav/quad106.zip", t0=30.0),
    "testlog2": dict(label="TestLog2 flight", path=SHARED / "inertialnav/TestLog2.mat", t0=200.0),
    "comma": dict(label="comma2k19 highway", path=SHARED / "comma2k19_example1/segment", t0=20.0),
}
ESTIMATORS = ["batch", "rts", "ekf", "fixed_lag", "fixed_lag_smoothed", "isam2"]
COLS = ["batch", "rts", "ekf", "fixed_lag", "fixed_lag_smoothed", "isam2"]
HEAD = {"batch": "batch", "rts": "EKF + RTS", "ekf": "EKF forward", "fixed_lag": "fixed lag 10 s",
        "fixed_lag_smoothed": "fixed lag 10 s smoothed", "isam2": "iSAM2"}


def settings(key, lengths):
    d = LOGS[key]
    return list(d.get("extra", [])) + [(d["t0"], L, L + 20.0) for L in lengths]


def run_dir(out, key, L):
    return out / f"{key}_{L:g}s"


def diverged(r, ekf):
    ar = r.get("after_return_max")
    m = r["max_horizontal"]["max"]
    return (ar is not None and ar > 10.0) or (m is not None and ekf is not None and m > 3.0 * ekf)


def check(rows):
    """The issue's targets on one run: list of (target, holds, figures)."""
    R = {r["name"]: r for r in rows}
    g = lambda n, k: R[n]["max_horizontal"][k] if n in R else None  # noqa: E731
    res = []
    for k in ("mean", "max"):
        e, b, s = g("ekf", k), g("batch", k), g("rts", k)
        for on in ("fixed_lag", "isam2"):
            if g(on, k) is not None and e is not None:
                res.append((f"{HEAD[on]} <= EKF forward ({k})", g(on, k) <= e, f"{g(on, k):.1f} vs {e:.1f}"))
        if b is not None and e is not None:
            res.append((f"batch <= EKF forward / 4 ({k})", b <= e / 4, f"{b:.1f} vs {e / 4:.1f}"))
        if s is not None and b is not None:
            res.append((f"EKF + RTS <= 1.5 batch ({k})", s <= 1.5 * b, f"{s:.1f} vs {1.5 * b:.1f}"))
        c, sm = g("fixed_lag", k), g("fixed_lag_smoothed", k)
        if c is not None and sm is not None:
            res.append((f"fixed lag smoothed <= causal / 2 ({k})", sm <= c / 2, f"{sm:.1f} vs {c / 2:.1f}"))
    ekf = g("ekf", "max")
    for r in rows:
        ar = r.get("after_return_max")
        res.append((f"{HEAD.get(r['name'], r['name'])} does not diverge", not diverged(r, ekf),
                    f"in-outage max {r['max_horizontal']['max'] or float('nan'):.1f} m vs 3 x EKF forward "
                    f"{3 * (ekf or float('nan')):.1f} m; 10 s after GNSS returns "
                    f"{float('nan') if ar is None else ar:.1f} m"))
    return res


def table(out, keys, lengths):
    lines = ["", "|---|---|" + "---|" * len(COLS)]
    fails, iterated = [], []
    for key in keys:
        for T0, L, P in settings(key, lengths):
            js = run_dir(out, key, L) / "validate.json"
            if not js.is_file():
                lines.append(f"| {LOGS[key]['label']}, {L:g} s every {P:g} s from {T0:g} s | (not run) |"
                             + " |" * len(COLS))
                continue
            s = json.loads(js.read_text())
            R = {r["name"]: r for r in s["results"]}
            sm = R.get("rts", {}).get("smoother") or {}
            if sm.get("iterations"):
                iterated.append((f"{key} {L:g} s", sm["iterations"], sm.get("cpu_s", float("nan"))))
            n = max(r["outages"] for r in s["results"])
            sk = len(s["outages"]["skipped"])
            cells = []
            for c in COLS:
                r = R.get(c)
                if r is None or r["max_horizontal"]["mean"] is None:
                    cells.append("–")
                    continue
                dv = " (diverges)" if diverged(r, R.get("ekf", {}).get("max_horizontal", {}).get("max")) else ""
                cells.append(f"{r['max_horizontal']['mean']:.2f} / {r['max_horizontal']['max']:.2f}{dv}")
            first = s["outages"]["t0"] + sk * P
            lines.append(f"| {LOGS[key]['label']}, {L:g} s every {P:g} s from {first:g} s | {n} | "
                         + " | ".join(cells) + " |")
            for name, ok, fig in check(s["results"]):
                if not ok:
                    fails.append(f"{LOGS[key]['label']} {L:g} s: {name} FAILS ({fig})")
    head = dict(HEAD, rts="EKF + IEKS") if iterated else HEAD
    lines[0] = "| log, outages | n | " + " | ".join(head[c] for c in COLS) + " |"
    if iterated:
        lines += ["", "EKF + IEKS: the iterated smoother (fusion.ekf.ieks) in place of the RTS; iterations run and "
                  "its CPU time [s] (beyond the forward pass and its RTS): "
                  + ", ".join(f"{k} {n} / {c:.2f}" for k, n, c in iterated)]
    return "\n".join(lines), fails


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", nargs="+", default=list(LOGS), choices=list(LOGS))
    ap.add_argument("--lengths", nargs="+", type=float, default=[20.0, 30.0])
    ap.add_argument("--out", default=str(ROOT / "out" / "validate_all"))
    ap.add_argument("--table-only", action="store_true")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    ap.add_argument("--estimators", nargs="+", default=ESTIMATORS, choices=ESTIMATORS)
    ap.add_argument("--lag", type=float, default=10.0, help="the fixed-lag window [s]")
    ap.add_argument("--smooth-iterations", type=int, default=0, metavar="N",
                    help="the EKF + RTS row with the iterated smoother (fusion.ekf.ieks), at most N "
                         "re-linearizations (ekf.smoother_iterations; 0: the RTS)")
    a = ap.parse_args()
    out = Path(a.out)
    if not a.table_only:
        from fusion.validate import validate
        extra = {}
        for kv in a.set:
            k, _, v = kv.partition("=")
            try:
                extra[k] = json.loads(v)
            except ValueError:
                extra[k] = v
        if a.smooth_iterations:
            extra["ekf.smoother_iterations"] = a.smooth_iterations
        for key in a.logs:
            d = LOGS[key]
            for T0, L, P in settings(key, a.lengths):
                t = time.perf_counter()
                print(f"=== {d['label']}: {L:g} s every {P:g} s from {T0:g} s", flush=True)
                validate(d["path"], run_dir(out, key, L), outage=(T0, L, P), estimators=a.estimators,
                         overrides={**d.get("set", {}), **extra}, lag=a.lag)
                print(f"    [{time.perf_counter() - t:.0f} s]", flush=True)
    if a.lag != 10.0:
        HEAD.update(fixed_lag=f"fixed lag {a.lag:g} s", fixed_lag_smoothed=f"fixed lag {a.lag:g} s smoothed")
    tab, fails = table(out, a.logs, a.lengths)
    print_table(tab, fails, "GNSS withheld, scored on the withheld fixes at the antenna")


def print_table(tab: str, fails, what: str) -> None:
    """Print the table of :func:`table` under its title (``what`` in parentheses) and the
    targets that fail."""
    print()
    print(f"Largest horizontal error inside each outage [m], mean / max over the outages ({what}):")
    print()
    print(tab)
    print()
    print("Targets that fail:" if fails else "All targets hold.")
    for f in fails:
        print("- " + f)


if __name__ == "__main__":
    main()
