#!/usr/bin/env python3
"""Accuracy and speed of the reference EKF (and RTS smoother) on the i2Nav synthetic drives,
next to KF-GINS's figures from ../shared/benchmarks/PEERS.md.

The drives come from ``../shared/tools/i2nav_synth/gen_synth.py`` (A15 and ADIS16465, seed 1),
which uses the GRS80 normal-gravity series of KF-GINS: the configs written here set
``gravity: grs80`` (fusion's default is WGS84 Somigliana). Settings are the peers' (PEERS.md):
initial state = truth at start, their noise parameters, lever arms, and GNSS outages of
60 s every 150 s from 456700 (A15) / 357900 (ADIS).

Usage::

    python scripts/bench_ekf.py [--data /work/synth] [--drives A15 ADIS16465] [--no-zupt-run]
                                [--cov-every N]

``--cov-every 1`` propagates the covariance at every IMU sample, as KF-GINS does (fusion's
default is every 0.1 s, ``EkfOptions.cov_dt``): the same work as KF-GINS for the speed rows.

Each run is a separate whole process (``python -c 'run_filter(...)'``: imports, numba cache
load, reading the text files, filter, smoother, writing the .nav at IMU rate and the std
file), timed by wall clock. Errors are against ``truth.nav`` at every output epoch, the first
200 s after the start skipped (fusion.metrics.summary); outage figures by
fusion.metrics.outage_errors: horizontal error at the last output epoch before GNSS returns,
and the largest |down|, |yaw| and horizontal error inside each outage.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PEERS = {  # KF-GINS rows of PEERS.md
    "A15": dict(pos_rms=(.0059, .0056, .0098), pos_max=(.025, .025, .047), vel_rms=(.0014, .0014, .0016),
                att_rms=(.0005, .0005, .0064), att_max=(.0014, .0017, .025), out_n=20, out_mean=0.28,
                out_max=0.65, out_down=0.44, out_yaw=0.014, rate=42.5e3, smooth_target=(0.07, 0.16)),
    "ADIS16465": dict(pos_rms=(.0090, .0105, .0224), pos_max=(.045, .041, .074), vel_rms=(.0047, .0049, .0054),
                      att_rms=(.0073, .0072, .043), att_max=(.023, .026, .19), out_n=8, out_mean=5.1,
                      out_max=9.9, out_down=2.06, out_yaw=0.28, rate=38.0e3, smooth_target=(1.3, 2.5)),
}

DRIVES = {
    "A15": dict(imu="Leador-A15.txt", gnss="GNSS-RTK.txt", cols=7, start=456300.0,
                att=(0.0, 0.0, 185.70235133), posstd=(0.005, 0.004, 0.008), velstd=(0.003, 0.004, 0.004),
                attstd=(0.003, 0.003, 0.023), arw=0.003, vrw=0.03, gb=0.027, ab=15, gs=300, as_=300, corr=4,
                lever=(0.136, -0.301, -0.184), outage0=456700.0),
    "ADIS16465": dict(imu="ADIS16465.txt", gnss="GNSS_RTK.pos", cols=8, start=357473.0,
                      att=(0.0, -0.30, 274.91), posstd=(0.1, 0.1, 0.2), velstd=(0.05, 0.05, 0.05),
                      attstd=(0.5, 0.5, 1.0), arw=0.1, vrw=0.1, gb=25, ab=200, gs=1000, as_=1000, corr=1,
                      lever=(-0.073, 0.302, 0.087), outage0=357900.0),
}


def truth_at_start(folder, t0):
    """Initial position (deg, deg, m) and velocity from truth.nav at ``t0``."""
    with open(folder / "truth.nav") as fh:
        for line in fh:
            v = line.split()
            if abs(float(v[1]) - t0) < 1e-4:
                return [float(x) for x in v[2:5]], [float(x) for x in v[5:8]]
    raise SystemExit(f"{t0} not in {folder / 'truth.nav'}")


def write_config(path, folder, d, zupt=True, outage=True, cov_every=None):
    pos, vel = truth_at_start(folder, d["start"])
    v3 = lambda a: "[" + ", ".join(repr(float(x)) for x in a) + "]"  # noqa: E731
    text = f"""imupath: "{folder / d['imu']}"
