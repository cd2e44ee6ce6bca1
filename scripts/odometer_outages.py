"""Odometer + NHC through 60 s GNSS outages: end-of-outage horizontal error with and without
them, in the EKF and the graph's causal fixed lag, and the cost of the graph's Python factor.

1. The simulated car (``fusion simulate --profile car`` with its wheel-speed sensor),
   industrial IMU, outage 50-110 s, seeds 1..N (the test's set-up, tests/test_odometer_outage.py).
2. With ``--adis DIR`` (the shared synthetic ADIS16465 drive, ../shared/tools/i2nav_synth, with
   its odometer column): an OB_GINS config read by fusion (fusion.io.obgins_yaml), outages of
   60 s every 150 s from 357900 s as in ../shared/benchmarks/PEERS.md (OB_GINS with odometer:
   0.23 / 0.50 m mean / max; without: 5.4 / 10.2 m), scored against ``truth.nav``; the
   batch smoother's figure is not causal (it sees the fixes after each outage), its run time
   with and without the odometer factors is the cost of the Python ``CustomFactor``.

3. With ``--comma DIR`` (the real comma2k19 car, CAN speed): ``fusion validate`` scores with
   and without the odometer, and with the mounting / scale calibrated from the seen data.

    python scripts/odometer_outages.py [--seeds 5] [--adis /work/synth/ADIS16465]
        [--comma ../shared/data/comma2k19_example1]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fusion import earth  # noqa: E402
from fusion.ekf.run import estimate as ekf_estimate  # noqa: E402
from fusion.graph.run import estimate as graph_estimate  # noqa: E402
from fusion.graph.smoother import GraphOptions  # noqa: E402
from fusion.odometer import OdometerOptions  # noqa: E402
from fusion.simulate import flight_config, simulate  # noqa: E402
from fusion.types import InitialState  # noqa: E402


def horizontal_errors(traj, truth, times):
    i = np.clip(np.searchsorted(traj.t, np.asarray(times) - 1e-6), 0, len(traj.t) - 1)
    j = np.clip(np.searchsorted(truth.t, traj.t[i] - 1e-6), 0, len(truth.t) - 1)
    d = np.einsum("nij,nj->ni", earth.rot_ne(truth.lat[j], truth.lon[j]),
                  earth.geodetic_to_ecef(traj.lat[i], traj.lon[i], traj.h[i])
                  - earth.geodetic_to_ecef(truth.lat[j], truth.lon[j], truth.h[j]))
    return np.hypot(d[:, 0], d[:, 1])


def car(seeds):
    print("## simulated car, industrial IMU, GNSS outage 50-110 s: horizontal error at the outage end [m]\n")
    print("| seed | EKF free | EKF odo+NHC | ratio | fixed lag free | fixed lag odo+NHC | ratio | "
          "graph s free / odo |")
    print("|---|---|---|---|---|---|---|---|")
    for seed in range(1, seeds + 1):
        f = simulate("car", grade="industrial", seed=seed, duration=115.0, outages=[(50.0, 110.0)], odometer=True)
        f.meta["input"] = "config"
        cfg = flight_config(f)
        init = InitialState.from_config(cfg)
        t_end = [f.meta["sow0"] + 109.5]
        odo = OdometerOptions(lever=f.meta["odometer"]["lever"], std=0.05, scale_std=1e-3)
        row, secs = [], []
        for name in ("ekf", "graph"):
            pair = []
            for o in (None, odo):
                cfg.odometer = o
                t0 = time.perf_counter()
                if name == "ekf":
                    tr = ekf_estimate(f, init, cfg).trajectory()
                else:
                    tr = graph_estimate(f, init, cfg, options=GraphOptions(output="causal"), estimator="fixed_lag")
                    secs.append(time.perf_counter() - t0)
                pair.append(float(horizontal_errors(tr, f.truth, t_end)[0]))
            row += [f"{pair[0]:.2f}", f"{pair[1]:.2f}", f"{pair[1] / pair[0]:.3f}"]
        print(f"| {seed} | " + " | ".join(row) + f" | {secs[0]:.2f} / {secs[1]:.2f} |")


OBGINS_YAML = """imufile: "{dir}/ADIS16465.txt"
gnssfile: "{dir}/GNSS_RTK.pos"
outputpath: "{out}"
windows: 30
starttime: 357473
endtime: 359090
num_iterations: 20
is_outlier_culling: true
initvel: [0, 0, 0]
initatt: [0.0, -0.30, 274.91]
initgb: [0, 0, 0]
initab: [0, 0, 0]
imudatalen: 8
imudatarate: 200
isearth: true
antlever: [-0.073, 0.302, 0.087]
odolever: [-0.64, -0.628, 2.122]
bodyangle: [0.0, -0.30, -1.09]
odometer:
    isuseodo: {odo}
    std: [0.05, 0.05, 0.05]
    srw: 100
