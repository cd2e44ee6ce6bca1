"""Round trip of ``fusion convert``: ``fusion filter LOG`` against ``fusion filter`` on the
converted KF-GINS config; prints the largest position / velocity / attitude difference.

    python scripts/convert_roundtrip.py LOG [--set KEY=VALUE ...] [--smooth]
"""
import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


def nav_difference(a_path, b_path):
    """Largest 3-D position [m], velocity [m/s] and attitude [deg] difference of two .nav
    files at their common epochs (and the number of common epochs)."""
    from fusion.earth import geodetic_to_ecef
    from fusion.io.i2nav import read_nav
    a, b = read_nav(a_path), read_nav(b_path)
    ta, tb = np.round(a.t, 6), np.round(b.t, 6)
    common, ia, ib = np.intersect1d(ta, tb, return_indices=True)
    pa = geodetic_to_ecef(a.lat[ia], a.lon[ia], a.h[ia])
    pb = geodetic_to_ecef(b.lat[ib], b.lon[ib], b.h[ib])
    dp = float(np.max(np.linalg.norm(pa - pb, axis=1)))
    dv = float(np.max(np.linalg.norm(a.vel_n[ia] - b.vel_n[ib], axis=1)))
    de = np.degrees(np.angle(np.exp(1j * (a.euler[ia] - b.euler[ib]))))
    return dp, dv, float(np.max(np.abs(de))), len(common)


def roundtrip(log, sets=(), smooth=False, workdir=None, cwd=None):
    work = Path(workdir or tempfile.mkdtemp())
    s = [x for kv in sets for x in ("--set", kv)]
    sm = ["--smooth"] if smooth else []
    run = lambda *a: subprocess.run([sys.executable, "-m", "fusion.cli", *a], check=True, cwd=cwd,  # noqa: E731
                                    capture_output=True, text=True)
    run("convert", str(log), "--to", "i2nav", "--out", str(work / "conv"), "--quiet", *s)
    run("filter", str(log), "--out", str(work / "log.nav"), "--quiet", *s, *sm)
    run("filter", str(work / "conv" / "config.yaml"), "--out", str(work / "cfg.nav"), "--quiet", *sm)
    return nav_difference(work / "log.nav", work / "cfg.nav")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("log")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--smooth", action="store_true")
    a = ap.parse_args()
    dp, dv, de, n = roundtrip(a.log, a.set, a.smooth)
    print(f"{Path(a.log).name} {' '.join(a.set)}{' --smooth' if a.smooth else ''}: {n} common epochs, "
          f"max |dp| {dp * 100:.4f} cm, max |dv| {dv * 100:.4f} cm/s, max |datt| {de:.5f} deg")
