"""Where the live estimator's records come from, and where its estimates go.

Sources (``fusion online --source URL``):

* ``udp://HOST:PORT`` / ``udpin:HOST:PORT``: MAVLink datagrams received through pymavlink's
  UDP connection (``HIGHRES_IMU`` / ``SCALED_IMU`` / ``RAW_IMU``, ``GPS_RAW_INT``), one frame
  per datagram as autopilots and ``fusion replay`` send them;
* ``FILE.tlog``: the frames of a telemetry log, fed one by one exactly as if they had
  arrived in that order (so a ``.tlog`` of the received packets, ``--tlog``, reproduces a
  live run);
* ``-`` (stdin) or ``tcp://HOST:PORT``: i2Nav text lines as they arrive: 7 columns
  ``t dtheta(3) [rad] dvel(3) [m/s]`` an IMU increment, 13 columns ``t lat lon [deg] h [m]
  std(3) [m] vel_ned(3) [m/s] vel_std(3) [m/s]`` a GNSS fix; an optional first token
  ``IMU`` / ``GNSS`` names the kind (needed for 7-column GNSS lines without velocity).

Every source goes through a :class:`~fusion.io.mavlink.MavlinkDecoder`-style jitter buffer
(duplicates and late records dropped and counted, records released in time order).
Estimates go out as NDJSON lines (:class:`NdjsonSink`: stdout, or UDP datagrams with
``--emit udp://HOST:PORT``).
"""
from __future__ import annotations

import json
import os
import socket
import struct
import sys
import time
from pathlib import Path

import numpy as np

from fusion import gnssprep
from fusion.errors import InputError
from fusion.io.detect import read_log
from fusion.io.mavlink import UNKNOWN_VD_STD, MavlinkDecoder, connection_string
from fusion.io.textparse import atomic_write

RCVBUF = 4 << 20            #: receive buffer asked for the UDP socket [bytes] (kernel-capped)


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on ``host`` that is free now (bound once and released), for a loopback
    sender / receiver pair (tests, benchmarks)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def realtime_priority(priority: int) -> None:
    """Run this process under the real-time FIFO policy (``SCHED_FIFO``) at ``priority``
    (1-99): a packet's wake-up then preempts the ordinary (``SCHED_OTHER``) processes at once
    instead of waiting for a scheduler tick (4 ms at 250 Hz) behind them, which on a shared
    machine is most of the tail from a packet to its estimate. The estimator sleeps between
    packets (a few per cent of one core at 200 Hz), so it cannot starve the others. Needs
    root or ``CAP_SYS_NICE``; raises :class:`~fusion.errors.InputError` otherwise."""
    if not 1 <= int(priority) <= 99:
        raise InputError(f"--rt-priority {priority}: expected 1..99")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (AttributeError, OSError) as err:
        raise InputError(f"--rt-priority {priority}: the real-time policy was refused ({err}); it needs root or "
                         f"CAP_SYS_NICE") from None


def split_tlog(data: bytes):
    """The frames of a ``.tlog`` (8-byte stamp, then one MAVLink v1 / v2 frame) in file order,
    as ``(stamp_us, frame bytes)``; bytes that start no frame are skipped (the decoder's
    checksum test then drops a corrupted frame)."""
    out = []
    i, n = 0, len(data)
    while i + 8 < n:
        magic = data[i + 8]
        if magic == 0xFE and i + 9 < n:
            ln = data[i + 9] + 8
        elif magic == 0xFD and i + 10 < n:
            ln = data[i + 9] + 12 + (13 if data[i + 10] & 1 else 0)
        else:
            i += 1
            continue
        out.append((struct.unpack(">Q", data[i:i + 8])[0], data[i + 8:i + 8 + ln]))
        i += 8 + ln
    return out


class LineDecoder(MavlinkDecoder):
    """i2Nav text lines to IMU rate records and GNSS rows, through the same jitter buffer."""

    def __post_init__(self):
        super().__post_init__()
        self._t_prev = None
        self.bad_lines = 0

    def feed(self, data: bytes) -> None:
        for line in data.decode("ascii", "replace").splitlines():
            self.feed_line(line)

    def feed_line(self, line: str) -> None:
        tok = line.split()
        if not tok or tok[0].startswith("#"):
            return
        kind = None
        if tok[0].upper() in ("IMU", "GNSS"):
            kind, tok = tok[0].upper(), tok[1:]
        try:
            v = np.array([float(x) for x in tok])
        except ValueError:
            self.bad_lines += 1
            return
        if kind is None:
            kind = {7: "IMU", 8: "IMU", 13: "GNSS"}.get(len(v))
        if kind == "IMU" and len(v) in (7, 8):
            t = float(v[0])
            if self._t_prev is not None and t > self._t_prev:
                dt = t - self._t_prev
                self._push("imu", t, (t, tuple(v[1:4] / dt), tuple(v[4:7] / dt)))
            if self._t_prev is None or t > self._t_prev:
                self._t_prev = t
        elif kind == "GNSS" and len(v) in (7, 13):
            deg = np.pi / 180.0
            vel = v[7:10] if len(v) == 13 else np.zeros(3)
            vs = v[10:13] if len(v) == 13 else np.full(3, UNKNOWN_VD_STD)
            row = (float(v[0]), v[1] * deg, v[2] * deg, v[3], *v[4:7], *vel, *vs)
            self._push("gnss", float(v[0]), tuple(float(x) for x in row))
        else:
            self.bad_lines += 1


