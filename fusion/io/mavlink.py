"""MAVLink as IMU and GNSS input: live streams, telemetry logs (``.tlog``), and replay.

Messages used (MAVLink common dialect, read and written with `pymavlink
<https://github.com/ArduPilot/pymavlink>`_):

* IMU: ``HIGHRES_IMU`` (``time_usec``; ``x/y/zacc`` [m/s^2], ``x/y/zgyro`` [rad/s], body FRD),
  else ``SCALED_IMU`` / ``RAW_IMU`` (``x/y/zacc`` [mG], ``x/y/zgyro`` [mrad/s]: the scaled units
  ArduPilot and PX4 put in both; ``SCALED_IMU`` has ``time_boot_ms`` only). A sample is the
  mean rate over the interval since the previous one (PX4 streams its ``sensor_combined``
  means), so increments are ``w (t[k] - t[k-1])`` (:func:`fusion.io._logutil.rates_to_imu`,
  ``"rectangle"``) and a dropped packet leaves no hole in the integration.
* GNSS: ``GPS_RAW_INT`` with ``fix_type >= 3``: ``lat``/``lon`` [1e-7 deg], ``alt_ellipsoid``
  [mm] when non-zero else ``alt`` [mm], horizontal velocity from ``vel`` [cm/s] and ``cog``
  [cdeg]; accuracies ``h_acc`` / ``v_acc`` [mm] and ``vel_acc`` [mm/s] when given (else the
  defaults below). The message has no vertical velocity: it gets a standard deviation of
  :data:`UNKNOWN_VD_STD` (the estimators then weigh the horizontal components only).
* Clock: ``time_usec`` of the messages. Times after 2001 are Unix time (GPS seconds of week
  after conversion, the week in ``meta["gps_week"]``), smaller ones seconds since boot.

Frames are found, checksummed and decoded in bulk by :mod:`fusion.io.mavframes` (numba and
numpy; pymavlink only encodes and provides the message definitions), so a long ``.tlog`` reads
at ~2 million frames per second. A live link delivers packets late, twice, out of order or
never: :class:`MavlinkDecoder`
drops duplicates (same message type and time), holds records for ``reorder`` seconds and
releases them in time order, and counts every late or duplicate packet
(``meta["stream"]``).

:func:`replay` sends any :class:`~fusion.types.Flight` as such a stream (``fusion replay``),
at the log's pace or faster, optionally with packet faults for tests and a ``.tlog`` copy.
"""
from __future__ import annotations

import heapq
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fusion.errors import InputError
from fusion.io import _logutil as U
from fusion.io.mavframes import message_dtype, payloads, scan
from fusion.io.textparse import atomic_write
from fusion.types import Flight, GnssData

G0 = 9.80665                    #: standard gravity [m/s^2] of the milli-G units
UNIX_2001 = 978307200.0         #: time_usec above this (in s) is Unix time
UNKNOWN_VD_STD = 1.0e3          #: sigma of the missing vertical velocity of GPS_RAW_INT [m/s]
DEFAULT_POS_STD = (2.5, 2.5, 5.0)   #: NED position sigma [m] when the fix states none
DEFAULT_VEL_STD = 0.3           #: horizontal velocity sigma [m/s] when the fix states none
IMU_MESSAGES = ("HIGHRES_IMU", "SCALED_IMU", "RAW_IMU")
GPS_RAW_INT_ID = 24             #: MAVLink message id of GPS_RAW_INT


# --- decoding --------------------------------------------------------------------------
#: (time field, its scale to s, gyro scale to rad/s, accelerometer scale to m/s^2)
_IMU_UNITS = {"HIGHRES_IMU": ("time_usec", 1e-6, 1.0, 1.0),
              "RAW_IMU": ("time_usec", 1e-6, 1e-3, 1e-3 * G0),
              "SCALED_IMU": ("time_boot_ms", 1e-3, 1e-3, 1e-3 * G0)}


