"""MAVLink input and replay: a real pymavlink stream on loopback, and .tlog files.

What is asserted is what the message formats allow: HIGHRES_IMU carries float32 rates
(relative rounding 2^-24), GPS_RAW_INT integer 1e-7 deg, mm and cm/s; everything else of a
flight must come back exactly, and packet faults must be counted, not silently absorbed.
"""
from __future__ import annotations

import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from fusion.io import mavlink as M
from fusion.io.detect import read_log
from fusion.live_sources import free_udp_port

ROOT = Path(__file__).resolve().parents[1]
PX4 = ROOT / "data" / "px4_fixedwing" / "InputFilesPX4_flow.zip"
F32 = 2.0 ** -24


@pytest.fixture(scope="module")
def short_flight():
    """The first 30 s of the bundled PX4 flight."""
    fl = read_log(PX4)
    t0 = fl.imu.t[0]
    fl.imu = fl.imu.slice(-np.inf, t0 + 30.0)
    fl.gnss = fl.gnss.select(fl.gnss.t <= t0 + 30.0)
    return fl



def _receive(sock, out, reorder=0.2, timeout=30.0):
    """Read datagrams until the sender has been quiet for 1 s (or ``timeout``)."""
    import time
    dec = M.MavlinkDecoder(reorder=reorder)
    recs, t_end = [], time.monotonic() + timeout
    sock.settimeout(1.0)
    while time.monotonic() < t_end:
        try:
            data = sock.recv(65536)
        except socket.timeout:
            if recs or dec.counts.late or dec._heap:
                break
            continue
        dec.feed(data)
        recs += dec.ready()
    recs += dec.drain()
    sock.close()
    out["records"], out["counts"] = recs, dec.counts


def _stream(flight, faults=None, speed=15.0, seed=1):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 24)
    sock.bind(("127.0.0.1", 0))
    out = {}
    th = threading.Thread(target=_receive, args=(sock, out))
    th.start()
    sent = M.replay(flight, f"udp://127.0.0.1:{sock.getsockname()[1]}", speed=speed, faults=faults, seed=seed)
    th.join(40)
    return sent, out


def _check_imu_equal(a, b):
    """Rates through float32 (relative 2^-24) and times through integer microseconds: the
    increments after the first (whose interval start a stream cannot carry) agree within
    ``2^-23 |x| + |x / dt| 1e-6``."""
    assert len(a.imu) == len(b.imu)
    assert np.max(np.abs(a.imu.t - b.imu.t)) <= 1e-6
    dt = b.imu.dt[1:, None]
    for x, y in ((a.imu.dtheta, b.imu.dtheta), (a.imu.dvel, b.imu.dvel)):
        tol = 2 * F32 * np.abs(y[1:]) + np.abs(y[1:] / dt) * 1.01e-6
        assert np.all(np.abs(x[1:] - y[1:]) <= tol)


def _check_gnss_equal(a, b):
    deg = np.pi / 180
    assert len(a.gnss) == len(b.gnss)
    assert np.max(np.abs(a.gnss.t - b.gnss.t)) <= 1e-6
    assert np.max(np.abs(a.gnss.lat - b.gnss.lat)) <= 0.5e-7 * deg + 1e-15
    assert np.max(np.abs(a.gnss.lon - b.gnss.lon)) <= 0.5e-7 * deg + 1e-15
    assert np.max(np.abs(a.gnss.h - b.gnss.h)) <= 0.5e-3 + 1e-9
    # horizontal velocity through cm/s speed and centidegree course
    sp = np.hypot(b.gnss.vel_n[:, 0], b.gnss.vel_n[:, 1])
    err = np.hypot(*(a.gnss.vel_n[:, :2] - b.gnss.vel_n[:, :2]).T)
    assert np.all(err <= 0.005 + sp * np.radians(0.005) + 1e-9)
    assert np.all(a.gnss.vel_std[:, 2] == M.UNKNOWN_VD_STD)


def test_loopback_stream_reproduces_the_log(short_flight):
    sent, out = _stream(short_flight)
    got = M.flight_from_records(out["records"], "udp", out["counts"])
    c = out["counts"]
    assert (c.imu, c.gnss, c.duplicates, c.late) == (len(short_flight.imu), len(short_flight.gnss), 0, 0)
    _check_imu_equal(got, short_flight)
    _check_gnss_equal(got, short_flight)


