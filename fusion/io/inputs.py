"""A config's IMU and GNSS files in any supported format, chosen by content and extension.

IMU: i2Nav increments (:func:`fusion.io.i2nav.read_imu`) or, with the config key
``imuformat: rates``, a rate CSV (:func:`fusion.io.csv_imu.read_csv_imu`, ``imuunits``,
``imucolumns``, ``imusamples``).
GNSS: an RTKLIB ``.pos`` solution (a ``%`` header naming RTKLIB columns,
:func:`fusion.io.rtklib.read_rtklib_pos`), NMEA sentences (:func:`fusion.io.nmea.read_nmea`)
or an i2Nav GNSS file (:func:`fusion.io.i2nav.read_gnss`).
"""
from __future__ import annotations
from fusion.io.csv_imu import read_csv_imu
from fusion.io.i2nav import read_gnss, read_imu
from fusion.io.nmea import looks_like_nmea, read_nmea
from fusion.io.rtklib import looks_like_rtklib, read_rtklib_pos

GNSS_FORMATS = ("rtklib", "nmea", "i2nav")


def gnss_format(path) -> str:
    """``"rtklib"``, ``"nmea"`` or ``"i2nav"`` from the file's content (and extension)."""
    if looks_like_rtklib(path):
        return "rtklib"
    if looks_like_nmea(path):
        return "nmea"
    return "i2nav"


def read_gnss_file(path):
    """The GNSS fixes of ``path`` in whichever format :func:`gnss_format` finds."""
    fmt = gnss_format(path)
    if fmt == "rtklib":
        return read_rtklib_pos(path)
    if fmt == "nmea":
        return read_nmea(path)
    return read_gnss(path)


def read_imu_file(cfg):
    """The IMU of a :class:`~fusion.config.Config`: a rate CSV when its ``imuformat`` is
    ``rates`` (``cfg.extra["imu_format"]``), else the i2Nav increments file."""
    spec = (cfg.extra or {}).get("imu_format") or {}
    if spec.get("format", "i2nav") == "rates":
        return read_csv_imu(cfg.imu_path, units=spec.get("units"), columns=spec.get("columns"),
                            samples=spec.get("samples", "point"))
    return read_imu(cfg.imu_path, columns=cfg.imu_columns, rate=cfg.imu_rate)
