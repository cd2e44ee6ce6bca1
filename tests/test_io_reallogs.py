"""Readers of the real recorded logs in ../shared/data (skipped when absent, failed under
FUSION_REQUIRE_DATA=1; the bundled PX4 flow log falls back to data/), with numbers:
static specific force = g with z down (FRD), sensor rates as documented, the onboard
reference against GNSS, the comma2k19 quaternion convention, the KITTI axis conversion,
and clear errors on bad input."""
from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from fusion.attitude import euler_to_dcm
from fusion.errors import InputError
from fusion.io import _logutil as U
from fusion.io.detect import detect_format, read_log

from datapaths import find_shared, missing, shared_dir

ROOT = Path(__file__).resolve().parents[1]
SHARED = shared_dir("data")
INAV = SHARED / "inertialnav"
BUNDLED = ROOT / "data" / "px4_fixedwing" / "InputFilesPX4_flow.zip"
PX4_FLOW = find_shared("data/inertialnav/InputFilesPX4_flow.zip") or BUNDLED


def _kitti_folder():
    try:
        from fusion.io.kitti_gtsam import default_folder
        d = default_folder()
        return d if (d / "KittiEquivBiasedImu.txt").is_file() else None
    except InputError:
        return None


# name: (path, static window [s from start] or None for static-detected/whole log, README IMU rate,
#        GNSS rate, |g| tolerance [m/s^2], format)
LOGS = {
    "px4_flow": (PX4_FLOW, "detect", 140.0, 5.0, 0.3, "inertialnav"),
    # the F450's accelerometer reads 10.14 m/s^2 at rest (a +0.33 m/s^2 z error, 3.4 %)
    "f450": (INAV / "f450_glitch_log.zip", (0.0, 9.0), 37.0, 5.0, 0.4, "inertialnav"),
    "quad106": (INAV / "quad106.zip", (0.0, 3.0), 49.3, 5.0, 0.3, "inertialnav"),
    "testlog2": (INAV / "TestLog2.mat", (0.0, 165.0), 50.0, 5.0, 0.3, "dataflash_mat"),
    "ulog_small": (SHARED / "px4_ulog" / "sample_log_small.ulg", None, 200.0, 5.0, 0.3, "ulog"),
    "ulog_still": (SHARED / "px4_ulog" / "sample.ulg", None, 248.0, None, 0.3, "ulog"),
    "comma": (SHARED / "comma2k19_example1", None, 104.0, 10.0, 0.3, "comma2k19"),
    "kitti": (_kitti_folder(), None, 100.0, 1.0, 0.3, "kitti_gtsam"),
}
_cache = {}


def flight(name):
    path = LOGS[name][0]
    if path is None or not Path(path).exists():
        missing(f"{name}: {path}")
    if name not in _cache:
        _cache[name] = read_log(path)
    return _cache[name]


def _rates(imu):
    return imu.dtheta / imu.dt[:, None], imu.dvel / imu.dt[:, None]


def _static_mask(imu, gyro_max=0.05, win=1.0):
    """Samples inside 1-s windows whose mean gyro norm is below ``gyro_max`` rad/s."""
    w, _ = _rates(imu)
    wn = np.linalg.norm(w, axis=1)
    k = np.floor((imu.t - imu.t[0]) / win).astype(int)
    mean = np.bincount(k, wn) / np.maximum(np.bincount(k), 1)
    return mean[k] < gyro_max


@pytest.mark.parametrize("name", list(LOGS))
def test_static_specific_force_is_g_and_z_down(name):
    f = flight(name)
    _, window, _, _, tol, fmt = LOGS[name]
    assert f.meta["format"] == fmt
    _, fb = _rates(f.imu)
    t = f.imu.t - f.imu.t[0]
    if window == "detect":
        sel = _static_mask(f.imu)
        assert sel.sum() > 500                      # PX4 flow: still 15-22 s into the log
    elif window is None:
        sel = np.ones(len(t), bool)                 # still log, or no stop (car, KITTI): whole log
    else:
        sel = (t >= window[0]) & (t <= window[1])
    g = np.linalg.norm(fb[sel], axis=1).mean()
    assert abs(g - 9.81) < tol, g
    assert fb[sel, 2].mean() < -0.9 * 9.81                   # FRD: z reads -g
    assert abs(fb[sel, 2].mean()) > np.abs(fb[sel, :2].mean(axis=0)).max()


