"""Numbers on the real logs of ../shared/data (skipped when absent): the EKF + RTS smoother
set up from each log alone (:func:`fusion.logsetup.setup_from_log`, one grade for all:
``consumer``, these are PX4 / ArduPilot boards with MPU6000-class MEMS; no per-log tuning
against the references), compared with the onboard estimates.

Figures at the time of writing (consumer grade for all; the log's own GNSS / baro delays
from its timing.txt; baro heights in the EKF), degrees RMS / metres RMS vs the onboard
estimate:

=========================== =================== =================== =========================
log                         EKF + RTS r/p/y     graph batch r/p/y   horizontal vs onboard
=========================== =================== =================== =========================
PX4 fixed wing (150 s)      3.2 / 2.0 / 12.9    3.2 / 2.0 / 11.8    EKF 5.0, graph 4.6 (2.4 / 2.1
                                                                    with the onboard re-stamped
                                                                    by the 0.21 s GNSS delay)
F450 (170 s, glitch)        (reference ATT not roll/pitch/yaw)      EKF 4.1 outside 118-140 s
TestLog2 after the static   2.7 / 2.6 / 4.7     2.7 / 2.7 / 4.7     (attitude-only reference)
quad106 (multirotor, 670 s) 0.7 / 0.8 / 3.1                         (attitude-only reference)
=========================== =================== =================== =========================

TestLog2 at the end of its 170 s standstill: roll -0.25, pitch -0.05 deg vs ATT (GNSS
latency 0.20 s estimated from the log itself, :func:`fusion.logsetup.estimate_gnss_latency`). F450 glitch:
EKF gating rejects GNSS (110 position / 205 velocity epochs over the log), the graph's Huber
loss down-weights all 15 GNSS epochs of 123-126 s; neither track jumps.
PX4 distance to the GNSS fixes (time of validity), RMS: graph 1.1 m, EKF + RTS 1.5 m; the
onboard GPOS is 4.6 m from them (1.8 m at their receipt time). The graph counts the grade's
scale-factor sigmas as IMU noise (``scale_noise``, the set-up's graph default; without it
5.6 m RMS, 11 m in turns). PX4 yaw against the magnetometer heading: ours 4 deg RMS, ATT 9 deg.
Thresholds are those figures with a margin; where they miss the brief's targets (roll /
pitch 2 deg, yaw 5 deg, horizontal 3 m) the test says so.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "inertialnav"
DEG = np.pi / 180.0


def _need(name):
    p = DATA / name
    if not p.exists():
        pytest.skip(f"real log {name} not available")
    return p


def _run(name, **kw):
    from fusion.logsetup import run_ekf_on_log, setup_from_log
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        flight, cfg = setup_from_log(_need(name), grade="consumer", **kw)
    res, traj = run_ekf_on_log(flight, cfg, smooth=True)
    return flight, cfg, res, traj


def _rms(x):
    return float(np.sqrt(np.mean(np.asarray(x) ** 2)))


@pytest.fixture(scope="module")
def px4():
    return _run("InputFilesPX4_flow.zip")


@pytest.fixture(scope="module")
def f450():
    return _run("f450_glitch_log.zip")


@pytest.fixture(scope="module")
def testlog2():
    return _run("TestLog2.mat")


# --- PX4 fixed wing ---------------------------------------------------------------------
def test_px4_attitude_and_position(px4):
    from fusion.metrics import nav_errors
    flight, cfg, res, traj = px4
    e = nav_errors(traj, flight.truth)
    roll, pitch, yaw = (_rms(e["att"][:, i]) / DEG for i in range(3))
    hor = _rms(e["horizontal"])
    print(f"PX4: RMS roll {roll:.2f} pitch {pitch:.2f} yaw {yaw:.2f} deg, horizontal {hor:.2f} m vs onboard; "
          f"accepted {res.accepted}, rejected {res.rejected}")
    # targets 2 / 2 / 5 deg and 3 m are missed: ~3.2 / 2.0 / 12.9 deg, 5.0 m. The yaw error
    # has zero mean (no declination offset) and 12 deg spread; the gyro-integrated rotation over
    # 1 s differs from the onboard ATT's by 2.3 deg median in flight, so part of it is the
    # onboard estimate's own noise / lag.
    assert roll < 4.5 and pitch < 3.0 and yaw < 16.0
    assert hor < 6.5
    # horizontal: the onboard GPOS follows the GNSS fixes at their receipt time; we use them at
    # their time of validity (the log's timing.txt: position delay 0.21 s, ~4 m at 20 m/s).
    # Re-stamped by that delay the onboard track is within the 3 m target of ours.
    import dataclasses
    d = flight.meta["setup"]["gnss_delay"]["pos"]
    e2 = nav_errors(traj, dataclasses.replace(flight.truth, t=flight.truth.t - d))
    hor2 = _rms(e2["horizontal"])
    print(f"PX4: horizontal {hor2:.2f} m vs the onboard re-stamped by the GNSS delay {d} s")
    assert hor2 < 3.0


# --- F450 with the GPS glitch ---------------------------------------------------------------
GLITCH = (123.0, 126.0)        # GNSS ground speed up to 50 m/s in this window


def test_f450_glitch_rejected(f450):
    from fusion import earth
    flight, cfg, res, traj = f450
    g = flight.gnss
    sp = np.hypot(g.vel_n[:, 0], g.vel_n[:, 1])
    bad = (g.t > GLITCH[0]) & (g.t < GLITCH[1]) & (sp > 15.0)
    assert bad.sum() >= 5                          # the glitch is in the data
    n_rej = res.rejected["gnss_pos"] + res.rejected["gnss_vel"]
    print(f"F450: {bad.sum()} glitch epochs; rejected gnss_pos {res.rejected['gnss_pos']}, "
          f"gnss_vel {res.rejected['gnss_vel']} of {res.accepted['gnss_pos']} / {res.accepted['gnss_vel']} accepted")
    assert n_rej > 0
    # the smoothed speed never follows the glitch and the track has no jump
    k = (traj.t > GLITCH[0] - 1) & (traj.t < GLITCH[1] + 3)
    v = np.hypot(traj.vel_n[k, 0], traj.vel_n[k, 1])
    assert v.max() < 15.0
    p = earth.geodetic_to_ecef(traj.lat[k], traj.lon[k], traj.h[k])
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert step.max() < 5.0
    # no jump against the GNSS-free motion: displacement over the window ~ integrated speed
    assert np.linalg.norm(p[-1] - p[0]) < np.sum(step) + 1e-6


def test_f450_horizontal_vs_onboard(f450):
    from fusion.metrics import nav_errors
    flight, cfg, res, traj = f450
    e = nav_errors(traj, flight.truth)
    # the onboard estimate itself followed the glitch (its speed reads 25 m/s at 125 s,
    # 44 m off ours a second later): compare outside 118 .. 140 s
    out = (e["t"] < 118.0) | (e["t"] > 140.0)
    hor = _rms(e["horizontal"][out])
    print(f"F450: horizontal {hor:.2f} m RMS vs onboard outside the glitch, {_rms(e['horizontal']):.2f} m overall")
    assert hor < 5.0


def test_f450_level_at_rest(f450):
    """The onboard ATT.txt of this log reads roll 56 deg at rest while the accelerometers read
    level within 1 deg, and its yaw stays near 0 while the gyros turn through 180 deg: its
    attitude columns are not roll / pitch / yaw, so attitude is checked against leveling."""
    from fusion.alignment import coarse_level, mean_rates
    flight, cfg, res, traj = f450
    a, b = flight.meta["setup"]["static_start"]
    r, p = coarse_level(mean_rates(flight.imu, a, b)[0])
    k = (traj.t > a) & (traj.t < b)
    assert np.all(np.abs(traj.euler[k, 0] - r) < 2 * DEG)
    assert np.all(np.abs(traj.euler[k, 1] - p) < 2 * DEG)
    assert abs(np.degrees(flight.truth.euler[0, 0])) > 45      # the reference's oddity, documented


# --- TestLog2: 170 s static, then loops and rolls ------------------------------------------
def test_testlog2_static_then_flight(testlog2):
    from fusion.metrics import interpolate_trajectory, nav_errors
    flight, cfg, res, traj = testlog2
    st = flight.meta["setup"]
    assert "static_start" in st
    zs = flight.zupt[np.argmax(flight.zupt[:, 1] - flight.zupt[:, 0])]
    assert zs[1] - zs[0] > 150.0                       # the long standstill was found
    assert res.accepted["zupt"] > 0 and res.accepted["zaru"] > 0
    # leveled at the end of the static stretch
    te = zs[1] - 1.0
    ref = flight.truth
    R_ref = interpolate_trajectory(ref, [te])["R_nb"][0]
    j = np.searchsorted(traj.t, te)
    from fusion.attitude import dcm_to_euler
    rr, pr, _ = dcm_to_euler(R_ref)
    droll, dpitch = np.degrees(traj.euler[j, 0] - rr), np.degrees(traj.euler[j, 1] - pr)
    # flight after the static part
    e = nav_errors(traj, ref)
    after = e["t"] > zs[1]
    roll, pitch, yaw = (_rms(e["att"][after, i]) / DEG for i in range(3))
    print(f"TestLog2: end of static ({zs[1] - zs[0]:.0f} s): roll {droll:+.2f} pitch {dpitch:+.2f} deg vs ATT; "
          f"flight RMS roll {roll:.2f} pitch {pitch:.2f} yaw {yaw:.2f} deg; zupt {res.accepted['zupt']}")
    assert abs(droll) < 2.0 and abs(dpitch) < 2.0
    assert roll < 4.0 and pitch < 4.0 and yaw < 8.5


def test_run_log_writes_nav(tmp_path):
    """run_log end to end on the shortest log (filter + RTS), the .nav in the log's own clock."""
    from fusion.io.i2nav import read_nav
    from fusion.logsetup import run_log
    p = _need("f450_glitch_log.zip")
    out = tmp_path / "f450.nav"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        traj = run_log(p, "filter", out, smooth=True, quiet=True)
    back = read_nav(out)
    assert back.week == 0 and len(back.t) == len(traj.t)
    assert abs(back.t[0] - traj.t[0]) < 1e-6 and back.t[-1] < 200.0
    assert any("IMU rate" in w for w in traj.meta["warnings"])


