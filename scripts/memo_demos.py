#!/usr/bin/env python3
"""The memo's demonstrations (Basic Inertial Navigation, NAWCWPNS TM 8128) as figures, each
with the number it demonstrates printed.

* ``schuler.png`` -- Schuler oscillation: a 1e-4 rad roll error, perfect sensors, spherical
  Earth, vertical held; position error over ~3 periods; measured period vs 2 pi sqrt(R/g)
  = 84.4 min, amplitude vs 2 R tilt (appendix D).
* ``gyrocompass.png`` -- gyrocompass convergence against latitude: reference EKF static
  alignment (ZUPT only, 1200 s, tactical IMU with 1 deg/h gyro bias) at 0..80 deg; final
  heading sigma and error against the bound sigma_b / (Omega cos lat).
* ``vertical.png`` -- vertical-channel divergence and its baro fix: free vertical, a +1 m
  height error grows as cosh(t / tau), tau = sqrt(R / 2g) ~ 570 s; the EKF with 1 Hz
  height updates (0.5 m) stays bounded.
* ``tilt_bias.png`` -- tilt / accelerometer-bias separation by a 180 deg turn (memo fig. 4):
  static, f_x = b_x + g dtheta cannot be split (bias sigma stays at its prior, pitch error
  = b_x / g); after the turn both are observable.

The set-ups are the physics tests' (tests/test_strapdown.py, tests/test_ekf.py: closed-form
IMUs ``rest_imu`` and ``turning_imu``, ``corrupt``, ``noise``, ``init_state``, ``att_error``),
imported from there.

Usage::

    python scripts/memo_demos.py [--out out/memo_demos] [--only schuler gyrocompass vertical tilt_bias]
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import matplotlib  # noqa: E402
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import test_ekf as TE  # noqa: E402  (closed-form turning IMU, noise / initial-state helpers)
import test_strapdown as TS  # noqa: E402  (closed-form rest IMU, zero crossings)
from fusion import earth  # noqa: E402
from fusion import strapdown as sd  # noqa: E402

DEG, DPH, MG = TE.DEG, TE.DPH, TE.MG


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"  -> {path}")


# --- 1. Schuler oscillation ---------------------------------------------------------------
def demo_schuler(out):
    lat, lon, tilt, dt = TS.LAT, TS.LON, 1e-4, 1.0
    true = sd.StrapdownState.from_nav(0.0, lat, lon, 0.0, np.zeros(3), np.zeros(3), earth_model="spherical")
    T_s = true.mech.schuler_period
    R = true.mech.radius
    n = int(3.2 * T_s / dt)
    imu = TS.rest_imu(true, n, dt)
    nav = sd.StrapdownState.from_nav(0.0, lat, lon, 0.0, np.zeros(3), [tilt, 0.0, 0.0], earth_model="spherical",
                                     vertical="hold")
    tr = sd.navigate(imu, nav)
    east = (tr.lon - lon) * R * math.cos(lat)
    north = (tr.lat - lat) * R
    zc = TS.zero_crossings(tr.t, tr.vel_n[:, 1])
    period = 2.0 * float(np.mean(np.diff(zc)))
    amp = float(np.abs(east).max())
    # flat Earth, same tilt: 0.5 g tilt t^2, no Schuler feedback (for comparison)
    flat = 0.5 * true.mech.g * math.sin(tilt) * tr.t ** 2
    print(f"Schuler: 1e-4 rad roll error, spherical Earth, vertical held, {n} s: measured period "
          f"{period / 60:.2f} min (2 pi sqrt(R/g) = {T_s / 60:.2f} min; memo 84.4 min), east amplitude "
          f"{amp:.1f} m (2 R tilt = {2 * R * tilt:.1f} m), north {np.abs(north).max():.2e} m; flat Earth "
          f"after the same {tr.t[-1] / 60:.0f} min: {flat[-1] / 1e3:.0f} km")
    fig, ax = plt.subplots(figsize=(8, 4.5))
    tm = tr.t / 60.0
    ax.plot(tm, east, label="east position error (spherical Earth)")
    ax.plot(tm, north, label="north position error")
    ax.plot(tm, -R * tilt * (1 - np.cos(2 * np.pi * tr.t / T_s)), "k:", lw=1,
            label=r"$-R\,\delta\theta\,(1-\cos\omega_s t)$")
    k = flat < 1.3 * amp
    ax.plot(tm[k], -flat[k], color="C3", ls="--", label=r"flat Earth: $-\frac{1}{2} g\,\delta\theta\,t^2$")
    for j in range(1, 4):
        ax.axvline(j * T_s / 60, color="0.7", lw=0.8)
    ax.set_xlabel("time [min]")
    ax.set_ylabel("position error [m]")
    ax.set_title(f"Schuler oscillation, tilt 1e-4 rad: period {period / 60:.2f} min (theory {T_s / 60:.2f}), "
                 f"amplitude {amp:.0f} m", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    _save(fig, out / "schuler.png")
    return dict(period_min=period / 60, theory_min=T_s / 60, amplitude=amp)


# --- 2. gyrocompass convergence against latitude ------------------------------------------
def gyrocompass_run(lat_deg, T=1200.0, gb=1.0 * DPH):
    """tests/test_ekf.py::test_gyrocompass_heading_sigma at one latitude: (sigma, error) [rad]."""
    from fusion.alignment import static_alignment
    from fusion.ekf import EkfOptions, run_ekf
    lat, lon, h = lat_deg * DEG, -20 * DEG, 50.0
    eul0 = np.array([0.5 * DEG, -1.0 * DEG, 40 * DEG])
    exact, yaw = TE.turning_imu(lat, lon, h, eul0, T, rate=50.0)
    rng = np.random.default_rng(int(lat_deg) + 3)
    bg_true = rng.standard_normal(3) * gb
    imu = TE.corrupt(exact, bg=bg_true, ba=rng.standard_normal(3) * 0.3 * MG, arw=0.07 * DEG / 60,
                     vrw=0.05 / 60, seed=int(lat_deg))
    nz = TE.noise(0.07 * DEG / 60, 0.05 / 60, gb, 0.3 * MG)
    coarse = static_alignment(imu, 0.0, 60.0)
    init = TE.init_state(lat, lon, h, coarse, np.array([1.0, 1.0, 40.0]) * DEG, gb, 0.3 * MG)
    r = run_ekf(imu, init, nz, options=EkfOptions(zaru=False, zupt_dvmax=1.0, cov_every=5),
                static=np.ones(len(imu), bool))
    err = TE.att_error(r, yaw, eul0)[:, 2]
    # the heading error the east gyro bias alone explains: Omega cos(lat) dpsi = -b_E
    b_n = TE.euler_to_dcm(*eul0) @ bg_true
    return dict(sigma=float(r.cov_std[-1, 8]), error=float(err[-1]), cov_t=r.cov_t, sig_t=r.cov_std[:, 8],
                coarse_err=float(TE.wrap_angle(coarse[2] - eul0[2])),
                explained=float(-b_n[1] / (earth.OMEGA_E * math.cos(lat))))


def demo_gyrocompass(out, lats=(0, 10, 20, 30, 40, 50, 60, 70, 80)):
    gb = 1.0 * DPH
    runs = {}
    for L in lats:
        runs[L] = gyrocompass_run(float(L), gb=gb)
    bound = {L: gb / (earth.OMEGA_E * math.cos(L * DEG)) for L in lats}
    print("Gyrocompass (EKF static alignment, 1200 s, gyro bias sigma 1 deg/h, ARW 0.07 deg/sqrt(h)): "
          "final heading sigma vs sigma_b / (Omega cos lat) [deg]")
    for L in lats:
        r = runs[L]
        print(f"  lat {L:2d} deg: sigma {r['sigma'] / DEG:7.3f}, bound {bound[L] / DEG:7.3f}, ratio "
              f"{r['sigma'] / bound[L]:.2f}; error {r['error'] / DEG:+7.3f} ({abs(r['error']) / r['sigma']:.1f} sigma; "
              f"-b_E / (Omega cos lat) = {r['explained'] / DEG:+7.3f}; coarse start {r['coarse_err'] / DEG:+7.2f})")
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.5))
    lf = np.linspace(0, 82, 200)
    a1.plot(lf, gb / (earth.OMEGA_E * np.cos(lf * DEG)) / DEG, "k-", lw=1.2,
            label=r"bound $\sigma_b/(\Omega\cos\varphi)$")
    a1.plot(lats, [runs[L]["sigma"] / DEG for L in lats], "o", color="C0", label="EKF heading sigma after 1200 s")
    a1.plot(lats, [abs(runs[L]["error"]) / DEG for L in lats], "x", color="C3", label="|heading error| after 1200 s")
    a1.plot(lats, [abs(runs[L]["explained"]) / DEG for L in lats], "+", color="C2", ms=9,
            label=r"$|b_E|/(\Omega\cos\varphi)$ of the drawn bias")
    a1.set_yscale("log")
    a1.set_xlabel("latitude [deg]")
    a1.set_ylabel("heading [deg]")
    a1.set_title("gyrocompass limit against latitude (1 deg/h gyro bias)", fontsize=10)
    a1.grid(True, which="both", alpha=0.3)
    a1.legend(fontsize=8)
    for i, L in enumerate(lats[::2]):
        r = runs[L]
        c = plt.cm.viridis(i / max(1, len(lats[::2]) - 1))
        a2.plot(r["cov_t"] / 60, r["sig_t"] / DEG, color=c, label=f"lat {L} deg")
        a2.axhline(bound[L] / DEG, color=c, ls=":", lw=1)
    a2.set_yscale("log")
    a2.set_xlabel("time [min]")
    a2.set_ylabel("heading sigma [deg]")
    a2.set_title("convergence of the heading sigma (dotted: bound)", fontsize=10)
    a2.grid(True, which="both", alpha=0.3)
    a2.legend(fontsize=8)
    _save(fig, out / "gyrocompass.png")
    return {L: runs[L]["sigma"] / bound[L] for L in lats}


# --- 3. vertical channel ----------------------------------------------------------------
def demo_vertical(out, T=2000.0):
    from scipy.optimize import curve_fit
    from fusion.ekf import EkfOptions, Measurements, run_ekf
    lat, lon, h = TS.LAT, TS.LON, TS.H
    dt = 0.05
    true = sd.StrapdownState.from_nav(0.0, lat, lon, h, np.zeros(3), np.zeros(3))
    nav = sd.StrapdownState.from_nav(0.0, lat, lon, h + 1.0, np.zeros(3), np.zeros(3))
    tr = sd.navigate(TS.rest_imu(true, int(T / dt), dt), nav)
    dh = tr.h - h
    tau = earth.vertical_time_constant()
    (a, tau_fit), _ = curve_fit(lambda t, a, tau: a * np.cosh(t / tau), tr.t, dh, p0=(1.0, 500.0))
    # EKF with height updates (baro-like, 0.5 m, 1 Hz), same +1 m initial error, tactical-like noise
    exact, _ = TE.turning_imu(lat, lon, h, np.zeros(3), T, rate=50.0)
    imu = TE.corrupt(exact, arw=0.07 * DEG / 60, vrw=0.05 / 60, seed=9)
    nz = TE.noise(0.07 * DEG / 60, 0.05 / 60, 1 * DPH, 1 * MG)
    init = TE.init_state(lat, lon, h + 1.0, np.zeros(3), np.array([0.1, 0.1, 1.0]) * DEG, 1 * DPH, 1 * MG,
                         pos_std=1.0)
    opt = EkfOptions(zupt=False, zaru=False)
    free = run_ekf(exact, init, nz, options=opt)          # no aiding, exact IMU: the EKF's own divergence
    rng = np.random.default_rng(4)
    th = np.arange(1.0, T)
    aided = run_ekf(imu, init, nz, Measurements.build(heights=(th, h + 0.5 * rng.standard_normal(len(th)), 0.5)),
                    options=opt)
    h_free, h_aid = free.nav()[2] - h, aided.nav()[2] - h
    late = aided.t > 100.0
    print(f"Vertical channel: free, +1 m at t=0 -> {dh[-1]:.1f} m after {T:.0f} s (cosh(T/tau) = "
          f"{np.cosh(T / tau):.1f}); fitted tau {tau_fit:.0f} s, a {a:.3f} m vs sqrt(R/2g) = {tau:.0f} s; "
          f"EKF unaided (exact IMU) {h_free[-1]:.1f} m; EKF with 1 Hz height updates (0.5 m): max |dh| after 100 s "
          f"{np.abs(h_aid[late]).max():.2f} m, final {h_aid[-1]:+.2f} m")
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, log in ((a1, False), (a2, True)):
        ax.plot(tr.t, dh, label="strapdown, free vertical (exact IMU)")
        ax.plot(tr.t, np.cosh(tr.t / tau), "k:", label=rf"$\cosh(t/\tau)$, $\tau=\sqrt{{R/2g}}$ = {tau:.0f} s")
        ax.plot(free.t, h_free, color="C1", alpha=0.8, lw=1, label="EKF, no aiding (exact IMU)")
        ax.plot(aided.t, np.abs(h_aid) if log else h_aid, color="C2", lw=1,
                label="EKF + height updates" + (" (|dh|)" if log else ""))
        ax.set_xlabel("time [s]")
        ax.set_ylabel("height error [m]")
        ax.grid(True, which="both", alpha=0.3)
        if log:
            ax.set_yscale("log")
            ax.set_ylim(1e-2, None)
    a1.set_title(f"vertical channel: +1 m -> {dh[-1]:.1f} m in {T:.0f} s; baro-aided stays < "
                 f"{np.abs(h_aid[late]).max():.1f} m", fontsize=10)
    a2.set_title("same, log scale", fontsize=10)
    a1.legend(fontsize=8)
    _save(fig, out / "vertical.png")
    return dict(tau_fit=tau_fit, tau=tau, final=dh[-1], aided_max=float(np.abs(h_aid[late]).max()))


# --- 4. tilt / accelerometer-bias separation by a 180 deg turn ---------------------------------
def demo_tilt_bias(out):
    """tests/test_ekf.py::test_tilt_and_accel_bias_correlated_static_separated_by_180_turn."""
    from fusion.ekf import EkfOptions, run_ekf
    lat, lon, h = 45 * DEG, 7 * DEG, 200.0
    eul0 = np.array([0.0, 0.0, 10 * DEG])
    T1, Tturn, T2 = 200.0, 20.0, 200.0
    ab_std = 1 * MG
    ba_true = np.array([1.0, -0.7, 0.5]) * MG
    exact, yaw = TE.turning_imu(lat, lon, h, eul0, T1 + Tturn + T2, turns=[(T1, Tturn, np.pi)])
    imu = TE.corrupt(exact, bg=np.array([0.02, -0.03, 0.01]) * DPH, ba=ba_true, arw=0.01 * DEG / 60,
                     vrw=0.01 / 60, seed=1)
    nz = TE.noise(0.01 * DEG / 60, 0.01 / 60, 0.05 * DPH, ab_std)
    init = TE.init_state(lat, lon, h, eul0 + np.array([0.3, -0.4, 0.5]) * DEG, np.array([1.0, 1.0, 2.0]) * DEG,
                         0.05 * DPH, ab_std)
    static = np.ones(len(imu), bool)
    static[(imu.t > T1 - 1) & (imu.t < T1 + Tturn + 2)] = False
    r = run_ekf(imu, init, nz, options=EkfOptions(zaru=False, zupt_dvmax=1.0, cov_every=5), static=static)
    err = TE.att_error(r, yaw, eul0)
    i1 = np.searchsorted(r.cov_t, T1 - 1.5)
    k1 = np.searchsorted(r.t, T1 - 1.5)
    g = 9.806
    sig0, sig1 = r.cov_std[i1, 12], r.cov_std[-1, 12]
    be0, be1 = r.cov_x[i1, 3] - ba_true[0], r.cov_x[-1, 3] - ba_true[0]
    print(f"Tilt/bias (x accel bias 1.0 mg, prior sigma 1 mg): before the 180 deg turn bias sigma {sig0 / MG:.3f} mg "
          f"({sig0 / ab_std:.0%} of prior), bias error {be0 / MG:+.3f} mg, pitch error {err[k1, 1] * 1e3:+.4f} mrad "
          f"(b_x/g = {ba_true[0] / g * 1e3:.4f} mrad); after: sigma {sig1 / MG:.4f} mg ({sig1 / ab_std:.1%}), "
          f"bias error {be1 / MG:+.4f} mg, pitch error {err[-1, 1] * 1e3:+.4f} mrad")
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    a1.plot(r.cov_t, r.cov_x[:, 3] / MG, label="x accel bias estimate")
    a1.fill_between(r.cov_t, (r.cov_x[:, 3] - r.cov_std[:, 12]) / MG, (r.cov_x[:, 3] + r.cov_std[:, 12]) / MG,
                    alpha=0.25, label=r"$\pm 1\sigma$")
    a1.axhline(ba_true[0] / MG, color="k", ls=":", label="true 1.0 mg")
    a1.set_ylabel("accel bias x [mg]")
    a1.legend(fontsize=8, loc="lower right")
    a1.set_title(f"tilt / bias separation: bias sigma {sig0 / MG:.2f} mg static -> {sig1 / MG:.3f} mg after "
                 f"the 180 deg turn", fontsize=10)
    a2.plot(r.t, err[:, 1] * 1e3, label="pitch error")
    a2.axhline(ba_true[0] / g * 1e3, color="k", ls=":", label=r"$b_x/g$ (leveling absorbs the bias)")
    a2.set_ylim(-1.5, 1.5)
    a2.set_ylabel("pitch error [mrad]")
    a2.set_xlabel("time [s]")
    a2.legend(fontsize=8, loc="lower right")
    for ax in (a1, a2):
        ax.axvspan(T1, T1 + Tturn, color="C1", alpha=0.2)
        ax.grid(alpha=0.3)
    _save(fig, out / "tilt_bias.png")
    return dict(sig_before=sig0 / ab_std, sig_after=sig1 / ab_std)


DEMOS = dict(schuler=demo_schuler, gyrocompass=demo_gyrocompass, vertical=demo_vertical, tilt_bias=demo_tilt_bias)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "out" / "memo_demos"))
    ap.add_argument("--only", nargs="+", choices=list(DEMOS), default=list(DEMOS))
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for name in a.only:
        t = time.perf_counter()
        DEMOS[name](out)
        print(f"  [{name}: {time.perf_counter() - t:.1f} s]", flush=True)


if __name__ == "__main__":
    main()