@pytest.mark.parametrize("name", list(LOGS))
def test_rates_match_readme(name):
    f = flight(name)
    _, _, imu_rate, gnss_rate, _, _ = LOGS[name]
    assert abs(f.meta["imu_rate"] / imu_rate - 1) < 0.02, f.meta["imu_rate"]
    assert f.meta["imu_rate_median"] > 0 and f.meta["duration"] > 5
    if gnss_rate is None:
        assert f.gnss is None and "GNSS" in f.meta["missing"]
    else:
        assert abs(f.meta["gnss_rate"] / gnss_rate - 1) < 0.05, f.meta["gnss_rate"]
        assert np.all(f.gnss.pos_std > 0) and f.meta["gnss_std_source"]


@pytest.mark.parametrize("name,max_rms", [("px4_flow", 3.0), ("f450", 3.0), ("comma", 2.5)])
def test_reference_track_agrees_with_gnss(name, max_rms):
    """Onboard PX4 (GPOSonboard vs GPSraw): 1.7 m, F450 2.1 m, comma2k19 pose vs u-blox 1.5 m RMS."""
    f = flight(name)
    rms = U.horizontal_rms(f.truth, f.gnss)
    assert 0.3 < rms < max_rms, rms


def test_durations():
    expect = {"px4_flow": 150.0, "f450": 170.4, "testlog2": 613.1, "ulog_small": 6.5, "comma": 60.0,
              "kitti": 471.5}
    for name, d in expect.items():
        assert abs(flight(name).meta["duration"] - d) < 0.5, (name, flight(name).meta["duration"])


def test_comma2k19_quaternion_maps_body_to_ecef():
    """``R(q)`` maps device FRD to ECEF: the velocity in body axes is forward, z is down."""
    f = flight("comma")
    tr = f.truth
    R_nb = euler_to_dcm(*tr.euler.T)
    v_b = np.einsum("nji,nj->ni", R_nb, tr.vel_n)
    speed = np.linalg.norm(v_b, axis=1)
    assert speed.min() > 5
    assert np.mean(v_b[:, 0] / speed) > 0.99                 # measured 0.998
    assert np.abs(np.degrees(tr.euler[:, :2])).max() < 10     # a car: level within a few degrees
    assert f.meta["gps_week"] == 2012 and tr.week == 2012
    assert f.imu.odometer is not None and abs(np.median(f.imu.odometer) - np.median(speed)) < 1.0


def test_testlog2_static_start_and_gps_time():
    f = flight("testlog2")
    w, _ = _rates(f.imu)
    wn = np.linalg.norm(w, axis=1)
    t = f.imu.t - f.imu.t[0]
    assert wn[t < 170].mean() < 0.01                          # still on the ground (0.004 rad/s)
    k = np.floor(t).astype(int)
    mean = np.bincount(k, wn) / np.bincount(k)
    first_move = np.argmax(mean > 0.05)
    assert 170 <= first_move <= 200, first_move               # measured 185 s
    assert f.meta["gps_week"] == 1768 and 0 < f.imu.t[0] < 604800
    assert "reference position" in f.meta["missing"] and np.isnan(f.truth.lat).all()
    assert np.all(f.gnss.pos_std[:, 0] >= 1.0) and np.all(f.gnss.pos_std[:, 2] == 2 * f.gnss.pos_std[:, 0])


def test_testlog2_ref_position_from_gnss():
    flight("testlog2")                                        # skips when absent
    f = read_log(LOGS["testlog2"][0], ref_position="gnss")
    assert np.isfinite(f.truth.lat[(f.truth.t > f.gnss.t[0]) & (f.truth.t < f.gnss.t[-1])]).all()
    assert "reference position" not in f.meta["missing"]


def test_kitti_axes_converted_to_frd():
    """Integrated yaw (FRD z gyro, clockwise from above) follows the OXTS track heading."""
    f = flight("kitti")
    tr = f.truth
    yaw = np.concatenate([[0.0], np.cumsum(f.imu.dtheta[:, 2])])
    t_yaw = np.concatenate([[f.imu.t0], f.imu.t])
    speed = np.hypot(tr.vel_n[:, 0], tr.vel_n[:, 1])
    ok = speed > 3
    heading = np.unwrap(np.arctan2(tr.vel_n[ok, 1], tr.vel_n[ok, 0]))
    d = heading - np.interp(tr.t[ok], t_yaw, yaw)
    assert np.degrees(np.std(d - np.median(d))) < 5.0         # measured 2.9 deg; a flipped z gives tens
    assert "reference attitude" in f.meta["missing"]


