#!/usr/bin/env python3
"""Which standstill intervals a config's EKF should take: the forward EKF on the i2Nav drives
(scripts/bench_ekf.py's configs: 60 s GNSS outages every 150 s, standstill updates on), fed
each interval set of :mod:`fusion.standstill`, scored against ``truth.nav``.

Rows:

* ``Flight.still`` -- the IMU-only detector at the ``ekf:`` detector settings over the EKF's
  window (the pipeline's choice; the EKF's in-loop gates decide each update);
* ``Flight.zupt`` -- the graph's GNSS-confirmed, trimmed intervals (after the outages are
  dropped from the GNSS);
* ``zupt, no GNSS test`` -- the same detector and trimming, without the GNSS confirmation
  (isolates what the confirmation removes);
* ``zupt, full GNSS`` -- confirmed by the GNSS before the outages were dropped;
* ``truth at rest`` -- the runs of ``truth.nav`` slower than 1 mm/s (what a perfect detector
  would give; not available to an estimator).

Printed per row: intervals, seconds of standstill in total and inside the outages, ZUPT
updates accepted, the largest true speed at a flagged IMU sample (``truth.nav``), and the
outage figures of scripts/bench_ekf.py (horizontal error at the
end of each outage, mean / max [m]).

Usage::

    python scripts/standstill_sources.py [--data /work/synth] [--drives A15 ADIS16465]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

import bench_ekf as be  # noqa: E402
from fusion import standstill  # noqa: E402
from fusion.ekf.run import estimate  # noqa: E402
from fusion.io.i2nav import read_gnss, read_nav  # noqa: E402
from fusion.metrics import nav_errors  # noqa: E402
from fusion.pipeline import load  # noqa: E402


def seconds(iv, windows=None):
    """Total length of the intervals [s], or of their parts inside ``windows``."""
    iv = np.asarray(iv, float).reshape(-1, 2)
    if windows is None:
        return float(np.sum(iv[:, 1] - iv[:, 0]))
    return float(sum(max(0.0, min(b, d) - max(a, c)) for a, b in iv for c, d in windows))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("/work/synth"))
    ap.add_argument("--drives", nargs="+", default=["A15", "ADIS16465"])
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="standstill_sources_"))
    for name in a.drives:
        d, folder = be.DRIVES[name], a.data / name
        cfg_path = work / f"{name}.yaml"
        be.write_config(cfg_path, folder, d, zupt=True, outage=True)
        flight, init, cfg = load(cfg_path)
        truth = read_nav(folder / "truth.nav")
        t1 = float(flight.imu.t[-1])
        windows = [(s, s + 60.0) for s in np.arange(d["outage0"], t1, 150.0)]
        lat = float(np.asarray(cfg.init_pos, float)[0])
        gbs = np.maximum(np.max(cfg.noise.gb_std), np.max(cfg.init_gyro_bias_std))
        kw = dict(t_start=cfg.start_time, t_end=np.inf, lat=lat, gyro_bias_std=gbs)
        speed = np.linalg.norm(truth.vel_n, axis=1)
        sets = {
            "Flight.still": flight.still,
            "Flight.zupt": flight.zupt,
            "zupt, no GNSS test": standstill.standstill_intervals(flight.imu, cfg.noise, None, cfg.standstill, **kw),
            "zupt, full GNSS": standstill.standstill_intervals(flight.imu, cfg.noise, read_gnss(cfg.gnss_path),
                                                               cfg.standstill, **kw),
            "truth at rest": standstill.runs_to_intervals(speed < 1e-3, np.asarray(truth.t, float)),
        }
        print(f"=== {name}: {len(windows)} outages of 60 s every 150 s from {d['outage0']:.0f}")
        print(f"  {'intervals from':20s} {'count':>5s} {'total s':>8s} {'in outages s':>12s} {'ZUPTs':>6s} "
              f"{'true speed max':>14s} {'outage end mean / max [m]':>26s}")
        for label, iv in sets.items():
            flight.still = iv
            res = estimate(flight, init, cfg)
            st = be.stats(nav_errors(res.trajectory(with_std=False), truth), d["start"], d["outage0"])
            flagged = standstill.flags_from_intervals(truth.t, iv)
            vmax = float(speed[flagged].max()) if flagged.any() else 0.0
            print(f"  {label:20s} {len(iv):5d} {seconds(iv):8.1f} {seconds(iv, windows):12.1f} "
                  f"{res.accepted['zupt']:6d} {vmax:10.4f} m/s {st['out_mean']:12.3f} / {st['out_max']:.3f}")


if __name__ == "__main__":
    main()
