"""The report: figures exist and show something, summary tables hold the known errors."""
import json

import numpy as np
import pytest
from matplotlib import image as mpimg

from fusion.attitude import dcm_to_euler, euler_to_dcm, rot_z
from fusion.earth import ecef_to_geodetic, geodetic_to_ecef, rot_ne
from fusion.errors import InputError
from fusion.io.i2nav import write_gnss, write_nav
from fusion.plots import decimate_index
from fusion.report import add_arguments, report, run_from_args
from fusion.types import GnssData, Trajectory

D2R = np.pi / 180
T = np.arange(0.0, 200.0, 0.1) + 356000.0            # seconds of week, 10 Hz


def _reference(t=T, lat0=30.5, lon0=114.3):
    """A curving, climbing drive with rolling, pitching and turning attitude."""
    s = t - t[0]
    w = 2 * np.pi / 120
    lat = D2R * (lat0 + 1e-3 * np.sin(w * s))
    lon = D2R * (lon0 + 2e-3 * (1 - np.cos(w * s)))
    h = 50 + 0.5 * s
    vel = np.stack([10 * np.cos(w * s), 8 * np.sin(w * s), -0.5 + 0 * s], -1)
    eul = np.stack([0.1 * np.sin(0.3 * s), 0.05 * np.cos(0.2 * s), 3.0 * np.sin(w * s)], -1)
    return Trajectory(t.copy(), lat, lon, h, vel, eul, week=2200)


def _displace(ref, d_ned, d_vel=(0, 0, 0), yaw=0.0):
    """The reference moved by NED offsets (3,) or (N, 3), velocity offsets, a yaw rotation."""
    p_e = geodetic_to_ecef(ref.lat, ref.lon, ref.h)
    R_en = np.swapaxes(rot_ne(ref.lat, ref.lon), -1, -2)
    d = np.broadcast_to(np.asarray(d_ned, float), (len(ref.t), 3))
    lat, lon, h = ecef_to_geodetic(p_e + np.einsum("nij,nj->ni", R_en, d))
    Rz = np.swapaxes(rot_z(yaw), -1, -2)                  # active rotation about NED down
    eul = np.stack(dcm_to_euler(Rz @ euler_to_dcm(*ref.euler.T)), -1)
    return Trajectory(ref.t.copy(), lat, lon, h, ref.vel_n + np.asarray(d_vel, float), eul, week=ref.week)


def _write_std(path, t, pos_std=1.0, bg_degh=(1.0, -2.0, 3.0), ba_mgal=(50.0, 0.0, -50.0)):
    """A companion file in the EKF's 34-column layout (fusion/io/navfile.py)."""
    n = len(t)
    cols = [t, *np.full((3, n), pos_std), *np.full((3, n), 0.05), *np.full((3, n), 0.02)]
    cols += [*(np.outer(bg_degh, np.ones(n)) * (1 + 0.1 * np.exp(-(t - t[0]) / 30))),
             *(np.outer(ba_mgal, np.ones(n))), *np.full((6, n), 100.0)]
    cols += [*np.full((3, n), 0.5), *np.full((3, n), 10.0), *np.full((6, n), 50.0)]
    np.savetxt(path, np.column_stack(cols), fmt="%.6f", header="t ... companion")


def _distinct_colours(png):
    rgb = (mpimg.imread(png)[..., :3] * 255).astype(np.int64)
    packed = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]
    return int(np.count_nonzero(np.bincount(packed.ravel(), minlength=1 << 24)))


