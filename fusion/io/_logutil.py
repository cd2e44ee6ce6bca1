"""Shared pieces of the real-log readers (InertialNav, DataFlash .mat, ULog, KITTI, comma2k19).

* :class:`Members` reads named files from a zip archive or a folder and labels them for
  error messages (``archive.zip!IMU.txt``).
* :func:`parse_numeric` parses a whitespace/comma separated numeric table from bytes and
  raises :class:`~fusion.errors.InputError` naming the file, the 1-based line and the
  problem (a field that is not a number, a wrong field count, e.g. a truncated last line).
* :func:`rates_to_imu` turns sampled rates (gyro [rad/s], specific force [m/s^2]) into the
  increments of :class:`~fusion.types.ImuData`: ``"trapezoid"`` for point samples (the
  integral over ``(t[k-1], t[k]]`` of the linear interpolant), ``"rectangle"`` for rates that
  are already means over the interval ending at ``t[k]``.
* Rates: :func:`mean_rate` is samples per second over the span ((N-1)/(t[-1]-t[0])), which is
  what the data README quotes; :func:`median_rate` is 1/median interval. Both go into meta.
* Interpolation of angles (unwrapped) and quaternions (normalized linear, sign-aligned).
* GPS time: :func:`utc_to_gps` (leap-second table) and the default GNSS accuracies used when a
  log carries none.
"""
from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np

from fusion.attitude import wrap_angle
from fusion.earth import radii
from fusion.errors import InputError
from fusion.io.i2nav import MAX_ACCEL, MAX_RATE_DEG_S
from fusion.io.textparse import parse_table
from fusion.types import ImuData, Trajectory

#: Default 1-sigma accuracies of a standalone (single-frequency, code) receiver, used when a
#: log has no accuracy fields: north/east [m], down [m], velocity per axis [m/s].
DEFAULT_POS_STD_H = 2.5
DEFAULT_POS_STD_V = 5.0
DEFAULT_VEL_STD = 0.3
DEFAULT_STD_NOTE = (f"no accuracy in the log: default standalone-receiver 1-sigma {DEFAULT_POS_STD_H} m "
                    f"north/east, {DEFAULT_POS_STD_V} m down, {DEFAULT_VEL_STD} m/s velocity")

GPS_EPOCH_UNIX = 315964800.0          #: 1980-01-06T00:00:00Z in Unix seconds
SECONDS_PER_WEEK = 604800.0
# (Unix time from which it applies, GPS - UTC [s]); the last entry is 2017-01-01.
_GPS_UTC = [(0.0, 0), (362793600, 1), (394329600, 2), (425865600, 3), (489024000, 4), (567993600, 5),
            (631152000, 6), (662688000, 7), (709948800, 8), (741484800, 9), (773020800, 10),
            (820454400, 11), (867715200, 12), (915148800, 13), (1136073600, 14), (1230768000, 15),
            (1341100800, 16), (1435708800, 17), (1483228800, 18)]


def gps_minus_utc(unix_seconds) -> np.ndarray:
    """GPS - UTC [s] (leap seconds since 1980) at the given Unix times (table to 2017-01-01: 18 s)."""
    starts = np.array([s for s, _ in _GPS_UTC])
    vals = np.array([v for _, v in _GPS_UTC], float)
    return vals[np.searchsorted(starts, np.asarray(unix_seconds, float), side="right") - 1]


def utc_to_gps(unix_seconds):
    """(GPS week, seconds of week) of Unix UTC times."""
    u = np.asarray(unix_seconds, float)
    g = u - GPS_EPOCH_UNIX + gps_minus_utc(u)
    week = np.floor(g / SECONDS_PER_WEEK)
    return week.astype(int), g - week * SECONDS_PER_WEEK


# --- files ----------------------------------------------------------------------------
#: Zip members are refused before extraction when they declare more than MAX_MEMBER_BYTES, or
#: more than BOMB_MIN_BYTES at a compression ratio above MAX_RATIO (text logs compress 5-20:1:
#: the shared InertialNav logs 10.8, 14.5 and 16.0 at most; a zip bomb 500:1 and more).
MAX_MEMBER_BYTES = 1 << 30
BOMB_MIN_BYTES = 16 << 20
MAX_RATIO = 100.0


