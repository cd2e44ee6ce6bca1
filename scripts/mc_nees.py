#!/usr/bin/env python3
"""Monte-Carlo consistency of the reference EKF: NEES of position, velocity and attitude.

Requirement: "over 20 seeded simulated drives, the time-averaged NEES of position, velocity
and attitude lies inside the 95 % chi-square band".

Setup of each run (seed s):

* :func:`fusion.simulate.simulate` of the ``car`` profile (stop-and-go, turns, grades), GNSS
  position + velocity at 1 Hz with the white noise its fixes report, and GNSS outages (by
  default 60 s from 200 s and 30 s from 420 s), so the covariance grows and shrinks;
* an IMU whose errors are those the filter models (``--model``):

  - ``constant`` (default): the grade's white noise, turn-on biases and scale factors as
    random constants; the filter's ``ImuNoise`` has ``corr_time = inf`` (random constants,
    no process noise on the sensor states), initial sensor sigmas from ``init_std()``;
  - ``gm``: white noise and first-order Gauss-Markov biases (stationary, sigma = the
    grade's turn-on and in-run bias in quadrature, ``--tau``), no scale factor;
  - ``preset``: the grade as it is (turn-on + Gauss-Markov biases, scale factors,
    misalignment) with ``to_noise()`` / ``init_std()`` -- a diagnostic of what an
    unmodelled error does, not the consistency test (tactical, seeds 1-20: 1 Hz NEES
    2.88 / 2.77 / 5.76, the unmodelled 100 urad misalignments make attitude overconfident,
    up to 12 in one run; the filter's single GM state for "turn-on + GM" bias decays the
    turn-on part with tau);

* the filter's initial navigation state is the truth plus an error *drawn from the initial
  covariance it is given* (NED position, velocity and tilt/heading sigmas below), so the
  first epochs are consistent too; its sensor-error estimates start at zero with the
  ``init_std()`` sigmas, of which the simulator's draws are samples.

* no ZUPT / ZARU (``--zupt`` to switch them on): the simulated standstills are exact (no
  vibration), so a zero-velocity pseudo-measurement with the filter's 0.02 m/s noise is a
  measurement-model mismatch -- the filter is then conservative (NEES of velocity ~1 and
  position ~2 at the stops; 1 Hz averages 2.80 / 2.72 / 2.76 over seeds 1-20, 600 s); any
  ZUPT noise > 0 is pessimistic against exact zero velocity.

NEES: errors in ECEF (``p_hat - p``, ``v_hat - v`` and the filter's attitude error
``phi`` of ``R_eb_hat = exp(-[phi x]) R_eb``), against the filter's full 3x3 ECEF blocks of
``P+`` at its smoother nodes (``store_nodes=True``: a node at every update and at least every
second), at 1 Hz epochs. The 3x3 NEES is invariant to the frame, so this equals the NED
NEES of :func:`fusion.metrics.nav_errors`' ``pos`` / ``vel`` / ``rot_n`` with the
covariance rotated to NED (checked by ``--check-ned``).

The band is :func:`fusion.metrics.nees_band` with ``3 N M`` degrees of freedom, which
assumes *independent* epochs. Navigation errors are correlated in time: on 100 other drives
(seeds 1001-1100) the spread of the per-run 1 Hz averages corresponds to ~68 independent
position / velocity epochs and ~17 attitude epochs per 600 s run (correlation times ~10 s
and ~35 s), so at 1 Hz the band is ~3x (position, velocity) and ~6x (attitude) too narrow:
random 20-run subsets of those drives landed inside it 38 %, 44 % and 23 % of the time
(inside the 30 s band below: 91 %, 98 %, 93 %). The table
therefore also gives the average over epochs ``--decor`` seconds apart (default 30 s, where
the position / velocity epochs are independent and the attitude ones nearly so) with the
band for *that* dof, the standard error of the grand mean from the spread of the runs, and
the share of 1 Hz epochs whose run average lies in its own ``3 M`` dof band (runs are
independent).

Result (tactical, ``constant``, seeds 1-20, 600 s; ~40 s): 1 Hz averages 2.940 / 2.948 /
2.938 (s.e. from the runs 0.050 / 0.055 / 0.133; band [2.956, 3.044]); 30 s epochs 3.006 /
3.057 / 2.968 in [2.765, 3.245]. Seeds 1001-1100: 3.054 / 3.044 / 2.920 at 1 Hz (s.e. 0.03 /
0.03 / 0.06). ``gm`` (seeds 1001-1060): 2.936 / 2.941 / 2.856 (s.e. 0.03 / 0.04 / 0.09).

Factor graph (``--estimator batch`` / ``fixed_lag``, :func:`run_graph_one` /
:func:`run_fixed_lag_one`; seeds 1-20, 30 s epochs, figures in docs/benchmarks.md): the fixed
lag's causal output with Gaussian GNSS factors (``--robust none``) 3.005 / 3.055 / 2.966, the
EKF's to three digits; with the default Huber loss 2.739 / 2.934 / 2.909 (the loss
down-weights most fixes: conservative position). Batch: 2.826 / 2.908 / 2.682 (Huber),
2.958 / 2.952 / 2.670 (none): its attitude is conservative (low yaw), as is the EKF's RTS
smoother's on the same drives (per-axis attitude z^2 0.96 / 0.93 / 0.82 both).

Usage::

    python scripts/mc_nees.py [--runs 20] [--duration 600] [--grade tactical] [--decor 30]
                              [--model constant|gm|preset] [--zupt] [--out DIR]
                              [--estimator ekf|batch|fixed_lag] [--robust huber|none]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fusion import earth  # noqa: E402
from fusion.attitude import dcm_to_euler, dcm_to_rotvec, euler_to_dcm, quat_to_dcm, rotvec_to_dcm  # noqa: E402
from fusion.ekf import EkfOptions, InitialState, Measurements, run_ekf  # noqa: E402
from fusion.metrics import nees_band  # noqa: E402
from fusion.sensors import ImuErrorModel, TriadErrors, preset  # noqa: E402
from fusion.simulate import simulate  # noqa: E402

DEG = np.pi / 180.0
BLOCKS = ("position", "velocity", "attitude")
#: initial navigation sigmas given to the filter (and drawn for the initial error): NED
#: position [m], NED velocity [m/s], roll / pitch / yaw [rad] (north / east / down tilt)
INIT_POS_STD = np.array([0.5, 0.5, 1.0])
INIT_VEL_STD = np.array([0.05, 0.05, 0.05])
INIT_ATT_STD = np.array([0.05, 0.05, 0.5]) * DEG
DEFAULT_OUTAGES = ((200.0, 260.0), (420.0, 450.0))


def modelled_errors(grade: str = "tactical", kind: str = "constant", tau: float = 3600.0) -> ImuErrorModel:
    """The grade's IMU reduced to the errors the filter models (module docstring)."""
    g0 = preset(grade)
    if kind == "preset":
        return g0

    def triad(te: TriadErrors) -> TriadErrors:
        if kind == "constant":
            return TriadErrors(noise=te.noise, bias=te.bias, scale=te.scale, corr_time=np.full(3, np.inf))
        if kind == "gm":
            return TriadErrors(noise=te.noise, bias_instability=np.sqrt(te.bias ** 2 + te.drift_variance()),
                               corr_time=np.full(3, float(tau)))
        raise ValueError(f"unknown model kind {kind!r}")

    return ImuErrorModel(gyro=triad(g0.gyro), accel=triad(g0.accel), name=f"{grade}-{kind}")