gnsspath: "{folder / d['gnss']}"
outputpath: "{path.parent}"
imudatalen: {d['cols']}
imudatarate: 200
starttime: {d['start']}
endtime: -1
initpos: {v3(pos)}
initvel: {v3(vel)}
initatt: {v3(d['att'])}
initposstd: {v3(d['posstd'])}
initvelstd: {v3(d['velstd'])}
initattstd: {v3(d['attstd'])}
imunoise:
  arw: {v3([d['arw']] * 3)}
  vrw: {v3([d['vrw']] * 3)}
  gbstd: {v3([d['gb']] * 3)}
  abstd: {v3([d['ab']] * 3)}
  gsstd: {v3([d['gs']] * 3)}
  asstd: {v3([d['as_']] * 3)}
  corrtime: {d['corr']}
antlever: {v3(d['lever'])}
isuseoutage: {'true' if outage else 'false'}
outagetime: {d['outage0']}
outagelen: 60
outageperiod: 150
gravity: grs80
ekf:
  zupt: {'true' if zupt else 'false'}
  zaru: {'true' if zupt else 'false'}
""" + (f"  cov_every: {int(cov_every)}\n" if cov_every else "")
    path.write_text(text)


def run_process(cfg, out, smooth):
    code = (f"import sys; sys.path.insert(0, {str(ROOT)!r}); from fusion.pipeline import run_filter; "
            f"run_filter({str(cfg)!r}, {str(out)!r}, smooth={smooth}, quiet=False)")
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    wall = time.perf_counter() - t
    if r.returncode:
        raise SystemExit(r.stderr)
    return wall, r.stdout.strip()


_TRUTH = {}


def errors(nav_path, folder):
    """fusion.metrics.nav_errors of a .nav against the drive's truth.nav."""
    from fusion.io.i2nav import read_nav
    from fusion.metrics import nav_errors
    if folder not in _TRUTH:
        _TRUTH[folder] = read_nav(folder / "truth.nav")
    return nav_errors(read_nav(nav_path), _TRUTH[folder])


def stats(err, start, outage0, period=150.0, length=60.0):
    """RMS / MAX after 200 s (fusion.metrics.summary) and outage figures
    (fusion.metrics.outage_errors: horizontal error at the last epoch before GNSS returns;
    max |down|, |yaw| and horizontal error inside each outage)."""
    from fusion.metrics import outage_errors, outage_windows, summary
    e = dict(err)
    sel = e["t"] >= start - 1e-6
    e = {k: (v[sel] if isinstance(v, np.ndarray) and len(v) == len(sel) else v) for k, v in e.items()}
    sm = summary(e, skip=200.0)
    r, m = sm["rms"], sm["max"]
    d = 180.0 / np.pi
    out = outage_errors(e, outage_windows(outage0, length, period, float(e["t"][-1])))
    fin = out["final_horizontal"]
    return dict(pos_rms=(r["north"], r["east"], r["down"]), pos_max=(m["north"], m["east"], m["down"]),
                vel_rms=(r["vn"], r["ve"], r["vd"]), att_rms=(r["roll"] * d, r["pitch"] * d, r["yaw"] * d),
                att_max=(m["roll"] * d, m["pitch"] * d, m["yaw"] * d), out_n=len(fin),
                out_mean=float(np.mean(fin)), out_max=float(np.max(fin)), out_down=out["max"]["max_down"],
                out_yaw=out["max"]["max_yaw"] * d, in_mean=out["mean"]["max_horizontal"],
                in_max=out["max"]["max_horizontal"])


def fmt3(a, nd=4):
    return "/".join(f"{x:.{nd}f}" for x in a)