class Members:
    """Named files of a zip archive or a folder, matched by base name (case-insensitive).

    Zip members are checked before they are read (declared size and compression ratio,
    :data:`MAX_MEMBER_BYTES`, :data:`MAX_RATIO`) and streamed in blocks that stop at the
    declared size, so a zip bomb costs neither memory nor time."""

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.exists():
            raise InputError("no such file or folder", path)
        self.is_zip = self.path.is_file()
        if self.is_zip:
            try:
                self._zip = zipfile.ZipFile(self.path)
            except zipfile.BadZipFile as e:
                raise InputError(f"not a readable zip archive ({e})", path) from None
            names = [n for n in self._zip.namelist() if not n.endswith("/")]
        else:
            names = [p.name for p in self.path.iterdir() if p.is_file()]
        self._names = {}
        for n in sorted(names, key=len):           # the shallowest wins
            self._names.setdefault(n.rsplit("/", 1)[-1].lower(), n)

    def close(self):
        if self.is_zip:
            self._zip.close()

    def has(self, name: str) -> bool:
        return name.lower() in self._names

    def label(self, name: str) -> str:
        """How errors name the member: ``archive.zip!IMU.txt`` or ``folder/IMU.txt``."""
        real = self._names.get(name.lower(), name)
        return f"{self.path}!{real}" if self.is_zip else str(self.path / real)

    def read(self, name: str) -> bytes:
        if not self.has(name):
            where = "archive" if self.is_zip else "folder"
            raise InputError(f"required member {name} missing from the {where}", self.path)
        real = self._names[name.lower()]
        if self.is_zip:
            return self._read_member(real)
        f = self.path / real
        if f.stat().st_size > MAX_MEMBER_BYTES:
            raise InputError(f"{f.stat().st_size / 2**20:.0f} MiB (more than {MAX_MEMBER_BYTES >> 20} MiB): refused",
                             self.label(name))
        return f.read_bytes()

    def _read_member(self, real: str) -> bytes:
        info = self._zip.getinfo(real)
        size, packed = info.file_size, max(info.compress_size, 1)
        label = self.label(real.rsplit("/", 1)[-1])
        if size > MAX_MEMBER_BYTES:
            raise InputError(f"member expands to {size / 2**20:.0f} MiB (more than {MAX_MEMBER_BYTES >> 20} MiB): "
                             "refused", label)
        if size > BOMB_MIN_BYTES and size / packed > MAX_RATIO:
            raise InputError(f"member expands {size / packed:.0f}:1 to {size / 2**20:.0f} MiB (a zip bomb? logs "
                             f"compress at most ~20:1; limit {MAX_RATIO:g}:1): refused", label)
        out = bytearray()
        try:
            with self._zip.open(info) as fh:
                while True:
                    block = fh.read(1 << 20)
                    if not block:
                        break
                    out += block
                    if len(out) > size:
                        raise InputError(f"member holds more than its declared {size} bytes: corrupt archive", label)
        except (zipfile.BadZipFile, OSError, EOFError) as e:
            raise InputError(f"cannot extract {real} ({e})", self.path) from None
        return bytes(out)


# --- numeric text tables --------------------------------------------------------------
def parse_numeric(data: bytes, label: str, ncols=None, header_words=None):
    """Parse a numeric text table; ``#``/``%`` lines and blank lines are skipped.

    The block parser of :func:`fusion.io.textparse.parse_table` on the bytes (memory: the
    data rows found, however many blank lines there are; a field that is not a number stops
    it at once).

    Parameters
    ----------
    data : file content.
    label : the file's name in error messages.
    ncols : required field count (int or tuple of allowed counts); None: that of the first row.
    header_words : if given, a first non-blank line starting with one of these words is a
        header and skipped.

    Returns
    -------
    values (R, C) float array, lines (R,) 1-based line numbers.

    Raises
    ------
    InputError naming ``label``, the line and the problem (a field that is not a number or
    not finite, a field count unlike the lines before: e.g. a truncated last line).
    """
    import re
    offset = 0
    if header_words:
        m = re.compile(rb"[ \t\r\n]*").match(data)
        start = m.end()
        eol = data.find(b"\n", start)
        first = data[start:eol if eol >= 0 else len(data)].decode("utf-8", "replace").strip()
        if first and first.split(None, 1)[0].split(",")[0] in header_words:
            offset = data.count(b"\n", 0, start) + 1
            data = data[eol + 1:] if eol >= 0 else b""
    allowed = None if ncols is None else ((ncols,) if np.isscalar(ncols) else tuple(ncols))
    tab = parse_table(io.BytesIO(data), max(allowed) if allowed else 64)
    lines = tab.lines + offset
    found = []                                   # (line, message): the earliest wins
    if tab.bad_line:
        last = tab.bad_line == _last_line(data)
        found.append((tab.bad_line + offset, tab.problem + (" (truncated last line?)" if last else "")))
    if len(tab):
        want = int(tab.ncols[0])
        if allowed is not None and want not in allowed:
            found.append((int(lines[0]), f"expected {' or '.join(map(str, allowed))} fields, got {want}"))
        else:
            bad = np.flatnonzero(tab.ncols != want)
            if len(bad):
                i = bad[0]
                found.append((int(lines[i]), f"expected {want} fields like the lines before, got {tab.ncols[i]} "
                                             "(truncated or garbled line)"))
            vals = tab.values[:, :want]
            fin = np.isfinite(vals)
            bad = np.flatnonzero(~fin.all(axis=1))
            if len(bad):
                i = bad[0]
                j = int(np.argmin(fin[i]))
                found.append((int(lines[i]), f"field {j + 1} is not finite: {float(vals[i, j])}"))
    if found:
        line, msg = min(found)
        raise InputError(msg, label, line)
    if not len(tab):
        raise InputError("no data lines", label)
    return np.ascontiguousarray(tab.values[:, :int(tab.ncols[0])]), np.asarray(lines)