def test_ulog_attitude_quaternion_is_q_nb():
    """vehicle_attitude roll/pitch equal the accelerometer leveling of the still board."""
    f = flight("ulog_still")
    _, fb = _rates(f.imu)
    m = fb.mean(axis=0)
    roll, pitch = np.arctan2(-m[1], -m[2]), np.arctan2(m[0], np.hypot(m[1], m[2]))
    e = np.nanmean(f.truth.euler, axis=0)
    assert abs(np.degrees(e[0] - roll)) < 0.5 and abs(np.degrees(e[1] - pitch)) < 0.5


def test_ulog_gnss_and_time():
    f = flight("ulog_small")
    assert f.meta["gps_week"] == 2154 and "ellipsoidal" in f.meta["gnss_height_datum"]
    assert np.allclose(np.degrees(f.gnss.lat.mean()), 63.417, atol=1e-3)
    assert f.gnss.t[0] > f.imu.t[0] - 1 and f.gnss.t[-1] < f.imu.t[-1] + 1
    assert "reference horizontal position" in f.meta["missing"]


def test_inertialnav_course_unit_and_velocity():
    assert flight("px4_flow").meta["gnss_velocity_source"].startswith("GPSraw")
    q = flight("quad106")
    assert q.meta["gps_course_unit"] == "deg" and q.meta["gnss_height_datum"] == "relative"
    assert {"reference position", "reference velocity"} <= set(q.meta["missing"])


def test_inertialnav_att_layouts():
    """ATT.txt holds roll / pitch / yaw [deg] in PX4 flow and quad106, but (qw, qx, qy) x 180/pi
    in the F450 log (the first fields of sdlog2's ATT message; it read "56 deg roll" at rest).
    The rotation over 0.3 s of each reading against the gyros' integral tells them apart."""
    from fusion.alignment import coarse_level
    for name, layout, best in (("px4_flow", "euler_deg", 0.12), ("quad106", "euler_deg", 0.08),
                               ("f450", "quat_wxy_deg", 0.12)):
        f = flight(name)
        chk = f.meta["att_layout_check"]
        assert f.meta["att_layout"] == layout, (name, chk)
        assert chk["gyro_mismatch_" + ("euler" if layout == "euler_deg" else "quat")] < best, (name, chk)
    f = flight("f450")
    chk = f.meta["att_layout_check"]
    assert chk["gyro_mismatch_euler"] > 0.7                 # as roll/pitch/yaw it does not turn with the gyros
    assert any("qw, qx, qy" in n for n in f.meta["notes"])
    # at rest (first 9 s): the reconstructed roll / pitch agree with accelerometer leveling
    # (measured 0.83 / 0.74 deg vs 0.83 / 0.87 deg), yaw 24 deg (not 0.45)
    _, fb = _rates(f.imu)
    k = f.imu.t - f.imu.t[0] < 9.0
    r, p = coarse_level(fb[k].mean(axis=0))
    kt = f.truth.t < f.imu.t[0] + 9.0
    assert abs(np.mean(f.truth.euler[kt, 0]) - r) < 0.5 * np.pi / 180
    assert abs(np.mean(f.truth.euler[kt, 1]) - p) < 0.5 * np.pi / 180
    assert 20.0 < np.degrees(np.mean(f.truth.euler[kt, 2])) < 28.0


def test_bundled_copy_reads_like_the_shared_one():
    for name in ("LICENSE.md", "SOURCE.txt"):
        assert (BUNDLED.parent / name).is_file()
    f = read_log(BUNDLED)
    assert len(f.imu) == 20976 and len(f.gnss) == 741 and len(f.truth) == 20972


def test_detect_formats():
    for name, (path, *_, fmt) in LOGS.items():
        if path is not None and Path(path).exists():
            assert detect_format(path) == fmt, name


# --- bad input ------------------------------------------------------------------------
IMU_LINES = ["{:.7e} {:.7e} 1.0e-3 2.0e-3 3.0e-3 0.1 0.2 -9.8".format(t, t) for t in range(0, 200, 10)]
GPS_LINE = "{t} 3 {t} 0 0 0 47.4584 7.9354 634.1 634.1 0.12 0.37 0.33 0"