def test_known_offsets_give_exact_statistics_and_figures(tmp_path):
    ref = _reference()
    drive = tmp_path / "drive"
    drive.mkdir()
    write_nav(drive / "truth.nav", ref)
    tt = ref.t[::10]
    bias = np.column_stack([tt, np.tile([1.0, -2.0, 3.0], (len(tt), 1)), np.tile([50, 0, -50.0], (len(tt), 1))])
    np.savetxt(drive / "imu_error_truth.txt", bias, fmt="%.6f")          # deg/h, mGal
    (drive / "imu_scale_truth.txt").write_text("gyro_scale_ppm [ 100. 100. 100.]\n"
                                                "accel_scale_ppm [100. 100. 100.]\n")        # gen_synth's layout
    a = _displace(ref, [2.0, 0.0, 0.0], yaw=0.01)
    b = _displace(ref, [0.0, -1.0, 0.5], d_vel=[0.0, 0.1, 0.0])
    write_nav(tmp_path / "ekf.nav", a)
    write_nav(tmp_path / "graph.nav", b)
    _write_std(tmp_path / "ekf_std.txt", ref.t[::5])
    out = tmp_path / "rep"
    s = report([tmp_path / "ekf.nav", tmp_path / "graph.nav"], drive / "truth.nav", out, quiet=True)

    js = json.loads((out / "summary.json").read_text())
    assert js == s
    ra, rb = js["results"]
    assert [ra["label"], rb["label"]] == ["ekf", "graph"]
    assert ra["rms"]["north"] == pytest.approx(2.0, abs=1e-6)
    assert ra["max"]["north"] == pytest.approx(2.0, abs=3e-6)          # .nav rounds lat to 1e-11 deg
    assert ra["rms"]["horizontal"] == pytest.approx(2.0, abs=1e-6)
    assert ra["rms"]["east"] < 1e-5 and ra["rms"]["down"] < 1e-5
    assert ra["rms"]["yaw"] == pytest.approx(np.degrees(0.01), abs=1e-6)      # 0.573 deg
    assert ra["rms"]["roll"] < 1e-6 and ra["rms"]["pitch"] < 1e-6
    assert rb["rms"]["east"] == pytest.approx(1.0, abs=1e-6)
    assert rb["rms"]["down"] == pytest.approx(0.5, abs=1e-6)
    assert rb["rms"]["ve"] == pytest.approx(0.1, abs=1e-6)
    assert rb["rms"]["yaw"] < 1e-6
    assert ra["n"] == len(ref.t) and js["units"]["yaw"] == "deg"
    # the companion std file was found; sensor estimates compared with the truth files
    assert ra["companion"] and not rb["companion"]
    assert ra["sensor_rms"]["accel_bias"] == pytest.approx([0, 0, 0], abs=1e-6)
    assert ra["sensor_rms"]["gyro_scale"] == pytest.approx([0, 0, 0], abs=1e-6)
    assert ra["sensor_rms"]["gyro_bias"][2] > 0.05                            # the 10 % transient
    assert len(js["sensor_truth"]) == 2
    # figures
    names = {"track", "height", "pos_err", "vel_err", "att_err", "bias", "scale"}
    assert set(js["figures"]) == names
    for n in names:
        png = out / f"{n}.png"
        assert png.stat().st_size > 10_000, n
        assert _distinct_colours(png) > 30, n
    md = (out / "summary.md").read_text()
    assert "| ekf | 2 |" in md and "0.573" in md and "![pos_err](pos_err.png)" in md
    assert "GNSS outages" not in md


def test_outage_statistics(tmp_path):
    ref = _reference()
    t = ref.t
    # north error 2 m, growing 0.1 m/s inside each outage (OB_GINS windows (t0 - 1, t0 + L))
    t0, L, P = T[0] + 50, 20.0, 60.0
    d = np.zeros((len(t), 3))
    d[:, 0] = 2.0
    for k in range(3):
        s, e = t0 - 1 + k * P, t0 + L + k * P
        inside = (t > s) & (t < e)
        d[inside, 0] += 0.1 * (t[inside] - s)
    est = _displace(ref, d, yaw=0.01)
    s = report([est], ref, tmp_path, labels=["ramp"], outages=(t0, L, P), skip=10.0, quiet=True, figures=False)
    o = s["results"][0]["outage"]
    assert o["n"] == 3 and len(s["outages"]["windows"]) == 3
    assert s["outages"]["windows"][0] == pytest.approx([t0 - 1, t0 + L])
    end = 2.0 + 0.1 * (L + 0.9)                       # last 10 Hz epoch before GNSS returns
    assert o["mean"]["final_horizontal"] == pytest.approx(end, abs=1e-6)
    assert o["max"]["max_horizontal"] == pytest.approx(end, abs=1e-6)
    assert o["max"]["max_yaw"] == pytest.approx(np.degrees(0.01), abs=1e-6)
    assert s["results"][0]["n"] == len(t) - 100       # 10 s skipped
    md = (tmp_path / "summary.md").read_text()
    assert "GNSS outages (3 windows: 20 s every 60 s" in md and "| ramp | 3 |" in md
    assert s["figures"] == {} and not list(tmp_path.glob("*.png"))


def test_reference_without_position_leaves_those_panels_out(tmp_path):
    ref = _reference(np.arange(0.0, 60.0, 0.1))
    est = _displace(ref, [1.0, 0.0, 0.0], yaw=-0.02)
    ref.lat = np.full_like(ref.lat, np.nan)           # an attitude-only log
    ref.lon = np.full_like(ref.lon, np.nan)
    ref.h = np.full_like(ref.h, np.nan)
    s = report([est], ref, tmp_path, quiet=True)
    r = s["results"][0]
    assert r["rms"]["north"] is None and r["rms"]["horizontal"] is None
    assert r["rms"]["yaw"] == pytest.approx(np.degrees(0.02), abs=1e-6)
    assert "pos_err" not in s["figures"] and not (tmp_path / "pos_err.png").exists()
    assert {"track", "height", "vel_err", "att_err"} <= set(s["figures"])
    assert any("no horizontal position" in n for n in s["notes"])
    assert "n/a" in (tmp_path / "summary.md").read_text()