# --- the graph batch smoother on the same set-up ---------------------------------------------
def _graph(name):
    from fusion.graph.smoother import GraphOptions, smooth
    from fusion.logsetup import setup_from_log
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        flight, cfg = setup_from_log(_need(name), grade="consumer")
    # the set-up's graph options (as run_log uses them): scale sigmas counted as noise
    gopt = GraphOptions(**cfg.extra["sections"].get("graph", {}))
    return flight, cfg, smooth(flight, cfg, gopt, estimator="batch")


def test_graph_batch_testlog2():
    from fusion.metrics import nav_errors
    flight, cfg, traj = _graph("TestLog2.mat")
    zs = flight.zupt[np.argmax(flight.zupt[:, 1] - flight.zupt[:, 0])]
    e = nav_errors(traj, flight.truth)
    after = e["t"] > zs[1]
    roll, pitch, yaw = (_rms(e["att"][after, i]) / DEG for i in range(3))
    print(f"TestLog2 graph batch: flight RMS roll {roll:.2f} pitch {pitch:.2f} yaw {yaw:.2f} deg")
    assert roll < 4.0 and pitch < 4.0 and yaw < 8.5


def _gnss_offsets(traj, g):
    """Horizontal distances [m] of the track (interpolated) from the GNSS fixes in its span."""
    from fusion import earth
    k = (g.t > traj.t[0]) & (g.t < traj.t[-1])
    lat, lon = np.interp(g.t[k], traj.t, traj.lat), np.interp(g.t[k], traj.t, traj.lon)
    d = earth.geodetic_to_ecef(lat, lon, g.h[k]) - earth.geodetic_to_ecef(g.lat[k], g.lon[k], g.h[k])
    d = d @ earth.rot_ne(g.lat[0], g.lon[0]).T
    return np.hypot(d[:, 0], d[:, 1])


