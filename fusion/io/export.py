"""Exports of a :class:`~fusion.types.Trajectory` to the formats other tools open.

``fusion export RESULT.nav --format csv|kml|gpx|geojson --out FILE``:

``csv``
    one header line naming every column with its unit in brackets (``lat[deg]``,
    ``vel_N[m/s]``, ``pos_std_N[m]`` ...), then one row per epoch; the standard
    deviations and sensor-error estimates appear when the trajectory has them (for a
    ``.nav`` file: from its ``OUT_std.txt`` companion, :func:`read_result`).
``kml``
    KML 2.2 (``http://www.opengis.net/kml/2.2``): one ``Placemark`` with a
    ``LineString`` of ``lon,lat,h`` (Google Earth, QGIS). ``altitudeMode absolute``:
    the heights are ellipsoidal, KML expects heights above mean sea level, so the track
    floats by the geoid undulation (-100 .. +85 m) above or below the terrain.
``gpx``
    GPX 1.1 (``http://www.topografix.com/GPX/1/1``): one ``trk`` with one ``trkseg`` of
    ``trkpt lat lon`` with ``ele`` (ellipsoidal height [m]) and, when the GPS week is
    known, ``time`` in UTC (GPS time minus the leap seconds).
``geojson``
    RFC 7946 ``FeatureCollection`` with one ``LineString`` Feature, coordinates
    ``[lon, lat, h]`` (longitude first), ``properties`` with the source, GPS week, time
    span, and per-vertex ``t_gps_sow`` (and ``coordTimes`` in UTC when the week is known,
    the convention of Mapbox's togeojson).

Every file is written atomically (:func:`fusion.io.textparse.atomic_write`).
"""
from __future__ import annotations

import json
from datetime import datetime, timezone
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from fusion.errors import InputError
from fusion.io._logutil import GPS_EPOCH_UNIX, gps_minus_utc
from fusion.io.i2nav import read_nav
from fusion.io.navfile import read_companion
from fusion.io.textparse import atomic_write, atomic_write_text, format_chunks
from fusion.types import trajectory_columns  # noqa: F401 (re-exported: the column table is the data contract's)

FORMATS = ("csv", "kml", "gpx", "geojson")
KML_NS = "http://www.opengis.net/kml/2.2"
GPX_NS = "http://www.topografix.com/GPX/1/1"
SECONDS_PER_WEEK = 604800.0


def to_dataframe(traj):
    """``traj`` as a :class:`pandas.DataFrame` (:meth:`fusion.types.Trajectory.to_dataframe`)."""
    return traj.to_dataframe()


def write_csv(path, traj):
    """Comma-separated values, one header line ``name[unit],...`` (see :func:`trajectory_columns`)."""
    cols = trajectory_columns(traj)
    fmt = " ".join(["%d", "%.6f", "%.11f", "%.11f", "%.4f"] + ["%.6e"] * (len(cols) - 5))
    with atomic_write(path) as f:
        f.write((",".join(cols) + "\n").encode())
        for chunk in format_chunks(list(cols.values()), fmt):
            f.write(bytes(chunk).replace(b" ", b","))