def perturbed_initial_state(fl, rng, pos_std=INIT_POS_STD, vel_std=INIT_VEL_STD, att_std=INIT_ATT_STD) -> InitialState:
    """Truth at the first IMU epoch plus an error drawn from the filter's initial covariance."""
    tr, model = fl.truth, fl.meta["error_model"]
    lat, lon, h = float(tr.lat[0]), float(tr.lon[0]), float(tr.h[0])
    dp = pos_std * rng.standard_normal(3)                    # NED
    dv = vel_std * rng.standard_normal(3)
    phi_n = att_std * rng.standard_normal(3)                 # R_nb_hat = exp(-[phi_n x]) R_nb (filter's phi)
    R_m, R_n = earth.radii(lat)
    R_nb = euler_to_dcm(*tr.euler[0])
    R_hat = rotvec_to_dcm(-phi_n) @ R_nb
    ini = model.init_std()
    return InitialState(float(tr.t[0]), lat + dp[0] / (R_m + h), lon + dp[1] / ((R_n + h) * np.cos(lat)), h - dp[2],
                        np.asarray(tr.vel_n[0]) + dv, np.array(dcm_to_euler(R_hat)), pos_std, vel_std, att_std,
                        ini["gyro_bias"], ini["accel_bias"], ini["gyro_scale"], ini["accel_scale"])


