#!/usr/bin/env python3
"""Speed of GTSAM preintegration from Python, per variant, and the whole batch process.

Prints microseconds per IMU sample (best of ``--repeat`` runs; the machine is shared,
the best run is the least disturbed) for each way of building 1 s ImuFactor PIMs from
200 Hz increments:

  naive        integrateMeasurement(dvel[k]/dt[k], dtheta[k]/dt[k], dt[k]) with indexing
  loop         fusion's loop: rates and row views made once, bound method, zip
               (+ fresh params with omegaCoriolis and midpoint gravitation per segment)
  combined     the same loop into PreintegratedCombinedMeasurements (15x15 covariance)
  runner       GTSAM's C++ loop: ScenarioRunner.integrate over a DiscreteScenario built
               from Python dicts of the samples (exact, keeps omegaCoriolis)
  numba+arch   numba replica of GTSAM's preintegration + GTSAM archive (deserialize);
               valid only WITHOUT omegaCoriolis (deserialization drops it)
  numba        the numba replica alone (mean, bias Jacobians, covariance)

then, with ``--data DIR`` (a folder from ../shared/tools/i2nav_synth/gen_synth.py A15),
the whole process: read the i2Nav files, batch graph, solve, predict every IMU epoch,
write the .nav file, with a per-stage breakdown and IMU samples per second.

    python scripts/bench_graph_preint.py [--samples 60000] [--data /tmp/synth_A15]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gtsam  # noqa: E402

from fusion import earth  # noqa: E402
from fusion.graph import _kernels  # noqa: E402
from fusion.graph.preintegration import (ImuModel, Preintegrator, build_stream, keyframe_times,  # noqa: E402
                                         make_params)
from fusion.types import ImuData  # noqa: E402


def synthetic_imu(n, rate=200.0, seed=0):
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate
    t = 456300.0 + dt * np.arange(1, n + 1)
    dth = (earth.W_IE_E * 0.5 + rng.normal(size=(n, 3)) * 0.05) * dt
    dv = (np.array([0.0, 0.0, -9.79]) + rng.normal(size=(n, 3)) * 0.3) * dt
    return ImuData(t, dth, dv, t0=456300.0)


def best(fn, repeat):
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts)


def bench_variants(imu, repeat):
    model = ImuModel(np.full(3, (0.03 / 60) ** 2), np.full(3, np.deg2rad(0.003 / 60) ** 2),
                     np.full(3, 1e-12), np.full(3, 1e-16))
    kf = keyframe_times(imu.t0, imu.t[-1], None, 1.0)
    stream, idx, _ = build_stream(imu, kf)
    n = len(stream)
    S = len(idx) - 1
    p0 = earth.geodetic_to_ecef(np.deg2rad(30.44), np.deg2rad(114.47), 20.0)
    P = np.tile(p0, (S + 1, 1))
    Vv = np.zeros((S + 1, 3))
    bias = np.zeros(6)
    dvel, dth, dts = imu.dvel, imu.dtheta, imu.dt
    src0 = stream.src
    out = {}

    def naive():
        pre = Preintegrator(stream, idx, model, True)
        G = pre.gravity(P[:-1], Vv[:-1], pre.T)
        for s in range(S):
            pim = gtsam.PreintegratedImuMeasurements(make_params(model, G[s], True), gtsam.imuBias.ConstantBias())
            for k in range(idx[s], idx[s + 1]):
                j = src0[k]
                pim.integrateMeasurement(dvel[j] / dts[j], dth[j] / dts[j], dts[j])
    out["naive"] = best(naive, repeat)

    def loop():
        pre = Preintegrator(stream, idx, model, True)
        stream._rows = None                       # include building the row views
        pre.all_segments(P, Vv, bias)
    out["loop"] = best(loop, repeat)

    def combined():
        A, W, H = stream.rows()
        for s in range(S):
            p = gtsam.PreintegrationCombinedParams(earth.gravitation_ecef(p0))
            p.setAccelerometerCovariance(np.diag(model.acc_psd))
            p.setGyroscopeCovariance(np.diag(model.gyro_psd))
            p.setIntegrationCovariance(np.eye(3) * 1e-12)
            p.setBiasAccCovariance(np.diag(model.acc_bias_psd))
            p.setBiasOmegaCovariance(np.diag(model.gyro_bias_psd))
            p.setOmegaCoriolis(earth.W_IE_E)
            pim = gtsam.PreintegratedCombinedMeasurements(p)
            f = pim.integrateMeasurement
            i0, i1 = idx[s], idx[s + 1]
            for a, w, h in zip(A[i0:i1], W[i0:i1], H[i0:i1]):
                f(a, w, h)
    out["combined"] = best(combined, repeat)

    def runner():
        # constant dt per segment only (the runner steps uniformly from t = 0)
        acc_g = stream.acc
        for s in range(S):
            i0, i1 = idx[s], idx[s + 1]
            g = earth.gravitation_ecef(p0)
            params = make_params(model, g, True)
            h = float(stream.dt[i0])
            ts = (np.arange(i1 - i0) * h).tolist()
            sc = gtsam.DiscreteScenario({0.0: gtsam.Pose3()}, dict(zip(ts, stream.gyr[i0:i1])),
                                        {0.0: np.zeros(3)}, dict(zip(ts, acc_g[i0:i1] + g)))
            run = gtsam.ScenarioRunner(sc, params, h, gtsam.imuBias.ConstantBias())
            run.integrate((i1 - i0 + 0.5) * h, gtsam.imuBias.ConstantBias(), False)
    out["runner"] = best(runner, max(1, repeat // 2))

    def numba_archive():
        pre = Preintegrator(stream, idx, model, False, p_start=p0, method="numba")
        pre.all_segments(P, Vv, bias)
    numba_archive()                                   # compile
    out["numba+arch"] = best(numba_archive, repeat)

    mats = (np.diag(model.acc_psd), np.diag(model.gyro_psd), np.eye(3) * 1e-12)

    def numba_only():
        for s in range(S):
            i0, i1 = idx[s], idx[s + 1]
            _kernels.tangent_preintegrate(stream.acc[i0:i1], stream.gyr[i0:i1], stream.dt[i0:i1], np.zeros(3),
                                          np.zeros(3), *mats)
    numba_only()
    out["numba"] = best(numba_only, repeat)

    # exactness of the runner against the loop (same samples, same params)
    i0, i1 = idx[1], idx[2]
    g = earth.gravitation_ecef(p0)
    params = make_params(model, g, True)
    ref = gtsam.PreintegratedImuMeasurements(params)
    for a, w, h in zip(stream.acc[i0:i1], stream.gyr[i0:i1], stream.dt[i0:i1]):
        ref.integrateMeasurement(a, w, h)
    h = float(stream.dt[i0])
    ts = (np.arange(i1 - i0) * h).tolist()
    sc = gtsam.DiscreteScenario({0.0: gtsam.Pose3()}, dict(zip(ts, stream.gyr[i0:i1])), {0.0: np.zeros(3)},
                                dict(zip(ts, stream.acc[i0:i1] + g)))
    pim = gtsam.ScenarioRunner(sc, params, h, gtsam.imuBias.ConstantBias()).integrate(
        (i1 - i0 + 0.5) * h, gtsam.imuBias.ConstantBias(), False)
    dev = np.abs(pim.preintegrated() - ref.preintegrated()).max()
    return n, S, out, dev


def whole_process(data: Path, repeat: int = 1):
    """read -> batch graph -> solve -> full-rate .nav, on an i2nav_synth A15 folder."""
    from fusion.config import Config, ImuNoise
    from fusion.graph.smoother import GraphOptions, solve_graph
    from fusion.io.i2nav import read_gnss, read_imu, read_nav, write_nav
    from fusion.types import Flight

    imu_file = next(p for p in data.glob("*.txt") if p.name.startswith(("Leador", "ADIS")))
    gnss_file = next(p for p in list(data.glob("GNSS*")))
    is_a15 = imu_file.name.startswith("Leador")
    t_start = 456300.0 if is_a15 else 357473.0
    truth = read_nav(data / "truth.nav")
    k = int(np.argmin(np.abs(truth.t - t_start)))
    D2R = np.pi / 180
    if is_a15:
        noise = ImuNoise(np.full(3, 0.003 * D2R / 60), np.full(3, 0.03 / 60), np.full(3, 0.027 * D2R / 3600),
                         np.full(3, 15e-5), np.full(3, 300e-6), np.full(3, 300e-6), 4 * 3600.0)
        pstd, vstd, astd = (0.005, 0.004, 0.008), (0.003, 0.004, 0.004), np.array([0.003, 0.003, 0.023]) * D2R
        lever = (0.136, -0.301, -0.184)
    else:
        noise = ImuNoise(np.full(3, 0.1 * D2R / 60), np.full(3, 0.1 / 60), np.full(3, 25 * D2R / 3600),
                         np.full(3, 200e-5), np.full(3, 1000e-6), np.full(3, 1000e-6), 3600.0)
        pstd, vstd, astd = (0.1, 0.1, 0.2), (0.05, 0.05, 0.05), np.array([0.5, 0.5, 1.0]) * D2R
        lever = (-0.073, 0.302, 0.087)
    cfg = Config(imu_file, gnss_file, None, 7, 200.0, t_start, np.inf,
                 np.array([truth.lat[k], truth.lon[k], truth.h[k]]), truth.vel_n[k].copy(), truth.euler[k].copy(),
                 np.array(pstd), np.array(vstd), astd, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3),
                 noise.gb_std, noise.ab_std, noise.gs_std, noise.as_std, noise, np.array(lever),
                 gravity_model="grs80")
    stages = {}
    t_all, c_all = time.perf_counter(), time.process_time()
    t, c = time.perf_counter(), time.process_time()
    imu = read_imu(imu_file, rate=200.0)
    gnss = read_gnss(gnss_file)
    stages["read"] = (time.perf_counter() - t, time.process_time() - c)
    t, c = time.perf_counter(), time.process_time()
    traj = solve_graph(Flight(imu, gnss, meta={"week": int(truth.week)}), cfg, GraphOptions(), "batch")
    stages["graph (all)"] = (time.perf_counter() - t, time.process_time() - c)
    t, c = time.perf_counter(), time.process_time()
    with tempfile.TemporaryDirectory() as td:
        write_nav(Path(td) / "out.nav", traj)
    stages["write .nav"] = (time.perf_counter() - t, time.process_time() - c)
    total = (time.perf_counter() - t_all, time.process_time() - c_all)
    st = traj.meta["stats"]
    # accuracy against truth at the output epochs (first 200 s skipped, as PEERS.md)
    j = np.clip(np.searchsorted(truth.t, traj.t), 0, len(truth.t) - 1)
    ok = (np.abs(truth.t[j] - traj.t) < 1e-6) & (traj.t > t_start + 200)
    j = j[ok]
    pt = earth.geodetic_to_ecef(truth.lat[j], truth.lon[j], truth.h[j])
    pe = earth.geodetic_to_ecef(traj.lat[ok], traj.lon[ok], traj.h[ok])
    dn = np.einsum("nij,nj->ni", earth.rot_ne(truth.lat[j], truth.lon[j]), pe - pt)
    return len(traj.t), stages, total, st, np.sqrt((dn ** 2).mean(0)), np.abs(dn).max(0)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=60000, help="IMU samples for the per-variant figures")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--data", type=Path, default=None, help="i2nav_synth folder for the whole-process run")
    ap.add_argument("--whole-repeat", type=int, default=1, help="whole-process runs (best reported)")
    args = ap.parse_args()
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    print(f"machine: {os.cpu_count()} CPUs, load average {load:.2f} (figures: best of {args.repeat}; "
          "on a shared machine the CPU time is the fairer figure)")
    imu = synthetic_imu(args.samples)
    n, S, out, dev = bench_variants(imu, args.repeat)
    print(f"\npreintegration of {n} samples into {S} one-second PIMs (200 Hz):")
    for k, v in out.items():
        print(f"  {k:11s} {1e6 * v / n:7.3f} us/sample   ({v:.3f} s; 672k samples -> {672400 * v / n:.2f} s)")
    print(f"  runner vs loop, max |preintegrated| difference: {dev:.1e}")
    print(f"  loop / naive speed-up {out['naive'] / out['loop']:.2f}x; numba+archive / loop {out['loop'] / out['numba+arch']:.1f}x")
    if args.data is not None:
        runs = [whole_process(args.data) for _ in range(args.whole_repeat)]
        n, stages, total, st, rms, mx = min(runs, key=lambda r: r[2][0])
        print(f"\nwhole process on {args.data} ({n} IMU epochs processed, batch LM, full-rate .nav):")
        for k, (w, c) in stages.items():
            print(f"  {k:12s} wall {w:6.2f} s   cpu {c:6.2f} s")
        for k in ("t_setup", "t_guess", "t_preintegrate", "t_build", "t_solve", "t_output"):
            print(f"    {k:15s} wall {st.get(k, float('nan')):6.2f} s")
        print(f"    keyframes {st['keyframes']}, factors {st['factors']}, LM iterations {st['iterations']}")
        print(f"  total wall {total[0]:.2f} s -> {n / total[0] / 1e3:.0f}k IMU samples/s; "
              f"cpu {total[1]:.2f} s -> {n / total[1] / 1e3:.0f}k/s (target >= 175k)")
        print(f"  position error RMS N/E/D {rms[0]:.4f} {rms[1]:.4f} {rms[2]:.4f} m, "
              f"max {mx[0]:.3f} {mx[1]:.3f} {mx[2]:.3f} m")


if __name__ == "__main__":
    main()