class NdjsonSink:
    """Keyframe records as NDJSON: one line per record to ``stream`` (default stdout) or one
    UDP datagram each to ``udp://HOST:PORT``."""

    def __init__(self, url: str | None = None, stream=None):
        self.sock = self.addr = None
        self.stream = stream if stream is not None else sys.stdout
        if url:
            if not url.startswith("udp://"):
                raise InputError(f"--emit {url!r}: expected udp://HOST:PORT")
            host, _, port = url[len("udp://"):].rpartition(":")
            try:
                self.addr = (host or "127.0.0.1", int(port))
            except ValueError:
                raise InputError(f"--emit {url!r}: expected udp://HOST:PORT") from None
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def __call__(self, rec: dict):
        line = json.dumps(rec, separators=(",", ":"))
        if self.sock is not None:
            self.sock.sendto(line.encode(), self.addr)
        else:
            self.stream.write(line + "\n")
            self.stream.flush()

    def close(self):
        if self.sock is not None:
            self.sock.close()


def _feed(decoder, live, data: bytes, t_arrival: float):
    decoder.feed(data)
    live.feed(decoder.ready(), t_arrival)


def run_tlog(path, live, decoder: MavlinkDecoder | None = None):
    """Feed the frames of ``path`` one by one (as datagrams) to ``live``; returns the decoder."""
    p = Path(path)
    if not p.is_file():
        raise InputError("no such file", path)
    decoder = decoder or MavlinkDecoder()
    for _, frame in split_tlog(p.read_bytes()):
        _feed(decoder, live, frame, time.perf_counter())
    live.feed(decoder.drain(), time.perf_counter())
    return decoder


def _udp_socket(url: str):
    """pymavlink's UDP listening connection for ``udp://HOST:PORT`` / ``udpin:HOST:PORT``
    with a large receive buffer; returns ``(connection, socket)``."""
    from pymavlink import mavutil

    if url.startswith("udpout:") or url.startswith("tcp"):
        raise InputError(f"--source {url!r}: listen with udp://HOST:PORT or udpin:HOST:PORT")
    conn = mavutil.mavlink_connection(connection_string(url, listen=True))
    sock = conn.port
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
    except OSError:
        pass
    return conn, sock


def _reader_process(url: str, pipe, stop):
    """Child process of :func:`run_udp`: take the datagrams off the socket as they come,
    stamped on arrival (``time.perf_counter`` is the system's monotonic clock, shared with
    the parent), and hand them over in batches by a sender thread, so that neither the
    parent's long steps (the set-up, a GTSAM update holding the GIL) nor a full pipe ever
    keep this loop from the socket."""
    import collections
    import select
    import signal
    import threading
    signal.signal(signal.SIGINT, signal.SIG_IGN)        # Ctrl-C is the parent's to handle
    conn, sock = _udp_socket(url)
    sock.setblocking(False)
    pending: collections.deque = collections.deque()
    have = threading.Condition()

    def sender():
        while True:
            with have:
                while not pending and not stop.is_set():
                    have.wait(0.1)
                batch = list(pending)
                pending.clear()
            if batch:
                pipe.send(batch)
            elif stop.is_set():
                return

    th = threading.Thread(target=sender, daemon=True)
    th.start()
    pipe.send("ready")
    while not stop.is_set():
        r, _, _ = select.select([sock], [], [], 0.1)
        if not r:
            continue
        got = []
        while True:
            try:
                data = sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                break
            got.append((time.perf_counter(), int(time.time() * 1e6), data))
        with have:
            pending.extend(got)
            have.notify()
    conn.close()


