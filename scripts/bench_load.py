#!/usr/bin/env python3
"""CPU time of ``pipeline.load`` (a config's read, GNSS preparation and standstill stages,
no estimator) beside a control tree, alternating child processes (the machine is shared:
the ratio to the control beside it is the figure).

    python scripts/bench_load.py --control /path/to/other/checkout [--drives A15 ADIS16465]

Configs are scripts/bench_ekf.py's (GNSS throughout, standstill updates on). Each child
loads once to warm up (numba cache, first calls), then prints the best of ``--inner`` loads.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

_CHILD = r"""
import sys, time
tree, cfg, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
sys.path.insert(0, tree)
import fusion.pipeline as P
assert P.__file__.startswith(tree), P.__file__
P.load(cfg)
best = float("inf")
for _ in range(n):
    t0 = time.process_time()
    P.load(cfg)
    best = min(best, time.process_time() - t0)
print(best)
"""


def main() -> None:
    import bench_ekf as be
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--control", type=Path, required=True, help="the control checkout of fusion")
    ap.add_argument("--data", type=Path, default=Path("/work/synth"))
    ap.add_argument("--drives", nargs="+", default=["A15", "ADIS16465"])
    ap.add_argument("--repeat", type=int, default=3, help="alternating rounds (best of N per tree)")
    ap.add_argument("--inner", type=int, default=3, help="loads per child process")
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_load_"))
    trees = {"this": ROOT, "control": a.control.resolve()}
    for name in a.drives:
        cfg = work / f"{name}.yaml"
        be.write_config(cfg, a.data / name, be.DRIVES[name], zupt=True, outage=False)
        best = {}
        for _ in range(a.repeat):
            for tag, tree in trees.items():
                p = subprocess.run([sys.executable, "-c", _CHILD, str(tree), str(cfg), str(a.inner)],
                                   capture_output=True, text=True, cwd=tree)
                if p.returncode:
                    raise SystemExit(p.stderr[-3000:])
                best[tag] = min(best.get(tag, float("inf")), float(p.stdout.split()[-1]))
        print(f"=== {name}: pipeline.load CPU, best of {a.repeat} x {a.inner}: this {best['this']:.3f} s, "
              f"control {best['control']:.3f} s, this / control {best['this'] / best['control']:.3f}")


if __name__ == "__main__":
    main()