def _last_line(data: bytes) -> int:
    """1-based number of the last non-blank line of ``data``."""
    end = len(data.rstrip())
    return data.count(b"\n", 0, end) + 1


def check_increasing(t, lines, label, what="time"):
    """InputError at the first line whose time does not increase (``lines`` may be None)."""
    bad = np.flatnonzero(~(np.diff(t) > 0))
    if len(bad):
        i = bad[0] + 1
        line = None if lines is None else int(lines[i])
        raise InputError(f"{what} {t[i]:.6f} does not increase (previous {t[i - 1]:.6f})", label, line)


def strictly_increasing(t):
    """Indices keeping the first of any repeated or backwards time stamps."""
    keep = np.ones(len(t), bool)
    last = -np.inf
    for i, x in enumerate(t):
        if x > last:
            last = x
        else:
            keep[i] = False
    return np.flatnonzero(keep)


# --- rates and increments -------------------------------------------------------------
def median_rate(t) -> float:
    return float(1.0 / np.median(np.diff(t))) if len(t) > 1 else float("nan")


def mean_rate(t) -> float:
    return float((len(t) - 1) / (t[-1] - t[0])) if len(t) > 1 and t[-1] > t[0] else float("nan")


def rates_to_imu(t, w_b, f_b, method: str, t0=None, odometer=None) -> ImuData:
    """ImuData from gyro rates ``w_b`` [rad/s] and specific forces ``f_b`` [m/s^2] at ``t``.

    ``method="trapezoid"``: point samples, ``dtheta[k] = (w[k-1] + w[k]) / 2 * dt[k]``;
    ``"rectangle"``: interval means, ``dtheta[k] = w[k] dt[k]``. The first interval starts at
    ``t0`` (default ``t[0]`` minus the median interval) and uses the first sample alone.
    """
    t = np.asarray(t, float)
    w_b, f_b = np.asarray(w_b, float), np.asarray(f_b, float)
    if t0 is None:
        t0 = float(t[0] - np.median(np.diff(t))) if len(t) > 1 else float(t[0] - 1.0)
    dt = np.diff(np.concatenate([[t0], t]))[:, None]
    if method == "trapezoid":
        wm = np.concatenate([w_b[:1], 0.5 * (w_b[1:] + w_b[:-1])])
        fm = np.concatenate([f_b[:1], 0.5 * (f_b[1:] + f_b[:-1])])
    elif method == "rectangle":
        wm, fm = w_b, f_b
    else:
        raise ValueError(f"unknown increment method {method!r}")
    return ImuData(t, np.ascontiguousarray(wm * dt), np.ascontiguousarray(fm * dt), odometer, float(t0))


def reject_impossible(imu: ImuData):
    """Replace physically impossible IMU samples of a log by their neighbours' mean rates.

    A sample is impossible when it is not finite or its mean angular rate or specific force
    over its interval exceeds :data:`fusion.io.i2nav.MAX_RATE_DEG_S` /
    :data:`~fusion.io.i2nav.MAX_ACCEL` (a corrupt record: a log is read on, an i2Nav file
    is an error). Its increments become the mean rate of the nearest good samples times its
    interval, so the integration keeps no hole.

    Returns
    -------
    (ImuData, indices of the rejected samples).
    """
    dt = imu.dt
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        w = np.abs(imu.dtheta).max(axis=1) / dt
        f = np.abs(imu.dvel).max(axis=1) / dt
    ok = (w <= np.radians(MAX_RATE_DEG_S)) & (f <= MAX_ACCEL) & np.isfinite(imu.dtheta).all(axis=1) \
        & np.isfinite(imu.dvel).all(axis=1)
    bad = np.flatnonzero(~ok)
    if not len(bad) or not ok.any():
        return imu, bad
    good = np.flatnonzero(ok)
    dth, dv = imu.dtheta.copy(), imu.dvel.copy()
    for k in range(3):
        dth[bad, k] = np.interp(imu.t[bad], imu.t[good], imu.dtheta[good, k] / dt[good]) * dt[bad]
        dv[bad, k] = np.interp(imu.t[bad], imu.t[good], imu.dvel[good, k] / dt[good]) * dt[bad]
    return ImuData(imu.t, dth, dv, imu.odometer, imu.t0), bad