def _direct_datagrams(url: str, stop_after, ready):
    """Datagrams read on this thread, each with its kernel arrival time (``SO_TIMESTAMPNS``,
    turned into ``time.perf_counter`` units) and Unix microseconds; ``stop_after()`` is asked
    after every quiet 0.1 s."""
    conn, sock = _udp_socket(url)
    so_ts = getattr(socket, "SO_TIMESTAMPNS", 35)
    try:
        sock.setsockopt(socket.SOL_SOCKET, so_ts, 1)
    except OSError:
        so_ts = None
    sock.settimeout(0.1)
    if ready is not None:
        ready()
    try:
        while True:
            try:
                data, anc, _, _ = sock.recvmsg(65535, 64)
            except (socket.timeout, BlockingIOError):
                if stop_after():
                    return
                continue
            now_perf, now_unix = time.perf_counter(), time.time()
            t_arr = now_perf
            for level, kind, raw in anc:
                if so_ts is not None and level == socket.SOL_SOCKET and kind == so_ts and len(raw) >= 16:
                    sec, nsec = struct.unpack("qq", raw[:16])
                    t_arr = now_perf - max(now_unix - (sec + 1e-9 * nsec), 0.0)
            yield t_arr, int(now_unix * 1e6), data
    finally:
        conn.close()


def run_udp(url: str, live, idle_timeout: float | None = None, tlog: list | None = None,
            decoder: MavlinkDecoder | None = None, ready=None, reader: str = "direct"):
    """Receive MAVLink datagrams on ``url`` until SIGINT (KeyboardInterrupt, after which the
    records received are still fed) or ``idle_timeout`` seconds without data after the first.

    ``reader="direct"`` (default): this thread reads the socket (4 MB receive buffer: ~30 s
    of a 200 Hz link while the set-up runs), arrival stamped by the kernel; ``"process"``:
    :func:`run_udp_buffered` (a burst faster than the estimator, e.g. ``replay --speed 0``).
    Datagrams are decoded and estimated one at a time in arrival order, as a ``.tlog`` of
    them is replayed. ``tlog``: a list the datagrams are appended to (``(stamp_us, bytes)``);
    ``ready``: called once the socket listens. Returns the decoder."""
    if reader == "process":
        return run_udp_buffered(url, live, idle_timeout, tlog, decoder, ready)
    if reader != "direct":
        raise InputError(f"--reader {reader!r}: direct or process")
    if url.startswith("udpout:") or url.startswith("tcp"):
        raise InputError(f"--source {url!r}: listen with udp://HOST:PORT or udpin:HOST:PORT")
    decoder = decoder or MavlinkDecoder()
    state = {"got": False, "t_last": time.perf_counter()}

    def stop_after():
        return state["got"] and idle_timeout is not None and time.perf_counter() - state["t_last"] > idle_timeout
    try:
        for t_arr, stamp, data in _direct_datagrams(url, stop_after, ready):
            if tlog is not None:
                tlog.append((stamp, data))
            _feed(decoder, live, data, t_arr)
            state["got"], state["t_last"] = True, time.perf_counter()
    finally:
        live.feed(decoder.drain(), time.perf_counter())
    return decoder


def run_udp_buffered(url: str, live, idle_timeout: float | None = None, tlog: list | None = None,
                     decoder: MavlinkDecoder | None = None, ready=None):
    """Receive MAVLink datagrams on ``url`` until SIGINT (KeyboardInterrupt, after which the
    records received are still fed) or ``idle_timeout`` seconds without data after the first.

    A reader process (:func:`_reader_process`) takes the datagrams off the socket, stamped on
    arrival, so a burst (a sender at full speed, the set-up's catch-up) waits in memory
    rather than overflowing the kernel's buffer; this process decodes and estimates them in
    arrival order (one datagram at a time, as a ``.tlog`` of them is replayed).
    ``tlog``: a list the datagrams are appended to (``(stamp_us, bytes)``); ``ready``: called
    once the socket listens. Returns the decoder."""
    import multiprocessing as mp
    if url.startswith("udpout:") or url.startswith("tcp"):
        raise InputError(f"--source {url!r}: listen with udp://HOST:PORT or udpin:HOST:PORT")
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    stop = ctx.Event()
    proc = ctx.Process(target=_reader_process, args=(url, child, stop), daemon=True)
    proc.start()
    decoder = decoder or MavlinkDecoder()
    try:
        if not parent.poll(30.0) or parent.recv() != "ready":
            raise InputError(f"--source {url!r}: could not listen")
        if ready is not None:
            ready()
        got = False
        t_last = time.perf_counter()
        while True:
            if not parent.poll(0.1):
                if not proc.is_alive():
                    raise InputError(f"--source {url!r}: the receiver stopped (is the port in use?)")
                if got and idle_timeout is not None and time.perf_counter() - t_last > idle_timeout:
                    break
                continue
            for t_arr, stamp, data in parent.recv():
                if tlog is not None:
                    tlog.append((stamp, data))
                _feed(decoder, live, data, t_arr)
            got, t_last = True, time.perf_counter()
    finally:
        stop.set()
        proc.join(2.0)
        if proc.is_alive():
            proc.terminate()
        live.feed(decoder.drain(), time.perf_counter())
    return decoder


