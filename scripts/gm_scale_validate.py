#!/usr/bin/env python3
"""validate_all's table for a graph variant, running only the graph estimators.

The EKF forward and EKF + RTS rows do not read the ``graph.*`` options, so a variant of the
factor graph (e.g. the Gauss-Markov scale states, ``graph.scale_states=true
graph.scale_model=gauss_markov``) needs only the batch, fixed lag and iSAM2 runs; their rows
are merged with the EKF rows of a full ``scripts/validate_all.py --out BASE`` run with the
same non-graph overrides, and the table and the issue's targets are printed by validate_all's
own code (:func:`validate_all.table`).

Usage::

    OPENBLAS_NUM_THREADS=1 python scripts/gm_scale_validate.py --base BASE --out OUT \\
        [--logs testlog2 f450 ...] [--lengths 20 30] [--set KEY=VALUE ...] [--table-only] [--wait] [--resume] [--merge-later]
        [--estimators batch fixed_lag isam2]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

import validate_all as VA  # noqa: E402

GRAPH = ["batch", "fixed_lag", "isam2"]
EKF_ROWS = ("rts", "ekf")


def merge(base_js: Path, out_js: Path):
    """The EKF rows (``rts``, ``ekf``) of ``base_js`` into ``out_js`` (in place, rows in
    validate_all's order)."""
    b = json.loads(base_js.read_text())
    o = json.loads(out_js.read_text())
    have = {r["name"]: r for r in o["results"]}
    for r in b["results"]:
        if r["name"] in EKF_ROWS:
            have[r["name"]] = r
    o["results"] = [have[n] for n in VA.ESTIMATORS if n in have]
    out_js.write_text(json.dumps(o, indent=1))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="a validate_all.py --out folder with the EKF rows")
    ap.add_argument("--out", required=True)
    ap.add_argument("--logs", nargs="+", default=list(VA.LOGS), choices=list(VA.LOGS))
    ap.add_argument("--lengths", nargs="+", type=float, default=[20.0, 30.0])
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    ap.add_argument("--table-only", action="store_true")
    ap.add_argument("--estimators", nargs="+", default=GRAPH, choices=GRAPH)
    ap.add_argument("--resume", action="store_true", help="skip the runs whose OUT/<log>_<L>s/validate.json exists")
    ap.add_argument("--merge-later", action="store_true",
                    help="run without the base run, then wait for it to merge its EKF rows")
    ap.add_argument("--wait", action="store_true", help="wait for each base run to appear (a base run under way)")
    a = ap.parse_args()
    out, base = Path(a.out), Path(a.base)
    extra = {}
    for kv in a.set:
        k, _, v = kv.partition("=")
        try:
            extra[k] = json.loads(v)
        except ValueError:
            extra[k] = v
    if not a.table_only:
        from fusion.validate import validate
        pending = []      # (base json, run json) to merge
        for key in a.logs:
            d = VA.LOGS[key]
            for T0, L, P in VA.settings(key, a.lengths):
                bj = VA.run_dir(base, key, L) / "validate.json"
                while a.wait and not a.merge_later and not bj.is_file():
                    time.sleep(20)
                if not bj.is_file() and not a.merge_later:
                    print(f"=== {d['label']} {L:g} s: no base run in {bj.parent}: skipped", flush=True)
                    continue
                od = VA.run_dir(out, key, L)
                if a.resume and (od / "validate.json").is_file():
                    pending.append((bj, od / "validate.json"))
                    continue
                t = time.perf_counter()
                print(f"=== {d['label']}: {L:g} s every {P:g} s from {T0:g} s", flush=True)
                validate(d["path"], od, outage=(T0, L, P), estimators=a.estimators, overrides={**d.get("set", {}), **extra})
                if a.merge_later:
                    pending.append((bj, od / "validate.json"))
                    print(f"    [{time.perf_counter() - t:.0f} s]", flush=True)
                    continue
                merge(bj, od / "validate.json")
                print(f"    [{time.perf_counter() - t:.0f} s]", flush=True)
        for bj, oj in pending:
            while not bj.is_file():
                time.sleep(20)
            merge(bj, oj)
    tab, fails = VA.table(out, a.logs, a.lengths)
    VA.print_table(tab, fails, f"graph overrides {extra}; EKF rows from {base}")


if __name__ == "__main__":
    main()