def decode_imu(rec, kind: str):
    """``t`` (n,) [s], ``w_ib_b`` (n, 3) [rad/s], ``f_b`` (n, 3) [m/s^2] of IMU payloads
    (a structured array from :func:`fusion.io.mavframes.payloads`)."""
    tf, kt, kw, kf = _IMU_UNITS[kind]
    t = rec[tf].astype(float) * kt
    w = np.stack([rec[c].astype(float) for c in ("xgyro", "ygyro", "zgyro")], -1) * kw
    f = np.stack([rec[c].astype(float) for c in ("xacc", "yacc", "zacc")], -1) * kf
    return t, w, f


def decode_gps(rec) -> np.ndarray:
    """GNSS rows ``(t, lat, lon, h, sN, sE, sD, vN, vE, vD, svN, svE, svD)`` (SI, radians),
    (n, 13), of the ``GPS_RAW_INT`` payloads with a 3-D fix (``fix_type >= 3``)."""
    rec = rec[rec["fix_type"] >= 3]
    deg = np.pi / 180.0
    h_mm = np.where(rec["alt_ellipsoid"] != 0, rec["alt_ellipsoid"], rec["alt"]).astype(float)
    s_h = np.where(rec["h_acc"] > 0, rec["h_acc"] * 1e-3 / np.sqrt(2.0), DEFAULT_POS_STD[0])
    s_v = np.where(rec["v_acc"] > 0, rec["v_acc"] * 1e-3, DEFAULT_POS_STD[2])
    s_vel = np.where(rec["vel_acc"] > 0, rec["vel_acc"] * 1e-3 / np.sqrt(2.0), DEFAULT_VEL_STD)
    known = rec["vel"] != 65535
    speed = np.where(known, rec["vel"] * 1e-2, 0.0)
    s_vel = np.where(known, s_vel, UNKNOWN_VD_STD)
    cog = rec["cog"] * 1e-2 * deg
    n = len(rec)
    big = np.full(n, UNKNOWN_VD_STD)
    return np.stack([rec["time_usec"] * 1e-6, rec["lat"] * 1e-7 * deg, rec["lon"] * 1e-7 * deg, h_mm * 1e-3,
                     s_h, s_h, s_v, speed * np.cos(cog), speed * np.sin(cog), np.zeros(n), s_vel, s_vel, big], -1)


def decode_frames(frames, imu_message: str | None = None):
    """IMU and GNSS records of scanned frames: ``(imu_message, (t, w, f), gnss rows)``;
    the IMU message is the first of :data:`IMU_MESSAGES` present unless given."""
    mid = frames[3]
    if imu_message is None:
        imu_message = next((k for k in IMU_MESSAGES if np.any(mid == message_dtype(k)[0])), None)
    imu = decode_imu(payloads(frames, imu_message), imu_message) if imu_message else \
        (np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))
    return imu_message, imu, decode_gps(payloads(frames, "GPS_RAW_INT"))


