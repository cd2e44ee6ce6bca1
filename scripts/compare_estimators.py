#!/usr/bin/env python3
"""All estimators on one drive, with and without GNSS outages: one table and the report figures.

Estimators: EKF forward, EKF + RTS, graph batch (Levenberg-Marquardt), graph online causal
(fixed-lag smoother, each keyframe's first estimate), and the rough preintegration model
(graph batch with ``earth_rotation: false``) -- each on the drive with GNSS throughout and
with outages of 60 s every 150 s (OB_GINS convention).

Drives: the i2Nav synthetic drives (``--drive ADIS16465``, the default, or ``--drive A15``;
configs by bench_ekf.write_config: the peers' initial state, noise, lever arm, gravity grs80,
ZUPT on) or a simulated drive (``--drive sim``, fusion.simulate ``--profile`` / ``--grade``,
outages from 300 s after the start).

Usage::

    python scripts/compare_estimators.py [--drive ADIS16465|A15|sim] [--data /work/synth]
        [--profile flight|car] [--grade tactical] [--lag 10] [--out out/compare_ADIS16465]

Prints the table and writes into ``--out``: ``compare.md`` (the table), ``report_gnss/`` and
``report_outage/`` (fusion.report.report figures and summaries against truth.nav), the
configs and the ``.nav`` outputs. Errors with bench_ekf.stats: RMS after the first 200 s
(over the whole run, outages included, for the outage runs); outage "end" = horizontal error
at the last epoch before GNSS returns, "in" = largest horizontal error inside each outage,
mean / max over the complete outages (GNSS back before the drive ends). samples/s = IMU samples / in-process wall time of the run
(reading, estimation, writing the .nav at IMU rate; imports and numba cache load are paid
once, by the first run, which is an untimed warm-up).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))
import bench_ekf as BE  # noqa: E402
from outage_sweep import outage_stats  # noqa: E402  (complete outages only)

import matplotlib  # noqa: E402
matplotlib.use("Agg")

OUT_LEN, OUT_PERIOD = 60.0, 150.0

#: (key, label, kind, estimator options)
ESTIMATORS = [
    ("ekf", "EKF forward", "ekf", dict(smooth=False)),
    ("rts", "EKF + RTS", "ekf", dict(smooth=True)),
    ("batch", "graph batch", "graph", dict(estimator="batch")),
    ("online", "graph online causal (fixed lag)", "graph", dict(estimator="fixed_lag")),
    ("rough", "rough preint. (batch, no Earth rate)", "graph", dict(estimator="batch", rough=True)),
]


def prepare_drive(a, work):
    """Configs (GNSS throughout, outages) and the facts of the drive:
    dict(name, folder, truth, gnss, start, outage0, cfg_a, cfg_o)."""
    work.mkdir(parents=True, exist_ok=True)
    if a.drive in BE.DRIVES:
        d = BE.DRIVES[a.drive]
        folder = Path(a.data) / a.drive
        if not (folder / "truth.nav").is_file():
            raise SystemExit(f"no truth.nav in {folder} (--data?)")
        cfg_a, cfg_o = work / "gnss.yaml", work / "outage.yaml"
        BE.write_config(cfg_a, folder, d, zupt=True, outage=False)
        BE.write_config(cfg_o, folder, d, zupt=True, outage=True)
        return dict(name=a.drive, folder=folder, gnss=folder / d["gnss"], start=d["start"], outage0=d["outage0"],
                    cfg_a=cfg_a, cfg_o=cfg_o)
    if a.drive != "sim":
        raise SystemExit(f"unknown drive {a.drive!r}: A15, ADIS16465 or sim")
    from fusion.io.kfgins_yaml import load_config, write_config
    from fusion.simulate.dataset import write_dataset
    folder = work / f"sim_{a.profile}_{a.grade}"
    paths = write_dataset(folder, profile=a.profile, grade=a.grade, seed=a.seed, duration=a.duration)
    cfg = load_config(paths["config"])
    start = float(cfg.start_time)
    outage0 = float(np.floor(start + 300.0))
    cfg_a, cfg_o = work / "gnss.yaml", work / "outage.yaml"
    write_config(cfg_a, dataclasses.replace(cfg, use_outage=False))
    write_config(cfg_o, dataclasses.replace(cfg, use_outage=True, outage_time=outage0, outage_len=OUT_LEN,
                                            outage_period=OUT_PERIOD))
    return dict(name=f"simulated {a.profile} ({a.grade})", folder=folder, gnss=paths["gnss"], start=start,
                outage0=outage0, cfg_a=cfg_a, cfg_o=cfg_o)


def rough_config(cfg):
    """A copy of ``cfg`` with ``graph: earth_rotation: false`` (the rough preintegration)."""
    p = cfg.with_name(cfg.stem + "_rough.yaml")
    text = cfg.read_text()
    if "\ngraph:" in text:
        raise SystemExit(f"{cfg} already has a graph section")
    p.write_text(text + "graph:\n  earth_rotation: false\n")
    return p


def run_one(kind, opts, cfg, out, lag):
    """Run one estimator in-process: (wall s, samples)."""
    from fusion.pipeline import run_filter, run_graph
    t = time.perf_counter()
    if kind == "ekf":
        res = run_filter(cfg, out, smooth=opts["smooth"], quiet=True)
        n = len(res.t)
    else:
        if opts.get("rough"):
            cfg = rough_config(cfg)
        est = opts["estimator"]
        traj = run_graph(cfg, out, estimator=est, lag=lag if est == "fixed_lag" else None, quiet=True)
        n = len(traj.t)
    return time.perf_counter() - t, n


def warm_up(cfg, work):
    """Untimed short runs: imports, numba caches, GTSAM, so the timed runs compare estimators."""
    from fusion.io.kfgins_yaml import load_config
    text = Path(cfg).read_text()
    c = load_config(cfg)
    short = work / "warmup.yaml"
    lines = [ln if not ln.startswith("endtime:") else f"endtime: {c.start_time + 60.0}" for ln in text.splitlines()]
    short.write_text("\n".join(lines) + "\n")
    from fusion.pipeline import run_filter, run_graph
    run_filter(short, work / "warmup.nav", smooth=True, quiet=True)
    run_graph(short, work / "warmup.nav", estimator="fixed_lag", lag=10.0, quiet=True)
    run_graph(short, work / "warmup.nav", estimator="batch", quiet=True)


def fmt3(a, nd=4):
    return "/".join(f"{x:.{nd}f}" for x in a)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drive", default="ADIS16465", help="ADIS16465 (default), A15 or sim")
    ap.add_argument("--data", default="/work/synth", help="folder holding the synthetic drives")
    ap.add_argument("--profile", default="flight", help="sim: flight or car")
    ap.add_argument("--grade", default="tactical", help="sim: IMU grade")
    ap.add_argument("--seed", type=int, default=1, help="sim: seed")
    ap.add_argument("--duration", type=float, default=None, help="sim: length [s] (default: the profile's)")
    ap.add_argument("--lag", type=float, default=10.0, help="fixed-lag window of the online run [s]")
    ap.add_argument("--out", default=None, help="output folder (default out/compare_<drive>)")
    ap.add_argument("--no-figures", action="store_true")
    a = ap.parse_args()
    out = Path(a.out or ROOT / "out" / f"compare_{a.drive}")
    work = out / "runs"
    t_all = time.perf_counter()
    drv = prepare_drive(a, work)
    print(f"=== {drv['name']} ({drv['folder']}); outages {OUT_LEN:g} s every {OUT_PERIOD:g} s from "
          f"{drv['outage0']:.0f}; online = fixed lag {a.lag:g} s, causal")
    warm_up(drv["cfg_a"], work)
    rows, navs = [], {"gnss": [], "outage": []}
    for scen, cfg in (("gnss", drv["cfg_a"]), ("outage", drv["cfg_o"])):
        for key, label, kind, opts in ESTIMATORS:
            nav = work / f"{key}_{scen}.nav"
            wall, n = run_one(kind, opts, cfg, nav, a.lag)
            err = BE.errors(nav, drv["folder"])
            s = BE.stats(err, drv["start"], drv["outage0"], OUT_PERIOD, OUT_LEN)
            s.update(outage_stats(err, drv["start"], drv["outage0"], OUT_LEN, OUT_PERIOD))
            rows.append(dict(scen=scen, key=key, label=label, wall=wall, n=n, **s))
            navs[scen].append((nav, label))
            end = f"end {s['out_mean']:.3f}/{s['out_max']:.3f} in {s['in_mean']:.3f}/{s['in_max']:.3f}" \
                if scen == "outage" else ""
            print(f"  [{scen:6s}] {label:38s} {wall:6.2f} s {n / wall / 1e3:6.0f}k/s  pos RMS {fmt3(s['pos_rms'])}"
                  f"  att RMS {fmt3(s['att_rms'])} {end}", flush=True)

    head = ("| estimator | GNSS | pos RMS N/E/D [m] | att RMS R/P/Y [deg] | outage end mean / max [m] "
            "| in-outage max mean / max [m] | samples/s |")
    lines = [f"# Estimators on {drv['name']}", "",
             f"Outage runs: {OUT_LEN:g} s every {OUT_PERIOD:g} s from {drv['outage0']:.0f} "
             f"({rows[-1]['out_n']} outages). RMS after the first 200 s (outages included in the outage runs). "
             f"Online: fixed lag {a.lag:g} s, causal output. samples/s: in-process wall time of the run "
             f"(read, estimate, write the IMU-rate .nav), 2 shared cores.", "",
             head, "|" + "---|" * 7]
    for r in rows:
        o = r["scen"] == "outage"
        lines.append(f"| {r['label']} | {'outages' if o else 'throughout'} | {fmt3(r['pos_rms'])} | "
                     f"{fmt3(r['att_rms'])} | "
                     + (f"{r['out_mean']:.3f} / {r['out_max']:.3f} | {r['in_mean']:.3f} / {r['in_max']:.3f}"
                        if o else "– | –")
                     + f" | {r['n'] / r['wall'] / 1e3:.0f}k |")
    S = {(r["scen"], r["key"]): r for r in rows}
    ro, bo = S[("outage", "rough")], S[("outage", "batch")]
    lines += ["", f"Rough / rotating-Earth preintegration (batch, in-outage mean, max): "
              f"{ro['in_mean'] / bo['in_mean']:.2f}, {ro['in_max'] / bo['in_max']:.2f}; "
              f"smoother / filter in-outage max (graph batch / EKF forward): "
              f"{bo['in_max'] / S[('outage', 'ekf')]['in_max']:.3f}."]
    md = "\n".join(lines) + "\n"
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.md").write_text(md)
    print()
    print(md)
    if not a.no_figures:
        from fusion.report import report
        for scen, outages in (("gnss", None), ("outage", (drv["outage0"], OUT_LEN, OUT_PERIOD))):
            paths, labels = zip(*navs[scen])
            rep = report(list(paths), drv["folder"] / "truth.nav", out / f"report_{scen}", labels=list(labels),
                         skip=200.0, outages=outages, gnss=drv["gnss"], quiet=True)
            print(f"report ({scen}): {len(rep['figures'])} figures -> {out / f'report_{scen}'} "
                  f"({', '.join(sorted(Path(p).name for p in rep['figures'].values()))})")
    print(f"table -> {out / 'compare.md'}; total {time.perf_counter() - t_all:.0f} s")


if __name__ == "__main__":
    main()