def run_one(seed: int, grade: str = "tactical", kind: str = "constant", duration: float = 600.0,
            outages=DEFAULT_OUTAGES, stride: float = 1.0, tau: float = 3600.0, options: EkfOptions | None = None,
            check_ned: bool = False) -> dict:
    """One simulated drive and forward filter (default options :func:`no_zupt`); NEES per
    block at the epochs ``stride`` seconds apart.

    Returns dict ``t`` (N,) run time [s], ``nees`` (3, N) position / velocity / attitude,
    ``err`` (3, N, 3) ECEF errors, ``std_n`` (3, N, 3) NED sigmas, ``counts``.
    """
    model = modelled_errors(grade, kind, tau)
    fl = simulate("car", error_model=model, seed=seed, duration=duration, outages=outages)
    rng = np.random.default_rng([seed, 20240517])
    init = perturbed_initial_state(fl, rng)
    res = run_ekf(fl.imu, init, model.to_noise(), Measurements.build(fl.gnss), lever=fl.meta["antlever"],
                  options=options or no_zupt(), store_nodes=True)
    nodes = res.nodes
    if nodes is None:
        raise RuntimeError("the filter stored no smoother nodes")
    sow0 = fl.meta["sow0"]
    # epochs: whole multiples of `stride` after the start; the node at each one (P+ there)
    grid = sow0 + stride * np.arange(1, int(np.floor(duration / stride + 1e-9)) + 1)
    j = np.clip(np.searchsorted(nodes["t"], grid), 1, len(nodes["t"]) - 1)
    j = np.where(np.abs(nodes["t"][j - 1] - grid) < np.abs(nodes["t"][j] - grid), j - 1, j)
    ok = np.abs(nodes["t"][j] - grid) < 1e-4
    grid, j = grid[ok], j[ok]
    P = nodes["pp"][j]
    # the filter's IMU-rate state at the epoch (corrected there), and the exact truth
    k = np.searchsorted(res.t, grid - 1e-6)
    kt = np.searchsorted(fl.truth.t, grid - 1e-6)
    if np.max(np.abs(res.t[k] - grid)) > 1e-6 or np.max(np.abs(fl.truth.t[kt] - grid)) > 1e-6:
        raise RuntimeError("epochs are not IMU sample times")
    tm = fl.truth.meta
    dp = res.p_e[k] - tm["p_e"][kt]
    dv = res.v_e[k] - tm["v_e"][kt]
    R_hat = quat_to_dcm(res.q_eb[k])
    phi = -dcm_to_rotvec(R_hat @ np.swapaxes(tm["R_eb"][kt], -1, -2))   # R_hat = exp(-[phi x]) R
    err = np.stack([dp, dv, phi])
    nees = np.empty((3, len(grid)))
    std_n = np.empty((3, len(grid), 3))
    R_ne = earth.rot_ne(fl.truth.lat[kt], fl.truth.lon[kt])
    for b in range(3):
        Pb = P[:, 3 * b:3 * b + 3, 3 * b:3 * b + 3]
        nees[b] = np.einsum("ni,ni->n", err[b], np.linalg.solve(Pb, err[b][..., None])[..., 0])
        std_n[b] = np.sqrt(np.einsum("nij,njk,nik->ni", R_ne, Pb, R_ne))
    out = dict(t=grid - sow0, nees=nees, err=err, std_n=std_n, counts=(res.accepted, res.rejected), seed=seed)
    if check_ned:
        out["nees_ned"] = _ned_nees(res, fl, grid, P)
    return out