@dataclass
class StreamCounts:
    """What a link did to the packets (``meta["stream"]``): records released, duplicates and
    late packets dropped, bytes that were not a valid frame, frames of other messages."""
    imu: int = 0
    gnss: int = 0
    duplicates: int = 0
    late: int = 0
    junk_bytes: int = 0
    other: int = 0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class MavlinkDecoder:
    """IMU samples and GNSS fixes from a live link's datagrams, in time order.

    ``feed(data)`` takes the bytes of one datagram (one or more frames); ``ready()``
    releases the records older than the newest one by ``reorder`` seconds, ``drain()`` all.
    A record at a time already released (a late packet) or seen before (a duplicate) is
    dropped and counted.

    Parameters
    ----------
    imu_message : the IMU message to use (default: the first of :data:`IMU_MESSAGES` seen).
    reorder : jitter buffer [s].
    """
    imu_message: str | None = None
    reorder: float = 0.2
    counts: StreamCounts = field(default_factory=StreamCounts)

    def __post_init__(self):
        self._heap: list = []
        self._seen: set = set()
        self._released = {"imu": -np.inf, "gnss": -np.inf}
        self._newest = -np.inf

    def feed(self, data: bytes) -> None:
        frames = scan(data)
        self.counts.junk_bytes += frames[4]
        if len(frames[3]) == 1 and self._feed_one_imu(data, frames):
            return
        kind, (t, w, f), gps = decode_frames(frames, self.imu_message)
        self.imu_message = self.imu_message or kind
        self.counts.other += len(frames[3]) - len(t) - len(gps)
        for k in range(len(t)):
            self._push("imu", float(t[k]), (float(t[k]), tuple(w[k]), tuple(f[k])))
        for row in gps:
            self._push("gnss", float(row[0]), tuple(row))

    def _feed_one_imu(self, data, frames) -> bool:
        """A datagram of one IMU frame, decoded without the bulk arrays (a live link's
        common case: ~5 us instead of ~100 us); the same arithmetic as :func:`decode_imu`.
        False when the frame is something else."""
        mid = int(frames[3][0])
        kind = self.imu_message
        if kind is None:
            kind = next((k for k in IMU_MESSAGES if message_dtype(k)[0] == mid), None)
            if kind is None:
                return False
        msgid, dt = message_dtype(kind)
        if mid != msgid:
            return False
        self.imu_message = kind
        off, ln = int(frames[1][0]), int(frames[2][0])
        pay = bytes(data[off:off + min(ln, dt.itemsize)]).ljust(dt.itemsize, b"\0")
        r = np.frombuffer(pay, dt)[0]
        tf, kt, kw, kf = _IMU_UNITS[kind]
        t = float(r[tf]) * kt
        self._push("imu", t, (t, (float(r["xgyro"]) * kw, float(r["ygyro"]) * kw, float(r["zgyro"]) * kw),
                              (float(r["xacc"]) * kf, float(r["yacc"]) * kf, float(r["zacc"]) * kf)))
        return True

    def _push(self, stream, t, rec):
        key = (stream, round(t * 1e6))
        if key in self._seen:
            self.counts.duplicates += 1
        elif t <= self._released[stream]:
            self.counts.late += 1
        else:
            self._seen.add(key)
            heapq.heappush(self._heap, (t, stream, rec))
            self._newest = max(self._newest, t)

    def _pop_until(self, t_max):
        out = []
        while self._heap and self._heap[0][0] <= t_max:
            t, stream, rec = heapq.heappop(self._heap)
            self._seen.discard((stream, round(t * 1e6)))
            self._released[stream] = t
            setattr(self.counts, stream, getattr(self.counts, stream) + 1)
            out.append((stream, rec))
        return out

    def ready(self):
        """``[(stream, record), ...]`` in time order, up to ``newest - reorder``."""
        return self._pop_until(self._newest - self.reorder)

    def drain(self):
        """Every record still held, in time order."""
        return self._pop_until(np.inf)


def _clock(t, meta):
    """Times in GPS seconds of week when they are Unix times (the week into ``meta``)."""
    t = np.asarray(t, float)
    if len(t) and t[0] > UNIX_2001:
        week, sow = U.utc_to_gps(t)
        meta.update(time_system="GPS seconds of week (from Unix time_usec)", gps_week=int(week[0]))
        return sow + (week - week[0]) * U.SECONDS_PER_WEEK
    meta.update(time_system="seconds since boot", gps_week=0)
    return t


def _first_of_each_time(t):
    """Indices of ``t`` sorted (stable), the first of equal times kept: duplicates out."""
    order = np.argsort(t, kind="stable")
    ts = t[order]
    keep = np.r_[True, np.diff(ts) > 0][:len(ts)]
    return order[keep], int(np.count_nonzero(~keep))


