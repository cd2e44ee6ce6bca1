"""Input formats (fusion/io/csv_imu.py, rtklib.py, nmea.py, inputs.py): an IMU in rates as a
CSV with a header, RTKLIB .pos and NMEA GNSS. Each is written from a simulated flight and
the EKF on it is compared with the EKF on the same flight's i2Nav files."""
import datetime
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from fusion.io.inputs import gnss_format, read_gnss_file
from fusion.simulate import write_dataset

sys.path.insert(0, str(Path(__file__).parent))
from sim_drive import moving_profile  # noqa: E402

DEG = np.pi / 180


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        paths = write_dataset(out, profile=moving_profile(), grade="industrial", seed=3, quiet=True)
    return paths


def _config(paths, tmp_path, **keys):
    cfg = yaml.safe_load(paths["config"].read_text())
    cfg["imupath"] = str(paths["imu"])
    cfg["gnsspath"] = str(paths["gnss"])
    cfg.update(keys)
    p = tmp_path / f"c{len(list(tmp_path.glob('c*.yaml')))}.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


def _filter(cfg, out):
    from fusion.pipeline import run_filter
    from fusion.io.i2nav import read_nav
    run_filter(cfg, out, quiet=True)
    return read_nav(out)


@pytest.fixture(scope="module")
def reference(drive, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ref")
    return _filter(_config(drive, tmp), tmp / "ref.nav")


def _max_pos_diff(a, b):
    from fusion.earth import geodetic_to_ecef
    assert len(a.t) == len(b.t) and np.allclose(a.t, b.t, atol=1e-6)
    return float(np.max(np.linalg.norm(geodetic_to_ecef(a.lat, a.lon, a.h) - geodetic_to_ecef(b.lat, b.lon, b.h),
                                       axis=1)))


def test_rate_csv_in_deg_s_and_g_matches_increments(drive, reference, tmp_path):
    """Interval-mean rates in deg/s and g, time in ms, named columns: the increments come back,
    and the EKF follows the i2Nav run to a millimetre."""
    fl = drive["flight"]
    imu = fl.imu
    w = imu.dtheta / imu.dt[:, None] / DEG
    f = imu.dvel / imu.dt[:, None] / 9.80665
    rows = np.column_stack([imu.t * 1000.0, w, f])
    csv = tmp_path / "imu.csv"
    np.savetxt(csv, rows, fmt="%.6f" + ",%.15e" * 6, delimiter=",",
               header="time_ms,wx,wy,wz,acc_x,acc_y,acc_z", comments="")
    cfg = _config(drive, tmp_path, imupath=str(csv), imuformat="rates",
                  imuunits={"gyro": "deg/s", "accel": "g", "time": "ms"}, imucolumns={"t": "time_ms"},
                  imusamples="mean")
    from fusion.io.csv_imu import read_csv_imu
    got = read_csv_imu(csv, units={"gyro": "deg/s", "accel": "g", "time": "ms"}, columns={"t": "time_ms"},
                       samples="mean")
    # the ms time stamps (1 ns) make each interval differ by ~1e-7 relative
    assert np.allclose(got.dtheta[1:], imu.dtheta[1:], rtol=1e-6, atol=1e-15)
    assert np.allclose(got.dvel[1:], imu.dvel[1:], rtol=1e-6, atol=1e-15)
    d = _max_pos_diff(_filter(cfg, tmp_path / "csv.nav"), reference)
    assert d < 1e-3, d


def test_rate_csv_errors(tmp_path):
    from fusion.errors import InputError
    from fusion.io.csv_imu import read_csv_imu
    p = tmp_path / "x.csv"
    p.write_text("time,gx,gy,gz,ax,ay\n0,0,0,0,0,0\n")
    with pytest.raises(InputError, match=r"x\.csv:1: no column for az"):
        read_csv_imu(p)
    p.write_text("time,gx,gy,gz,ax,ay,az\n0.00,0,0,0,0,0,-9.8\n0.01,0,0,0,0,0,-9.8\n0.005,0,0,0,0,0,1\n")
    with pytest.raises(InputError, match=r"x\.csv:4: time"):
        read_csv_imu(p)
    with pytest.raises(InputError, match="imuunits gyro: 'rpm'"):
        read_csv_imu(p, units={"gyro": "rpm"})


def _rtklib_pos(g, week, path, dated=True, velocity=True):
    """An RTKLIB solution file as rnx2rtkp writes it (GPST, lat/lon/height, optional velocity)."""
    gps0 = datetime.datetime(1980, 1, 6)
    cols = "  latitude(deg) longitude(deg)  height(m)   Q  ns   sdn(m)   sde(m)   sdu(m)  sdne(m)  sdeu(m)  sdun(m) " \
           "age(s)  ratio"
    if velocity:
        cols += "  vn(m/s)  ve(m/s)  vu(m/s)   sdvn   sdve   sdvu  sdvne  sdveu  sdvun"
    lines = ["% program   : RTKLIB ver.2.4.3", "% (lat/lon/height=WGS84/ellipsoidal,Q=1:fix,2:float,5:single)",
             ("%  GPST                  " if dated else "%  GPST           ") + cols]
    for i in range(len(g)):
        if dated:
            tt = gps0 + datetime.timedelta(weeks=week, seconds=float(g.t[i]))
            ts = tt.strftime("%Y/%m/%d %H:%M:%S.") + f"{tt.microsecond // 1000:03d}"
        else:
            ts = f"{week:4d} {g.t[i]:10.3f}"
        s = (f"{ts} {np.degrees(g.lat[i]):14.9f} {np.degrees(g.lon[i]):14.9f} {g.h[i]:10.4f}   1  12 "
             f"{g.pos_std[i, 0]:8.4f} {g.pos_std[i, 1]:8.4f} {g.pos_std[i, 2]:8.4f}   0.0000   0.0000   0.0000 "
             "  0.00  999.9")
        if velocity:
            s += (f" {g.vel_n[i, 0]:8.5f} {g.vel_n[i, 1]:8.5f} {-g.vel_n[i, 2]:8.5f} {g.vel_std[i, 0]:6.4f} "
                  f"{g.vel_std[i, 1]:6.4f} {g.vel_std[i, 2]:6.4f} 0.0000 0.0000 0.0000")
        lines.append(s)
    path.write_text("\n".join(lines) + "\n")
    return path


def test_rtklib_pos_both_time_forms_and_the_ekf(drive, reference, tmp_path):
    fl = drive["flight"]
    g, week = fl.gnss, fl.meta["week"]
    a = _rtklib_pos(g, week, tmp_path / "sol.pos")
    b = _rtklib_pos(g, week, tmp_path / "wk.pos", dated=False, velocity=False)
    assert gnss_format(a) == "rtklib" and gnss_format(drive["gnss"]) == "i2nav"
    ga, gb = read_gnss_file(a), read_gnss_file(b)
    assert ga.week == week and np.allclose(ga.t, g.t, atol=1e-6) and np.allclose(gb.t, g.t, atol=1e-6)
    assert np.allclose(ga.lat, g.lat, atol=1e-9 * DEG) and np.allclose(ga.h, g.h, atol=1e-4)
    assert np.allclose(ga.vel_n, g.vel_n, atol=1e-5) and gb.vel_n is None
    d = _max_pos_diff(_filter(_config(drive, tmp_path, gnsspath=str(a)), tmp_path / "pos.nav"), reference)
    assert d < 2e-3, d                   # the .pos rounds positions to 0.1 mm and velocities to 10 um/s


def test_rtklib_refuses_ecef(tmp_path):
    from fusion.errors import InputError
    p = tmp_path / "x.pos"
    p.write_text("%  GPST          x-ecef(m)      y-ecef(m)      z-ecef(m)   Q  ns\n2000 1.0 1 2 3 1 5\n")
    with pytest.raises(InputError, match="not a geodetic solution"):
        read_gnss_file(p)


def _nmea(g, week, path):
    from pynmeagps import NMEAMessage
    from fusion.io._logutil import GPS_EPOCH_UNIX, gps_minus_utc
    out = []
    for i in range(len(g)):
        gps_unix = GPS_EPOCH_UNIX + week * 604800.0 + g.t[i]
        u = datetime.datetime.fromtimestamp(gps_unix - gps_minus_utc(gps_unix - 18.0), datetime.timezone.utc)
        lat, lon = np.degrees(g.lat[i]), np.degrees(g.lon[i])
        common = dict(time=u.time(), lat=lat, NS="N" if lat >= 0 else "S", lon=lon,
                      EW="E" if lon >= 0 else "W")
        sep = 30.0
        out.append(NMEAMessage("GN", "GGA", 0, quality=1, numSV=14, HDOP=0.7, alt=round(g.h[i] - sep, 3),
                               altUnit="M", sep=sep, sepUnit="M", **common))
        sp = np.hypot(*g.vel_n[i, :2]) / (1852 / 3600)
        cog = np.degrees(np.arctan2(g.vel_n[i, 1], g.vel_n[i, 0])) % 360
        out.append(NMEAMessage("GN", "RMC", 0, status="A", spd=round(sp, 4), cog=round(cog, 4), date=u.date(),
                               posMode="A", **common))
        out.append(NMEAMessage("GN", "GST", 0, time=u.time(), rangeRms=1.0, stdMajor=1.0, stdMinor=1.0, orient=0.0,
                               stdLat=0.5, stdLong=0.6, stdAlt=0.9))
    path.write_bytes(b"".join(m.serialize() for m in out))
    return path


def test_nmea_gga_rmc_gst(drive, tmp_path):
    fl = drive["flight"]
    g, week = fl.gnss, fl.meta["week"]
    p = _nmea(g, week, tmp_path / "rx.nmea")
    assert gnss_format(p) == "nmea"
    n = read_gnss_file(p)
    assert n.week == week and len(n) == len(g)
    assert np.allclose(n.t, g.t, atol=0.011)                       # hhmmss.ss: 10 ms
    from fusion.io._logutil import ned_offset
    d = ned_offset(g.lat, g.lon, g.h, n.lat, n.lon, n.h)
    assert np.max(np.abs(d[:, :2])) < 0.02 and np.max(np.abs(d[:, 2])) < 0.002   # ddmm.mmmmm: 1.9 cm; MSL + sep
    assert np.allclose(n.pos_std, [0.5, 0.6, 0.9])
    assert np.allclose(n.vel_n[:, :2], g.vel_n[:, :2], atol=0.01) and np.allclose(n.vel_std[:, 2], 10.0)


def test_nmea_bad_checksum(tmp_path):
    from fusion.errors import InputError
    p = tmp_path / "x.nmea"
    p.write_text("$GPGGA,092750.000,5321.6802,N,00630.3372,W,1,8,1.03,61.7,M,55.2,M,,*77\n")
    with pytest.raises(InputError, match=r"x\.nmea:1: bad NMEA sentence"):
        read_gnss_file(p)


def test_rate_csv_is_a_log_for_fusion_allan(tmp_path):
    """A rate CSV alone is read as an IMU-only log (detect.py), e.g. for `fusion allan`."""
    from fusion.io.detect import detect_format, read_log
    rng = np.random.default_rng(1)
    t = np.arange(1, 2001) * 0.01
    w = 1e-3 * rng.standard_normal((2000, 3))
    f = 1e-2 * rng.standard_normal((2000, 3)) + [0, 0, -9.8]
    p = tmp_path / "static.csv"
    np.savetxt(p, np.column_stack([t, w, f]), fmt="%.6f", delimiter=",", header="time,gx,gy,gz,ax,ay,az",
               comments="")
    assert detect_format(p) == "csv_imu"
    fl = read_log(p)
    assert fl.gnss is None and len(fl.imu) == 2000 and fl.imu.rate == pytest.approx(100.0)
    assert np.allclose(fl.imu.dvel[1:, 2], -9.8 * 0.01, atol=1e-3)