def _graph_problem(seed, grade, kind, duration, outages, tau, scale_states, estimator, robust="huber",
                   graph_options=None):
    """The drive, IMU and initial error of :func:`run_one` as a :class:`GraphProblem` for
    ``estimator`` (default options, no standstill factors and no causal zero velocity, as the
    filter has no ZUPT; scale-factor states when the IMU has scale errors, ``kind``
    ``constant`` / ``preset``, as the filter's); ``robust`` the GNSS factors' M-estimator
    (``GraphOptions.robust``: the default Huber, or None, the filter's Gaussian update);
    ``graph_options`` further :class:`~fusion.graph.smoother.GraphOptions` fields (``--graph``)."""
    from fusion.graph import smoother as GS
    from fusion.simulate.dataset import flight_config
    model = modelled_errors(grade, kind, tau)
    fl = simulate("car", error_model=model, seed=seed, duration=duration, outages=outages)
    fl.zupt = None
    rng = np.random.default_rng([seed, 20240517])
    init = perturbed_initial_state(fl, rng)
    opts = GS.GraphOptions(marginals=False, causal_zupt=False, robust=robust,
                           scale_states=(kind != "gm") if scale_states is None else scale_states,
                           **(graph_options or {}))
    return fl, GS.GraphProblem(fl, flight_config(fl), opts, estimator=estimator, init=init)


def _graph_nees(fl, problem, est, Px, Pv, duration, stride):
    """NEES per block at the keyframes on the ``stride`` grid of keyframe estimates ``est``
    against pose / velocity covariances ``Px`` (K,6,6), ``Pv`` (K,3,3) in GTSAM's tangent
    coordinates: ``R = R_hat Exp(dtheta)``, ``p = p_hat + R_hat dt`` (body frame), velocity
    in ECEF (the 3x3 NEES is frame invariant: equal to the NED one of :func:`run_one`)."""
    sow0 = fl.meta["sow0"]
    grid = sow0 + stride * np.arange(1, int(np.floor(duration / stride + 1e-9)) + 1)
    kt_all = np.asarray(problem.kf_t)
    j = np.clip(np.searchsorted(kt_all, grid), 1, len(kt_all) - 1)
    j = np.where(np.abs(kt_all[j - 1] - grid) < np.abs(kt_all[j] - grid), j - 1, j)
    ok = np.abs(kt_all[j] - grid) < 1e-4
    grid, j = grid[ok], j[ok]
    kt = np.searchsorted(fl.truth.t, grid - 1e-6)
    if np.max(np.abs(fl.truth.t[kt] - grid)) > 1e-6:
        raise RuntimeError("keyframes are not truth sample times")
    tm = fl.truth.meta
    R_hat = est.R_eb[j]
    R_hatT = np.swapaxes(R_hat, -1, -2)
    dth = dcm_to_rotvec(R_hatT @ tm["R_eb"][kt])                           # R = R_hat Exp(dth)
    dt = np.einsum("nij,nj->ni", R_hatT, tm["p_e"][kt] - est.p_e[j])          # p = p_hat + R_hat dt
    dv = tm["v_e"][kt] - est.v_e[j]
    blocks = ((dt, Px[j][:, 3:, 3:]), (dv, Pv[j]), (dth, Px[j][:, :3, :3]))
    nees = np.array([np.einsum("ni,ni->n", e, np.linalg.solve(P, e[..., None])[..., 0]) for e, P in blocks])
    return dict(t=grid - sow0, nees=nees, n_keyframes=problem.K)