def flight_from_arrays(imu, gps, source: str, counts: StreamCounts | None = None) -> Flight:
    """A :class:`~fusion.types.Flight` from IMU ``(t, w, f)`` rates and GNSS rows (n, 13)."""
    t, w, f = (np.asarray(x, float) for x in imu)
    if len(t) < 2:
        raise InputError(f"no IMU stream (none of {', '.join(IMU_MESSAGES)}, or fewer than 2 samples)", source)
    meta: dict = {"format": "mavlink", "source": source,
                  "missing": ["reference (a MAVLink stream carries no onboard estimate here)",
                              "GNSS vertical velocity (GPS_RAW_INT has none)"]}
    tt = _clock(t, meta)
    imu_data = U.rates_to_imu(tt, w, f, "rectangle")
    gnss = None
    g = np.asarray(gps, float).reshape(-1, 13)
    if len(g):
        g = g.copy()
        g[:, 0] = _clock(g[:, 0], dict(meta))
        gnss = GnssData(g[:, 0], g[:, 1], g[:, 2], g[:, 3], g[:, 4:7], g[:, 7:10], g[:, 10:13])
        meta.update(U.gnss_meta(gnss.t))
        meta["gnss_std_source"] = "GPS_RAW_INT h_acc/v_acc/vel_acc (defaults where zero)"
    meta.update(U.imu_meta(imu_data))
    if counts is not None:
        meta["stream"] = counts.as_dict()
    return Flight(imu=imu_data, gnss=gnss, meta=meta)


def flight_from_records(records, source: str, counts: StreamCounts | None = None) -> Flight:
    """A Flight from the ``[(stream, record), ...]`` a :class:`MavlinkDecoder` released."""
    imu = [r for s, r in records if s == "imu"]
    gps = [r for s, r in records if s == "gnss"]
    arrays = (np.array([r[0] for r in imu], float), np.array([r[1] for r in imu], float).reshape(-1, 3),
              np.array([r[2] for r in imu], float).reshape(-1, 3))
    return flight_from_arrays(arrays, np.array(gps, float).reshape(-1, 13), source, counts)


TLOG_BLOCK = 1 << 26        #: bytes of a .tlog scanned at once


def read_tlog(path, imu_message: str | None = None) -> Flight:
    """A MAVLink telemetry log (``.tlog``: an 8-byte big-endian Unix-microsecond stamp before
    each frame, as QGroundControl and MAVProxy write it) as a :class:`~fusion.types.Flight`.

    Read in blocks of :data:`TLOG_BLOCK` bytes (memory bounded by the records, not the file);
    frames with a bad checksum and junk are skipped and counted (``meta["stream"]``)."""
    p = Path(path)
    if not p.is_file():
        raise InputError("no such file", path)
    counts = StreamCounts()
    imu_parts, gps_parts = [], []
    with open(p, "rb") as fh:
        carry = b""
        while True:
            block = fh.read(TLOG_BLOCK)
            data = carry + block
            if not data:
                break
            final = not block or len(block) < TLOG_BLOCK
            frames = scan(data, tlog=True, final=final)
            counts.junk_bytes += frames[4]
            kind, imu, gps = decode_frames(frames, imu_message)
            imu_message = imu_message or kind
            counts.other += len(frames[3]) - len(imu[0]) - len(gps)
            imu_parts.append(imu)
            gps_parts.append(gps)
            if final:
                break
            carry = data[max(frames[5] - 8, 0):]
    t = np.concatenate([x[0] for x in imu_parts]) if imu_parts else np.zeros(0)
    w = np.concatenate([x[1] for x in imu_parts]) if imu_parts else np.zeros((0, 3))
    f = np.concatenate([x[2] for x in imu_parts]) if imu_parts else np.zeros((0, 3))
    g = np.concatenate(gps_parts) if gps_parts else np.zeros((0, 13))
    k, dup_i = _first_of_each_time(t)
    j, dup_g = _first_of_each_time(g[:, 0])
    counts.duplicates = dup_i + dup_g
    counts.imu, counts.gnss = len(k), len(j)
    if imu_message is None:
        raise InputError(f"no IMU messages ({', '.join(IMU_MESSAGES)}) in this .tlog", path)
    return flight_from_arrays((t[k], w[k], f[k]), g[j], str(p), counts)


