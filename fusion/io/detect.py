"""One entry point for recorded logs: :func:`read_log` detects the format and returns a
:class:`~fusion.types.Flight`.

* ``ulog``: ``.ulg`` suffix or the ``ULog`` magic bytes -> :func:`fusion.io.ulog.read_ulog`
* ``mavlink_tlog``: ``.tlog`` suffix -> :func:`fusion.io.mavlink.read_tlog`
* ``dataflash_mat``: ``.mat`` suffix or a ``MATLAB 5.0 MAT-file`` header ->
  :func:`fusion.io.dataflash_mat.read_dataflash_mat`
* ``inertialnav``: a zip archive or a folder holding ``IMU.txt`` ->
  :func:`fusion.io.inertialnav.read_inertialnav`
* ``comma2k19``: a folder with ``processed_log/`` (or a ``segment/`` holding one) ->
  :func:`fusion.io.comma2k19.read_comma2k19`
* ``kitti_gtsam``: one of the ``Kitti*.txt`` files or a folder holding them ->
  :func:`fusion.io.kitti_gtsam.read_kitti_gtsam`
* ``kfgins``: a ``.yaml``/``.yml`` KF-GINS config (or a folder with exactly one): the config
  (:func:`fusion.io.kfgins_yaml.load_config`; an OB_GINS config, top-level ``imufile``:
  :func:`fusion.io.obgins_yaml.load_config`), its IMU and GNSS files (:mod:`fusion.io.i2nav`)
* ``dataflash_bin``: a file opening with a DataFlash FMT message (``A3 95 80``) ->
  :func:`fusion.io.dataflash_bin.read_dataflash_bin` (eco)
* ``csv_imu``: a ``.csv`` whose header names time and six rate columns (IMU only, e.g. for
  ``fusion allan``) -> :func:`fusion.io.csv_imu.read_csv_imu` (eco)
* ``i2nav_imu``: a text file of 7 or 8 numbers a line whose angle increments are < 0.5 rad ->
  :func:`fusion.io.i2nav.read_imu`

Keyword arguments of :func:`read_log` go to the reader (e.g. ``ref_position="gnss"``,
``gps_time=False``; for ``i2nav_imu`` also ``gnss=`` a GNSS file and ``truth=`` a ``.nav`` file).
"""
from __future__ import annotations

import warnings
import zipfile
from pathlib import Path

import numpy as np

from fusion.errors import InputError
from fusion.io import obgins_yaml
from fusion.io._logutil import gnss_meta, imu_meta, reject_impossible
from fusion.io.comma2k19 import read_comma2k19
from fusion.io.csv_imu import looks_like_csv_imu, read_csv_imu
from fusion.io.dataflash_bin import read_dataflash_bin
from fusion.io.dataflash_mat import read_dataflash_mat
from fusion.io.i2nav import read_gnss, read_imu, read_nav
from fusion.io.inertialnav import read_inertialnav
from fusion.io.kfgins_yaml import load_config
from fusion.io.kitti_gtsam import read_kitti_gtsam
from fusion.io.mavlink import read_tlog
from fusion.io.ulog import read_ulog
from fusion.types import Flight

FORMATS = ("ulog", "mavlink_tlog", "dataflash_mat", "inertialnav", "comma2k19", "kitti_gtsam", "kfgins", "i2nav_imu",
           "dataflash_bin", "csv_imu")
_KITTI_FILES = ("kittiequivbiasedimu.txt", "kittigps_converted.txt", "kittiequivbiasedimu_metadata.txt")


def _zip_has_imu(path: Path) -> bool:
    try:
        with zipfile.ZipFile(path) as z:
            return any(n.rsplit("/", 1)[-1].lower() == "imu.txt" for n in z.namelist())
    except zipfile.BadZipFile:
        return False


