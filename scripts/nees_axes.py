#!/usr/bin/env python3
"""Per-axis normalized errors of the smoothers: where the low attitude NEES of the batch
graph comes from (docs/benchmarks.md, NEES paragraph).

For the drives of :mod:`mc_nees` (seeds ``1 .. --runs``, 600 s, tactical ``constant``, no
ZUPT), the time average over 1 Hz epochs of ``e_i^2 / sigma_i^2`` per NED axis of position
and attitude (tilt north, east, yaw) for the EKF's forward pass, its RTS smoother
(:func:`fusion.ekf.rts.rts_smooth`, NED sigmas) and, with ``--batch``, the batch factor graph
(keyframe marginals rotated to NED, Gaussian GNSS factors), with the standard error from
the run spread. A consistent estimator gives 1 on every axis.

Usage::

    python scripts/nees_axes.py [--runs 20] [--batch]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

import mc_nees as m  # noqa: E402
from fusion import earth  # noqa: E402
from fusion.attitude import dcm_to_rotvec  # noqa: E402
from fusion.ekf import Measurements, run_ekf  # noqa: E402
from fusion.ekf.rts import rts_smooth  # noqa: E402
from fusion.metrics import nav_errors  # noqa: E402
from fusion.simulate import simulate  # noqa: E402


def ekf_axes(seed: int, duration: float = 600.0):
    """(2, 6) per-axis mean z^2 (position N/E/D, attitude N/E/D): forward pass, RTS."""
    model = m.modelled_errors()
    fl = simulate("car", error_model=model, seed=seed, duration=duration, outages=m.DEFAULT_OUTAGES)
    init = m.perturbed_initial_state(fl, np.random.default_rng([seed, 20240517]))
    res = run_ekf(fl.imu, init, model.to_noise(), Measurements.build(fl.gnss), lever=fl.meta["antlever"],
                  options=m.no_zupt(), store_nodes=True)
    grid = fl.meta["sow0"] + np.arange(1, int(duration) + 1.0)
    out = []
    for tr in (res.trajectory(), rts_smooth(res).trajectory()):
        e = nav_errors(tr, fl.truth, t=grid)
        i = np.searchsorted(tr.t, e["t"] - 1e-6)
        out.append(np.concatenate([e["pos"] ** 2 / tr.pos_std[i] ** 2, e["rot_n"] ** 2 / tr.att_std[i] ** 2], 1).mean(0))
    return np.array(out)


def batch_axes(seed: int, duration: float = 600.0):
    """(6,) per-axis mean z^2 of the batch graph (``robust=None``) at its 1 Hz keyframes."""
    from fusion.graph import smoother as GS
    from fusion.graph.marginals import keyframe_blocks
    fl, problem = m._graph_problem(seed, "tactical", "constant", duration, m.DEFAULT_OUTAGES, 3600.0, None,
                                   "batch", None)
    est = GS.solve_batch(problem, {})
    from fusion.graph.marginals import graph_at_solution
    graph, values = graph_at_solution(problem, est)
    Px, _ = keyframe_blocks(problem, graph, values)
    grid = fl.meta["sow0"] + np.arange(1, int(duration) + 1.0)
    j = np.searchsorted(np.asarray(problem.kf_t), grid - 1e-4)
    kt = np.searchsorted(fl.truth.t, grid - 1e-6)
    if np.max(np.abs(np.asarray(problem.kf_t)[j] - grid)) > 1e-4:
        raise RuntimeError("keyframes are not on the 1 Hz grid")
    tm = fl.truth.meta
    R_hat = est.R_eb[j]
    R_hatT = np.swapaxes(R_hat, -1, -2)
    R_nb = earth.rot_ne(fl.truth.lat[kt], fl.truth.lon[kt]) @ R_hat
    z = []
    for e_b, P in ((np.einsum("nij,nj->ni", R_hatT, tm["p_e"][kt] - est.p_e[j]), Px[j][:, 3:, 3:]),
                   (dcm_to_rotvec(R_hatT @ tm["R_eb"][kt]), Px[j][:, :3, :3])):
        e_n = np.einsum("nij,nj->ni", R_nb, e_b)
        z.append(e_n ** 2 / np.einsum("nii->ni", R_nb @ P @ np.swapaxes(R_nb, 1, 2)))
    return np.concatenate(z, 1).mean(0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--batch", action="store_true", help="also the batch factor graph (~10 s a drive)")
    a = ap.parse_args(argv)
    rows = {"EKF forward": [], "EKF RTS": [], "batch graph": []}
    for seed in range(1, a.runs + 1):
        f, s = ekf_axes(seed)
        rows["EKF forward"].append(f)
        rows["EKF RTS"].append(s)
        if a.batch:
            rows["batch graph"].append(batch_axes(seed))
    print(f"per-axis mean of e^2/sigma^2 over {a.runs} drives x 600 epochs (1 = consistent), +- s.e. of the runs")
    print(f"  {'estimator':12s}" + "".join(f"{c:>14s}" for c in ("pos N", "pos E", "pos D", "tilt N", "tilt E", "yaw")))
    for name, z in rows.items():
        if not z:
            continue
        z = np.array(z)
        se = z.std(0, ddof=1) / np.sqrt(len(z)) if len(z) > 1 else np.full(6, np.nan)
        print(f"  {name:12s}" + "".join(f"{v:8.3f}+-{s:4.3f}" for v, s in zip(z.mean(0), se)))


if __name__ == "__main__":
    main()