# --- connections -----------------------------------------------------------------------
def connection_string(url: str, listen: bool) -> str:
    """pymavlink's connection string of ``udp://HOST:PORT`` / ``tcp://HOST:PORT`` (or its own
    ``udpin:``, ``udpout:``, ``tcp:`` forms, passed through)."""
    if url.startswith("udp://"):
        return ("udpin:" if listen else "udpout:") + url[len("udp://"):]
    if url.startswith("tcp://"):
        return ("tcpin:" if listen else "tcp:") + url[len("tcp://"):]
    for pre in ("udpin:", "udpout:", "tcp:", "tcpin:"):
        if url.startswith(pre):
            return url
    raise InputError(f"not a MAVLink address: {url!r} (udp://HOST:PORT, tcp://HOST:PORT, udpin:HOST:PORT)")


# --- replay ----------------------------------------------------------------------------
@dataclass
class Faults:
    """Packet faults of a replay (fractions of packets), for testing a live consumer."""
    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    gnss_gap: tuple | None = None    #: (t_start, t_end) [s of the log's clock] without GNSS

    @classmethod
    def parse(cls, text: str | None) -> "Faults":
        """``"drop=0.05,duplicate=0.01,reorder=0.01,gnss_gap=100:120"``."""
        out = cls()
        for item in filter(None, (text or "").split(",")):
            k, sep, v = item.partition("=")
            k = k.strip()
            if not sep or k not in cls.__dataclass_fields__:
                raise InputError(f"--faults: {item!r}: expected one of "
                                 f"{', '.join(cls.__dataclass_fields__)} as KEY=VALUE")
            try:
                val = tuple(float(x) for x in v.split(":")) if k == "gnss_gap" else float(v)
            except ValueError:
                raise InputError(f"--faults: {item!r}: not a number") from None
            if k == "gnss_gap" and len(val) != 2:
                raise InputError(f"--faults: {item!r}: gnss_gap=START:END")
            if k != "gnss_gap" and not 0.0 <= val <= 1.0:
                raise InputError(f"--faults: {item!r}: a fraction in [0, 1]")
            setattr(out, k, val)
        return out


def _usec(t_sow, week: int) -> np.ndarray:
    """``time_usec`` of log times: Unix microseconds for GPS time of week, else as they are."""
    t = np.asarray(t_sow, float)
    if week:
        g = t + week * U.SECONDS_PER_WEEK
        unix = g + U.GPS_EPOCH_UNIX
        unix = unix - U.gps_minus_utc(unix)
        return np.round(unix * 1e6).astype(np.int64)
    return np.round(t * 1e6).astype(np.int64)


def encode_flight(flight: Flight, mav):
    """The messages of a flight in time order: ``[(t, packed bytes), ...]``: one
    ``HIGHRES_IMU`` per IMU interval (its mean rates, stamped at the interval's end), one
    ``GPS_RAW_INT`` per fix, a ``HEARTBEAT`` and ``SYSTEM_TIME`` every second."""
    imu, g = flight.imu, flight.gnss
    week = int(flight.meta.get("gps_week", 0) or 0)
    dt = imu.dt
    w = imu.dtheta / dt[:, None]
    f = imu.dvel / dt[:, None]
    us = _usec(imu.t, week)
    out = []
    for k in range(len(imu)):
        m = mav.highres_imu_encode(int(us[k]), f[k, 0], f[k, 1], f[k, 2], w[k, 0], w[k, 1], w[k, 2],
                                   0, 0, 0, 0, 0, 0, 0, 0b111111)
        out.append((float(imu.t[k]), m.pack(mav)))
    if g is not None and len(g):
        gus = _usec(g.t, week)
        deg = 180.0 / np.pi
        vn = g.vel_n if g.vel_n is not None else np.zeros((len(g), 3))
        vs = g.vel_std if g.vel_std is not None else np.full((len(g), 3), DEFAULT_VEL_STD)
        for j in range(len(g)):
            sp = float(np.hypot(vn[j, 0], vn[j, 1]))
            cog = (np.degrees(np.arctan2(vn[j, 1], vn[j, 0])) + 360.0) % 360.0
            h_acc = float(np.hypot(g.pos_std[j, 0], g.pos_std[j, 1]))
            m = mav.gps_raw_int_encode(int(gus[j]), 3, int(round(g.lat[j] * deg * 1e7)),
                                       int(round(g.lon[j] * deg * 1e7)), int(round(g.h[j] * 1e3)), 65535, 65535,
                                       min(int(round(sp * 100)), 65534), min(int(round(cog * 100)), 35999), 12,
                                       int(round(g.h[j] * 1e3)), max(1, int(round(h_acc * 1e3))),
                                       max(1, int(round(g.pos_std[j, 2] * 1e3))),
                                       max(1, int(round(np.hypot(vs[j, 0], vs[j, 1]) * 1e3))), 0, 0)
            out.append((float(g.t[j]), m.pack(mav)))
    for ts in np.arange(np.ceil(imu.t[0]), imu.t[-1], 1.0):
        out.append((float(ts) - 1e-7, mav.heartbeat_encode(2, 0, 0, 0, 4).pack(mav)))
        out.append((float(ts) - 1e-7, mav.system_time_encode(int(_usec([ts], week)[0]), 0).pack(mav)))
    out.sort(key=lambda x: x[0])
    return out