def run_graph_one(seed: int, grade: str = "tactical", kind: str = "constant", duration: float = 600.0,
                  outages=DEFAULT_OUTAGES, stride: float = 1.0, tau: float = 3600.0, scale_states: bool | None = None,
                  robust: str | None = "huber", graph_options=None, **_) -> dict:
    """The same drive, IMU and initial error as :func:`run_one` (:func:`_graph_problem`),
    through the batch factor graph (:func:`fusion.graph.smoother.solve_batch`). NEES at the
    keyframes on the ``stride`` grid against the keyframe marginals
    (:func:`fusion.graph.marginals.keyframe_blocks`, :func:`_graph_nees`). Returns the dict
    of :func:`run_one` (``nees``, ``t``, ``seed``, ...)."""
    from fusion.graph import smoother as GS
    from fusion.graph.marginals import keyframe_blocks
    import gtsam
    fl, problem = _graph_problem(seed, grade, kind, duration, outages, tau, scale_states, "batch", robust,
                                 graph_options)
    est = GS.solve_batch(problem, {})
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for k in range(problem.K):                  # the graph as solve_batch built it, at the solution
        fs, extra = problem.factors_at(k, est.R_eb[k], est.bias[max(k - 1, 0)])
        for f in fs:
            graph.add(f)
        problem.values_at(k, est, extra, into=values)
    Px, Pv = keyframe_blocks(problem, graph, values)
    return dict(_graph_nees(fl, problem, est, Px, Pv, duration, stride), seed=seed)


def run_fixed_lag_one(seed: int, grade: str = "tactical", kind: str = "constant", duration: float = 600.0,
                      outages=DEFAULT_OUTAGES, stride: float = 1.0, tau: float = 3600.0,
                      scale_states: bool | None = None, robust: str | None = "huber", graph_options=None,
                      **_) -> dict:
    """The same drive through the incremental fixed-lag smoother (default 10 s lag), scored
    on its causal output -- each keyframe's estimate right after its own update, what
    ``fusion online`` writes -- against the marginal covariance it had then
    (:class:`fusion.graph.online.OnlineEstimator` with ``record_covariance``). ``resets``:
    the monitor's re-anchorings (none expected)."""
    from fusion.graph.online import OnlineEstimator
    fl, problem = _graph_problem(seed, grade, kind, duration, outages, tau, scale_states, "fixed_lag", robust,
                                 graph_options)
    stats: dict = {}
    oe = OnlineEstimator(problem, True, stats, record_covariance=True)
    oe.run()
    Px, Pv = oe.causal_cov
    out = _graph_nees(fl, problem, oe.causal, Px, Pv, duration, stride)
    if not np.all(np.isfinite(out["nees"])):
        raise RuntimeError(f"seed {seed}: keyframes without a marginal covariance")
    return dict(out, seed=seed, resets=stats["resets"])


def _ned_nees(res, fl, grid, P):
    """The same NEES from fusion.metrics.nav_errors (NED errors, ``rot_n``) and P rotated to NED."""
    from fusion.metrics import nav_errors
    e = nav_errors(res.trajectory(with_std=False), fl.truth, t=grid)
    kt = np.searchsorted(fl.truth.t, e["t"] - 1e-6)
    R_ne = earth.rot_ne(fl.truth.lat[kt], fl.truth.lon[kt])
    out = []
    for b, key in enumerate(("pos", "vel", "rot_n")):
        Pn = R_ne @ P[:len(kt), 3 * b:3 * b + 3, 3 * b:3 * b + 3] @ np.swapaxes(R_ne, -1, -2)
        x = e[key]
        out.append(np.einsum("ni,ni->n", x, np.linalg.solve(Pn, x[..., None])[..., 0]))
    return np.array(out)


def no_zupt() -> EkfOptions:
    """The filter options of the study: defaults without ZUPT / ZARU (module docstring)."""
    return EkfOptions(zupt=False, zaru=False)


def summarize(eps: np.ndarray, confidence: float = 0.95) -> dict:
    """Grand mean, band and per-run averages of NEES ``eps`` (3 blocks, M runs, N epochs)."""
    _, m, n = eps.shape
    band = nees_band(3, n, m, confidence)
    per_run = eps.mean(2)
    mean = eps.mean((1, 2))
    return dict(mean=mean, band=band, inside=(band[0] <= mean) & (mean <= band[1]), per_run=per_run,
                sem=per_run.std(1, ddof=1) / np.sqrt(m) if m > 1 else np.full(3, np.nan), n_epochs=n, n_runs=m)