def _zip(tmp_path, members):
    p = tmp_path / "log.zip"
    with zipfile.ZipFile(p, "w") as z:
        for name, text in members.items():
            z.writestr(name, text)
    return p


def test_small_inertialnav_zip_reads(tmp_path):
    p = _zip(tmp_path, {"IMU.txt": "\n".join(IMU_LINES) + "\n",
                        "GPS.txt": "\n".join(GPS_LINE.format(t=t) for t in (0, 200)) + "\n"})
    f = read_log(p)
    assert np.allclose(f.imu.dt, 0.01) and np.allclose(f.imu.dvel[1:, 2], -0.098)
    assert np.allclose(np.degrees(f.gnss.lat), 47.4584) and f.gnss.vel_n.shape == (2, 3)
    assert "reference attitude" in f.meta["missing"]


def test_truncated_imu_line_names_zip_member_and_line(tmp_path):
    text = "\n".join(IMU_LINES) + "\n" + IMU_LINES[-1].replace("0.2 -9.8", "0.2")[:-2]
    p = _zip(tmp_path, {"IMU.txt": text})
    with pytest.raises(InputError) as e:
        read_log(p)
    assert str(e.value).startswith(f"{p}!IMU.txt:{len(IMU_LINES) + 1}: ")
    assert "fields" in str(e.value) or "truncated" in str(e.value)


def test_garbled_gps_field(tmp_path):
    gps = [GPS_LINE.format(t=t) for t in (0, 200, 400)]
    gps[1] = gps[1].replace("47.4584", "47.45x84")
    p = _zip(tmp_path, {"IMU.txt": "\n".join(IMU_LINES), "GPS.txt": "\n".join(gps)})
    with pytest.raises(InputError, match=r"log\.zip!GPS\.txt:2: field 7 is not a number: '47\.45x84'"):
        read_log(p)


def test_backwards_time_and_missing_member(tmp_path):
    lines = list(IMU_LINES)
    lines[5], lines[6] = lines[6], lines[5]
    with pytest.raises(InputError, match=r"IMU\.txt:7: time .* does not increase"):
        read_log(_zip(tmp_path, {"IMU.txt": "\n".join(lines)}))
    folder = tmp_path / "f"
    folder.mkdir()
    (folder / "IMU.txt").write_text("\n".join(IMU_LINES))
    from fusion.io.inertialnav import read_inertialnav
    assert len(read_inertialnav(folder).imu) == len(IMU_LINES)
    (folder / "IMU.txt").unlink()
    (folder / "GPS.txt").write_text(GPS_LINE.format(t=0))
    with pytest.raises(InputError, match="required member IMU.txt missing"):
        read_inertialnav(folder)


def test_bad_mat_ulog_comma_inputs(tmp_path):
    from scipy.io import savemat
    m = tmp_path / "log.mat"
    savemat(m, {"GPS": np.zeros((2, 2)), "GPS_label": np.array([["LineNo"], ["Status"]], dtype=object)})
    with pytest.raises(InputError, match=r"required array IMU .* missing"):
        read_log(m)
    u = tmp_path / "cut.ulg"
    u.write_bytes(b"ULog\x01\x12\x35\x01" + b"\x00" * 40)
    with pytest.raises(InputError, match="cut.ulg"):
        read_log(u)
    seg = tmp_path / "seg"
    (seg / "processed_log" / "IMU" / "accelerometer").mkdir(parents=True)
    with pytest.raises(InputError, match="required array processed_log/IMU/accelerometer/t missing"):
        read_log(seg)
    (tmp_path / "junk.bin").write_bytes(b"\x00\x01\x02")
    with pytest.raises(InputError, match="unknown log format"):
        read_log(tmp_path / "junk.bin")


# --- dispatch to the i2Nav readers -----------------------------------------------------
IO_DATA = Path(__file__).parent / "data" / "io"
KFGINS = (IO_DATA / "kf-gins.yaml").read_text()   # KF-GINS's own example config


