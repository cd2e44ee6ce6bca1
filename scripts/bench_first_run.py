#!/usr/bin/env python3
"""First and second run of the README's main job, as a new user meets it.

The main job is ``fusion validate data/px4_fixedwing/InputFilesPX4_flow.zip --out DIR
--outage 30 20 40``, ``fusion smooth <the zip> --out OUT.nav`` and ``fusion report OUT.nav
--reference <the zip> --out DIR``. "First run" means no numba
cache: the commands run with ``NUMBA_CACHE_DIR`` pointing at a new empty folder (numba then
ignores any ``__pycache__`` caches in the tree), so every kernel a command uses compiles; the
second run repeats the job with the cache the first one wrote. Each command is a whole
process (``python -m fusion.cli``, cwd = the repository); the script prints wall time and
CPU time (user + sys of the child) per command and in total. On a shared machine the CPU
time is the steadier figure; on an idle one the two agree.

``--kernels`` adds, for the first run, the numba compile CPU time of every kernel compiled
from Python (callees included in their first caller), measured with numba's compile events
inside each command's process.

``--precompile`` runs the install step ``python -m fusion.precompile`` in the fresh cache
first (its time printed apart): the "first run" is then the first after such an install.

Usage: python scripts/bench_first_run.py [--repeat N] [--kernels] [--precompile] [--keep DIR]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LOG = "data/px4_fixedwing/InputFilesPX4_flow.zip"

# run the CLI in-process with a numba compile-event listener; print per-kernel CPU seconds
_PROBE = r"""
import json, sys, time
from numba.core import event
stack, top = [], {}
class _L(event.Listener):
    def on_start(self, ev):
        d = ev.data["dispatcher"]
        stack.append((time.process_time(), f"{d.py_func.__module__}.{d.py_func.__qualname__}"))
    def on_end(self, ev):
        t0, name = stack.pop()
        if not stack:
            top[name] = top.get(name, 0.0) + time.process_time() - t0
event.register("numba:compile", _L())
from fusion.cli import main
try:
    rc = main(sys.argv[1:])
finally:
    print("KERNELS " + json.dumps(top), file=sys.stderr)
"""


def commands(out: Path):
    nav = out / "px4_fixedwing.nav"
    return [("validate", ["validate", LOG, "--out", str(out / "px4_validate"), "--outage", "30", "20", "40"]),
            ("smooth", ["smooth", LOG, "--out", str(nav)]),
            ("report", ["report", str(nav), "--reference", LOG, "--out", str(out / "px4_fixedwing_report")])]


def run(args, env, probe: bool):
    """One command as a child process: (wall [s], cpu [s], kernels dict or None)."""
    cmd = [sys.executable, "-c", _PROBE, *args] if probe else [sys.executable, "-m", "fusion.cli", *args]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        sys.exit(f"{' '.join(args)} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    kernels = None
    for line in p.stderr.splitlines():
        if line.startswith("KERNELS "):
            kernels = json.loads(line[8:])
    return wall, cpu, kernels


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=1, help="fresh-cache repetitions (each: first + second run)")
    ap.add_argument("--kernels", action="store_true", help="per-kernel compile CPU time of the first run")
    ap.add_argument("--precompile", action="store_true", help="run python -m fusion.precompile first (install step)")
    ap.add_argument("--keep", type=Path, default=None, help="folder for the cache and outputs (default: temporary)")
    a = ap.parse_args()
    base = Path(tempfile.mkdtemp(prefix="fusion-first-run-")) if a.keep is None else a.keep
    rows = []
    try:
        for rep in range(a.repeat):
            cache = base / f"numba_cache_{rep}"
            shutil.rmtree(cache, ignore_errors=True)
            cache.mkdir(parents=True)
            env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT))
            if a.precompile:
                r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
                t0 = time.perf_counter()
                subprocess.run([sys.executable, "-m", "fusion.precompile", "--quiet"], cwd=ROOT, env=env, check=True)
                r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
                print(f"run {rep} install step (python -m fusion.precompile): wall {time.perf_counter() - t0:6.2f} s, "
                      f"cpu {(r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime):6.2f} s", flush=True)
            for which in ("first", "second"):
                for name, args in commands(base / f"out_{rep}"):
                    wall, cpu, kern = run(args, env, probe=a.kernels and which == "first")
                    rows.append((rep, which, name, wall, cpu))
                    print(f"run {rep} {which:6s} {name:6s}: wall {wall:6.2f} s, cpu {cpu:6.2f} s", flush=True)
                    if kern:
                        for k, v in sorted(kern.items(), key=lambda kv: -kv[1]):
                            print(f"    compile {v:6.2f} s cpu  {k}")
    finally:
        if a.keep is None:
            shutil.rmtree(base, ignore_errors=True)
    print("\nmain job (validate + smooth + report), best of", a.repeat)
    for which in ("first", "second"):
        tot = {}
        for rep, w, name, wall, cpu in rows:
            if w == which:
                t = tot.setdefault(rep, [0.0, 0.0])
                t[0] += wall
                t[1] += cpu
        wall, cpu = min(tot.values())
        print(f"  {which} run: wall {wall:6.2f} s, cpu {cpu:6.2f} s")


if __name__ == "__main__":
    main()
