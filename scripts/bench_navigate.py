#!/usr/bin/env python3
"""Benchmark ``fusion navigate`` (free-inertial strapdown) on the clean synthetic A15 drive.

Generates the error-free A15 drive with the shared i2Nav generator
(``../shared/tools/i2nav_synth/gen_synth.py A15 DIR --clean``) into a cache folder unless
present, writes a KF-GINS-style config (initial state = truth at 456300 s from
``truth.nav``; ``gravity: grs80``, the generator's model, then ``gravity: wgs84``), runs
``fusion navigate`` as a whole process (``/usr/bin/time -v`` for the max RSS when
available) and prints IMU samples, wall time, samples/s, max RSS and the error against
truth over the first 1200 s (horizontal max / RMS, vertical max).

Peer figures (../shared/benchmarks/PEERS.md): KF-GINS 42.5k samples/s whole process and
2.3 mm over 1200 s free-inertial on this drive; pyins 180-270k samples/s.

Usage: python scripts/bench_navigate.py [--data DIR] [--cache DIR] [--repeat N]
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
SHARED = ROOT.parent / "shared"
GEN = SHARED / "tools" / "i2nav_synth" / "gen_synth.py"
sys.path.insert(0, str(ROOT))
START = 456300.0
WINDOW = 1200.0


def ensure_drive(folder: Path) -> Path:
    if (folder / "Leador-A15.txt").is_file() and (folder / "truth.nav").is_file():
        return folder
    if not GEN.is_file():
        sys.exit(f"generator not found: {GEN}")
    folder.mkdir(parents=True, exist_ok=True)
    print(f"generating the clean A15 drive into {folder} ...", flush=True)
    subprocess.run([sys.executable, str(GEN), "A15", str(folder), "--clean"], check=True,
                   stdout=subprocess.DEVNULL)
    return folder


def write_config(path: Path, drive: Path, truth_row, gravity: str) -> None:
    lat, lon, h = truth_row[2:5]
    vn, ve, vd = truth_row[5:8]
    roll, pitch, yaw = truth_row[8:11]
    path.write_text(f"""# fusion benchmark: free-inertial navigation on the clean A15 drive (KF-GINS keys)
imupath: "{drive / 'Leador-A15.txt'}"
gnsspath: "{drive / 'GNSS-RTK.txt'}"
outputpath: "{path.parent}"
imudatalen: 7
imudatarate: 200
starttime: {START:.3f}
endtime: -1
initpos: [ {lat:.11f}, {lon:.11f}, {h:.5f} ]
initvel: [ {vn:.6f}, {ve:.6f}, {vd:.6f} ]
initatt: [ {roll:.8f}, {pitch:.8f}, {yaw:.8f} ]
initposstd: [ 0.005, 0.004, 0.008 ]
initvelstd: [ 0.003, 0.004, 0.004 ]
initattstd: [ 0.003, 0.003, 0.023 ]
imunoise:
  arw: 0.003
  vrw: 0.03
  gbstd: 0.027
  abstd: 15.0
  gsstd: 300.0
  asstd: 300.0
  corrtime: 4.0