def _msgid(frame: bytes) -> int:
    """Message id of one packed MAVLink v1 / v2 frame."""
    return frame[5] if frame[0] == 0xFE else frame[7] | (frame[8] << 8) | (frame[9] << 16)


def _apply_faults(packets, faults: Faults, rng):
    """Drop, duplicate and swap neighbouring packets; remove the GNSS packets in the gap
    (``GPS_RAW_INT`` only: an IMU sample at the same time stays)."""
    out = []
    gap = faults.gnss_gap
    for t, b in packets:
        if gap is not None and gap[0] <= t < gap[1] and _msgid(b) == GPS_RAW_INT_ID:
            continue
        if rng.random() < faults.drop:
            continue
        out.append((t, b))
        if rng.random() < faults.duplicate:
            out.append((t, b))
    for i in range(len(out) - 1):
        if rng.random() < faults.reorder:
            out[i], out[i + 1] = out[i + 1], out[i]
    return out


def replay(flight: Flight, to: str, speed: float = 1.0, faults: Faults | None = None, seed: int = 0,
           tlog=None, progress=None) -> dict:
    """Send ``flight`` as a MAVLink stream to ``to`` (``udp://HOST:PORT`` ...).

    Parameters
    ----------
    speed : pace relative to the log's clock (1: real time; 0: as fast as possible).
    faults : packet faults (:class:`Faults`); seed : their random draw.
    tlog : also write the packets sent to this ``.tlog`` file (written atomically).

    Returns counts: ``packets``, ``imu``, ``gnss``, ``seconds`` (wall time).
    """
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    packets = encode_flight(flight, mav)
    n_gnss = 0 if flight.gnss is None else len(flight.gnss)
    if faults is not None:
        packets = _apply_faults(packets, faults, np.random.default_rng(seed))
    conn = mavutil.mavlink_connection(connection_string(to, listen=False), source_system=1)
    t0, w0 = packets[0][0], time.perf_counter()
    log = [] if tlog is not None else None
    try:
        for i, (t, b) in enumerate(packets):
            if speed > 0:
                lag = (t - t0) / speed - (time.perf_counter() - w0)
                if lag > 0:
                    time.sleep(lag)
            conn.write(b)
            if log is not None:
                log.append(struct.pack(">Q", int(time.time() * 1e6)) + b)
            if progress is not None and i % 1000 == 0:
                progress(i, len(packets))
    finally:
        conn.close()
    if log is not None:
        with atomic_write(tlog) as fh:
            fh.write(b"".join(log))
    return dict(packets=len(packets), imu=len(flight.imu), gnss=n_gnss, seconds=time.perf_counter() - w0)