def test_dispatch_kfgins_config_and_i2nav_imu(tmp_path):
    import shutil
    (tmp_path / "dataset").mkdir()
    shutil.copy(IO_DATA / "Leador-A15_head.txt", tmp_path / "dataset" / "Leador-A15.txt")
    shutil.copy(IO_DATA / "GNSS-RTK_head.txt", tmp_path / "dataset" / "GNSS-RTK.txt")
    (tmp_path / "kf-gins.yaml").write_text(KFGINS)
    for p in (tmp_path / "kf-gins.yaml", tmp_path):
        assert detect_format(p) == "kfgins"
        f = read_log(p)
        assert f.meta["format"] == "kfgins" and abs(f.meta["imu_rate"] - 200) < 1
        assert np.allclose(f.meta["antlever"], [0.136, -0.301, -0.184]) and len(f.gnss) > 0
    imu = IO_DATA / "ADIS16465_head.txt"
    assert detect_format(imu) == "i2nav_imu"
    f = read_log(imu, gnss=IO_DATA / "GNSS-RTK_head.txt", truth=IO_DATA / "truth_head.nav")
    assert f.meta["missing"] == [] and len(f.truth) > 0
    with pytest.raises(InputError, match="GNSS file"):
        read_log(IO_DATA / "GNSS-RTK_head.txt")


def _att_case(tmp_path, layout, garble=False):
    """A 20 s log turning about all axes (yaw through 600 deg) with its ATT.txt in ``layout``."""
    from fusion.attitude import dcm_to_euler, dcm_to_quat, rotvec_to_dcm
    dt, n = 0.01, 2001
    t = np.arange(n) * dt
    w = lambda tt: np.stack([0.6 * np.sin(0.7 * tt), 0.4 * np.cos(0.45 * tt), 0.52 + 0 * tt], -1)  # noqa: E731
    R = [np.eye(3)]
    for i in range(n - 1):                                   # fine sub-steps: exact enough
        Ri = R[-1]
        for j in range(10):
            Ri = Ri @ rotvec_to_dcm(w(t[i] + (j + 0.5) * dt / 10) * dt / 10)
        R.append(Ri)
    R = np.array(R)
    imu = "\n".join("{0:.3f} {0:.3f} {1:.9e} {2:.9e} {3:.9e} 0 0 -9.80665".format(1e3 * ti, *wi)
                     for ti, wi in zip(t, w(t)))
    if layout == "euler_deg":
        cols = np.degrees(np.column_stack(dcm_to_euler(R)))
    else:
        cols = np.degrees(dcm_to_quat(R)[:, :3])
    if garble:
        cols = np.random.default_rng(1).uniform(-40, 40, cols.shape)
    att = "\n".join("{0:.3f} {0:.3f} {1:.8e} {2:.8e} {3:.8e} 0 0".format(1e3 * ti, *c) for ti, c in zip(t, cols))
    return _zip(tmp_path, {"IMU.txt": imu, "ATT.txt": att}), R


@pytest.mark.parametrize("layout", ["euler_deg", "quat_wxy_deg"])
def test_att_layout_detected_and_qz_sign_recovered(tmp_path, layout):
    from fusion.attitude import dcm_to_rotvec, euler_to_dcm
    p, R = _att_case(tmp_path, layout)
    f = read_log(p)
    assert f.meta["att_layout"] == layout, f.meta["att_layout_check"]
    Rr = euler_to_dcm(*f.truth.euler.T)
    err = np.linalg.norm(dcm_to_rotvec(np.einsum("nji,njk->nik", R, Rr)), axis=1)
    # qz's sign right everywhere (quaternion case); where qz changes sign its size is ~0 and
    # the sample at the split may take either sign (0.24 deg measured there)
    assert np.percentile(np.degrees(err), 99) < 0.01 and np.degrees(err).max() < 0.5


def test_att_layout_not_understood_names_file_and_line(tmp_path):
    p, _ = _att_case(tmp_path, "euler_deg", garble=True)
    with pytest.raises(InputError, match=r"log\.zip!ATT\.txt:\d+: fields 3-5 are neither roll/pitch/yaw"):
        read_log(p)
    lines = ["{0} {0} 1.0 2.0 {1} 0 0".format(10 * i, 400.0 if i == 3 else 5.0) for i in range(20)]
    p = _zip(tmp_path, {"IMU.txt": "\n".join(IMU_LINES), "ATT.txt": "\n".join(lines)})
    with pytest.raises(InputError, match=r"ATT\.txt:4: roll/pitch/yaw .* out of range"):
        read_log(p)
