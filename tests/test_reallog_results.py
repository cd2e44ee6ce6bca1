"""Numbers on the real logs of ../shared/data (skipped when absent, failed under
FUSION_REQUIRE_DATA=1): the EKF + RTS smoother
set up from each log alone (:func:`fusion.logsetup.setup_from_log`, one grade for all:
``consumer``, these are PX4 / ArduPilot boards with MPU6000-class MEMS; no per-log tuning
against the references), compared with the onboard estimates.

Figures at the time of writing (consumer grade for all; the log's own GNSS / baro delays
from its timing.txt; baro heights in the EKF), degrees RMS / metres RMS vs the onboard
estimate:

=========================== =================== =================== =========================
log                         EKF + RTS r/p/y     graph batch r/p/y   horizontal vs onboard
=========================== =================== =================== =========================
PX4 fixed wing (150 s)      3.2 / 2.0 / 12.9    3.2 / 2.0 / 11.8    EKF 5.0, graph 4.6 (1.4
                                                                    with the onboard re-stamped
                                                                    by its 0.30 s lag)
F450 (170 s, glitch),       0.8 / 0.5 / 12.5    0.7 / 0.6 / 12.4    EKF 1.3, graph 0.9 before
before the onboard reset    (yaw: -12 offset,   (-12 offset, 2.9    the glitch (118 s); 4.1 /
at 124 s                    2.9 deg spread)     spread)             4.0 outside 118-140 s
TestLog2 after the static   2.7 / 2.6 / 4.7     2.7 / 2.7 / 4.7     (attitude-only reference)
quad106 (multirotor, 670 s) 0.7 / 0.8 / 3.1                         (attitude-only reference)
=========================== =================== =================== =========================

F450: ATT.txt holds (qw, qx, qy) x 180/pi, not roll / pitch / yaw (read as such since the
reader tells the layouts apart); whole log 4.3 / 6.8 / 20.9 deg: the onboard filter was
re-initialised in the glitch (124 s) and its yaw came back 45 deg off (against the gyros and
the magnetometer, test_f450_onboard_attitude_reset_in_glitch / test_f450_attitude_vs_onboard).
PX4 against ATT (test_px4_att_reference_explained): no time offset, no mounting offset, ZYX;
ATT turns 2-11 % less than the gyros and its yaw has a 9.7 deg heading-dependent error
against the magnetometer (ours 2.8). GPOSonboard lags the fixes' time of validity by 0.30 s
(test_px4_onboard_position_lag). F450 after 160 s: the GNSS positions glitch again (55 m
against 1 m of integrated GNSS velocity); GPOSonboard follows them, ours does not.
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

import numpy as np
import pytest

from datapaths import find_shared, missing, shared_dir

DATA = shared_dir("data") / "inertialnav"
DEG = np.pi / 180.0


def _need(name):
    p = find_shared(f"data/inertialnav/{name}")
    if p is None:
        missing(f"real log {name}")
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
    pre = _rms(e["horizontal"][e["t"] < 118.0])
    print(f"F450: horizontal {hor:.2f} m RMS vs onboard outside the glitch, {pre:.2f} m before it, "
          f"{_rms(e['horizontal']):.2f} m overall")
    assert pre < 2.0                   # the 3 m target, met before the glitch (1.3 m)
    assert hor < 5.0                   # missed after it (4.1 m): see below
    # after 160 s the GNSS positions glitch again (no speed jump this time): over 160-172 s they
    # move 55 m while their own velocities integrate to 1 m. Ours stays with the
    # velocities (and the IMU), GPOSonboard follows the positions: 12 m RMS apart there.
    from fusion.io import _logutil as U
    g = flight.gnss
    k = np.nonzero((g.t >= 160.0) & (g.t <= 172.0))[0]
    dpos = U.ned_offset(g.lat[k[0]], g.lon[k[0]], g.h[k[0]], g.lat[k[-1]], g.lon[k[-1]], g.h[k[-1]])[:2]
    dvel = np.sum(0.5 * (g.vel_n[k[1:], :2] + g.vel_n[k[:-1], :2]) * np.diff(g.t[k])[:, None], axis=0)
    lat, lon = (np.interp(g.t[[k[0], k[-1]]], traj.t, x) for x in (traj.lat, traj.lon))
    dour = U.ned_offset(lat[0], lon[0], 0.0, lat[1], lon[1], 0.0)[:2]
    late = _rms(e["horizontal"][e["t"] > 160.0])
    print(f"F450 160-172 s: GNSS position moves {np.linalg.norm(dpos):.1f} m, its velocity integrates to "
          f"{np.linalg.norm(dvel):.1f} m, ours moves {np.linalg.norm(dour):.1f} m; "
          f"vs onboard after 160 s {late:.1f} m RMS")
    assert np.linalg.norm(dpos) > 20.0 and np.linalg.norm(dvel) < 5.0 and np.linalg.norm(dour) < 8.0


RESET = 124.0     # the onboard filter re-initialised: its stored quaternion changes sign at 124.05 s


def _mag_heading_offsets(flight, traj, windows, fit=(55.0, RESET)):
    """Median and RMS-about-it of (yaw - magnetometer heading) [deg] per time window, the
    magnetometer levelled with the trajectory's own roll / pitch and its hard iron fitted as
    a sphere over ``fit`` (the F450's MAG.txt offsets are zero). Independent of our estimate:
    the magnetometer is not used by it."""
    from fusion.attitude import euler_to_dcm
    m = flight.meta["aux"]["mag"]
    tm, mb = np.asarray(m["t"]), np.asarray(m["value"])
    k = (tm > fit[0]) & (tm < fit[1])
    sol = np.linalg.lstsq(np.column_stack([2 * mb[k], np.ones(k.sum())]), np.sum(mb[k] ** 2, 1), rcond=None)[0]
    mb = mb - sol[:3]
    out = []
    for a, b in windows:
        k = (tm > a) & (tm < b) & (tm > traj.t[0]) & (tm < traj.t[-1])
        e = np.stack([np.interp(tm[k], traj.t, np.unwrap(traj.euler[:, i])) for i in range(3)], -1)
        mh = np.einsum("nij,nj->ni", euler_to_dcm(e[:, 0], e[:, 1], np.zeros(k.sum())), mb[k])
        d = np.angle(np.exp(1j * (e[:, 2] - np.arctan2(-mh[:, 1], mh[:, 0]))))
        med = np.median(d)
        out.append((np.degrees(med), _rms(np.angle(np.exp(1j * (d - med)))) / DEG))
    return out


def test_f450_attitude_vs_onboard(f450):
    """Against ATT.txt read as the quaternion it is (fusion.io.inertialnav, ``quat_wxy_deg``).
    Before the onboard filter's reset in the glitch (124 s) roll / pitch meet the 2 deg target
    (0.8 / 0.5 deg RMS at the time of writing); yaw has a constant -12 deg offset (2.9 deg
    spread) that is the reference's: the magnetometer (hard iron fitted, not used by us) puts
    ours 6 deg from it before and after the glitch (the local declination is ~8 deg E), ATT
    17 deg before and -30 deg after."""
    from fusion.metrics import nav_errors
    flight, cfg, res, traj = f450
    assert flight.meta["att_layout"] == "quat_wxy_deg"
    e = nav_errors(traj, flight.truth)
    pre = e["t"] < RESET
    a = e["att"][pre] / DEG
    roll, pitch, yaw = (_rms(a[:, i]) for i in range(3))
    ym, ys = float(np.mean(a[:, 2])), float(np.std(a[:, 2]))
    allr = [_rms(e["att"][:, i]) / DEG for i in range(3)]
    print(f"F450 vs ATT before the onboard reset: RMS roll {roll:.2f} pitch {pitch:.2f} yaw {yaw:.2f} deg "
          f"(yaw mean {ym:+.1f}, std {ys:.1f}); whole log {allr[0]:.2f} / {allr[1]:.2f} / {allr[2]:.2f}")
    assert roll < 1.5 and pitch < 1.5                  # the 2 deg target, met before the reset
    assert ys < 4.0 and 8.0 < -ym < 16.0               # yaw: a constant offset (target 5 deg missed)
    assert allr[2] > 15.0                              # after the reset ATT's yaw is 30-40 deg away
    (o1, s1), (o2, s2) = _mag_heading_offsets(flight, traj, [(55.0, RESET), (140.0, 170.0)])
    (a1, _), (a2, _) = _mag_heading_offsets(flight, flight.truth, [(55.0, RESET), (140.0, 170.0)])
    print(f"F450 yaw - magnetometer heading (median): ours {o1:+.1f} / {o2:+.1f} deg before / after the glitch "
          f"(RMS about it {s1:.1f} / {s2:.1f}), ATT {a1:+.1f} / {a2:+.1f}")
    assert abs(o1 - o2) < 4.0 and abs(o1) < 10.0 and s1 < 9.0
    assert a1 - o1 > 8.0 and abs(a2 - a1) > 30.0       # ATT: off before, moved ~45 deg by the reset


def test_f450_onboard_attitude_reset_in_glitch():
    """The reference's own behaviour, from the log alone: its stored quaternion changes sign
    at 124.05 s (a re-initialisation; an EKF does not do that) and over 124-131 s its yaw turns
    tens of degrees unlike the gyros (by |qz| alone: |yaw| reaches 3 deg at 126-127 s while
    the gyros keep it near 40 deg)."""
    from fusion.attitude import dcm_to_euler, euler_to_dcm, rotvec_to_dcm
    from fusion.io.detect import read_log
    flight = read_log(_need("f450_glitch_log.zip"))
    imu, ref = flight.imu, flight.truth
    bias = np.mean(imu.dtheta[imu.t < 50.0] / imu.dt[imu.t < 50.0, None], axis=0)
    def drift(t0, t1):
        R0, R1 = (euler_to_dcm(*[np.interp(t, ref.t, np.unwrap(ref.euler[:, i])) for i in range(3)]) for t in (t0, t1))
        for i in np.nonzero((imu.t > t0) & (imu.t <= t1))[0]:
            R0 = R0 @ rotvec_to_dcm(imu.dtheta[i] - bias * imu.dt[i])
        return np.degrees(np.angle(np.exp(1j * (dcm_to_euler(R1)[2] - dcm_to_euler(R0)[2]))))
    before, across = drift(90.0, 120.0), drift(120.0, 131.0)
    print(f"F450 ATT yaw minus its gyro propagation: {before:+.1f} deg over 90-120 s, {across:+.1f} over 120-131 s")
    assert abs(before) < 5.0 and abs(across) > 30.0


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
    from fusion.graph.smoother import GraphOptions, solve_graph
    from fusion.logsetup import setup_from_log
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        flight, cfg = setup_from_log(_need(name), grade="consumer")
    # the set-up's graph options (as run_log uses them): scale sigmas counted as noise
    gopt = GraphOptions(**cfg.extra["sections"].get("graph", {}))
    return flight, cfg, solve_graph(flight, cfg, gopt, estimator="batch")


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
    # roll / yaw miss the 2 / 5 deg targets against ATT: ATT itself turns 2-11 % less than the
    # gyros and has a heading-dependent yaw error (test_px4_att_reference_explained,
    # test_px4_yaw_vs_magnetometer)
    assert roll < 4.0 and pitch < 2.6 and yaw < 14.0
    # 3 m target vs the onboard estimate missed (4.6 m): the onboard GPOS lags (0.21 s GNSS delay
    # + 0.09 s, test_px4_onboard_position_lag); re-stamped by the GNSS delay alone it is 2.2 m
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


def _att_gyro_mismatch(t_att, R, imu, lag=0.3, t_min=45.0):
    """Median |rotation over ``lag`` s - the gyros' integral| / median rotation (moving spans
    in flight) and the per-axis slopes rotation / gyro integral."""
    from fusion.attitude import dcm_to_rotvec
    from fusion.io.inertialnav import _gyro_pairs
    k, j, G, _ = _gyro_pairs(t_att, imu.t, imu.dtheta / imu.dt[:, None], lag)
    mv = (np.linalg.norm(G, axis=1) > 3 * DEG) & (t_att[k] > t_min)
    A = dcm_to_rotvec(np.einsum("nji,njk->nik", R[k[mv]], R[j[mv]]))
    G = G[mv]
    return (float(np.median(np.linalg.norm(A - G, axis=1)) / np.median(np.linalg.norm(G, axis=1))),
            np.sum(A * G, 0) / np.sum(G * G, 0))


def test_px4_att_reference_explained(px4_graph):
    """Why roll (3.2) and yaw (11.8 deg RMS) miss the 2 / 5 deg targets against ATT, with numbers
    at the time of writing (graph batch):

    * not a time offset: ATT turns with the gyros best at 0 s shift (mismatch 0.067, 0.15 at
      +-0.03 s); re-stamping ATT by +-0.1 s raises the RMS to 4.2-4.4 / 12.1-12.4 deg;
    * not a mounting offset: mean errors -0.6 / 0.2 / -3.0 deg against RMS 3.2 / 2.0 / 11.8;
    * not the convention: ZYX (yaw from north) fits the gyros (0.067); XYZ / YXZ / ZXY 0.18-0.94;
    * ATT itself: over 0.3 s it turns 0.98 / 0.89 / 0.96 times what the gyros turn about x / y / z
      (ours 1.00 / 1.00 / 1.00), and its yaw minus the magnetometer heading has a heading-
      dependent (first harmonic) part of 9.7 deg (ours 2.8 deg); its roll error goes with its
      yaw error (correlation -0.6): the signature of a magnetometer error in the onboard filter.
    """
    import dataclasses
    from fusion.attitude import euler_to_dcm
    from fusion.metrics import nav_errors
    flight, cfg, traj = px4_graph
    ref, imu = flight.truth, flight.imu
    R_att = euler_to_dcm(*ref.euler.T)
    mis = {sh: _att_gyro_mismatch(ref.t + sh, R_att, imu)[0] for sh in (-0.06, -0.03, 0.0, 0.03, 0.06)}
    print("PX4 ATT vs gyro mismatch by ATT time shift: " + ", ".join(f"{k:+.2f} s {v:.3f}" for k, v in mis.items()))
    assert min(mis, key=mis.get) == 0.0 and mis[0.0] < 0.1
    e = nav_errors(traj, ref)
    a = e["att"] / DEG
    rms = np.array([_rms(a[:, i]) for i in range(3)])
    mean = a.mean(axis=0)
    shifted = [np.array([_rms(x) for x in nav_errors(traj, dataclasses.replace(ref, t=ref.t + sh))["att"].T]) / DEG
               for sh in (-0.1, 0.1)]
    print(f"PX4 vs ATT: RMS {np.round(rms, 2)}, mean {np.round(mean, 2)} deg; re-stamped -0.1 / +0.1 s: "
          f"{np.round(shifted[0], 2)} / {np.round(shifted[1], 2)}")
    assert np.all(shifted[0] > rms) and np.all(shifted[1] > rms)
    assert abs(mean[2]) < 0.35 * rms[2] and abs(mean[0]) < 0.35 * rms[0]
    # rotation orders: R = R_a(.) R_b(.) R_c(.) of the stored angles (roll about x, pitch y, yaw z)
    def rt(axis, ang):
        c, s_ = np.cos(ang), np.sin(ang)
        o, z = np.ones_like(c), np.zeros_like(c)
        i, j = [(1, 2), (2, 0), (0, 1)]["xyz".index(axis)]
        M = np.zeros(ang.shape + (3, 3))
        M[..., "xyz".index(axis), "xyz".index(axis)] = o
        M[..., i, i], M[..., j, j], M[..., i, j], M[..., j, i] = c, c, -s_, s_
        return M + 0 * z[..., None, None]
    ang = dict(zip("xyz", ref.euler.T))
    orders = {o: _att_gyro_mismatch(ref.t, rt(o[0], ang[o[0]]) @ rt(o[1], ang[o[1]]) @ rt(o[2], ang[o[2]]), imu)[0]
              for o in ("zyx", "xyz", "zxy", "yxz")}
    print("PX4 ATT rotation order vs gyros: " + ", ".join(f"R{o} {v:.3f}" for o, v in orders.items()))
    assert abs(orders["zyx"] - mis[0.0]) < 1e-6 and min(orders, key=orders.get) == "zyx"
    assert all(v > 2 * orders["zyx"] for o, v in orders.items() if o != "zyx")
    _, sl_att = _att_gyro_mismatch(ref.t, R_att, imu)
    _, sl_our = _att_gyro_mismatch(traj.t, euler_to_dcm(*traj.euler.T), imu)
    print(f"PX4 rotation over 0.3 s / gyro integral, x y z: ATT {np.round(sl_att, 3)}, ours {np.round(sl_our, 3)}")
    assert np.all(np.abs(sl_our - 1.0) < 0.01)
    assert sl_att[1] < 0.92 and np.all(sl_att < 0.99)
    # yaw minus the magnetometer heading: heading-dependent part (first harmonic)
    m = flight.meta["aux"]["mag"]
    tm, mb = np.asarray(m["t"]), np.asarray(m["value"])
    k = (tm > 45.0) & (tm < traj.t[-1])
    amp = {}
    for name, tr in (("ours", traj), ("ATT", ref)):
        eu = np.stack([np.interp(tm[k], tr.t, np.unwrap(tr.euler[:, i])) for i in range(3)], -1)
        mh = np.einsum("nij,nj->ni", euler_to_dcm(eu[:, 0], eu[:, 1], np.zeros(k.sum())), mb[k])
        hm = np.arctan2(-mh[:, 1], mh[:, 0])
        d = np.angle(np.exp(1j * (eu[:, 2] - hm)))
        c = np.linalg.lstsq(np.column_stack([np.ones(k.sum()), np.cos(hm), np.sin(hm)]), d, rcond=None)[0]
        amp[name] = float(np.hypot(c[1], c[2])) / DEG
    corr = float(np.corrcoef(a[:, 0], a[:, 2])[0, 1])
    print(f"PX4 yaw - magnetometer heading, first-harmonic amplitude: ours {amp['ours']:.1f}, "
          f"ATT {amp['ATT']:.1f} deg; "
          f"corr(roll error, yaw error) {corr:+.2f}")
    assert amp["ours"] < 4.0 and amp["ATT"] > 7.0 and corr < -0.4


def test_px4_onboard_position_lag(px4_graph):
    """GPOSonboard lags: against the GNSS fixes at their time of validity (the set-up moves them
    0.21 s earlier than GPS.txt stamps them, per timing.txt) it is closest (1.06 m RMS, 4.3 m as
    stamped) when re-stamped 0.30 s earlier, i.e. 0.1 s behind the fixes' receipt; re-stamped by
    that it is 1.4 m from ours (the 3 m target), 4.6 m as stamped."""
    import dataclasses
    from fusion.io import _logutil as U
    from fusion.metrics import nav_errors
    flight, cfg, traj = px4_graph
    ref, g = flight.truth, flight.gnss
    shifts = np.round(np.arange(0.0, 0.46, 0.05), 2)
    to_fix = np.array([U.horizontal_rms(dataclasses.replace(ref, t=ref.t - s), g) for s in shifts])
    lag = float(shifts[np.argmin(to_fix)])
    dp = flight.meta["setup"]["gnss_delay"]["pos"]
    hor = _rms(nav_errors(traj, dataclasses.replace(ref, t=ref.t - lag))["horizontal"])
    print(f"PX4 GPOSonboard vs GNSS fixes (time of validity) by re-stamp {shifts.tolist()} s: "
          f"{np.round(to_fix, 2).tolist()} m; lag {lag} s ({lag - dp:+.2f} s beyond the GNSS delay {dp} s); "
          f"vs ours re-stamped by it: {hor:.2f} m")
    assert 0.05 <= lag - dp <= 0.15 and to_fix.min() < 0.4 * to_fix[0]
    assert hor < 2.0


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


def test_graph_batch_comma2k19_recovers_and_tracks(tmp_path):
    """comma2k19 (phone-grade IMU, no standstill): the batch's one-step Gauss-Newton gravity
    refinement meets an indeterminant system (near x578) and falls back to damped steps
    instead of failing; the smoothed car stays at the GNSS level of the post-processed
    reference (1.47 m horizontal, 1.8 deg yaw RMS at the time of writing; the reference
    itself is 1.5 m RMS from the u-blox fixes)."""
    from fusion.logsetup import run_log, setup_from_log
    from fusion.metrics import nav_errors
    p = DATA.parent / "comma2k19_example1" / "segment"
    if not p.exists():
        missing("comma2k19 segment")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        flight, _ = setup_from_log(p, grade="consumer", quiet=True)
        traj = run_log(p, "smooth", tmp_path / "c.nav", quiet=True)
    e = nav_errors(traj, flight.truth)
    assert _rms(e["horizontal"]) < 2.0 and e["horizontal"].max() < 3.0
    assert _rms(e["att"][:, 2]) / DEG < 3.0