def study(n_runs: int = 20, seed0: int = 1, confidence: float = 0.95, decor: float = 30.0, verbose: bool = False,
          runner=None, **kw) -> dict:
    """``n_runs`` drives (seeds ``seed0 ..``, keywords of :func:`run_one`; default options
    :func:`no_zupt`): time-averaged NEES per block at every epoch (``"all"``) and at epochs
    ``decor`` seconds apart (``"decor"``), each with its chi-square band."""
    kw.setdefault("options", no_zupt())
    runner = runner or run_one
    runs = []
    for i in range(n_runs):
        t0 = time.perf_counter()
        r = runner(seed0 + i, **kw)
        runs.append(r)
        if verbose:
            m = r["nees"].mean(1)
            print(f"  seed {seed0 + i:3d}: NEES pos {m[0]:6.3f}  vel {m[1]:6.3f}  att {m[2]:6.3f}"
                  f"   ({len(r['t'])} epochs, {time.perf_counter() - t0:.1f} s)", flush=True)
    t = runs[0]["t"]
    if any(len(r["t"]) != len(t) or not np.allclose(r["t"], t) for r in runs):
        raise RuntimeError("runs have different epochs")
    eps = np.stack([r["nees"] for r in runs], 1)        # (3 blocks, M runs, N epochs)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    step = max(1, int(round(decor / dt)))
    sel = slice(step - 1, None, step)                   # epochs decor, 2 decor, ... after the start
    ep_mean = eps.mean(1)
    ep_band = nees_band(3, 1, n_runs, confidence)
    return dict(runs=runs, t=t, eps=eps, all=summarize(eps, confidence), decor=summarize(eps[:, :, sel], confidence),
                decor_s=step * dt, epoch_mean=ep_mean, epoch_band=ep_band,
                epoch_inside=((ep_band[0] <= ep_mean) & (ep_mean <= ep_band[1])).mean(1),
                n_runs=n_runs, confidence=confidence)


def format_table(s: dict) -> str:
    c = 100 * s["confidence"]
    lines = []
    for key, what in (("all", "every epoch (1 Hz)"), ("decor", f"epochs {s['decor_s']:g} s apart")):
        r = s[key]
        lo, hi = r["band"]
        lines += [f"{what}: {r['n_runs']} runs x {r['n_epochs']} epochs, {c:g} % chi-square band for "
                  f"dof 3 x {r['n_epochs']} x {r['n_runs']} = {3 * r['n_epochs'] * r['n_runs']}: [{lo:.4f}, {hi:.4f}]",
                  f"  {'block':10s}{'mean NEES':>10s}{'inside':>8s}{'s.e.(runs)':>12s}{'min run':>9s}{'max run':>9s}"]
        for b, name in enumerate(BLOCKS):
            pr = r["per_run"][b]
            lines.append(f"  {name:10s}{r['mean'][b]:10.4f}{('yes' if r['inside'][b] else 'NO'):>8s}"
                         f"{r['sem'][b]:12.4f}{pr.min():9.3f}{pr.max():9.3f}")
    lo, hi = s["epoch_band"]
    lines.append(f"1 Hz epochs whose {s['n_runs']}-run average is inside its {c:g} % band [{lo:.3f}, {hi:.3f}] "
                 f"(dof {3 * s['n_runs']}): " + ", ".join(f"{n} {100 * f:.1f} %" for n, f in
                                                          zip(BLOCKS, s["epoch_inside"])))
    lines.append("per-run time averages (1 Hz), position / velocity / attitude:")
    for i, r in enumerate(s["runs"]):
        m = s["all"]["per_run"][:, i]
        lines.append(f"  seed {r['seed']:4d}: {m[0]:6.3f} {m[1]:6.3f} {m[2]:6.3f}")
    return "\n".join(lines)


def plot(s: dict, path: Path, outages=(), name: str = "Reference EKF"):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axs = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    lo, hi = s["epoch_band"]
    for b, ax in enumerate(axs):
        ax.plot(s["t"], s["epoch_mean"][b], lw=0.8, label=f"mean over {s['n_runs']} runs")
        ax.axhline(3.0, color="k", lw=0.6)
        ax.axhspan(lo, hi, color="g", alpha=0.15, label=f"{100 * s['confidence']:g} % band, dof {3 * s['n_runs']}")
        m, (blo, bhi) = s["all"]["mean"][b], s["all"]["band"]
        ax.axhline(m, color="r", lw=0.8, ls="--", label=f"time average {m:.3f} (1 Hz band [{blo:.3f}, {bhi:.3f}])")
        for a, e in outages:
            ax.axvspan(a, e, color="0.8", alpha=0.5, lw=0)
        ax.set_ylabel(f"NEES {BLOCKS[b]}")
        ax.legend(loc="upper right", fontsize=7)
    axs[-1].set_xlabel("time [s] (grey: GNSS outages)")
    fig.suptitle(f"{name} consistency: NEES over a Monte-Carlo of simulated car drives")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


