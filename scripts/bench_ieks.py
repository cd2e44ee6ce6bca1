#!/usr/bin/env python3
"""EKF + RTS against EKF + iterated smoother (fusion.ekf.ieks) on the i2Nav synthetic drives.

The configs of ``scripts/bench_ekf.py`` (60 s GNSS outages every 150 s, standstill updates
on), run in-process through :func:`fusion.pipeline.run_filter` with ``smooth=True``, once
with the RTS and once with ``ekf: smoother_iterations: N``; scored against ``truth.nav``:
the largest horizontal error inside each outage (mean / max over the outages), RMS
position after 200 s, and the CPU seconds of each run.

Usage::

    python scripts/bench_ieks.py [--data /work/synth] [--drives A15 ADIS16465] [--iterations 5]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))


def main():
    import bench_ekf as B
    from fusion.pipeline import run_filter
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="/work/synth")
    ap.add_argument("--drives", nargs="+", default=["A15", "ADIS16465"])
    ap.add_argument("--iterations", type=int, default=5)
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_ieks_"))
    print("| drive | smoother | in-outage largest horizontal mean / max [m] | pos RMS N/E/D [m] | CPU [s] |")
    print("|---|---|---|---|---|")
    for name in a.drives:
        d, folder = B.DRIVES[name], Path(a.data) / name
        cfg = work / f"{name}.yaml"
        B.write_config(cfg, folder, d, zupt=True, outage=True)
        for label, extra in (("RTS", ""), (f"IEKS (<= {a.iterations} it.)", f"  smoother_iterations: {a.iterations}\n")):
            c = work / f"{name}_{len(extra)}.yaml"
            c.write_text(cfg.read_text() + extra)
            out = work / f"{name}_{len(extra)}.nav"
            t = time.process_time()
            res = run_filter(c, out, smooth=True, quiet=True)
            cpu = time.process_time() - t
            s = B.stats(B.errors(out, folder), d["start"], d["outage0"])
            it = getattr(res.smoothed, "meta", {}).get("iterations", 0)
            print(f"| {name} | {label}{f', {it} run' if it else ''} | {s['in_mean']:.3f} / {s['in_max']:.3f} | "
                  f"{B.fmt3(s['pos_rms'])} | {cpu:.1f} |", flush=True)


if __name__ == "__main__":
    main()