antlever: [ 0.136, -0.301, -0.184 ]
gravity: {gravity}
""")


def run_navigate(config: Path, out: Path):
    """One whole-process ``fusion navigate``; returns (wall s, CPU s or None, max RSS MB or
    None, stdout)."""
    cmd = [sys.executable, "-m", "fusion.cli", "navigate", str(config), "--out", str(out)]
    timer = Path("/usr/bin/time")
    if timer.exists():
        cmd = [str(timer), "-v"] + cmd
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=str(ROOT))
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        sys.exit(f"fusion navigate failed ({r.returncode}):\n{r.stdout}\n{r.stderr}")
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", r.stderr)
    rss = int(m.group(1)) / 1024.0 if m else None
    cpu = [re.search(rf"{k} time \(seconds\): ([\d.]+)", r.stderr) for k in ("User", "System")]
    cpu = sum(float(c.group(1)) for c in cpu) if all(cpu) else None
    return wall, cpu, rss, r.stdout.strip()


def phases(config: Path, out: Path) -> str:
    """In-process split of one run (after the imports): read, integrate, convert, write."""
    t0 = time.perf_counter()
    from fusion import strapdown
    from fusion.io.i2nav import read_imu, write_nav
    from fusion.io.kfgins_yaml import load_config
    t1 = time.perf_counter()
    cfg = load_config(config)
    imu = read_imu(cfg.imu_path, columns=cfg.imu_columns, rate=cfg.imu_rate).slice(cfg.start_time, cfg.end_time)
    t2 = time.perf_counter()
    st = strapdown.StrapdownState.from_nav(cfg.start_time, *cfg.init_pos, cfg.init_vel, cfg.init_att,
                                           gravity_model=cfg.gravity_model)
    _, o = strapdown.propagate(st, imu)
    t3 = time.perf_counter()
    traj = o.to_trajectory()
    t4 = time.perf_counter()
    write_nav(out, traj)
    t5 = time.perf_counter()
    n = len(imu.t)
    return (f"imports {t1 - t0:.2f} s, read {t2 - t1:.2f} s, integrate {t3 - t2:.3f} s "
            f"({n / (t3 - t2) / 1e6:.1f} M samples/s), convert {t4 - t3:.3f} s, write {t5 - t4:.2f} s")


def errors(nav_path: Path, truth):
    """Horizontal max / RMS and vertical max error [m] over (START, START + WINDOW]."""
    from fusion import earth
    from fusion.io.i2nav import read_nav

    nav = read_nav(nav_path)
    tt = truth[:, 1]
    sel = (nav.t > START) & (nav.t <= START + WINDOW + 1e-6)
    k = np.searchsorted(tt, nav.t[sel] - 1e-7)
    if not np.allclose(tt[k], nav.t[sel], atol=1e-6):
        sys.exit("output epochs do not match the truth epochs")
    lat, lon, h = np.radians(truth[k, 2]), np.radians(truth[k, 3]), truth[k, 4]
    R_m, R_n = earth.radii(lat)
    dn = (nav.lat[sel] - lat) * (R_m + h)
    de = (nav.lon[sel] - lon) * (R_n + h) * np.cos(lat)
    dd = -(nav.h[sel] - h)
    hor = np.hypot(dn, de)
    return len(nav.t), hor.max(), np.sqrt(np.mean(hor ** 2)), np.abs(dd).max()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None,
                    help="an existing clean A15 folder (default: generate into --cache)")
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "fusion-bench" / "A15_clean")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per gravity model (best is shown)")
    a = ap.parse_args()

    drive = a.data if a.data is not None else ensure_drive(a.cache)
    truth = np.loadtxt(drive / "truth.nav")
    row = truth[np.searchsorted(truth[:, 1], START - 1e-7)]
    if abs(row[1] - START) > 1e-6:
        sys.exit(f"no truth epoch at {START}")
    work = Path(tempfile.mkdtemp(prefix="fusion-bench-"))
    print(f"drive: {drive}    (clean A15, 200 Hz, free-inertial from truth at {START:.0f} s)")
    print(f"command: {sys.executable} -m fusion.cli navigate CONFIG --out OUT.nav")
    print(f"{'gravity':8s} {'samples':>8s} {'wall s':>7s} {'samples/s':>10s} {'CPU s':>6s} {'max RSS':>8s} "
          f"{'hor max':>9s} {'hor RMS':>9s} {'vert max':>9s}   (errors over the first {WINDOW:.0f} s)")
    for gravity in ("grs80", "wgs84"):
        cfg = work / f"a15_{gravity}.yaml"
        out = work / f"a15_{gravity}.nav"
        write_config(cfg, drive, row, gravity)
        runs = [run_navigate(cfg, out) for _ in range(max(1, a.repeat))]
        first = runs[0]
        wall, cpu, rss, line = min(runs, key=lambda r: r[0])
        n, hmax, hrms, vmax = errors(out, truth)
        rss_s = f"{rss:.0f} MB" if rss is not None else "n/a"
        cpu_s = f"{cpu:.2f}" if cpu is not None else "n/a"
        print(f"{gravity:8s} {n:8d} {wall:7.2f} {n / wall:10,.0f} {cpu_s:>6s} {rss_s:>8s} "
              f"{hmax * 1e3:7.2f}mm {hrms * 1e3:7.2f}mm {vmax * 1e3:7.2f}mm   (first run {first[0]:.2f} s)")
        print(f"         fusion: {line}")
        print(f"         phases (in-process, warm): {phases(cfg, work / 'phases.nav')}")
    print(f"load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores "
          "(timings scale with other load)")
    print("targets: >= 250k samples/s whole process; < 10 mm horizontal over 1200 s "
          "(KF-GINS: 42.5k samples/s, 2.3 mm; pyins 180-270k samples/s)")


if __name__ == "__main__":
    main()