def test_bad_paths_are_input_errors_naming_the_file(tmp_path):
    ref = _reference(np.arange(0.0, 10.0, 0.1))
    write_nav(tmp_path / "r.nav", ref)
    missing = tmp_path / "nope" / "truth.nav"
    with pytest.raises(InputError, match="truth.nav"):
        report([tmp_path / "r.nav"], missing, tmp_path / "o", quiet=True)
    with pytest.raises(InputError, match="missing.nav"):
        report([tmp_path / "missing.nav"], tmp_path / "r.nav", tmp_path / "o", quiet=True)
    later = _reference(np.arange(0.0, 10.0, 0.1) + 1000)
    write_nav(tmp_path / "later.nav", later)
    with pytest.raises(InputError, match="later.nav.*overlap"):
        report([tmp_path / "later.nav"], tmp_path / "r.nav", tmp_path / "o", quiet=True)


def test_decimation_keeps_extrema_and_bounds_the_count():
    rng = np.random.default_rng(3)
    y = rng.standard_normal(700_000)
    y[123_457] = 40.0
    y[555_555] = -35.0
    k = decimate_index([y], 20_000)
    assert len(k) <= 20_000 and k[0] == 0 and k[-1] == len(y) - 1
    assert np.all(np.diff(k) > 0)
    assert 123_457 in k and 555_555 in k
    assert len(decimate_index([y[:500]], 20_000)) == 500


def test_command_line_options_with_gnss_and_outages(tmp_path):
    import argparse
    ref = _reference()
    write_nav(tmp_path / "truth.nav", ref)
    write_nav(tmp_path / "est.nav", _displace(ref, [0.0, 3.0, 0.0]))
    k = slice(0, None, 10)                                # 1 Hz fixes
    write_gnss(tmp_path / "gnss.txt", GnssData(ref.t[k], ref.lat[k], ref.lon[k], ref.h[k],
                                               np.full((len(ref.t[k]), 3), 0.02)))
    (tmp_path / "est_std.txt").write_text("1 2 3\n")     # malformed companion: ignored, with a note
    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args(["est.nav", "--reference", "truth.nav", "--out", "rep", "--gnss", "gnss.txt",
                         "--outage", str(T[0] + 100), "30", "1000", "--quiet"])
    args.results = [tmp_path / r for r in args.results]
    args.reference, args.out, args.gnss = tmp_path / args.reference, tmp_path / args.out, tmp_path / args.gnss
    s = run_from_args(args)
    r = s["results"][0]
    assert s["gnss"] == 200 and r["rms"]["east"] == pytest.approx(3.0, abs=1e-6)
    assert r["outage"]["n"] == 1 and r["outage"]["max"]["final_horizontal"] == pytest.approx(3.0, abs=1e-6)
    assert any("companion file ignored" in n and "est_std.txt" in n for n in s["notes"])
    assert (tmp_path / "rep" / "track.png").stat().st_size > 10_000


def test_report_on_a_log_names_the_onboard_estimate_and_shows_the_gnss_residuals(tmp_path):
    """Against a log the onboard solution is labelled as another estimate, and every trajectory
    (results and the onboard one) is scored against the GNSS fixes. The PX4 onboard track lags
    the fixes by ~0.3 s (shared data README); a copy of it delayed by 0.5 s more lags by 0.8 s."""
    import dataclasses
    from pathlib import Path
    from fusion.io.detect import read_log
    px4 = Path(__file__).resolve().parents[1] / "data" / "px4_fixedwing" / "InputFilesPX4_flow.zip"
    on = read_log(px4).truth
    write_nav(tmp_path / "onboard.nav", on)
    write_nav(tmp_path / "late.nav", dataclasses.replace(on, t=on.t + 0.5))
    s = report([tmp_path / "onboard.nav", tmp_path / "late.nav"], px4, tmp_path / "r", quiet=True, figures=False)
    assert s["reference_is_onboard"] and "not truth" in s["reference_kind"]
    rg = s["reference_gnss"]
    assert 0.2 < rg["lag"] < 0.4 and rg["rms_at_lag"] < 0.5 * rg["rms"]
    g0, g1 = s["results"][0]["gnss"], s["results"][1]["gnss"]
    assert g0["rms"] == pytest.approx(rg["rms"], rel=1e-3)            # the same track, through a .nav file
    assert g1["lag"] == pytest.approx(rg["lag"] + 0.5, abs=0.015)
    md = (tmp_path / "r" / "summary.md").read_text()
    assert md.index("## Against the GNSS fixes") < md.index("## Differences from the onboard estimate (not truth)")