def _sniff_text(path: Path):
    """Field count and first fields of the first data line of a text file, or None."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(65536)
    except OSError:
        return None
    if b"\x00" in head:
        return None
    for raw in head.decode("utf-8", "replace").splitlines():
        s = raw.split("#", 1)[0].strip()
        if not s or s[0] == "%":
            continue
        try:
            return [float(x) for x in s.replace(",", " ").split()]
        except ValueError:
            return None
    return None


def detect_format(path) -> str:
    """The format name (one of :data:`FORMATS`) of a log file or folder; InputError if unknown."""
    p = Path(path)
    if not p.exists():
        raise InputError("no such file or folder", path)
    if p.is_dir():
        names = {c.name.lower(): c for c in p.iterdir()}
        if "imu.txt" in names:
            return "inertialnav"
        if (p / "processed_log").is_dir() or (p / "segment" / "processed_log").is_dir():
            return "comma2k19"
        if "kittiequivbiasedimu.txt" in names:
            return "kitti_gtsam"
        yamls = [c for c in p.iterdir() if c.suffix.lower() in (".yaml", ".yml")]
        if len(yamls) == 1:
            return "kfgins"
        raise InputError("unknown log folder: expected IMU.txt (InertialNav), processed_log/ (comma2k19), "
                         "KittiEquivBiasedImu.txt (KITTI) or one KF-GINS .yaml config", path)
    suffix = p.suffix.lower()
    with open(p, "rb") as fh:
        head = fh.read(128)
    if suffix == ".ulg" or head.startswith(b"ULog"):
        return "ulog"
    if suffix == ".tlog":
        return "mavlink_tlog"
    if suffix == ".mat" or head.startswith(b"MATLAB"):
        return "dataflash_mat"
    # --- eco: more input formats (io/dataflash_bin.py, io/csv_imu.py) ---
    if head.startswith(b"\xa3\x95\x80"):                 # DataFlash: the log opens with an FMT message
        return "dataflash_bin"
    if suffix == ".csv":
        if looks_like_csv_imu(p):
            return "csv_imu"
    # --- end eco ---
    if zipfile.is_zipfile(p):
        if _zip_has_imu(p):
            return "inertialnav"
        raise InputError("zip archive without IMU.txt: not an InertialNav log", path)
    if p.name.lower() in _KITTI_FILES:
        return "kitti_gtsam"
    if suffix in (".yaml", ".yml"):
        return "kfgins"
    fields = _sniff_text(p)
    if fields is not None:
        n = len(fields)
        if n in (7, 8) and all(abs(x) < 0.5 for x in fields[1:4]):      # angle increments [rad]
            return "i2nav_imu"
        if n in (7, 13):
            raise InputError("this looks like an i2Nav GNSS file; give the IMU file or the KF-GINS config", path)
        if n == 11:
            raise InputError("this looks like a .nav trajectory; give the IMU file or the KF-GINS config", path)
    raise InputError("unknown log format (expected .ulg, .mat, an InertialNav zip/folder, a comma2k19 "
                     "segment, the KITTI files, a KF-GINS config or an i2Nav IMU file)", path)


def _read_kfgins(path, **kw):
    p = Path(path)
    if p.is_dir():
        p = next(c for c in p.iterdir() if c.suffix.lower() in (".yaml", ".yml"))
    cfg = (obgins_yaml.load_config if obgins_yaml.looks_like_obgins(p) else load_config)(p)
    imu = read_imu(cfg.imu_path, columns=cfg.imu_columns, rate=cfg.imu_rate)
    gnss = read_gnss(cfg.gnss_path) if cfg.gnss_path is not None else None
    missing = ["reference"] + ([] if gnss is not None else ["GNSS"])
    meta = {"format": "kfgins", "source": str(p), "config": cfg, "antlever": np.asarray(cfg.antlever, float),
            "time_system": "GPS seconds of week", "missing": missing, **imu_meta(imu)}
    if gnss is not None:
        meta.update(gnss_meta(gnss.t))
        if gnss.vel_n is None:
            missing.append("GNSS velocity")
    return Flight(imu=imu, gnss=gnss, truth=None, meta=meta)


def _read_i2nav_imu(path, gnss=None, truth=None, columns=None, rate=None):
    imu = read_imu(path, columns=columns, rate=rate)
    g = read_gnss(gnss) if gnss is not None else None
    tr = read_nav(truth) if truth is not None else None
    missing = ([] if g is not None else ["GNSS"]) + ([] if tr is not None else ["reference"])
    meta = {"format": "i2nav_imu", "source": str(path), "time_system": "GPS seconds of week",
            "antlever": np.zeros(3), "missing": missing, **imu_meta(imu)}
    if g is not None:
        meta.update(gnss_meta(g.t))
    return Flight(imu=imu, gnss=g, truth=tr, meta=meta)


def read_log(path, **kwargs):
    """Read any supported log (see the module docstring) into a :class:`~fusion.types.Flight`.

    ``Flight.meta`` always has ``format``, ``source``, ``imu_rate`` (samples per second over the
    log), ``imu_rate_median`` (1 / median interval), ``duration`` [s] and ``missing`` (what the
    log lacks: GNSS velocity, reference attitude, ...). Physically impossible IMU samples of a
    log are replaced by their neighbours' rates (:func:`fusion.io._logutil.reject_impossible`),
    counted in ``meta["imu_rejected"]`` and reported with a warning.
    """
    flight = _read_any(path, **kwargs)
    if flight.imu is not None and len(flight.imu) > 1:
        flight.imu, bad = reject_impossible(flight.imu)
        flight.meta["imu_rejected"] = int(len(bad))
        if len(bad):
            warnings.warn(f"{path}: {len(bad)} physically impossible IMU sample(s) rejected (first at t = "
                          f"{flight.imu.t[bad[0]]:.6f} s) and replaced by their neighbours' rates", UserWarning,
                          stacklevel=2)
    return flight


def _read_csv_imu(path, **kwargs):                                                # eco
    imu = read_csv_imu(path, **kwargs)
    return Flight(imu=imu, meta={"format": "csv_imu", "source": str(path), "antlever": np.zeros(3),
                                 "time_system": "the file's", "missing": ["GNSS", "reference"], **imu_meta(imu)})


#: the reader of each format :func:`detect_format` names
READERS = {"ulog": read_ulog, "mavlink_tlog": read_tlog, "dataflash_mat": read_dataflash_mat,
           "inertialnav": read_inertialnav, "comma2k19": read_comma2k19, "kitti_gtsam": read_kitti_gtsam,
           "kfgins": _read_kfgins, "dataflash_bin": read_dataflash_bin, "csv_imu": _read_csv_imu,
           "i2nav_imu": _read_i2nav_imu}


def _read_any(path, **kwargs):
    return READERS[detect_format(path)](path, **kwargs)