def test_faults_are_counted_and_the_stream_stays_ordered(short_flight):
    faults = M.Faults(drop=0.05, duplicate=0.03, reorder=0.03)
    sent, out = _stream(short_flight, faults=faults, seed=7)
    c = out["counts"]
    n = len(short_flight.imu) + len(short_flight.gnss)
    kept = c.imu + c.gnss
    # 5 % dropped: the binomial count within 5 sigma; every duplicate seen and removed
    sd = np.sqrt(n * 0.05 * 0.95)
    assert abs((n - kept) - 0.05 * n) < 5 * sd
    assert c.duplicates > 0 and c.late == 0
    got = M.flight_from_records(out["records"], "udp", c)
    assert np.all(np.diff(got.imu.t) > 0) and np.all(np.diff(got.gnss.t) > 0)
    # a dropped IMU packet leaves no hole: the next sample's mean rate spans the interval
    # back to the previous sample received (the rectangle rule), exactly
    src = short_flight.imu
    w = src.dtheta / src.dt[:, None]
    k = np.searchsorted(src.t, got.imu.t - 5e-7)
    assert np.all(np.abs(src.t[k] - got.imu.t) <= 1e-6)
    assert len(k) < len(src) - 0.03 * len(src)
    span = np.diff(src.t[k])[:, None]
    pred = w[k[1:]] * span
    assert np.all(np.abs(got.imu.dtheta[1:] - pred) <= 2 * F32 * np.abs(pred) + np.abs(w[k[1:]]) * 1.01e-6)
    assert got.imu.t[-1] == pytest.approx(src.t[-1], abs=0.05)


def test_tlog_written_by_replay_reads_back(short_flight, tmp_path):
    tlog = tmp_path / "flight.tlog"
    M.replay(short_flight, f"udp://127.0.0.1:{free_udp_port()}", speed=0, tlog=tlog)
    got = read_log(tlog)
    assert got.meta["format"] == "mavlink"
    _check_imu_equal(got, short_flight)
    _check_gnss_equal(got, short_flight)


def test_unix_clock_becomes_gps_time_of_week(short_flight, tmp_path):
    fl = short_flight
    fl2 = type(fl)(imu=fl.imu, gnss=fl.gnss, meta=dict(fl.meta, gps_week=2100))
    from fusion.types import ImuData
    sow = 345600.0
    fl2.imu = ImuData(fl.imu.t + sow, fl.imu.dtheta, fl.imu.dvel, None, fl.imu.t0 + sow)
    fl2.gnss = fl.gnss.select(np.ones(len(fl.gnss), bool))
    fl2.gnss.t = fl.gnss.t + sow
    tlog = tmp_path / "gps.tlog"
    M.replay(fl2, f"udp://127.0.0.1:{free_udp_port()}", speed=0, tlog=tlog)
    got = read_log(tlog)
    assert got.meta["gps_week"] == 2100
    assert np.max(np.abs(got.imu.t - fl2.imu.t)) <= 1e-6


@pytest.mark.parametrize("argv, message", [
    (["--to", "foo"], "not a MAVLink address"),
    (["--to", "udp://127.0.0.1:9", "--faults", "drop=2"], "a fraction in [0, 1]"),
    (["--to", "udp://127.0.0.1:9", "--faults", "lose=0.1"], "expected one of"),
    (["--to", "udp://127.0.0.1:9", "--speed", "-1"], "must be >= 0"),
])
def test_replay_bad_arguments(argv, message):
    r = subprocess.run([sys.executable, "-m", "fusion.cli", "replay", str(PX4), *argv], capture_output=True,
                       text=True, cwd=ROOT)
    assert r.returncode == 2
    assert message in r.stderr and "Traceback" not in r.stderr


def test_junk_and_cut_tlogs(short_flight, tmp_path):
    """Junk is an input error naming the file; a log cut mid-frame reads up to the cut, and
    bytes of corrupted frames are skipped by their checksum, not decoded."""
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(np.random.default_rng(3).integers(0, 256, 200_000, dtype=np.uint8).tobytes())
    r = subprocess.run([sys.executable, "-m", "fusion.cli", "filter", str(junk), "--out", str(tmp_path / "j.nav")],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2 and "junk.tlog" in r.stderr and "no IMU" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "j.nav").exists()
    good = tmp_path / "good.tlog"
    M.replay(short_flight, f"udp://127.0.0.1:{free_udp_port()}", speed=0, tlog=good)
    data = bytearray(good.read_bytes())
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(bytes(data[: len(data) // 2 + 17]))
    half = read_log(cut)
    assert 0.45 * len(short_flight.imu) < len(half.imu) < 0.55 * len(short_flight.imu)
    bad = tmp_path / "bad.tlog"
    for i in range(1000, len(data) - 1000, 997):          # flip one byte every ~1 kB
        data[i] ^= 0x5A
    bad.write_bytes(bytes(data))
    got = read_log(bad)
    n_bad = len(range(1000, len(data) - 1000, 997))
    assert len(short_flight.imu) - n_bad - 5 <= len(got.imu) < len(short_flight.imu)
    assert got.meta["stream"]["junk_bytes"] > 0
    k = np.searchsorted(short_flight.imu.t, got.imu.t - 5e-7)
    assert np.all(np.abs(short_flight.imu.t[k] - got.imu.t) <= 1e-6)      # no invented samples