def _utc_iso(traj):
    """ISO 8601 UTC times of ``traj`` (None when the GPS week is unknown, i.e. 0)."""
    if not traj.week:
        return None
    g = GPS_EPOCH_UNIX + traj.week * SECONDS_PER_WEEK + np.asarray(traj.t, float)
    u = g - gps_minus_utc(g - 18.0)
    return [datetime.fromtimestamp(x, timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z" for x in u]


def _name(traj, name):
    return name or Path(str(traj.meta.get("source", "fusion trajectory"))).name


def write_kml(path, traj, name=None):
    """KML 2.2 document: one Placemark with the track as a LineString (see the module docstring)."""
    lon, lat, h = np.degrees(traj.lon), np.degrees(traj.lat), np.asarray(traj.h, float)
    coords = "\n".join(f"{a:.9f},{b:.9f},{c:.3f}" for a, b, c in zip(lon, lat, h))
    nm = escape(_name(traj, name))
    text = (f'<?xml version="1.0" encoding="UTF-8"?>\n<kml xmlns="{KML_NS}">\n<Document>\n<name>{nm}</name>\n'
            '<Style id="track"><LineStyle><color>ff0000ff</color><width>3</width></LineStyle></Style>\n'
            f'<Placemark>\n<name>{nm}</name>\n<styleUrl>#track</styleUrl>\n<LineString>\n<tessellate>1</tessellate>\n'
            f'<altitudeMode>absolute</altitudeMode>\n<coordinates>\n{coords}\n</coordinates>\n</LineString>\n'
            '</Placemark>\n</Document>\n</kml>\n')
    atomic_write_text(path, text)


def write_gpx(path, traj, name=None):
    """GPX 1.1 track: one trk / trkseg of trkpt with ele and (week known) UTC time."""
    lon, lat, h = np.degrees(traj.lon), np.degrees(traj.lat), np.asarray(traj.h, float)
    times = _utc_iso(traj)
    pts = []
    for i in range(len(lat)):
        tm = f"<time>{times[i]}</time>" if times else ""
        pts.append(f'<trkpt lat="{lat[i]:.9f}" lon="{lon[i]:.9f}"><ele>{h[i]:.3f}</ele>{tm}</trkpt>')
    nm = escape(_name(traj, name))
    text = (f'<?xml version="1.0" encoding="UTF-8"?>\n<gpx version="1.1" creator="fusion" xmlns="{GPX_NS}">\n'
            f'<trk>\n<name>{nm}</name>\n<trkseg>\n' + "\n".join(pts) + "\n</trkseg>\n</trk>\n</gpx>\n")
    atomic_write_text(path, text)


def write_geojson(path, traj, name=None):
    """RFC 7946 FeatureCollection: one LineString ``[lon, lat, h]`` Feature with properties."""
    coords = np.column_stack([np.degrees(traj.lon), np.degrees(traj.lat), np.asarray(traj.h, float)])
    sow = np.asarray(traj.t, float)
    props = {"name": _name(traj, name), "source": str(traj.meta.get("source", "")), "gps_week": int(traj.week),
             "t_start_gps_sow": float(sow[0]) if len(sow) else None,
             "t_end_gps_sow": float(sow[-1]) if len(sow) else None, "count": int(len(sow)),
             "height": "ellipsoidal [m]", "t_gps_sow": np.round(sow, 6).tolist()}
    times = _utc_iso(traj)
    if times:
        props["coordTimes"] = times
    feat = {"type": "Feature", "properties": props,
            "geometry": {"type": "LineString", "coordinates": np.column_stack([np.round(coords[:, :2], 9),
                                                                      np.round(coords[:, 2], 3)]).tolist()}}
    atomic_write_text(path, json.dumps({"type": "FeatureCollection", "features": [feat]}, separators=(",", ":")) + "\n")


WRITERS = {"csv": write_csv, "kml": write_kml, "gpx": write_gpx, "geojson": write_geojson}


def decimate(traj, rate):
    """Every epoch of ``traj`` at most ``rate`` [Hz] (the first in each 1/rate bin); all when None."""
    if rate is None:
        return traj
    if rate <= 0:
        raise InputError(f"--rate must be positive, got {rate:g}")
    import dataclasses
    k = np.unique(np.floor(np.asarray(traj.t, float) * rate + 1e-9), return_index=True)[1]
    pick = lambda a: None if a is None else np.asarray(a)[k]  # noqa: E731
    return dataclasses.replace(traj, t=traj.t[k], lat=traj.lat[k], lon=traj.lon[k], h=traj.h[k],
                               vel_n=traj.vel_n[k], euler=traj.euler[k], pos_std=pick(traj.pos_std),
                               vel_std=pick(traj.vel_std), att_std=pick(traj.att_std),
                               gyro_bias=pick(traj.gyro_bias), accel_bias=pick(traj.accel_bias),
                               gyro_scale=pick(traj.gyro_scale), accel_scale=pick(traj.accel_scale))


def read_result(nav_path):
    """A ``.nav`` result with what its ``OUT_std.txt`` companion holds (standard deviations
    and sensor-error estimates, each epoch taking the companion's last row at or before it,
    as :meth:`fusion.ekf.filter.EkfResult.trajectory` does), when the companion is there."""
    import warnings
    traj = read_nav(nav_path)
    comp, notes = read_companion(nav_path)
    for n in notes:
        warnings.warn(n, stacklevel=2)
    if comp is None:
        return traj
    t = np.asarray(traj.t, float)
    for base, fields in (("std_t", ("pos_std", "vel_std", "att_std")),
                         ("sens_t", ("gyro_bias", "accel_bias", "gyro_scale", "accel_scale"))):
        tc = comp.get(base)
        if tc is None or not len(tc):
            continue
        i = np.clip(np.searchsorted(tc, t + 1e-9, side="right") - 1, 0, len(tc) - 1)
        for f in fields:
            a = comp.get(f)
            if a is not None and np.isfinite(a).any():
                setattr(traj, f, np.asarray(a)[i])
    return traj


def export(traj, fmt: str, out_path, rate=None, name=None):
    """Write ``traj`` (or a ``.nav`` path) as ``fmt`` (one of :data:`FORMATS`) to ``out_path``,
    decimated to ``rate`` [Hz] when given. Returns the number of epochs written."""
    if fmt not in WRITERS:
        raise InputError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    if isinstance(traj, (str, Path)):
        traj = read_result(traj)
    traj = decimate(traj, rate)
    if len(traj.t) == 0:
        raise InputError("the trajectory has no epochs to export", traj.meta.get("source"))
    if fmt == "csv":
        write_csv(out_path, traj)
    else:
        WRITERS[fmt](out_path, traj, name=name)
    return len(traj.t)