def imu_meta(imu: ImuData) -> dict:
    """Rates, duration and gaps of an IMU stream for a Flight's meta."""
    dt = np.diff(imu.t)
    med = float(np.median(dt)) if len(dt) else float("nan")
    return {"imu_rate": mean_rate(imu.t), "imu_rate_median": median_rate(imu.t),
            "duration": float(imu.t[-1] - imu.t[0]) if len(imu.t) else 0.0,
            "imu_gaps": int(np.sum(dt > 1.5 * med)) if len(dt) else 0,
            "imu_max_interval": float(dt.max()) if len(dt) else float("nan")}


def gnss_meta(t) -> dict:
    return {"gnss_rate": mean_rate(t), "gnss_rate_median": median_rate(t)}


# --- interpolation --------------------------------------------------------------------
def interp(t_src, x, t):
    """Linear interpolation of the columns of ``x``; NaN outside ``[t_src[0], t_src[-1]]``."""
    x = np.asarray(x, float)
    one = x.ndim == 1
    x2 = x[:, None] if one else x
    out = np.column_stack([np.interp(t, t_src, x2[:, j], left=np.nan, right=np.nan)
                           for j in range(x2.shape[1])])
    return out[:, 0] if one else out


def interp_angles(t_src, ang, t):
    """Interpolate angles [rad] column-wise through their unwrapped values, wrapped to (-pi, pi]."""
    return wrap_angle(interp(t_src, np.unwrap(np.asarray(ang, float), axis=0), t))


def interp_quat(t_src, q, t):
    """Normalized linear interpolation of unit quaternions (sign-continuous); NaN outside."""
    q = np.asarray(q, float).copy()
    for i in range(1, len(q)):                    # make consecutive quaternions sign-continuous
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    out = interp(t_src, q, t)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def ned_offset(lat_ref, lon_ref, h_ref, lat, lon, h):
    """Small-offset NED difference [m] of points from references (both geodetic, rad)."""
    rm, rn = radii(lat_ref)
    return np.column_stack([(lat - lat_ref) * (rm + h_ref),
                            np.angle(np.exp(1j * (lon - lon_ref))) * (rn + h_ref) * np.cos(lat_ref),
                            -(h - h_ref)])


def horizontal_rms(traj, gnss, mask=None) -> float:
    """RMS horizontal distance [m] between GNSS fixes and a trajectory interpolated at their times."""
    lat = interp(traj.t, traj.lat, gnss.t)
    lon = interp(traj.t, np.unwrap(traj.lon), gnss.t)
    d = ned_offset(gnss.lat, gnss.lon, gnss.h, lat, lon, gnss.h)[:, :2]
    ok = np.isfinite(d).all(axis=1)
    if mask is not None:
        ok &= mask
    return float(np.sqrt(np.mean(np.sum(d[ok] ** 2, axis=1))))


def attitude_reference(ta, eul, gnss, ref_position: str, kind: str, missing: list, source: str, week: int = 0):
    """A reference :class:`~fusion.types.Trajectory` from an attitude-only onboard log.

    Position and velocity are NaN (and named in ``missing``) unless ``ref_position`` is
    ``"gnss"`` and fixes exist, in which case the fixes are interpolated to ``ta``.
    """
    pos = np.full((len(ta), 3), np.nan)
    vel = np.full((len(ta), 3), np.nan)
    if ref_position == "gnss" and gnss is not None:
        pos = np.column_stack([interp(gnss.t, gnss.lat, ta), interp(gnss.t, np.unwrap(gnss.lon), ta),
                               interp(gnss.t, gnss.h, ta)])
        vel = interp(gnss.t, gnss.vel_n, ta)
        kind += "; position and velocity are the GNSS fixes interpolated"
    else:
        missing += ["reference position", "reference velocity"]
    return Trajectory(ta, pos[:, 0], pos[:, 1], pos[:, 2], vel, eul, week=week,
                      meta={"source": source, "kind": kind})
