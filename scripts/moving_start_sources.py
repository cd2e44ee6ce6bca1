#!/usr/bin/env python3
"""The moving alignment (:func:`fusion.alignment.moving_alignment`) of the comma2k19 segment from
a short window at every whole second of the minute, one GNSS source at a time, against the
segment's post-processed pose (the attitude reference of that log):

* ``pos``       the u-blox fixes' positions (what the set-up uses: the segment has no velocity vector),
* ``rcv``       the receiver's own velocity (speed and bearing of ``live_gnss_ublox``; the
  vertical from the pose, which the receiver's log does not carry),
* ``pose``      the pose's velocities at the fix epochs (the IMU's own limit),
* ``pose+W``    the pose's velocities plus white noise of W m/s per axis and epoch, 10 Hz,
  with ``corr_time`` = the fix interval (independent epochs: a Doppler velocity's noise),
* ``pose+Wc``   the same noise low-passed over 1 s (a receiver's filtered velocity), ``corr_time`` 1 s.

Prints, per source: yaw error RMS / max [deg], median yaw sigma [deg], RMS of error / sigma,
roll / pitch error RMS [deg], and the first start (the car accelerating from 8 to 20 m/s).

``rcv@L`` moves the receiver's velocity L s earlier (its latency behind the fixes' epochs),
``...w`` takes its epochs as independent (``corr_time`` the fix interval).

``--latency``: instead, the receiver velocity's latency from the data alone, causally: the
log set-up and an EKF + RTS on the positions of the first N s, then
:func:`fusion.gnssprep.latency_regression` of the receiver's horizontal velocity on it (the
vertical taken from the reference itself: no information either way), as the live estimator's
:func:`fusion.live.latency_fit` does, for N = 10, 15, 20, 30, 45, 60 s.

Usage::

    python scripts/moving_start_sources.py [--window 3] [--sources pos,rcv,pose,pose+0.02,...] [--seed 1]
    python scripts/moving_start_sources.py --latency
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from fusion.alignment import moving_alignment  # noqa: E402
from fusion.io.comma2k19 import read_comma2k19  # noqa: E402

SEG = "/work/shared/data/comma2k19_example1/segment"
DEG = np.pi / 180


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def sources(fl, names, rng):
    """GnssData per source name, and its ``corr_time`` [s]."""
    g, tr = fl.gnss, fl.truth
    dt = float(np.median(np.diff(g.t)))
    v_pose = np.stack([np.interp(g.t, tr.t, tr.vel_n[:, i]) for i in range(3)], -1)
    out = {}
    for name in names:
        if name == "pos":
            out[name] = (dataclasses.replace(g, vel_n=None, vel_std=None), 1.0)
        elif name.startswith("rcv"):
            # rcv[@LAG][w][:z0|:zh]: velocity LAG s late (moved LAG earlier), w: independent
            # epochs; vertical from the pose (default), 0 (:z0) or the heights differenced over 1 s (:zh)
            base, _, vert = name.partition(":")
            white = base.endswith("w")
            lag = float(base.rstrip("w")[4:] or 0.0) if "@" in base else 0.0
            sp, brg = fl.meta["gnss_speed"], fl.meta["gnss_bearing"]
            vh = np.column_stack([sp * np.cos(brg), sp * np.sin(brg)])
            vh = np.stack([np.interp(g.t, g.t - lag, vh[:, i]) for i in range(2)], -1)
            vd = v_pose[:, 2]
            if vert == "z0":
                vd = np.zeros(len(g))
            elif vert == "zh":
                vd = -(np.interp(g.t + 0.5, g.t, g.h) - np.interp(g.t - 0.5, g.t, g.h))
            v = np.column_stack([vh, vd])
            out[name] = (dataclasses.replace(g, vel_n=v, vel_std=np.full((len(g), 3), 0.1)), dt if white else 1.0)
        elif name == "pose":
            out[name] = (dataclasses.replace(g, vel_n=v_pose, vel_std=np.full((len(g), 3), 0.01)), dt)
        elif name.startswith("pose+"):
            w = name[5:]
            coloured = w.endswith("c")
            sig = float(w.rstrip("c"))
            e = rng.standard_normal(v_pose.shape) * sig
            if coloured:        # a 1-s moving average, rescaled to the same per-epoch sigma
                n = max(1, int(round(1.0 / dt)))
                k = np.ones(n) / n
                e = np.stack([np.convolve(rng.standard_normal(len(g) + n) * sig, k, "same")[n // 2:n // 2 + len(g)]
                              for _ in range(3)], -1) * np.sqrt(n)
            out[name] = (dataclasses.replace(g, vel_n=v_pose + e, vel_std=np.full((len(g), 3), sig)),
                         1.0 if coloured else dt)
    return out


def receiver_latency():
    """The receiver velocity's latency over the first N s (see the module docstring)."""
    import warnings
    from fusion import gnssprep, pipeline
    from fusion.ekf.run import rts_config
    from fusion.live import LATENCY_FIT_MARGIN, LATENCY_FIT_WINDOW
    warnings.simplefilter("ignore")
    flight, init, cfg = pipeline.load(SEG, "consumer", {})
    g = flight.gnss
    sp, brg = flight.meta["gnss_speed"], flight.meta["gnss_bearing"]
    t0 = float(g.t[0])
    print("comma2k19: latency of the receiver's velocity (speed / bearing) behind the fix epochs")
    print(f"{'span [s]':>8s} {'latency [s]':>12s} {'sigma':>7s} {'n':>4s}")
    for T in (10.0, 15.0, 20.0, 30.0, 45.0, 60.0):
        c2 = dataclasses.replace(cfg, end_time=min(t0 + T, float(cfg.end_time)))
        gw = g.select(g.t <= t0 + T)
        tr = pipeline.estimate("filter_rts", dataclasses.replace(flight, gnss=gw), init, rts_config(c2))
        n = len(gw)
        vd = np.interp(gw.t, tr.t, tr.vel_n[:, 2])
        v = np.column_stack([sp[:n] * np.cos(brg[:n]), sp[:n] * np.sin(brg[:n]), vd])
        gv = dataclasses.replace(gw, vel_n=v, vel_std=np.full((n, 3), 0.1))
        fit = gnssprep.latency_regression(gv, tr, margin=min(LATENCY_FIT_MARGIN, T / 4), window=LATENCY_FIT_WINDOW,
                                          degree=1, corr_time=0.1)
        print(f"{T:8.0f} " + ("        none" if fit is None else f"{fit.latency:12.3f} {fit.std:7.3f} {fit.n:4d}"),
              flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--latency", action="store_true", help="the receiver velocity's latency, causally")
    ap.add_argument("--window", type=float, default=3.0)
    ap.add_argument("--sources", default="pos,rcv,pose,pose+0.02,pose+0.05,pose+0.1,pose+0.1c")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--after", type=float, default=30.0, help="seconds of data a start needs after it")
    a = ap.parse_args(argv)
    if a.latency:
        return receiver_latency()
    fl = read_comma2k19(SEG)
    rng = np.random.default_rng(a.seed)
    tr = fl.truth
    t_first = float(max(fl.gnss.t[0], fl.imu.t[0]))
    starts = np.arange(np.ceil(t_first), float(min(fl.gnss.t[-1], fl.imu.t[-1])) - a.after + 1e-9, 1.0)
    ref = np.stack([np.interp(starts, tr.t, np.unwrap(tr.euler[:, i])) for i in range(3)], -1)
    print(f"comma2k19, {len(starts)} starts, window {a.window:g} s")
    print(f"{'source':10s} {'yaw rms':>8s} {'max':>7s} {'med sig':>8s} {'err/sig':>8s} {'roll':>6s} {'pitch':>6s}"
          f"  first start: roll / pitch / yaw err (yaw sigma) [deg]")
    for name, (g, corr) in sources(fl, a.sources.split(","), rng).items():
        err, sig = [], []
        for t0 in starts:
            ma = moving_alignment(fl.imu, g, t0, t0 + a.window, corr_time=corr)
            if ma is None:
                err.append(np.full(3, np.nan))
                sig.append(np.full(3, np.nan))
                continue
            err.append(_wrap(ma.euler - ref[len(err)]))
            sig.append(ma.att_std)
        err, sig = np.array(err) / DEG, np.array(sig) / DEG
        ok = np.isfinite(err[:, 2])
        e, s = err[ok], sig[ok]
        print(f"{name:10s} {np.sqrt(np.mean(e[:, 2] ** 2)):8.2f} {np.max(np.abs(e[:, 2])):7.1f} "
              f"{np.median(s[:, 2]):8.2f} {np.sqrt(np.mean((e[:, 2] / s[:, 2]) ** 2)):8.2f} "
              f"{np.sqrt(np.mean(e[:, 0] ** 2)):6.2f} {np.sqrt(np.mean(e[:, 1] ** 2)):6.2f}  "
              f"{err[0, 0]:.2f} / {err[0, 1]:.2f} / {err[0, 2]:.2f} ({sig[0, 2]:.1f})", flush=True)


if __name__ == "__main__":
    main()