@pytest.fixture(scope="module")
def px4_graph():
    return _graph("InputFilesPX4_flow.zip")


def test_graph_batch_px4(px4_graph):
    """The graph follows the GNSS fixes (time of validity) within their noise; before the
    scale sigmas were counted as noise it left them by up to 11 m in turns (5.6 m RMS)."""
    import dataclasses
    from fusion.metrics import nav_errors
    flight, cfg, traj = px4_graph
    e = nav_errors(traj, flight.truth)
    roll, pitch, yaw = (_rms(e["att"][:, i]) / DEG for i in range(3))
    d = _gnss_offsets(traj, flight.gnss)
    dp = flight.meta["setup"]["gnss_delay"]["pos"]
    hor2 = _rms(nav_errors(traj, dataclasses.replace(flight.truth, t=flight.truth.t - dp))["horizontal"])
    print(f"PX4 graph batch: RMS roll {roll:.2f} pitch {pitch:.2f} yaw {yaw:.2f} deg, "
          f"horizontal {_rms(e['horizontal']):.2f} m vs onboard ({hor2:.2f} m re-stamped by {dp} s); "
          f"to the GNSS fixes RMS {_rms(d):.2f} m, max {d.max():.1f} m")
    assert _rms(d) < 1.5 and d.max() < 6.0
    # roll / yaw miss the 2 / 5 deg targets against ATT: ATT itself turns 4-7 % less than the
    # magnetometer and the wind triangle say (test_px4_yaw_vs_magnetometer)
    assert roll < 4.0 and pitch < 2.6 and yaw < 14.0
    # 3 m target vs the onboard estimate missed (4.6 m): the onboard GPOS follows the fixes at
    # their receipt time; re-stamped by the stated GNSS delay it is within 2.1 m of ours
    assert _rms(e["horizontal"]) < 5.5
    assert hor2 < 2.6


