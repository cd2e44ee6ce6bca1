"""``python -m fusion.precompile``: compile the numba kernels of the README's main job into
the on-disk cache once, at install, so that the first real run loads them instead of
compiling (~60 s of CPU).

It runs the main job itself on the bundled PX4 flight (``fusion validate`` with its outages,
then ``fusion smooth`` and ``fusion report``) into a temporary folder, through the same
command line (so the kernels are compiled for exactly the argument types real runs use), then
deletes the outputs. The work is split into :data:`SHARES`, one process each, run side by
side when the machine has a second core: numba compiles and caches each function apart, so
a share compiles what its commands call (the ones both call, the log's parser and the
standstill detector, are compiled by both at once: ~3 s CPU, the same entries). The EKF
share is the validate run of the EKF estimators (its loop and the RTS pass are most of the
compile); the graph share runs ``smooth``, ``report`` and the validate run of the graph
estimators, in one process, so that each kernel compiles once there.

The cache is numba's own (``NUMBA_CACHE_DIR`` if set, else the package's ``__pycache__``
folders, else the user-wide cache), stamped by :mod:`fusion.jitcache`: an edit of any numba
module of fusion invalidates it (run this again, or let the next run compile). A command
outside the main job may still compile kernels (other argument types, other branches), once.

Usage: ``python -m fusion.precompile [--quiet] [--workers N]``; prints the CPU time per job.
"""
from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PX4 = ROOT / "data" / "px4_fixedwing" / "InputFilesPX4_flow.zip"
OUTAGE = ["--outage", "30", "20", "40"]


def shares(out: Path):
    """The main job split in two: lists of ``(name, fusion command line)``, one per process.
    Together they run every estimator of ``fusion validate``'s default set once."""
    nav = out / "px4.nav"
    return [[("validate ekf rts", ["validate", str(PX4), "--out", str(out / "v_ekf"), *OUTAGE,
                                   "--estimators", "rts", "ekf"])],
            [("smooth", ["smooth", str(PX4), "--out", str(nav)]),
             ("report", ["report", str(nav), "--reference", str(PX4), "--out", str(out / "report")]),
             ("validate batch fixed_lag", ["validate", str(PX4), "--out", str(out / "v_graph"), *OUTAGE,
                                           "--estimators", "batch", "fixed_lag"])]]


def _run_share(jobs, quiet: bool) -> int:
    """Run ``jobs`` in this process through :func:`fusion.cli.main`."""
    from fusion.cli import main as fusion_main
    for name, args in jobs:
        t0 = _cpu()
        rc = fusion_main([*args, "--quiet"])
        if rc:
            print(f"fusion.precompile: `fusion {' '.join(args)}` failed ({rc})", file=sys.stderr)
            return rc
        if not quiet:
            print(f"precompiled {name:26s} {_cpu() - t0:6.1f} s CPU", flush=True)
    return 0


def _cpu() -> float:
    """CPU seconds of this process and the children it waited for (validate's forked one)."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + ru.ru_utime + ru.ru_stime


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:                 # pragma: no cover - not Linux
        return os.cpu_count() or 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fusion.precompile", description=__doc__.splitlines()[0])
    ap.add_argument("--quiet", action="store_true", help="print nothing but errors")
    ap.add_argument("--workers", type=int, default=None,
                    help="processes side by side (default: the cores, at most one per share)")
    ap.add_argument("--share", type=int, default=None, help=argparse.SUPPRESS)    # a worker: its share only
    ap.add_argument("--tmp", type=Path, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if not PX4.exists():
        print(f"fusion.precompile: bundled data not found ({PX4}); nothing compiled", file=sys.stderr)
        return 2
    if a.share is not None:
        return _run_share(shares(a.tmp)[a.share], a.quiet)
    out = Path(tempfile.mkdtemp(prefix="fusion-precompile-"))
    n = len(shares(out))
    workers = max(1, min(n, a.workers or _cores()))
    t0 = time.perf_counter()
    try:
        if workers == 1:
            rc = 0
            for jobs in shares(out):
                rc = rc or _run_share(jobs, a.quiet)
        else:
            cmd = [sys.executable, "-m", "fusion.precompile", "--tmp", str(out)] + (["--quiet"] if a.quiet else [])
            procs = [subprocess.Popen([*cmd, "--share", str(k)]) for k in range(n)]
            rc = max(p.wait() for p in procs)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    ru = resource.getrusage(resource.RUSAGE_CHILDREN if workers > 1 else resource.RUSAGE_SELF)
    if not a.quiet and not rc:
        print(f"fusion kernels of the main job compiled into numba's cache: {time.perf_counter() - t0:.1f} s wall, "
              f"{ru.ru_utime + ru.ru_stime:.1f} s CPU ({workers} process{'es' if workers > 1 else ''})")
    return rc


if __name__ == "__main__":
    sys.exit(main())
