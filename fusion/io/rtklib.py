"""RTKLIB solution files (``.pos``, rnx2rtkp / RTKPOST / RTKNAVI output) as GNSS input.

Header lines start with ``%``; the last one names the columns. Read here: geodetic
solutions in degrees (``latitude(deg) longitude(deg) height(m)``), time as
``yyyy/mm/dd hh:mm:ss.sss`` or ``week tow`` in GPST (or UTC, with the leap seconds added),
``Q`` (1 fix, 2 float, 3 sbas, 4 dgps, 5 single, 6 ppp), ``ns``, ``sdn sde sdu`` [m] (the
standard deviations used), and when the solution has them the velocity columns
``vn(m/s) ve(m/s) vu(m/s) sdvn sdve sdvu`` (up is turned to down). ECEF or ENU solutions
and degree-minute-second output are refused with the setting to change.
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from fusion.errors import InputError
from fusion.io._logutil import GPS_EPOCH_UNIX, gps_minus_utc
from fusion.types import GnssData

DEG = np.pi / 180.0
GPS_EPOCH = np.datetime64("1980-01-06T00:00:00", "us")
SECONDS_PER_WEEK = 604800.0
#: quality flags of RTKLIB solutions
QUALITY = {1: "fix", 2: "float", 3: "sbas", 4: "dgps", 5: "single", 6: "ppp"}


def looks_like_rtklib(path) -> bool:
    """True for a text file whose ``%`` header names RTKLIB solution columns."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(8192).decode("utf-8", "replace")
    except OSError:
        return False
    return any(ln.startswith("%") and ("GPST" in ln or "UTC" in ln) and ("latitude" in ln or "x-ecef" in ln
                                                                           or "e-baseline" in ln)
               for ln in head.splitlines())


def _header(lines, path):
    cols = None
    for ln in lines:
        if ln.startswith("%") and ("GPST" in ln or "UTC" in ln or "JST" in ln):
            cols = ln[1:].split()
    if cols is None:
        raise InputError("no RTKLIB column header (a '%  GPST  latitude(deg) ...' line)", path)
    if "JST" in cols[0]:
        raise InputError("JST times are not supported: output GPST or UTC (RTKPOST: Options > Output > Time)", path)
    if "latitude(deg)" not in cols:
        if "latitude(d'\")" in cols:
            raise InputError("latitude in degrees-minutes-seconds: output decimal degrees "
                             "(RTKPOST: Options > Output > Lat/Lon Format ddd.ddddddd)", path)
        raise InputError("not a geodetic solution (ECEF / ENU columns): output lat/lon/height "
                         "(RTKPOST: Options > Output > Solution Format Lat/Lon/Height)", path)
    return cols


def read_rtklib_pos(path) -> GnssData:
    """Read an RTKLIB ``.pos`` solution (module docstring) into :class:`~fusion.types.GnssData`.

    Times are GPS seconds of week of the first epoch's week (increasing across a rollover);
    ``GnssData`` has no room for them, so the week and the quality flags are returned on the
    object as ``gnss.week`` and ``gnss.quality``.
    """
    p = Path(path)
    text = p.read_text(errors="replace")
    lines = text.splitlines()
    cols = _header(lines, path)
    data = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.startswith("%")]
    if not data:
        raise InputError("no solution lines", path)
    first = data[0][1].split()
    dated = "/" in first[0]
    body = "\n".join(ln for _, ln in data)
    if dated:
        body = body.translate(str.maketrans("/:", "  "))
    try:
        v = np.loadtxt(io.StringIO(body), ndmin=2)
    except ValueError as e:
        bad = next((n for n, ln in data if len(ln.split()) != len(first)), data[0][0])
        raise InputError(f"unreadable solution line ({e})", path, bad) from None
    nt = 6 if dated else 2
    names = cols[1:]                                     # after the time column(s)
    c = {n: nt + i for i, n in enumerate(names)}
    if dated:
        ymd = [f"{int(a):04d}-{int(b):02d}-{int(d):02d}" for a, b, d in v[:, :3]]
        day = (np.array(ymd, "datetime64[D]") - GPS_EPOCH.astype("datetime64[D]")).astype(float)
        sec = day * 86400.0 + v[:, 3] * 3600 + v[:, 4] * 60 + v[:, 5]
    else:
        sec = v[:, 0] * SECONDS_PER_WEEK + v[:, 1]
    if "UTC" in cols[0]:
        sec = sec + gps_minus_utc(sec + GPS_EPOCH_UNIX)
    week = int(np.floor(sec[0] / SECONDS_PER_WEEK))
    t = sec - week * SECONDS_PER_WEEK
    bad = np.flatnonzero(~(np.diff(t) > 0))
    if len(bad):
        raise InputError(f"time {t[bad[0] + 1]:.3f} s does not increase", path, data[bad[0] + 1][0])
    std = v[:, [c["sdn(m)"], c["sde(m)"], c["sdu(m)"]]]
    nonpos = np.flatnonzero(~np.all(std > 0, axis=1))
    if len(nonpos):
        raise InputError("standard deviation sdn/sde/sdu must be positive", path, data[nonpos[0]][0])
    vel = vel_std = None
    if "vn(m/s)" in c:
        vel = v[:, [c["vn(m/s)"], c["ve(m/s)"], c["vu(m/s)"]]] * np.array([1.0, 1.0, -1.0])
        vel_std = np.maximum(v[:, [c["sdvn"], c["sdve"], c["sdvu"]]], 1e-3)
    g = GnssData(t, v[:, c["latitude(deg)"]] * DEG, v[:, c["longitude(deg)"]] * DEG, v[:, c["height(m)"]].copy(),
                 np.ascontiguousarray(std), vel, vel_std)
    g.week = week
    g.quality = v[:, c["Q"]].astype(int) if "Q" in c else None
    return g
