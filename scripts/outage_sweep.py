#!/usr/bin/env python3
"""GNSS-outage length sweep: filter (EKF forward) against smoothers (EKF + RTS, graph batch).

For each outage length L (default 10 20 30 60 90 120 s; period max(150, 2.5 L), OB_GINS
convention from the drive's first outage epoch) the drive is run with the reference EKF
(forward and RTS from the same pass) and the batch factor graph; per L the horizontal error
at the end of each outage and the largest horizontal error inside each outage (mean / max
over the outages) are tabulated, and ``outage_sweep.png`` draws the in-outage max against L
(log y, log x) with t^2 / t^3 guides.

Expected growth (memo, free-inertial error over a short outage, t << Schuler period):
accelerometer bias and an initial tilt give 1/2 (b_a or g dtheta) t^2, a gyro bias
1/6 g b_g t^3, so the forward filter's error grows like t^2..t^3 (the drive's turns add
heading-error terms). A smoother ties both ends of the outage to GNSS: the error is the
difference of two such growths meeting in the middle, much smaller (a random-walk bridge,
nearly zero at both ends) -- its slope is similar but its level one to two decades lower.

Usage::

    python scripts/outage_sweep.py [--drive ADIS16465|A15] [--data /work/synth]
        [--lengths 10 20 30 60 90 120] [--out out/outage_sweep_ADIS16465]

Configs by bench_ekf.write_config (peers' settings, gravity grs80, ZUPT on) with the outage
length and period replaced. Errors against truth.nav; only complete outages count (one still
running when the drive ends has no GNSS return to be bridged to: left out).
"""
from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))
import bench_ekf as BE  # noqa: E402

import matplotlib  # noqa: E402
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def period_of(L):
    return max(150.0, 2.5 * L)


def sweep_config(path, folder, d, L, P):
    """bench_ekf.write_config with outage length L and period P."""
    BE.write_config(path, folder, d, zupt=True, outage=True)
    text = path.read_text()
    text = re.sub(r"(?m)^outagelen: .*$", f"outagelen: {L:g}", text)
    text = re.sub(r"(?m)^outageperiod: .*$", f"outageperiod: {P:g}", text)
    path.write_text(text)


def outage_stats(err, start, t0, L, P):
    """Outage figures (fusion.metrics.outage_errors) over the complete outages only: an outage
    still running at the end of the drive (GNSS never returns) is left out. Keys as
    bench_ekf.stats: out_n, out_mean/out_max (end), in_mean/in_max (largest inside)."""
    from fusion.metrics import outage_errors, outage_windows
    t = np.asarray(err["t"], float)
    win = [w for w in outage_windows(t0, L, P, float(t[-1])) if w[1] <= t[-1] and w[0] >= start]
    o = outage_errors(err, win)
    fin = o["final_horizontal"]
    return dict(out_n=len(fin), out_mean=float(np.mean(fin)), out_max=float(np.max(fin)),
                in_mean=o["mean"]["max_horizontal"], in_max=o["max"]["max_horizontal"])


