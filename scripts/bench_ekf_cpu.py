#!/usr/bin/env python3
"""EKF speed as CPU time, beside a control tree: samples per CPU second of the forward filter
(``run_ekf`` alone) and of the whole process, for this tree and for a control tree run
alternately (the machine is shared: absolute times drift, the ratio to the control beside
it does not). ``filter_loop`` is the compiled loop alone, ``run_ekf`` adds its Python
set-up (arrays, the standstill flags, the result).

The control is another checkout of fusion, e.g. the commit before a change::

    git archive 8d62ce5 | tar -x -C /tmp/control
    python scripts/bench_ekf_cpu.py --control /tmp/control [--drives A15 ADIS16465] [--cov-every 1]

Each measurement is a whole process (``python -c``: imports, the numba cache load, reading
the text files, the filter, writing the ``.nav`` and ``_std.txt``); one warm-up process per
tree first fills its numba cache. Configs are scripts/bench_ekf.py's (GNSS throughout,
standstill updates on). Printed per drive and tree: best-of-N CPU of ``filter_loop``, ``run_ekf`` and of the
whole process (user + sys of the child), samples per CPU second, and this tree / control.
"""
from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

_CHILD = r"""
import sys, time
tree, cfg, out = sys.argv[1:4]
sys.path.insert(0, tree)
import fusion.ekf.filter as F
import fusion.ekf.loop as L
import fusion.ekf.run as R
assert F.__file__.startswith(tree), F.__file__
T = {}
def timed(f, key):
    def g(*a, **k):
        t0 = time.process_time(); r = f(*a, **k); T[key] = time.process_time() - t0; return r
    return g
F.run_ekf = timed(F.run_ekf, "EKF")
if hasattr(R, "run_ekf"):
    R.run_ekf = F.run_ekf
L.filter_loop = timed(L.filter_loop, "LOOP")
import fusion.pipeline as P
(P if hasattr(P, "run_filter") else R).run_filter(cfg, out, smooth=False, quiet=True)   # its home moved
print("EKF", T["EKF"], "LOOP", T["LOOP"])
"""


def one(tree: Path, cfg: Path, out: Path):
    """(filter_loop CPU, run_ekf CPU, whole-process CPU) [s] of one child process."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    p = subprocess.run([sys.executable, "-c", _CHILD, str(tree), str(cfg), str(out)], capture_output=True,
                       text=True, cwd=tree)
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode:
        raise SystemExit(p.stderr[-3000:])
    w = p.stdout.split()
    ekf, loop = float(w[w.index("EKF") + 1]), float(w[w.index("LOOP") + 1])
    return loop, ekf, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def main() -> None:
    import bench_ekf as be
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--control", type=Path, required=True, help="the control checkout of fusion")
    ap.add_argument("--data", type=Path, default=Path("/work/synth"))
    ap.add_argument("--drives", nargs="+", default=["A15", "ADIS16465"])
    ap.add_argument("--repeat", type=int, default=3, help="alternating rounds (best of N per tree)")
    ap.add_argument("--cov-every", type=int, default=None, help="covariance step in IMU samples")
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_ekf_cpu_"))
    trees = {"this": ROOT, "control": a.control.resolve()}
    for name in a.drives:
        cfg = work / f"{name}.yaml"
        be.write_config(cfg, a.data / name, be.DRIVES[name], zupt=True, outage=False, cov_every=a.cov_every)
        best = {}
        for tag, tree in trees.items():
            one(tree, cfg, work / f"{name}_{tag}.nav")      # warm-up: the tree's numba cache
        for _ in range(a.repeat):
            for tag, tree in trees.items():
                r = one(tree, cfg, work / f"{name}_{tag}.nav")
                b = best.setdefault(tag, list(r))
                b[:] = [min(u, w) for u, w in zip(b, r)]
        n = sum(1 for _ in open(work / f"{name}_this.nav"))
        same = (work / f"{name}_this.nav").read_bytes() == (work / f"{name}_control.nav").read_bytes()
        print(f"=== {name}: {n} samples, cov_every {a.cov_every or 'default (0.1 s)'}, best of {a.repeat}; "
              f".nav {'byte-identical' if same else 'DIFFERENT'} to the control's")
        for tag in trees:
            loop, ekf, cpu = best[tag]
            print(f"  {tag:8s} filter_loop {loop:6.3f} s = {n / loop / 1e3:5.0f}k/s; run_ekf {ekf:6.3f} s = "
                  f"{n / ekf / 1e3:5.0f}k/s; whole process {cpu:6.2f} s = {n / cpu / 1e3:4.0f}k samples/CPU s")
        r = [u / w for u, w in zip(best["this"], best["control"])]
        print(f"  this / control CPU: filter_loop {r[0]:.3f}, run_ekf {r[1]:.3f}, whole process {r[2]:.3f}")


if __name__ == "__main__":
    main()
