#!/usr/bin/env python3
"""First and second run of the README's main job, as a new user meets it.

The main job: step 1 ``fusion validate data/px4_fixedwing/InputFilesPX4_flow.zip --out DIR
--outage 30 20 40`` (the headline table), step 2 ``fusion smooth <the zip> --out OUT.nav``
and ``fusion report OUT.nav --reference <the zip> --out DIR``. "First run" means no numba
cache: the commands run with ``NUMBA_CACHE_DIR`` pointing at a new empty folder (numba then
ignores any ``__pycache__`` caches in the tree), so every kernel a command uses compiles; the
second run repeats the job with the cache the first one wrote. Each command is a whole
process (``python -m fusion.cli``, cwd = the tree measured); the script prints wall time and
CPU time (user + sys of the child and the children it waited for) per command, per step and
in total. ``PYTHONDONTWRITEBYTECODE`` is removed from the children's environment (a user's
shell does not set it; without bytecode caches every process compiles fusion's modules
again, ~0.2 s each).

``--precompile`` runs the install step ``python -m fusion.precompile`` in the fresh cache
first (its time printed apart): the "first run" is then the first after such an install.

``--clone REF`` (repeatable) measures fresh clones (``git clone`` of this repository, then
``REF`` checked out: no ``__pycache__``, no bytecode) instead of this working tree, one after
the other in every repetition, e.g. ``--clone main --clone HEAD``: on a shared machine only
alternating runs compare.

``--kernels`` adds, for the first run, the numba compile CPU time of every kernel compiled
from Python (callees included in their first caller), measured with numba's compile events
inside each command's process.

Usage: python scripts/bench_first_run.py [--repeat N] [--kernels] [--precompile] [--clone REF ...] [--keep DIR]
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
STEPS = {"validate": "step 1", "smooth": "step 2", "report": "step 2"}

# run the CLI in-process with a numba compile-event listener; one line per kernel compiled from
# Python (CPU seconds, callees included), printed at once so that a forked child's count too
_PROBE = r"""
import json, sys, time
from numba.core import event
stack = []
class _L(event.Listener):
    def on_start(self, ev):
        d = ev.data["dispatcher"]
        stack.append((time.process_time(), f"{d.py_func.__module__}.{d.py_func.__qualname__}"))
    def on_end(self, ev):
        t0, name = stack.pop()
        if not stack:
            print("KERNEL " + json.dumps([name, time.process_time() - t0]), file=sys.stderr, flush=True)
event.register("numba:compile", _L())
from fusion.cli import main
sys.exit(main(sys.argv[1:]))
"""


def commands(out: Path):
    nav = out / "px4_fixedwing.nav"
    return [("validate", ["validate", LOG, "--out", str(out / "px4_validate"), "--outage", "30", "20", "40"]),
            ("smooth", ["smooth", LOG, "--out", str(nav)]),
            ("report", ["report", str(nav), "--reference", LOG, "--out", str(out / "px4_fixedwing_report")])]


def _child_cpu(r0, r1):
    return (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def run(cmd, tree: Path, env):
    """One child process: (wall [s], cpu [s], kernels dict or None)."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    kernels = {}
    for line in p.stderr.splitlines():
        if line.startswith("KERNEL "):
            name, sec = json.loads(line[7:])
            kernels[name] = kernels.get(name, 0.0) + sec
    return wall, _child_cpu(r0, r1), kernels


def clone(ref: str, base: Path) -> tuple[str, Path]:
    """A fresh clone of this repository with ``ref`` checked out: (label, folder)."""
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", ref], capture_output=True, text=True,
                         check=True).stdout.strip()
    dest = base / f"clone_{ref.replace('/', '_')}_{sha}"
    if not dest.exists():
        subprocess.run(["git", "clone", "-q", "--no-checkout", str(ROOT), str(dest)], check=True)
        subprocess.run(["git", "-C", str(dest), "checkout", "-q", sha], check=True)
    return f"{ref} ({sha})", dest


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=1, help="fresh-cache repetitions (each: first + second run)")
    ap.add_argument("--kernels", action="store_true", help="per-kernel compile CPU time of the first run")
    ap.add_argument("--precompile", action="store_true", help="run python -m fusion.precompile first (install step)")
    ap.add_argument("--clone", action="append", default=[], metavar="REF", help="measure a fresh clone at REF")
    ap.add_argument("--keep", type=Path, default=None, help="folder for the cache and outputs (default: temporary)")
    a = ap.parse_args()
    base = Path(tempfile.mkdtemp(prefix="fusion-first-run-")) if a.keep is None else a.keep
    base.mkdir(parents=True, exist_ok=True)
    rows = []            # (tree label, rep, which, command, wall, cpu)
    try:
        trees = [clone(ref, base) for ref in a.clone] or [("working tree", ROOT)]
        for rep in range(a.repeat):
            for t, (label, tree) in enumerate(trees):
                cache = base / f"numba_cache_{t}_{rep}"
                shutil.rmtree(cache, ignore_errors=True)
                cache.mkdir(parents=True)
                env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(tree))
                env.pop("PYTHONDONTWRITEBYTECODE", None)
                tag = f"{label:18s} run {rep}"
                if a.precompile:
                    wall, cpu, _ = run([sys.executable, "-m", "fusion.precompile", "--quiet"], tree, env)
                    rows.append((label, rep, "install", "precompile", wall, cpu))
                    print(f"{tag} install step (python -m fusion.precompile): wall {wall:6.2f} s, cpu {cpu:6.2f} s",
                          flush=True)
                for which in ("first", "second"):
                    for name, args in commands(base / f"out_{t}_{rep}"):
                        probe = a.kernels and which == "first"
                        cmd = [sys.executable, "-c", _PROBE, *args] if probe else [sys.executable, "-m", "fusion.cli",
                                                                                    *args]
                        wall, cpu, kern = run(cmd, tree, env)
                        rows.append((label, rep, which, name, wall, cpu))
                        print(f"{tag} {which:6s} {name:8s}: wall {wall:6.2f} s, cpu {cpu:6.2f} s", flush=True)
                        for k, v in sorted((kern or {}).items(), key=lambda kv: -kv[1]):
                            print(f"    compile {v:6.2f} s cpu  {k}")
    finally:
        if a.keep is None:
            shutil.rmtree(base, ignore_errors=True)
    print(f"\nmain job, best of {a.repeat} (wall / cpu [s])")
    for label, _ in trees:
        print(f"  {label}")
        for which in (("install",) if a.precompile else ()) + ("first", "second"):
            parts = {}
            for lb, rep, w, name, wall, cpu in rows:
                if lb == label and w == which:
                    key = "install" if w == "install" else STEPS[name]
                    for k in (key, "job"):
                        p = parts.setdefault(k, {}).setdefault(rep, [0.0, 0.0])
                        p[0] += wall
                        p[1] += cpu
            txt = ", ".join(f"{k} {min(v.values())[0]:6.2f} / {min(v.values(), key=lambda x: x[1])[1]:6.2f}"
                            for k, v in parts.items() if not (which == "install" and k == "job"))
            print(f"    {which:7s} {txt}")


if __name__ == "__main__":
    main()
