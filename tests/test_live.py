"""The live estimator (issue 13 section 2): ``fusion online --source URL`` on real loopback UDP
fed by ``fusion replay`` / pymavlink, against the file-based run on the ``.tlog`` of the
packets it received; packet faults, a GNSS gap, SIGINT and a sender restart.

The log is the sample flight (2 min, 200 Hz IMU, 1 Hz GNSS: 60 s at rest, then driving with
two turns), set up as a stream carries it (no config: the tactical grade preset, the lever
arm given); replays at ``--speed 0``.
"""
from __future__ import annotations

import copy
import functools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fusion.live_sources import free_udp_port

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "data" / "sample_flight" / "config.yaml"
LEVER = [1.2, 0.1, -0.9]                    # the sample flight's antenna lever arm [m]
GAP = (300092.0, 300112.0)                  # 20 s without GNSS (straight, then a turn out)
SET = ["--grade", "tactical", "--set", "antlever=[1.2,0.1,-0.9]", "--lag", "10"]
READER = ["--reader", "process"]            # the senders run at --speed 0: bursts



def _env():
    return dict(os.environ, PYTHONPATH=str(ROOT))


def _cli(*args) -> list:
    return [sys.executable, "-m", "fusion.cli", *map(str, args)]


def _receiver(tmp, name, port, *extra, idle=True):
    """Start ``fusion online --source udp://...``; returns (process, paths) once it listens."""
    out = dict(nav=tmp / f"{name}.nav", ndjson=tmp / f"{name}.ndjson", tlog=tmp / f"{name}.tlog",
               err=tmp / f"{name}.err")
    args = _cli("online", "--source", f"udp://127.0.0.1:{port}", "--out", out["nav"], "--tlog", out["tlog"], *SET,
                *READER, *extra)
    if idle:
        args += ["--idle-timeout", "1.5"]
    p = subprocess.Popen(args, cwd=ROOT, env=_env(), stdout=open(out["ndjson"], "w"), stderr=open(out["err"], "w"))
    t0 = time.time()
    while "listening" not in out["err"].read_text():
        assert p.poll() is None, out["err"].read_text()
        assert time.time() - t0 < 60, "receiver did not start"
        time.sleep(0.05)
    return p, out


def _replay(port, faults=None):
    args = _cli("replay", CONFIG, "--to", f"udp://127.0.0.1:{port}", "--speed", "0", "--quiet")
    if faults:
        args += ["--faults", faults]
    subprocess.run(args, cwd=ROOT, env=_env(), check=True, timeout=120)


def _records(path):
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


@functools.lru_cache(maxsize=1)
def _fixes():
    from fusion import pipeline
    return pipeline.load(CONFIG)[0].gnss


def _held_score(nav):
    """Horizontal antenna error [m] at the fixes withheld in the gap: (RMS, max)."""
    from fusion.io.navfile import read_nav
    from fusion.validate import antenna_distance
    g = _fixes()
    held = g.select((g.t >= GAP[0]) & (g.t < GAP[1]))
    inside, d = antenna_distance(read_nav(nav), held, np.array(LEVER))
    assert inside.sum() == len(held) == 20
    return float(np.sqrt(np.mean(d ** 2))), float(np.max(d))


def _metres(a, b):
    """Largest position difference [m] between two lists of keyframe records."""
    lat = np.radians([r["lat"] for r in a]) - np.radians([r["lat"] for r in b])
    lon = np.radians([r["lon"] for r in a]) - np.radians([r["lon"] for r in b])
    h = np.array([r["h"] for r in a]) - np.array([r["h"] for r in b])
    return float(np.max(np.abs(np.r_[6.4e6 * lat, 6.4e6 * lon, h])))


@pytest.fixture(scope="module")
def gap_stream(tmp_path_factory):
    """The sample flight with a 20 s GNSS gap over real UDP (the reference of the fault runs)."""
    tmp = tmp_path_factory.mktemp("live")
    port = free_udp_port()
    p, out = _receiver(tmp, "gap", port)
    _replay(port, f"gnss_gap={GAP[0]}:{GAP[1]}")
    assert p.wait(timeout=120) == 0, out["err"].read_text()
    return tmp, out