def test_px4_yaw_vs_magnetometer(px4_graph):
    """An independent heading: the log's magnetometer (offset-corrected, levelled with the
    estimate's roll / pitch). Our yaw follows it (slope 1.01, 4 deg RMS after removing the
    median offset: declination and residual hard iron); the onboard ATT yaw turns only 0.93-0.94
    times as far (9 deg RMS), which is most of its 12 deg RMS difference from ours."""
    from fusion.attitude import euler_to_dcm
    flight, cfg, traj = px4_graph
    m = flight.meta["aux"]["mag"]
    tm, mb = np.asarray(m["t"]), np.asarray(m["value"])
    k = (tm > 45.0) & (tm < traj.t[-1])                 # in flight
    tm, mb = tm[k], mb[k]
    out = {}
    for name, tr in (("ours", traj), ("ATT", flight.truth)):
        e = np.stack([np.interp(tm, tr.t, np.unwrap(tr.euler[:, i])) for i in range(3)], -1)
        mh = np.einsum("nij,nj->ni", euler_to_dcm(e[:, 0], e[:, 1], np.zeros(len(tm))), mb)
        hm = np.unwrap(np.arctan2(-mh[:, 1], mh[:, 0]))
        d = e[:, 2] - hm
        d -= np.median(d)
        slope = np.polyfit(hm, e[:, 2], 1)[0]
        out[name] = (_rms(d) / DEG, slope)
    print("PX4 yaw vs magnetometer heading: " + ", ".join(f"{n} RMS {r:.1f} deg slope {s:.3f}"
                                                          for n, (r, s) in out.items()))
    assert out["ours"][0] < 6.0 and abs(out["ours"][1] - 1.0) < 0.03
    assert out["ATT"][0] > out["ours"][0] + 2.0 and out["ATT"][1] < 0.96