def run_lines(url: str, live, idle_timeout: float | None = None, ready=None):
    """i2Nav text lines from stdin (``-``) or a TCP server ``tcp://HOST:PORT`` (connected to);
    returns the decoder."""
    dec = LineDecoder()
    if url == "-":
        if ready is not None:
            ready()
        for line in sys.stdin:
            dec.feed_line(line)
            live.feed(dec.ready(), time.perf_counter())
        live.feed(dec.drain(), time.perf_counter())
        return dec
    host, _, port = url[len("tcp://"):].rpartition(":")
    try:
        s = socket.create_connection((host or "127.0.0.1", int(port)), timeout=10.0)
    except (OSError, ValueError) as err:
        raise InputError(f"--source {url!r}: cannot connect ({err})") from None
    if ready is not None:
        ready()
    buf = b""
    try:
        s.settimeout(idle_timeout)
        while True:
            try:
                chunk = s.recv(65536)
            except socket.timeout:
                break
            if not chunk:
                break
            buf += chunk
            *lines, buf = buf.split(b"\n")
            t_arr = time.perf_counter()
            for ln in lines:
                dec.feed_line(ln.decode("ascii", "replace"))
            live.feed(dec.ready(), t_arr)
    finally:
        s.close()
        if buf.strip():
            dec.feed_line(buf.decode("ascii", "replace"))
        live.feed(dec.drain(), time.perf_counter())
    return dec


def write_tlog(path, datagrams):
    """The received datagrams as a ``.tlog`` (atomic)."""
    with atomic_write(path) as fh:
        fh.write(b"".join(struct.pack(">Q", s) + d for s, d in datagrams))


def flight_records(flight):
    """A recorded :class:`~fusion.types.Flight` as the records a live link would deliver, in
    time order: ``("imu", (t, w, f))`` mean rates per interval, ``("gnss", row)`` fixes in the
    :func:`~fusion.io.mavlink.decode_gps` layout (radians, SI; a fix without velocity gets
    zero velocity with :data:`~fusion.io.mavlink.UNKNOWN_VD_STD`)."""
    imu, g = flight.imu, flight.gnss
    dt = imu.dt
    w = imu.dtheta / dt[:, None]
    f = imu.dvel / dt[:, None]
    recs = [(float(t), 0, ("imu", (float(t), tuple(a), tuple(b)))) for t, a, b in zip(imu.t, w.tolist(), f.tolist())]
    if g is not None and len(g):
        n = len(g)
        vn = g.vel_n if g.vel_n is not None else np.zeros((n, 3))
        vs = g.vel_std if g.vel_std is not None else np.full((n, 3), UNKNOWN_VD_STD)
        rows = np.column_stack([g.t, g.lat, g.lon, g.h, g.pos_std, vn, vs])
        recs += [(float(r[0]), 1, ("gnss", tuple(r))) for r in rows.tolist()]
    recs.sort(key=lambda x: (x[0], x[1]))
    return [r[2] for r in recs]


def run_flight(flight, live):
    """Feed a recorded flight to ``live`` record by record, as a link would (the set-up and
    every keyframe then see only the data before them)."""
    for rec in flight_records(flight):
        live.feed([rec], time.perf_counter())


def log_meta(flight) -> dict:
    """What a reader knows about a log that a stream does not carry and the set-up uses (the
    lever arm, where the GNSS sigmas come from)."""
    keep = ("antlever", "gnss_std_source", "gps_week", "sensor", "vehicle")
    return {k: flight.meta[k] for k in keep if k in flight.meta}


def run_source(url: str, live, idle_timeout: float | None = None, tlog=None, ready=None, reader: str = "direct"):
    """Dispatch ``--source``: a ``.tlog`` file, UDP MAVLink, or i2Nav lines (``-``, tcp://)."""
    if url == "-" or url.startswith("tcp://"):
        return run_lines(url, live, idle_timeout, ready)
    if url.startswith("udp://") or url.startswith("udpin:") or url.startswith("udpout:"):
        return run_udp(url, live, idle_timeout, tlog, ready=ready, reader=reader)
    if Path(url).suffix.lower() == ".tlog":
        if ready is not None:
            ready()
        return run_tlog(url, live)
    if Path(url).exists():
        # any other log: its records in time order through the live estimator (the causal
        # set-up and growth of a live run); stated receiver delays removed first
        fl = read_log(url)
        if fl.gnss is not None and len(fl.gnss):
            fl.gnss, _ = gnssprep.undelay(fl.gnss, fl.meta)
        live.meta = log_meta(fl)
        if ready is not None:
            ready()
        run_flight(fl, live)
        return MavlinkDecoder()
    raise InputError(f"--source {url!r}: expected udp://HOST:PORT, udpin:HOST:PORT, a .tlog or other log file, "
                     f"- or tcp://HOST:PORT")