RUNNERS = dict(ekf=run_one, batch=run_graph_one, fixed_lag=run_fixed_lag_one)
NAMES = dict(ekf="Reference EKF", batch="Batch factor graph", fixed_lag="Fixed-lag smoother (causal)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--seed0", type=int, default=1)
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--grade", default="tactical")
    ap.add_argument("--model", choices=("constant", "gm", "preset"), default="constant")
    ap.add_argument("--tau", type=float, default=3600.0, help="Gauss-Markov correlation time for --model gm [s]")
    ap.add_argument("--decor", type=float, default=30.0, help="spacing of the decorrelated epochs [s]")
    ap.add_argument("--outages", default="200:260,420:450", help="start:end,... [s from the start] ('' for none)")
    ap.add_argument("--zupt", action="store_true", help="ZUPT / ZARU at the standstills (filter defaults)")
    ap.add_argument("--check-ned", action="store_true", help="also compute the NEES from fusion.metrics.nav_errors")
    ap.add_argument("--robust", choices=("huber", "none"), default="huber",
                    help="factor graph: the GNSS factors' M-estimator (default Huber as shipped; none = Gaussian)")
    ap.add_argument("--graph", nargs="*", default=[], metavar="KEY=VALUE",
                    help="factor graph: further GraphOptions fields (values as JSON or text), e.g. "
                         "scale_model=gauss_markov scale_noise=true")
    ap.add_argument("--out", type=Path, default=None, help="folder for nees_vs_time.png")
    ap.add_argument("--estimator", choices=tuple(RUNNERS), default="ekf",
                    help="the reference EKF (forward filter), the batch factor graph (run_graph_one) or the "
                         "fixed-lag smoother's causal output (run_fixed_lag_one)")
    a = ap.parse_args(argv)
    outages = tuple(tuple(float(x) for x in w.split(":")) for w in a.outages.split(",") if w.strip())
    opts = EkfOptions() if a.zupt else no_zupt()
    t0 = time.perf_counter()
    name = NAMES[a.estimator]
    print(f"fusion {name} NEES Monte Carlo: car {a.duration:g} s, {a.grade} ({a.model}), GNSS 1 Hz, "
          f"outages {outages}, ZUPT/ZARU {'on' if a.zupt else 'off'}"
          + ("" if a.estimator == "ekf" else f", GNSS M-estimator {a.robust}"))
    gopt = {}
    for kv in a.graph:
        k, _, v = kv.partition("=")
        try:
            gopt[k] = json.loads(v)
        except ValueError:
            gopt[k] = v
    graph_kw = {} if a.estimator == "ekf" else dict(robust=None if a.robust == "none" else a.robust,
                                                    graph_options=gopt)
    s = study(a.runs, a.seed0, decor=a.decor, verbose=True, grade=a.grade, kind=a.model, duration=a.duration,
              outages=outages, **graph_kw, tau=a.tau, options=opts, check_ned=a.check_ned and a.estimator == "ekf",
              runner=RUNNERS[a.estimator])
    print(format_table(s))
    if a.check_ned and a.estimator == "ekf":
        ned = np.stack([r["nees_ned"] for r in s["runs"]], 1).mean((1, 2))
        print("NEES from fusion.metrics.nav_errors (NED, rot_n): " + "  ".join(
            f"{n} {v:.4f}" for n, v in zip(BLOCKS, ned)))
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
        png = a.out / ("nees_vs_time.png" if a.estimator == "ekf" else f"nees_vs_time_{a.estimator}.png")
        plot(s, png, outages, NAMES[a.estimator])
        print(f"plot -> {png}")
    print(f"total {time.perf_counter() - t0:.1f} s")
    return s


if __name__ == "__main__":
    main()
