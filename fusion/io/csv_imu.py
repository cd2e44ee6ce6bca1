"""IMU samples in rates (gyro rate, specific force) as a CSV file with a header line.

The first line names the columns (comma or whitespace separated); the columns used are
found by name, case-insensitive, from :data:`ALIASES` unless ``columns`` names them
(``{"t": "time_s", "gx": "gyro_x", ...}``). Units (``units``) are converted once here:

=========  =================================================
``gyro``   ``rad/s`` (default) or ``deg/s``
``accel``  ``m/s^2`` (default) or ``g`` (9.80665 m/s^2)
``time``   ``s`` (default), ``ms``, ``us`` or ``ns``
=========  =================================================

Axes are body forward-right-down, as every fusion input. ``samples``: ``point`` (default;
instantaneous readings -> trapezoidal increments) or ``mean`` (each row the mean over the
interval ending at its time -> rectangle increments), :func:`fusion.io._logutil.rates_to_imu`.

KF-GINS-style config keys (fusion extensions): ``imuformat: rates``, ``imuunits: {gyro: deg/s,
accel: g, time: s}``, ``imucolumns: {t: time, gx: wx, ...}``, ``imusamples: point``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fusion.errors import InputError
from fusion.io._logutil import rates_to_imu
from fusion.io.textparse import parse_table

G0 = 9.80665
UNITS = {"gyro": {"rad/s": 1.0, "deg/s": np.pi / 180.0},
         "accel": {"m/s^2": 1.0, "m/s2": 1.0, "g": G0},
         "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}}
#: accepted column names per quantity (lower case)
ALIASES = {
    "t": ("t", "time", "timestamp", "time_s", "t_s", "seconds", "sow"),
    "gx": ("gx", "gyro_x", "gyrox", "wx", "w_x", "gyr_x", "omega_x"),
    "gy": ("gy", "gyro_y", "gyroy", "wy", "w_y", "gyr_y", "omega_y"),
    "gz": ("gz", "gyro_z", "gyroz", "wz", "w_z", "gyr_z", "omega_z"),
    "ax": ("ax", "acc_x", "accel_x", "accx", "a_x", "fx", "f_x"),
    "ay": ("ay", "acc_y", "accel_y", "accy", "a_y", "fy", "f_y"),
    "az": ("az", "acc_z", "accel_z", "accz", "a_z", "fz", "f_z"),
}
QUANTITIES = tuple(ALIASES)


def _names(path):
    with open(path, "r", errors="replace") as fh:
        first = fh.readline()
    names = [c.strip().strip('"').lower() for c in first.replace(",", " ").split()]
    if not names or not names[0][:1].isalpha():
        raise InputError("the first line must name the columns (e.g. 'time,gx,gy,gz,ax,ay,az')", path, 1)
    return names


def _units(units, path):
    u = {"gyro": "rad/s", "accel": "m/s^2", "time": "s", **(units or {})}
    bad = set(u) - set(UNITS)
    if bad:
        raise InputError(f"unknown imuunits key(s) {sorted(bad)}; use gyro, accel, time", path)
    for k, v in u.items():
        if v not in UNITS[k]:
            raise InputError(f"imuunits {k}: {v!r} is not one of {', '.join(UNITS[k])}", path)
    return {k: UNITS[k][v] for k, v in u.items()}


def read_csv_imu(path, units=None, columns=None, samples: str = "point"):
    """Read a rate CSV (module docstring) into :class:`~fusion.types.ImuData` (increments)."""
    if not Path(path).is_file():
        raise InputError("no such file", path)
    if samples not in ("point", "mean"):
        raise InputError(f"imusamples must be 'point' or 'mean', got {samples!r}", path)
    names = _names(path)
    scale = _units(units, path)
    want = {q: (columns or {}).get(q) for q in QUANTITIES}
    idx = {}
    for q in QUANTITIES:
        cand = (want[q].lower(),) if want[q] else ALIASES[q]
        hit = next((names.index(c) for c in cand if c in names), None)
        if hit is None:
            raise InputError(f"no column for {q} (looked for {', '.join(cand)}; the header names "
                             f"{', '.join(names)}); name it with imucolumns", path, 1)
        idx[q] = hit
    tab = parse_table(Path(path), len(names), header=True)
    if tab.bad_line:
        raise InputError(f"field {tab.bad_field} is not a number: {tab.bad_text!r}", path, tab.bad_line)
    if len(tab) < 2:
        raise InputError("fewer than two samples", path)
    short = np.flatnonzero(tab.ncols != len(names))
    if len(short):
        raise InputError(f"expected {len(names)} fields (the header's), got {tab.ncols[short[0]]}", path,
                         int(tab.lines[short[0]]))
    v = tab.values
    t = v[:, idx["t"]] * scale["time"]
    back = np.flatnonzero(~(np.diff(t) > 0))
    if len(back):
        raise InputError(f"time {t[back[0] + 1]:.6f} s does not increase", path, int(tab.lines[back[0] + 1]))
    w = v[:, [idx["gx"], idx["gy"], idx["gz"]]] * scale["gyro"]
    f = v[:, [idx["ax"], idx["ay"], idx["az"]]] * scale["accel"]
    nan = np.flatnonzero(~np.isfinite(np.c_[w, f]).all(1))
    if len(nan):
        raise InputError("a rate is NaN or infinite", path, int(tab.lines[nan[0]]))
    return rates_to_imu(t, w, f, "trapezoid" if samples == "point" else "rectangle")


def looks_like_csv_imu(path) -> bool:
    """True for a text file whose first line names a time and six rate columns."""
    try:
        names = _names(path)
    except (InputError, OSError, UnicodeDecodeError):
        return False
    return all(any(a in names for a in ALIASES[q]) for q in QUANTITIES)
