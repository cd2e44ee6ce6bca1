"""``python -m fusion.precompile``: compile fusion's numba kernels into the on-disk cache once,
at install, so that the first real run loads them instead of compiling (~60 s of CPU).

It runs the README's main job on the bundled PX4 flight (``fusion validate`` with its
outages, ``fusion smooth``, ``fusion report``) and the sample flight's ``filter --smooth`` and
``navigate`` into a temporary folder, through the same command line (so the kernels are
compiled for exactly the argument types real runs use), then deletes the outputs. The cache
is numba's own (``NUMBA_CACHE_DIR`` if set, else the package's ``__pycache__`` folders, else
the user-wide cache), stamped by :mod:`fusion.jitcache`: an edit of any numba module of
fusion invalidates it (run this again, or let the next run compile). A kernel a later
command needs with other argument types still compiles then, once.

Usage: ``python -m fusion.precompile [--quiet]``; prints the CPU time per job.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PX4 = ROOT / "data" / "px4_fixedwing" / "InputFilesPX4_flow.zip"
SAMPLE = ROOT / "data" / "sample_flight" / "config.yaml"


def jobs(out: Path):
    """``(name, fusion command line)`` of every job run (the README's main job first)."""
    nav = out / "px4.nav"
    return [("validate", ["validate", str(PX4), "--out", str(out / "validate"), "--outage", "30", "20", "40"]),
            ("smooth", ["smooth", str(PX4), "--out", str(nav)]),
            ("report", ["report", str(nav), "--reference", str(PX4), "--out", str(out / "report")]),
            ("filter --smooth", ["filter", str(SAMPLE), "--out", str(out / "sample.nav"), "--smooth"]),
            ("navigate", ["navigate", str(SAMPLE), "--out", str(out / "sample_free.nav")])]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fusion.precompile", description=__doc__.splitlines()[0])
    ap.add_argument("--quiet", action="store_true", help="print nothing but errors")
    a = ap.parse_args(argv)
    from fusion.cli import main as fusion_main
    missing = [str(p) for p in (PX4, SAMPLE) if not p.exists()]
    if missing:
        print(f"fusion.precompile: bundled data not found ({', '.join(missing)}); nothing compiled",
              file=sys.stderr)
        return 2
    out = Path(tempfile.mkdtemp(prefix="fusion-precompile-"))
    t_all = time.process_time()
    try:
        for name, args in jobs(out):
            t0 = time.process_time()
            rc = fusion_main([*args, "--quiet"])
            if rc:
                print(f"fusion.precompile: `fusion {' '.join(args)}` failed ({rc})", file=sys.stderr)
                return rc
            if not a.quiet:
                print(f"precompiled {name:16s} {time.process_time() - t0:6.1f} s CPU", flush=True)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    if not a.quiet:
        print(f"fusion kernels compiled into numba's cache: {time.process_time() - t_all:.1f} s CPU")
    return 0


if __name__ == "__main__":
    sys.exit(main())