def slope(L, y):
    """Least-squares exponent of y ~ L^k."""
    return float(np.polyfit(np.log(L), np.log(y), 1)[0])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drive", default="ADIS16465", choices=sorted(BE.DRIVES))
    ap.add_argument("--data", default="/work/synth")
    ap.add_argument("--lengths", nargs="+", type=float, default=[10, 20, 30, 60, 90, 120])
    ap.add_argument("--out", default=None, help="output folder (default out/outage_sweep_<drive>)")
    a = ap.parse_args()
    from fusion.pipeline import run_filter, run_graph
    from fusion.io.i2nav import read_nav
    from fusion.metrics import nav_errors

    out = Path(a.out or ROOT / "out" / f"outage_sweep_{a.drive}")
    work = out / "runs"
    work.mkdir(parents=True, exist_ok=True)
    d = BE.DRIVES[a.drive]
    folder = Path(a.data) / a.drive
    truth = read_nav(folder / "truth.nav")
    t_all = time.perf_counter()
    print(f"=== {a.drive} ({folder}): outages of L s every max(150, 2.5 L) s from {d['outage0']:.0f}")
    res = {k: [] for k in ("ekf", "rts", "batch")}
    ns = []
    for L in a.lengths:
        P = period_of(L)
        cfg = work / f"outage_{L:g}.yaml"
        sweep_config(cfg, folder, d, L, P)
        t = time.perf_counter()
        r = run_filter(cfg, work / f"rts_{L:g}.nav", smooth=True, quiet=True)
        S = dict(ekf=outage_stats(nav_errors(r.trajectory(with_std=False), truth), d["start"], d["outage0"], L, P),
                 rts=outage_stats(nav_errors(r.smoothed.trajectory(with_std=False), truth), d["start"],
                                  d["outage0"], L, P))
        del r
        tr = run_graph(cfg, work / f"batch_{L:g}.nav", estimator="batch", quiet=True)
        S["batch"] = outage_stats(nav_errors(tr, truth), d["start"], d["outage0"], L, P)
        del tr
        for k in res:
            res[k].append(S[k])
        ns.append(S["ekf"]["out_n"])
        print(f"  L {L:5.0f} s, period {P:5.0f} s, {S['ekf']['out_n']:2d} outages: in-outage max (mean/max) "
              + "  ".join(f"{k} {S[k]['in_mean']:.3f}/{S[k]['in_max']:.3f}" for k in res)
              + f"   [{time.perf_counter() - t:.1f} s]", flush=True)

    L = np.asarray(a.lengths, float)
    lab = {"ekf": "EKF forward (filter)", "rts": "EKF + RTS (smoother)", "batch": "graph batch (smoother)"}
    lines = [f"# Outage-length sweep on {a.drive}", "",
             "Outages of L s every max(150, 2.5 L) s from "
             f"{d['outage0']:.0f}; horizontal error [m]: at the last epoch before GNSS returns (end) and the "
             "largest inside each outage (in), mean / max over the complete outages (GNSS back before the drive ends).", "",
             "| L [s] | period [s] | outages | " + " | ".join(f"{lab[k]} end | {lab[k]} in" for k in res) + " |",
             "|" + "---|" * (3 + 2 * len(res))]
    for i, l_ in enumerate(L):
        cells = []
        for k in res:
            s = res[k][i]
            cells += [f"{s['out_mean']:.3f} / {s['out_max']:.3f}", f"{s['in_mean']:.3f} / {s['in_max']:.3f}"]
        lines.append(f"| {l_:g} | {period_of(l_):g} | {ns[i]} | " + " | ".join(cells) + " |")
    lines.append("")
    fw = np.array([s["in_max"] for s in res["ekf"]])
    for k in res:
        y = np.array([s["in_max"] for s in res[k]])
        ym = np.array([s["in_mean"] for s in res[k]])
        lines.append(f"- {lab[k]}: in-outage max grows as L^{slope(L, y):.2f} (mean over outages L^"
                     f"{slope(L, ym):.2f}); at L = {L[-1]:g} s {y[-1]:.3f} m"
                     + ("" if k == "ekf" else f", {y[-1] / fw[-1]:.3f} of the filter's"))
    lines += ["", "Expected: forward ~ t^2 (accelerometer bias, tilt: 1/2 b t^2) to t^3 (gyro bias: "
              "1/6 g b_g t^3); a smoother, tied to GNSS at both ends, stays one to two decades lower."]
    md = "\n".join(lines) + "\n"
    (out / "outage_sweep.md").write_text(md)
    print()
    print(md)

    fig, ax = plt.subplots(figsize=(7.5, 5.0))
    sty = {"ekf": ("C3", "o"), "rts": ("C0", "s"), "batch": ("C2", "^")}
    for k in res:
        c, m = sty[k]
        y = np.array([s["in_max"] for s in res[k]])
        ym = np.array([s["in_mean"] for s in res[k]])
        ax.plot(L, y, marker=m, color=c, label=f"{lab[k]}: max over outages (~L^{slope(L, y):.1f})")
        ax.plot(L, ym, marker=m, color=c, ls=":", mfc="none", label=f"{lab[k]}: mean over outages")
    i0 = int(np.argmin(np.abs(L - 60.0)))
    Lg = np.geomspace(L[0], L[-1], 50)
    for p, ls in ((2, "--"), (3, "-.")):
        ax.plot(Lg, fw[i0] * (Lg / L[i0]) ** p, color="0.5", ls=ls, lw=1, label=f"t^{p} guide")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xticks(L)
    ax.set_xticklabels([f"{x:g}" for x in L])
    ax.set_xlabel("GNSS outage length L [s]")
    ax.set_ylabel("largest horizontal error inside the outage [m]")
    ax.set_title(f"{a.drive}: filter vs smoother through GNSS outages")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7.5, loc="upper left")
    fig.tight_layout()
    png = out / "outage_sweep.png"
    fig.savefig(png, dpi=120)
    print(f"figure -> {png}; table -> {out / 'outage_sweep.md'}; total {time.perf_counter() - t_all:.0f} s")


if __name__ == "__main__":
    main()