imumodel:
    arw: 0.1
    vrw: 0.1
    gbstd: 25.0
    abstd: 200.0
    corrtime: 1.0
isuseoutage: true
outagetime: 357900
outagelen: 60
outageperiod: 150
gnssthreshold: 20.0
"""


def adis(folder: Path):
    from fusion.io.i2nav import read_nav
    from fusion.pipeline import load
    truth = read_nav(folder / "truth.nav")
    print(f"\n## {folder}: OB_GINS config, outages 60 s every 150 s from 357900 s; horizontal error at "
          "the last epoch before GNSS returns [m]\n")
    print("| estimator | odometer | outages | mean | max | run [s] |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for use in ("false", "true"):
            p = Path(tmp) / f"ob_gins_{use}.yaml"
            p.write_text(OBGINS_YAML.format(dir=folder, out=tmp, odo=use))
            flight, init, cfg = load(p)
            ends = np.arange(357900.0 + 59.0, 359090.0, 150.0)
            ends = ends[ends < flight.imu.t[-1]]
            for name in ("ekf", "fixed_lag", "isam2", "batch"):
                t0 = time.perf_counter()
                if name == "ekf":
                    tr = ekf_estimate(flight, init, cfg).trajectory()
                else:
                    opts = GraphOptions(output="causal") if name != "batch" else GraphOptions()
                    tr = graph_estimate(flight, init, cfg, options=opts, estimator=name)
                dt = time.perf_counter() - t0
                e = horizontal_errors(tr, truth, ends)
                print(f"| {name} | {use} | {len(ends)} | {e.mean():.2f} | {e.max():.2f} | {dt:.1f} |")


def comma(folder: Path):
    """The real comma2k19 car (phone IMU, CAN speed as the odometer, lever and mounting
    unknown) under ``fusion validate``: GNSS withheld 15 s every 25 s, scored on the fixes
    never seen, without the odometer, with it as given, and calibrated from the seen data."""
    from fusion.validate import validate
    runs = [("no odometer", {}), ("odometer + NHC", {"odometer.std": 0.1, "nhc.std": 0.2}),
            ("odometer + NHC, calibrated", {"odometer.std": 0.1, "nhc.std": 0.2, "odometer.calibrate": True})]
    print(f"\n## {folder}: fusion validate --outage 15 15 25 (2 outages); withheld-GNSS scores [m]\n")
    print("| run | estimator | largest in outage mean / max | at outage end mean / max | seen RMS |")
    print("|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for label, ov in runs:
            out = Path(tmp) / label.replace(" ", "_").replace(",", "")
            validate(folder, out, outage=(15.0, 15.0, 25.0), estimators=("ekf", "rts", "batch", "fixed_lag"),
                     overrides=ov, quiet=True, figure=False)
            for line in (out / "validate.md").read_text().splitlines():
                cells = [c.strip() for c in line.strip("|").split("|")]
                if len(cells) >= 6 and cells[1].isdigit():
                    print(f"| {label} | {cells[0]} | {cells[2]} | {cells[3]} | {cells[5]} |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--adis", type=Path, default=None, help="the synthetic ADIS16465 folder (with odometer)")
    ap.add_argument("--comma", type=Path, default=None, help="the comma2k19 example segment (real car, CAN speed)")
    a = ap.parse_args(argv)
    if a.seeds > 0:
        car(a.seeds)
    if a.adis is not None:
        adis(a.adis)
    if a.comma is not None:
        comma(a.comma)


if __name__ == "__main__":
    main()
