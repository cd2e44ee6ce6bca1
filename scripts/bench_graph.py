#!/usr/bin/env python3
"""Accuracy and speed of the GTSAM factor graph (batch smoother, causal online estimators)
on the i2Nav synthetic drives, next to KF-GINS's figures from ../shared/benchmarks/PEERS.md
and the reference EKF forward filter.

Settings are bench_ekf.py's (its DRIVES and write_config: the peers' initial state, noise,
lever arms, gravity grs80, outages 60 s every 150 s); the graph runs with its defaults
(no ``graph:`` section) except the rough-model run (``graph: earth_rotation: false``).

Usage::

    python scripts/bench_graph.py [--data /work/synth] [--drives A15 ADIS16465] [--lag 10]

Each run is a whole process ``python -m fusion.cli smooth|online CONFIG --out OUT.nav``
under ``/usr/bin/time -v`` (wall, max RSS). Errors against truth.nav with bench_ekf.stats:
RMS/MAX after the first 200 s; outages: horizontal error at the last epoch before GNSS
returns (end) and the largest horizontal error inside each outage (in).
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))
import bench_ekf as BE  # noqa: E402


def run_cli(args, out):
    """``python -m fusion.cli ARGS --out OUT`` under /usr/bin/time -v: (wall s, max RSS MB, stdout)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = ["/usr/bin/time", "-v", sys.executable, "-m", "fusion.cli", *args, "--out", str(out)]
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    wall = time.perf_counter() - t
    if r.returncode:
        raise SystemExit(r.stderr)
    rss = float(re.search(r"Maximum resident set size \(kbytes\): (\d+)", r.stderr).group(1)) / 1024
    m = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): (\S+)", r.stderr)
    if m:
        parts = [float(x) for x in m.group(1).split(":")]
        wall = sum(p * 60 ** i for i, p in enumerate(reversed(parts)))
    return wall, rss, r.stdout.strip()