def test_graph_batch_f450_glitch_downweighted():
    """The Huber loss on the GNSS factors down-weights the glitch: its velocity residuals
    against the smoothed solution are far beyond the Huber threshold, and the track has no jump."""
    from fusion import earth
    from fusion.graph.smoother import GraphOptions
    flight, cfg, traj = _graph("f450_glitch_log.zip")
    g = flight.gnss
    k = (g.t > traj.t[0]) & (g.t < traj.t[-1])
    v = np.stack([np.interp(g.t[k], traj.t, traj.vel_n[:, i]) for i in range(3)], -1)
    z = np.abs(g.vel_n[k] - v) / g.vel_std[k]
    down = np.any(z > GraphOptions().robust_k, axis=1)
    glitch = (g.t[k] > GLITCH[0]) & (g.t[k] < GLITCH[1])
    print(f"F450 graph batch: {int(down.sum())} GNSS epochs down-weighted (|residual| > Huber k), "
          f"{int((down & glitch).sum())} of {int(glitch.sum())} in the glitch window")
    assert (down & glitch).sum() > 0
    w = (traj.t > GLITCH[0] - 1) & (traj.t < GLITCH[1] + 3)
    p = earth.geodetic_to_ecef(traj.lat[w], traj.lon[w], traj.h[w])
    assert np.linalg.norm(np.diff(p, axis=0), axis=1).max() < 5.0
    assert np.hypot(traj.vel_n[w, 0], traj.vel_n[w, 1]).max() < 15.0


def test_run_log_navigate_and_online(tmp_path):
    """The other two estimators through run_log on a 20 s slice (fixed lag 5 s, causal output)."""
    from fusion.io.i2nav import read_nav
    from fusion.logsetup import run_log
    p = _need("f450_glitch_log.zip")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        nav = run_log(p, "navigate", tmp_path / "n.nav", overrides={"end_time": 21.0}, quiet=True)
        onl = run_log(p, "online", tmp_path / "o.nav", overrides={"end_time": 21.0}, lag=5.0, quiet=True)
    for tr, f in ((nav, "n.nav"), (onl, "o.nav")):
        back = read_nav(tmp_path / f)
        assert len(back.t) == len(tr.t) and back.t[-1] <= 21.0 + 1e-6
        assert np.all(np.isfinite(back.lat))
    # 20 s at rest then a hop: free inertial with the static gyro bias stays within tens of metres,
    # the online graph within a few metres of the GNSS
    from fusion import earth
    p0 = earth.geodetic_to_ecef(nav.lat[0], nav.lon[0], nav.h[0])
    assert np.linalg.norm(earth.geodetic_to_ecef(onl.lat[-1], onl.lon[-1], onl.h[-1]) - p0) < 20.0


def test_quad106_multirotor_attitude():
    """A multirotor (course is not heading): the velocity-increment heading fit and the EKF +
    RTS track the onboard attitude (0.7 / 0.8 / 3.1 deg RMS at the time of writing)."""
    from fusion.metrics import nav_errors
    flight, cfg, res, traj = _run("quad106.zip")
    e = nav_errors(traj, flight.truth)
    roll, pitch, yaw = (_rms(e["att"][:, i]) / DEG for i in range(3))
    print(f"quad106: RMS roll {roll:.2f} pitch {pitch:.2f} yaw {yaw:.2f} deg; initial yaw error "
          f"{np.degrees(e['att'][0, 2]):+.1f} deg ({flight.meta['setup']['heading']})")
    assert abs(np.degrees(e["att"][0, 2])) < 10
    assert roll < 2.0 and pitch < 2.0 and yaw < 5.0