def test_stream_equals_the_file_run_on_its_tlog(gap_stream, capsys):
    """What the receiver estimated live equals ``fusion online --source`` on the .tlog of the
    packets it received (keyframe records and the full-rate .nav), and the estimate holds the
    fixes it saw (a tactical IMU with 5 cm fixes: within a few decimetres)."""
    tmp, out = gap_stream
    live = _records(out["ndjson"])
    from fusion.cli import main                     # the same command, in this process
    assert main(["online", "--source", str(out["tlog"]), "--out", str(tmp / "file.nav"), "--quiet", *SET]) == 0
    file = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert len(live) == len(file) > 100             # a keyframe per second over ~2 min
    assert [x["t"] for x in live] == [x["t"] for x in file]
    assert _metres(live, file) <= 1e-6
    assert max(abs(a - b) for x, y in zip(live, file) for a, b in zip(x["vel_ned"], y["vel_ned"])) <= 1e-6
    from fusion.io.navfile import read_nav
    a, b = read_nav(out["nav"]), read_nav(tmp / "file.nav")
    assert len(a.t) == len(b.t) > 20000
    assert np.max(np.abs(a.lat - b.lat)) * 6.4e6 <= 1e-6 and np.max(np.abs(a.h - b.h)) <= 1e-6
    # every packet arrived (loopback; the reader process keeps up with a full-speed sender)
    assert "24000 IMU, 100 GNSS records" in out["err"].read_text()
    # the causal estimate at the fixes it saw, after the 60 s at rest: the fix noise (5 cm)
    # and the IMU's drift between 1 Hz fixes
    from fusion.validate import antenna_distance
    g = _fixes()
    seen = g.select((g.t > 300061) & ((g.t < GAP[0]) | (g.t >= GAP[1] + 3)))
    _, d = antenna_distance(read_nav(out["nav"]), seen, np.array(LEVER))
    assert np.nanmax(d) < 0.5


def test_faulty_stream_keeps_running_and_scores_as_the_clean_one(gap_stream, tmp_path):
    """5 % of the packets dropped, 2 % duplicated and 2 % swapped with a neighbour, on top of
    the same GNSS gap: the jitter buffer drops and counts the duplicates and late packets,
    the run goes through, and its error at the fixes withheld in the gap stays within 20 % of
    the fault-free stream's (a dropped IMU packet's interval is covered by the next mean
    rate: a 5 % thinning of a smooth drive's samples)."""
    _, ref = gap_stream
    port = free_udp_port()
    p, out = _receiver(tmp_path, "faulty", port)
    _replay(port, f"drop=0.05,duplicate=0.02,reorder=0.02,gnss_gap={GAP[0]}:{GAP[1]}")
    assert p.wait(timeout=120) == 0, out["err"].read_text()
    err = out["err"].read_text()
    dup = int(err.split(" duplicates")[0].rsplit(" ", 1)[-1])
    late = int(err.split(" late")[0].rsplit(" ", 1)[-1])
    n_imu = int(err.split(" IMU,")[0].rsplit(" ", 1)[-1])
    # duplicates dropped and counted; the swapped neighbours are 5 ms apart, inside the
    # 0.2 s jitter buffer: put back in order, none late; ~5 % of the IMU packets missing
    assert dup > 0 and late == 0
    assert 0.93 * 24000 < n_imu < 0.97 * 24000
    rms0, max0 = _held_score(ref["nav"])
    rms1, max1 = _held_score(out["nav"])
    assert rms0 < 2.0                   # a 20 s outage of a tactical IMU: metres at most
    assert abs(rms1 - rms0) <= 0.2 * rms0 and abs(max1 - max0) <= 0.2 * max0


def test_sender_restart_and_sigint(gap_stream, tmp_path):
    """A sender stops after 80 s of the log and restarts from its beginning (a rebooted
    autopilot replaying): the receiver drops what it already had as late packets and goes on;
    Ctrl-C then ends it with a complete .nav, the same as the uninterrupted stream's."""
    from fusion import pipeline
    from fusion.io.mavlink import Faults, replay
    from fusion.io.navfile import read_nav
    _, ref = gap_stream
    fl, _, _ = pipeline.load(CONFIG)
    first = copy.copy(fl)
    first.imu = fl.imu.slice(-np.inf, 300080.0)
    first.gnss = fl.gnss.select(fl.gnss.t <= 300080.0)
    port = free_udp_port()
    p, out = _receiver(tmp_path, "restart", port, idle=False)
    gap = Faults(gnss_gap=GAP)
    replay(first, f"udp://127.0.0.1:{port}", speed=0, faults=gap)
    time.sleep(0.5)
    replay(fl, f"udp://127.0.0.1:{port}", speed=0, faults=gap)     # restarted from the beginning
    n_ref = len(_records(ref["ndjson"]))
    t0 = time.time()
    # hang guards only (a loaded machine processes the stream slower; nothing is timed)
    while len(_records(out["ndjson"])) < n_ref - 1 and time.time() - t0 < 300:   # the last waits for the end
        time.sleep(0.2)
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=180) == 0, out["err"].read_text()
    assert "(interrupted)" in out["err"].read_text()
    a, b = read_nav(out["nav"]), read_nav(ref["nav"])
    assert len(a.t) == len(b.t) and a.t[-1] > 300119.9
    assert np.max(np.abs(a.lat - b.lat)) * 6.4e6 <= 1e-6 and np.max(np.abs(a.h - b.h)) <= 1e-6
    assert Path(str(out["nav"]).replace(".nav", "_std.txt")).is_file()