def machine_jitter(n: int = 6000):
    """Wall times [ms] of a fixed single-threaded job (~0.5 ms) repeated ``n`` times in a
    fresh process: p50, p99, max. On a shared VM the maximum is the host's, not ours."""
    code = ("import time\n"
            "def w():\n    s = 0\n    for i in range(15000): s += i * i\n"
            f"ts = []\nfor _ in range({n}):\n    t = time.perf_counter(); w(); ts.append(time.perf_counter() - t)\n"
            "ts.sort(); print(1e3 * ts[len(ts) // 2], 1e3 * ts[int(0.99 * len(ts))], 1e3 * ts[-1])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    return tuple(float(x) for x in r.stdout.split())


def latency(msg):
    m = re.search(r"mean ([\d.]+), p50 ([\d.]+), p99 ([\d.]+), max ([\d.]+)", msg)
    return tuple(float(x) for x in m.groups()) if m else None


def row(lab, s):
    return (f"    {lab:26s} {BE.fmt3(s['pos_rms']):22s} {BE.fmt3(s['pos_max'], 3):20s} {BE.fmt3(s['vel_rms']):22s} "
            f"{BE.fmt3(s['att_rms']):22s} {BE.fmt3(s['att_max'], 4):20s}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="/work/synth")
    ap.add_argument("--drives", nargs="+", default=["A15", "ADIS16465"])
    ap.add_argument("--lag", type=float, default=10.0, help="fixed-lag window [s] of the online runs")
    ap.add_argument("--keep", default=None, help="folder for configs and outputs (default: temporary)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="runs of each batch / fixed-lag job; the fastest is reported (a shared VM's timings vary +-30 %%)")
    a = ap.parse_args()
    work = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="bench_graph_"))
    work.mkdir(parents=True, exist_ok=True)
    jit = machine_jitter()
    print(f"machine jitter: a fixed single-threaded job of {jit[0]:.2f} ms ran p99 {jit[1]:.2f} ms, "
          f"max {jit[2]:.2f} ms (the floor under any update-latency maximum below)")
    for name in a.drives:
        d, peer = BE.DRIVES[name], BE.PEERS[name]
        folder = Path(a.data) / name
        print(f"\n=== {name} ({folder}) — gravity grs80, outages 60 s every 150 s from {d['outage0']:.0f}")
        cfg_a, cfg_o = work / f"{name}_gnss.yaml", work / f"{name}_outage.yaml"
        BE.write_config(cfg_a, folder, d, zupt=True, outage=False)
        BE.write_config(cfg_o, folder, d, zupt=True, outage=True)
        runs = {}
        lagargs = ["--lag", str(a.lag)]
        for key, cfg, cmd in (("batch_a", cfg_a, ["smooth"]), ("batch_o", cfg_o, ["smooth"]),
                              ("lag_a", cfg_a, ["online", *lagargs]), ("lag_o", cfg_o, ["online", *lagargs]),
                              ("isam_o", cfg_o, ["online"])):
            out = work / f"{name}_{key}.nav"
            reps = [run_cli([cmd[0], str(cfg), *cmd[1:]], out) for _ in range(a.repeat if key != "isam_o" else 1)]
            runs[key] = min(reps, key=lambda r: r[0]) + (out,)
        # rough model (no Earth rotation) and the EKF forward filter on the outage config
        if name.startswith("ADIS"):
            cfg_r = work / f"{name}_outage_rough.yaml"
            cfg_r.write_text(cfg_o.read_text() + "graph:\n  earth_rotation: false\n")
            out = work / f"{name}_rough_o.nav"
            runs["rough_o"] = run_cli(["smooth", str(cfg_r)], out) + (out,)
            out = work / f"{name}_rough_lag_o.nav"
            runs["rough_lag_o"] = run_cli(["online", str(cfg_r), *lagargs], out) + (out,)
            cfg_ra = work / f"{name}_gnss_rough.yaml"
            cfg_ra.write_text(cfg_a.read_text() + "graph:\n  earth_rotation: false\n")
            out = work / f"{name}_rough_a.nav"
            runs["rough_a"] = run_cli(["smooth", str(cfg_ra)], out) + (out,)
        for key, cfg in (("ekf_a", cfg_a), ("ekf_o", cfg_o)):
            out = work / f"{name}_{key}.nav"
            runs[key] = run_cli(["filter", str(cfg)], out) + (out,)
        S = {k: BE.stats(BE.errors(v[3], folder), d["start"], d["outage0"]) for k, v in runs.items()}
        for k, v in runs.items():
            print(f"    [{k}] {v[2].splitlines()[0][:150]}")
        print("    accuracy with GNSS throughout (no outages):")
        print(f"    {'':26s} {'pos RMS N/E/D':22s} {'pos MAX N/E/D':20s} {'vel RMS N/E/D':22s} "
              f"{'att RMS R/P/Y':22s} {'att MAX R/P/Y':20s}")
        print(row("KF-GINS (PEERS.md)", peer))
        print(row("fusion EKF forward", S["ekf_a"]))
        print(row("graph batch", S["batch_a"]))
        print(row(f"graph online lag {a.lag:g} causal", S["lag_a"]))
        if "rough_a" in S:
            print(row("graph batch rough model", S["rough_a"]))
        r = np.asarray(S["batch_a"]["att_rms"]) / np.asarray(peer["att_rms"])
        print(f"    batch att RMS / KF-GINS per axis: {BE.fmt3(r, 2)} (target <= 0.8)")
        print(f"    outages ({S['batch_o']['out_n']}): horizontal error [m] at the end (mean/max) and largest inside "
              f"(mean/max); max |down| [m], max |yaw| [deg] inside")
        print(f"    {'KF-GINS (PEERS.md)':26s} end {peer['out_mean']:.3f} / {peer['out_max']:.3f}   "
              f"{'':22s} {peer['out_down']:.3f}   {peer['out_yaw']:.3f}")
        for lab, k in (("fusion EKF forward", "ekf_o"), ("graph batch", "batch_o"),
                       (f"graph online lag {a.lag:g} causal", "lag_o"), ("graph online iSAM2 causal", "isam_o"),
                       ("graph batch rough model", "rough_o"),
                       (f"graph online lag {a.lag:g} rough", "rough_lag_o")):
            if k not in S:
                continue
            s_ = S[k]
            print(f"    {lab:26s} end {s_['out_mean']:.3f} / {s_['out_max']:.3f}   in {s_['in_mean']:.3f} / "
                  f"{s_['in_max']:.3f}   {s_['out_down']:.3f}   {s_['out_yaw']:.3f}")
        tgt = [x / 4 for x in (peer["out_mean"], peer["out_max"])]
        print(f"    batch largest in-outage error mean/max {S['batch_o']['in_mean']:.3f} / {S['batch_o']['in_max']:.3f} m "
              f"(target <= 1/4 of KF-GINS end figures: {tgt[0]:.3f} / {tgt[1]:.3f})")
        for k in ("lag_o", "isam_o"):
            s_ = S[k]
            print(f"    {k} causal end mean/max vs KF-GINS: {s_['out_mean'] / peer['out_mean']:.2f}, "
                  f"{s_['out_max'] / peer['out_max']:.2f} (target <= 1); vs EKF forward: "
                  f"{s_['out_mean'] / S['ekf_o']['out_mean']:.2f}, {s_['out_max'] / S['ekf_o']['out_max']:.2f} "
                  f"(target <= 1.1)")
        if "rough_o" in S:
            print(f"    rough / rotating (batch, in-outage mean, max): "
                  f"{S['rough_o']['in_mean'] / S['batch_o']['in_mean']:.2f}, "
                  f"{S['rough_o']['in_max'] / S['batch_o']['in_max']:.2f} (target >= 2)")
            print(f"    rough / rotating (online lag causal, outage end mean, max): "
                  f"{S['rough_lag_o']['out_mean'] / S['lag_o']['out_mean']:.2f}, "
                  f"{S['rough_lag_o']['out_max'] / S['lag_o']['out_max']:.2f} (target >= 2; Tang et al. compare "
                  f"causal outputs, ours within 10 % of the EKF forward filter: see lag_o above)")
        nsamp = sum(1 for _ in open(runs["batch_a"][3]))
        print(f"    speed, whole process ({nsamp} samples; /usr/bin/time -v):")
        for k in ("batch_a", "batch_o", "lag_a", "lag_o", "isam_o", "ekf_a"):
            w, rss, msg, _ = runs[k]
            la = latency(msg)
            extra = f"; update ms mean/p50/p99/max {'/'.join(f'{x:.2f}' for x in la)}" if la else ""
            print(f"      {k:8s} {w:6.2f} s {nsamp / w / 1e3:6.0f}k samples/s  max RSS {rss:6.0f} MB{extra}")
        print("      targets (A15): batch >= 175k/s, <= 400 MB; fixed lag >= 100k/s, p99 <= 2 ms, max <= 20 ms")
    print(f"\noutputs in {work}")


if __name__ == "__main__":
    main()
