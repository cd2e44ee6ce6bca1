#!/usr/bin/env python3
"""The live estimator's latency and speed (issue 13 section 2): ``fusion replay`` sends a log as
MAVLink over loopback UDP, the live estimator (``fusion online --source udp://...``, run in
this process) receives it.

1. Real pace (``--speed 1``): for every keyframe, the time from the arrival of the packet that
   completed it (stamped by the reader process on receipt) to its NDJSON line written:
   p50 / p99 / max, after the set-up's catch-up; the smoother update alone; the age of the
   estimate in log time (newest record received minus the keyframe's time: the jitter buffer
   plus the wait that makes a keyframe final).
2. As fast as possible (``--speed 0``): real-time factor = log seconds / wall seconds from the
   first packet to the last estimate (network, decoding, set-up and estimation), and the same
   for the ``.tlog`` of the packets fed from a file (no network).

The default log is a simulated car drive (200 Hz consumer IMU, 1 Hz GNSS; ``fusion simulate``)
of ``--minutes`` plus the set-up; ``--log`` takes any log or config fusion reads.

Usage::

    python scripts/bench_live.py [--minutes 10] [--log PATH] [--lag 10] [--grade consumer] [--rt-priority N]
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from fusion.live_sources import free_udp_port  # noqa: E402



def _load(log):
    from fusion.io.detect import read_log
    from fusion.pipeline import is_config, load
    return load(log)[0] if is_config(log) else read_log(log)


def send(log, port: int, speed: float, seconds: float | None, tlog=None):
    """The sender (a child process): ``log`` cut to its first ``seconds`` as MAVLink."""
    from fusion.io.mavlink import replay
    fl = _load(log)
    if seconds is not None:
        t1 = fl.imu.t0 + seconds
        fl = copy.copy(fl)
        fl.imu = fl.imu.slice(-np.inf, t1)
        if fl.gnss is not None:
            fl.gnss = fl.gnss.select(fl.gnss.t <= t1)
    res = replay(fl, f"udp://127.0.0.1:{port}", speed=speed, tlog=tlog)
    print(json.dumps(res), file=sys.stderr)


class Sink:
    """NDJSON lines to a file; the arrival-to-written time of each."""

    def __init__(self, path, live, decoder):
        self.fh = open(path, "w")
        self.live, self.decoder = live, decoder
        self.lat, self.t, self.age = [], [], []

    def __call__(self, rec):
        self.fh.write(json.dumps(rec, separators=(",", ":")) + "\n")
        self.fh.flush()
        self.lat.append(time.perf_counter() - self.live._t_arrival)
        self.t.append(rec["t"])
        newest = self.live._clock(np.array([self.decoder._newest]))[0]     # newest packet received
        self.age.append(newest - rec["t"])


def receive(log, speed, seconds, lag, grade, out_dir, name, reader="direct", rt_priority=None):
    """One replay into the live estimator; returns its figures."""
    from fusion.live import LiveEstimator
    from fusion.io.mavlink import MavlinkDecoder
    from fusion.live_sources import realtime_priority, run_udp, write_tlog
    if rt_priority:
        realtime_priority(rt_priority)
    port = free_udp_port()
    live = LiveEstimator(name, grade=grade, lag=lag)
    dec = MavlinkDecoder()
    sink = Sink(out_dir / f"{name}.ndjson", live, dec)
    live.emit = sink
    received: list = []
    proc = []

    def ready():
        proc.append(subprocess.Popen([sys.executable, __file__, "--send", str(log), "--port", str(port), "--speed",
                                      str(speed), "--sent-tlog", str(out_dir / f"{name}_sent.tlog")]
                                     + (["--seconds", str(seconds)] if seconds else []),
                                     cwd=ROOT, stderr=subprocess.PIPE, text=True))
    try:
        run_udp(f"udp://127.0.0.1:{port}", live, idle_timeout=2.0, tlog=received, decoder=dec, ready=ready,
                reader=reader)
    finally:
        if rt_priority:         # back to the ordinary policy for the rest (close, the next run)
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    traj = live.close()
    t_end = time.perf_counter() - 2.0          # the idle wait is not work
    err = proc[0].communicate()[1]
    sent = json.loads(err.strip().splitlines()[-1])
    write_tlog(out_dir / f"{name}.tlog", received)
    span = float(traj.t[-1] - traj.t[0]) if traj is not None else 0.0
    setup_end = live.t_setup + 1.0             # the keyframes of the catch-up are not live ...
    k = np.asarray(sink.t) > setup_end
    # ... nor those whose packets queued in the socket while the set-up and the catch-up ran
    # (seconds on a loaded machine): from the first keyframe fed within 5 ms of its arrival on
    parts = 1e3 * np.asarray(live.timing)[-len(sink.t):]
    first = np.flatnonzero(k & (parts[:, 3] < 5.0))
    k &= np.arange(len(k)) >= (first[0] if len(first) else len(k))
    st = traj.meta["stats"]
    return dict(name=name, sent=sent["packets"], imu=dec.counts.imu, gnss=dec.counts.gnss, late=dec.counts.late,
                duplicates=dec.counts.duplicates, keyframes=len(sink.t), span=span,
                wall=t_end - live.t_first_arrival, lat=1e3 * np.asarray(sink.lat)[k], age=np.asarray(sink.age)[k],
                update=np.asarray(st["update_ms"]), resets=len(st.get("resets", [])),
                parts=parts[k], setup=live.t_setup - live.problem.kf_t[0], backlog=int(np.sum(np.asarray(sink.t) > setup_end)
                                                                                       - np.sum(k)))


def file_rtf(tlog, lag, grade):
    from fusion.live import LiveEstimator
    from fusion.live_sources import run_tlog
    live = LiveEstimator(str(tlog), grade=grade, lag=lag, emit=lambda r: None)
    t = time.perf_counter()
    run_tlog(tlog, live)
    traj = live.close()
    return float(traj.t[-1] - traj.t[0]) / (time.perf_counter() - t)


def _pct(a):
    a = np.asarray(a, float)
    if not len(a):
        return "n/a"
    return f"p50 {np.percentile(a, 50):.2f}  p99 {np.percentile(a, 99):.2f}  max {a.max():.2f}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="minutes of log streamed at real pace")
    ap.add_argument("--log", default=None, help="log or config to replay (default: a simulated 200 Hz car drive)")
    ap.add_argument("--lag", type=float, default=10.0, help="fixed-lag window [s] (0: iSAM2)")
    ap.add_argument("--grade", default="consumer")
    ap.add_argument("--skip-real-pace", action="store_true")
    ap.add_argument("--skip-speed0", action="store_true", help="no real-time factor run")
    ap.add_argument("--reader", default="direct", choices=["direct", "process"],
                    help="UDP reader at real pace (speed 0 always uses the buffering process)")
    ap.add_argument("--rt-priority", type=int, default=None, metavar="N",
                    help="run the receiver under SCHED_FIFO at priority N at real pace (fusion online --rt-priority)")
    ap.add_argument("--send", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--speed", type=float, default=1.0, help=argparse.SUPPRESS)
    ap.add_argument("--seconds", type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--sent-tlog", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.send:
        return send(a.send, a.port, a.speed, a.seconds, a.sent_tlog)
    lag = a.lag or None
    tmp = Path(tempfile.mkdtemp(prefix="bench_live_"))
    seconds = 60.0 * a.minutes + 35.0            # the set-up's 30 s come first
    log = a.log
    if log is None:
        subprocess.run([sys.executable, "-m", "fusion.cli", "simulate", "--profile", "car", "--grade", "consumer",
                        "--duration", str(seconds + 5), "--out", str(tmp / "sim")], cwd=ROOT, check=True,
                       stdout=subprocess.DEVNULL)
        log = tmp / "sim" / "config.yaml"
    fl = _load(log)
    print(f"log {log}: IMU {fl.imu.rate:.0f} Hz, {len(fl.gnss) if fl.gnss is not None else 0} GNSS fixes, "
          f"{fl.imu.t[-1] - fl.imu.t0:.0f} s; streamed {min(seconds, fl.imu.t[-1] - fl.imu.t0):.0f} s; "
          f"{'fixed lag %g s' % lag if lag else 'iSAM2'}")
    print(f"load average at the start {' '.join(f'{x:.1f}' for x in os.getloadavg())} ({os.cpu_count()} cores)")
    runs = [] if a.skip_real_pace else [("real pace", 1.0)]
    if not a.skip_speed0:
        runs.append(("speed 0", 0.0))
    for label, speed in runs:
        r = receive(log, speed, seconds, lag, a.grade, tmp, label.replace(" ", "_"),
                    a.reader if speed > 0 else "process", a.rt_priority if speed > 0 else None)
        rt = f", SCHED_FIFO {a.rt_priority}" if a.rt_priority and speed > 0 else ""
        print(f"\n[{label}{', ' + a.reader + ' reader' + rt if speed > 0 else ', process reader'}] {r['sent']} packets sent, {r['imu']} IMU + {r['gnss']} GNSS records decoded "
              f"({r['late']} late, {r['duplicates']} duplicates); {r['keyframes']} keyframes, {r['resets']} resets")
        if speed > 0:
            print(f"  arrival -> NDJSON written [ms]   {_pct(r['lat'])}   (n={len(r['lat'])}, after the set-up "
                  f"at {r['setup']:.0f} s of data, its catch-up and {r['backlog']} keyframes of the backlog)")
            print(f"  smoother update [ms]           {_pct(r['update'])}")
            labels = ("problem extend", "keyframe solve (predict, factors, update, read)",
                      "record (marginal sigmas, output dict)", "arrival to feed (socket, decoding, jitter buffer)",
                      "feed to step, less the extend (records in, schedule, grow)",
                      "after the line (step's rest, smoothed output; off the latency)")
            for j, part in zip(range(r["parts"].shape[1]), labels):
                print(f"  {part} [ms]: {_pct(r['parts'][:, j])}")
            print(f"  estimate age in log time [s]   {_pct(r['age'])}   (newest packet received minus the keyframe: jitter buffer + keyframe finality)")
        else:
            print(f"  real-time factor (UDP, first packet to last estimate): {r['span'] / r['wall']:.1f}x "
                  f"({r['span']:.0f} s of log in {r['wall']:.1f} s)")
            print(f"  real-time factor (every packet sent, from the sender's .tlog, no network): "
                  f"{file_rtf(tmp / (label.replace(' ', '_') + '_sent.tlog'), lag, a.grade):.1f}x")
    print(f"\n(outputs in {tmp}; load average {' '.join(f'{x:.1f}' for x in os.getloadavg())})")


if __name__ == "__main__":
    main()
