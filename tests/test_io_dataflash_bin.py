"""ArduPilot DataFlash ``.bin`` logs read with pymavlink's DFReader (fusion/io/dataflash_bin.py),
on a real-format file written with pymavlink's own DFFormat / DFMessage packing."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fusion.io.detect import detect_format, read_log
from fusion.simulate import simulate

sys.path.insert(0, str(Path(__file__).parent))
from dataflash_writer import DataflashWriter  # noqa: E402
from sim_drive import moving_profile  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BOOT = 37.25                      # log clock at the first sample [s]


@pytest.fixture(scope="module")
def binlog(tmp_path_factory):
    """A 73.5 s simulated drive (turns, 25 m/s) as an ArduPilot log: two IMU instances at 200 Hz,
    GPS 5 Hz with GPA accuracies, the onboard EKF3 (XKF1) and POS, BARO."""
    fl = simulate(moving_profile(), grade="perfect", gnss_rate=5.0, antlever=(0, 0, 0))
    sow0 = fl.meta["sow0"]
    imu = fl.imu
    w, f = imu.dtheta / imu.dt[:, None], imu.dvel / imu.dt[:, None]
    us = lambda t: np.round((t - sow0 + BOOT) * 1e6)  # noqa: E731
    wr = DataflashWriter()
    wr.define("IMU", "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ")
    wr.define("GPS", "QBBIHBCLLeffff", "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw")
    wr.define("GPA", "QBCCCC", "TimeUS,I,VDop,HAcc,VAcc,SAcc")
    wr.define("XKF1", "QBccCfff", "TimeUS,C,Roll,Pitch,Yaw,VN,VE,VD")
    wr.define("POS", "QLLfff", "TimeUS,Lat,Lng,Alt,RelHomeAlt,RelOriginAlt")
    wr.define("BARO", "QBf", "TimeUS,I,Alt")
    for inst, bias in ((1, 0.1), (0, 0.0)):                 # instance 1 first: the reader takes instance 0
        wr.write("IMU", TimeUS=us(imu.t), I=inst, GyrX=w[:, 0] + bias, GyrY=w[:, 1], GyrZ=w[:, 2], AccX=f[:, 0],
                 AccY=f[:, 1], AccZ=f[:, 2])
    g = fl.gnss
    sp, crs = np.hypot(g.vel_n[:, 0], g.vel_n[:, 1]), np.degrees(np.arctan2(g.vel_n[:, 1], g.vel_n[:, 0])) % 360
    wr.write("GPS", TimeUS=us(g.t), I=0, Status=3, GMS=np.round(g.t * 1000), GWk=fl.meta["week"], NSats=12, HDop=0.8,
             Lat=np.degrees(g.lat), Lng=np.degrees(g.lon), Alt=g.h, Spd=sp, GCrs=crs, VZ=g.vel_n[:, 2], Yaw=0.0)
    wr.write("GPA", TimeUS=us(g.t), I=0, VDop=1.0, HAcc=0.5, VAcc=0.8, SAcc=0.2)
    tr = fl.truth
    k = slice(None, None, 20)                              # 10 Hz onboard estimate
    eul = np.degrees(tr.euler[k])
    wr.write("XKF1", TimeUS=us(tr.t[k]), C=0, Roll=eul[:, 0], Pitch=eul[:, 1], Yaw=eul[:, 2] % 360,
             VN=tr.vel_n[k, 0], VE=tr.vel_n[k, 1], VD=tr.vel_n[k, 2])
    wr.write("POS", TimeUS=us(tr.t[k]), Lat=np.degrees(tr.lat[k]), Lng=np.degrees(tr.lon[k]), Alt=tr.h[k],
             RelHomeAlt=0.0, RelOriginAlt=0.0)
    wr.write("BARO", TimeUS=us(tr.t[k]), I=0, Alt=tr.h[k] - tr.h[0])
    path = tmp_path_factory.mktemp("bin") / "flight.bin"
    wr.save(path)
    return fl, path


def test_reads_imu_gnss_and_onboard_ekf(binlog):
    fl, path = binlog
    assert detect_format(path) == "dataflash_bin"
    b = read_log(path)
    assert b.meta["format"] == "dataflash_bin" and b.meta["gps_week"] == fl.meta["week"]
    # GPS time: log clock + median(GMS - TimeUS), to the microsecond of the written clock
    assert np.allclose(b.imu.t, fl.imu.t, atol=2e-6)
    w = fl.imu.dtheta / fl.imu.dt[:, None]
    trap = 0.5 * (w[1:] + w[:-1]) * np.diff(fl.imu.t)[:, None]          # point samples -> trapezoid
    assert np.allclose(b.imu.dtheta[1:], trap, rtol=1e-5, atol=1e-9)   # float32 in the log; instance 0 only
    g = b.gnss
    assert len(g) == len(fl.gnss)
    assert np.allclose(np.degrees(g.lat), np.degrees(fl.gnss.lat), atol=1e-7)      # 'L': 1e-7 deg
    assert np.allclose(g.h, fl.gnss.h, atol=0.006) and np.allclose(g.vel_n, fl.gnss.vel_n, atol=1e-4)
    assert np.allclose(g.pos_std, [0.5 / np.sqrt(2), 0.5 / np.sqrt(2), 0.8]) and np.allclose(g.vel_std, 0.2)
    r = b.truth
    assert "XKF1" in r.meta["kind"] and len(r.t) == len(fl.truth.t[::20])
    assert np.allclose(np.degrees(r.euler[:, :2]), np.degrees(fl.truth.euler[::20, :2]), atol=0.006)  # 'c': 0.01
    assert np.allclose(r.vel_n, fl.truth.vel_n[::20], atol=1e-4)
    assert "baro_height" in b.meta["aux"]


def test_fusion_filter_on_the_bin_log(binlog, tmp_path):
    """End to end: `fusion filter flight.bin` follows the exact drive (perfect sensors, GNSS
    quantized to 1e-7 deg and 1 cm by the log format, stated sigma 0.35 m): a time or axis
    mistake in the reader would leave metres in the turns."""
    fl, path = binlog
    out = tmp_path / "f.nav"
    r = subprocess.run([sys.executable, "-m", "fusion.cli", "filter", str(path), "--out", str(out), "--quiet",
                        "--set", "baro=false"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    from fusion.io.i2nav import read_nav
    from fusion.io._logutil import ned_offset
    est = read_nav(out)
    tr = fl.truth
    k = np.searchsorted(tr.t, est.t[-200:])
    d = ned_offset(tr.lat[k], tr.lon[k], tr.h[k], est.lat[-200:], est.lon[-200:], est.h[-200:])
    err = np.max(np.hypot(d[:, 0], d[:, 1]))            # measured 4 mm; a 10 ms time slip at 25 m/s: 25 cm
    assert err < 0.05, err


def test_bad_bin_file(tmp_path):
    p = tmp_path / "x.bin"
    p.write_bytes(b"\xa3\x95\x80" + b"\x00" * 20)
    r = subprocess.run([sys.executable, "-m", "fusion.cli", "filter", str(p), "--out", str(tmp_path / "o.nav")],
                       cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and "x.bin" in r.stderr and "Traceback" not in r.stderr