def ratio(ours, peer):
    return max(np.asarray(ours) / np.asarray(peer))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="/work/synth")
    ap.add_argument("--drives", nargs="+", default=["A15", "ADIS16465"])
    ap.add_argument("--no-zupt-run", action="store_true", help="skip the KF-GINS-like run without standstill updates")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs: best of N (the machine is shared)")
    ap.add_argument("--cov-every", type=int, default=None,
                    help="covariance step in IMU samples (1 = every sample, as KF-GINS; default: cov_dt 0.1 s)")
    ap.add_argument("--keep", default=None, help="folder for the configs and outputs (default: a temporary one)")
    a = ap.parse_args()
    work = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="bench_ekf_"))
    work.mkdir(parents=True, exist_ok=True)
    for name in a.drives:
        d, peer = DRIVES[name], PEERS[name]
        folder = Path(a.data) / name
        variants = [("zupt", True)] + ([] if a.no_zupt_run else [("nozupt", False)])
        print(f"\n=== {name} ({folder}) — gravity grs80, outages 60 s every 150 s from {d['outage0']:.0f}")
        for tag, zupt in variants:
            cfg_a = work / f"{name}_{tag}_gnss.yaml"
            cfg_o = work / f"{name}_{tag}_outage.yaml"
            write_config(cfg_a, folder, d, zupt=zupt, outage=False, cov_every=a.cov_every)
            write_config(cfg_o, folder, d, zupt=zupt, outage=True, cov_every=a.cov_every)
            out_a = work / f"{name}_{tag}_gnss.nav"
            out_f = work / f"{name}_{tag}_outage.nav"
            out_s = work / f"{name}_{tag}_outage_rts.nav"
            wall_a, msg_a = min(run_process(cfg_a, out_a, False) for _ in range(a.repeat))
            wall_f, msg_f = run_process(cfg_o, out_f, False)
            wall_s, msg_s = min(run_process(cfg_o, out_s, True) for _ in range(a.repeat))
            nsamp = sum(1 for _ in open(out_a))
            sa = stats(errors(out_a, folder), d["start"], d["outage0"])
            sf = stats(errors(out_f, folder), d["start"], d["outage0"])
            ss = stats(errors(out_s, folder), d["start"], d["outage0"])
            print(f"--- {name} standstill updates {'on' if zupt else 'off (as KF-GINS)'}")
            for m in (msg_a, msg_f, msg_s):
                print("   ", m)
            print("    accuracy with GNSS throughout (no outages):")
            print(f"    {'':22s} {'pos RMS N/E/D':22s} {'pos MAX N/E/D':20s} {'vel RMS N/E/D':22s} "
                  f"{'att RMS R/P/Y':22s} {'att MAX R/P/Y':20s}")
            print(f"    {'KF-GINS':22s} {fmt3(peer['pos_rms']):22s} {fmt3(peer['pos_max'], 3):20s} "
                  f"{fmt3(peer['vel_rms']):22s} {fmt3(peer['att_rms']):22s} {fmt3(peer['att_max'], 4):20s}")
            s_ = sa
            print(f"    {'fusion EKF forward':22s} {fmt3(s_['pos_rms']):22s} {fmt3(s_['pos_max'], 3):20s} "
                  f"{fmt3(s_['vel_rms']):22s} {fmt3(s_['att_rms']):22s} {fmt3(s_['att_max'], 4):20s}")
            rr = {k: ratio(sa[k], peer[k]) for k in ("pos_rms", "vel_rms", "att_rms")}
            print("    forward / KF-GINS worst ratio per RMS group: "
                  + ", ".join(f"{k} {v:.2f}" for k, v in rr.items()) + " (target <= 1.1)")
            print(f"    outages ({sf['out_n']}): horizontal end error mean/max [m], max |down| [m], max |yaw| [deg] (inside outages)")
            print(f"    {'KF-GINS':22s} {peer['out_mean']:.3f} / {peer['out_max']:.3f}   {peer['out_down']:.3f}   "
                  f"{peer['out_yaw']:.3f}")
            for lab, s_ in (("fusion EKF forward", sf), ("fusion EKF + RTS", ss)):
                print(f"    {lab:22s} {s_['out_mean']:.3f} / {s_['out_max']:.3f}   {s_['out_down']:.3f}   "
                      f"{s_['out_yaw']:.3f}")
            print(f"    forward / KF-GINS outage end mean, max: {sf['out_mean'] / peer['out_mean']:.2f}, "
                  f"{sf['out_max'] / peer['out_max']:.2f} (target <= 1.1)")
            tgt = peer["smooth_target"]
            print(f"    RTS largest in-outage horizontal error mean/max: {ss['in_mean']:.3f} / {ss['in_max']:.3f} m "
                  f"(target <= {tgt[0]} / {tgt[1]}); forward: {sf['in_mean']:.3f} / {sf['in_max']:.3f}")
            print(f"    whole process ({nsamp} samples, best of {a.repeat}): forward {wall_a:.2f} s = {nsamp / wall_a / 1e3:.0f}k samples/s, "
                  f"forward+RTS (outage run) {wall_s:.2f} s = {nsamp / wall_s / 1e3:.0f}k samples/s "
                  f"(KF-GINS {peer['rate'] / 1e3:.1f}k/s; target >= 125k/s)")
    print(f"\noutputs in {work}")


if __name__ == "__main__":
    main()
