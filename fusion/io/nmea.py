"""NMEA 0183 receiver output as GNSS input, parsed with ``pynmeagps``.

Per epoch (matched by the UTC time of day):

``GGA``   position (``alt`` above MSL + ``sep`` geoid separation = ellipsoidal height),
          fix quality (0 = no fix: dropped), ``HDOP``
``RMC``   the date (``ZDA`` too), speed over ground [knots] and course [deg]: horizontal
          velocity; the vertical is unknown (0 with a 10 m/s sigma, so it carries no weight)
``GST``   the receiver's position sigmas (latitude, longitude, altitude [m]); without them
          ``N = E = max(1 m, 1.5 m HDOP)``, ``D = 2 N``

Times are UTC: converted to GPS seconds of week with the leap-second table. Sentences with
a bad checksum are an error naming the line.
"""
from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from fusion.errors import InputError
from fusion.io._logutil import GPS_EPOCH_UNIX, gps_minus_utc
from fusion.types import GnssData

DEG = np.pi / 180.0
KNOT = 1852.0 / 3600.0
HDOP_UERE = 1.5
MIN_POS_STD = 1.0
VEL_STD_H = 0.3          #: horizontal velocity sigma without a stated accuracy [m/s]
VEL_STD_V = 10.0         #: the unknown vertical velocity's sigma [m/s]


def looks_like_nmea(path) -> bool:
    """True when the first non-empty line of the file is an NMEA sentence (``$GPGGA`` ...)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096).decode("ascii", "replace")
    except OSError:
        return False
    first = next((ln.strip() for ln in head.splitlines() if ln.strip()), "")
    return first.startswith("$") and len(first) > 6 and first[3:6].isalpha()


def _tod(t):
    return t.hour * 3600 + t.minute * 60 + t.second + t.microsecond * 1e-6


def read_nmea(path) -> GnssData:
    """Read GGA / RMC / GST / ZDA sentences (module docstring) into :class:`~fusion.types.GnssData`
    (``gnss.week`` holds the GPS week of the first epoch)."""
    try:
        from pynmeagps import NMEAReader
        from pynmeagps.exceptions import NMEAMessageError, NMEAParseError, NMEATypeError
    except ImportError:
        raise InputError("reading NMEA needs pynmeagps: pip install pynmeagps (or pip install 'fusion[nmea]')",
                         path) from None
    gga, rmc, gst, date = {}, {}, {}, None
    for n, raw in enumerate(Path(path).read_text(errors="replace").splitlines(), 1):
        s = raw.strip()
        if not s.startswith("$"):
            continue
        try:
            m = NMEAReader.parse(s, validate=1)
        except (NMEAMessageError, NMEAParseError, NMEATypeError, ValueError) as e:
            raise InputError(f"bad NMEA sentence ({e})", path, n) from None
        if m is None:
            continue
        kind = m.msgID
        if kind == "GGA" and m.quality and m.lat != "" and m.time != "":
            gga[_tod(m.time)] = (m.lat, m.lon, float(m.alt or 0) + float(m.sep or 0), float(m.HDOP or 99), n)
        elif kind == "RMC" and m.status == "A" and m.time != "":
            if m.date != "":
                date = date or (m.date, _tod(m.time))
            spd, cog = float(m.spd or 0) * KNOT, float(m.cog or 0) * DEG
            rmc[_tod(m.time)] = (spd * np.cos(cog), spd * np.sin(cog))
        elif kind == "GST" and m.time != "":
            gst[_tod(m.time)] = (float(m.stdLat or 0), float(m.stdLong or 0), float(m.stdAlt or 0))
        elif kind == "ZDA" and m.time != "" and date is None and m.year != "":
            from datetime import date as _date
            date = (_date(int(m.year), int(m.month), int(m.day)), _tod(m.time))
    if not gga:
        raise InputError("no GGA sentence with a fix", path)
    if date is None:
        raise InputError("no date in the file (RMC or ZDA sentences): cannot tell the GPS week", path)
    tod = np.array(sorted(gga))
    d0, tod0 = date
    day0 = datetime(d0.year, d0.month, d0.day, tzinfo=timezone.utc).timestamp()
    # a time of day below the dated epoch's by more than 12 h: the next UTC day
    days = np.cumsum(np.r_[0, np.diff(tod) < -43200.0]) + (tod < tod0 - 43200.0).astype(int)
    unix = day0 + days * 86400.0 + tod
    gps = unix - GPS_EPOCH_UNIX + gps_minus_utc(unix)
    week = int(np.floor(gps[0] / 604800.0))
    t = gps - week * 604800.0
    lat, lon, h, hdop, _ = (np.array(x, float) for x in zip(*(gga[k] for k in tod)))
    sh = np.maximum(MIN_POS_STD, HDOP_UERE * hdop)
    std = np.column_stack([sh, sh, 2 * sh])
    for i, k in enumerate(tod):
        if k in gst and all(x > 0 for x in gst[k]):
            std[i] = gst[k]
    vel = vel_std = None
    if rmc and all(k in rmc for k in tod):
        vel = np.array([(*rmc[k], 0.0) for k in tod])
        vel_std = np.tile([VEL_STD_H, VEL_STD_H, VEL_STD_V], (len(tod), 1))
    g = GnssData(t, lat * DEG, lon * DEG, h, std, vel, vel_std)
    g.week = week
    return g
