"""The KITTI drive shipped with GTSAM (``gtsam/Data``), the data of GTSAM's
``IMUKittiExampleGPS``.

Files
-----
``KittiEquivBiasedImu.txt``
    header ``Time dt accelX accelY accelZ omegaX omegaY omegaZ``; ``Time`` [s of day of the
    KITTI time stamps], ``dt`` = ``Time[k] - Time[k-1]`` (the interval ending at ``Time``;
    the first row's ``dt`` is its absolute time, meaningless), accelerometer [m/s^2] and gyro
    [rad/s] of the OXTS RT3003 at 100 Hz in its axes x forward, y left, z up
    (specific force z ~ +9.8 at rest).
``KittiEquivBiasedImu_metadata.txt``
    body-to-IMU pose (zero here), accelerometer / gyro / integration / bias sigmas and the
    average dt: ``meta["imu_metadata"]``.
``KittiGps_converted.txt``
    header ``Time,X,Y,Z``; 1 Hz OXTS positions [m] in a local Cartesian z-up frame.

Frames and conversions
----------------------
* IMU: x forward, y left, z up -> body FRD: ``(x, -y, -z)`` for both sensors, then
  rates x dt (GTSAM's example integrates each row over its own ``dt``: the interval ending
  at ``Time``). The first row gets the metadata's average dt. The 1.92 s gap after the
  first row is kept (``meta["imu_max_interval"]``).
* Local frame: GTSAM does not document the origin or azimuth of ``X, Y, Z``. The KITTI
  devkit (``convertOxtsToPose``, pykitti) builds OXTS positions in a Mercator-scaled
  East-North-Up frame, and the file is consistent with a right-handed z-up frame: the
  integrated z-up gyro yaw follows the track heading ``atan2(dY, dX)`` to 2.9 deg RMS over the
  drive. So ``X`` = east, ``Y`` = north, ``Z`` = up is assumed, about an assumed origin
  (default :data:`KITTI_ORIGIN`, Karlsruhe, where KITTI was recorded; pass ``origin=`` for
  another). ENU -> geodetic with :func:`pymap3d.enu2geodetic`. Absolute latitude and longitude
  are therefore approximate (they only matter for gravity and Earth rate); the relative track
  is exact. ``meta["local_origin"]`` records the choice.
* GNSS: the converted positions with 1-sigma 0.265 m per axis (``sqrt(0.07)``, the precision
  GTSAM's example gives its GPS factors); no velocity.
* Reference: the same OXTS positions (``Flight.truth``), NED velocity by central differences,
  attitude NaN (the file carries none).
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from fusion.errors import InputError
from fusion.io import _logutil as U
from fusion.types import Flight, GnssData, Trajectory

IMU_FILE = "KittiEquivBiasedImu.txt"
META_FILE = "KittiEquivBiasedImu_metadata.txt"
GPS_FILE = "KittiGps_converted.txt"
#: Assumed geodetic origin of the local ENU frame: Karlsruhe (lat, lon [deg], h [m]).
KITTI_ORIGIN = (49.011, 8.4165, 115.0)
GPS_STD = float(np.sqrt(0.07))
_FLU_TO_FRD = np.array([1.0, -1.0, -1.0])
_META_KEYS = ("BodyPtx", "BodyPty", "BodyPtz", "BodyPrx", "BodyPry", "BodyPrz", "AccelerometerSigma",
              "GyroscopeSigma", "IntegrationSigma", "AccelerometerBiasSigma", "GyroscopeBiasSigma",
              "AverageDeltaT")


def default_folder() -> Path:
    """The ``Data`` folder of the installed gtsam package (found without importing gtsam)."""
    spec = importlib.util.find_spec("gtsam")
    if spec is None or not spec.submodule_search_locations:
        raise InputError("gtsam is not installed: no KITTI example data")
    return Path(list(spec.submodule_search_locations)[0]) / "Data"


def read_kitti_gtsam(folder=None, *, origin=KITTI_ORIGIN) -> Flight:
    """Read GTSAM's KITTI example drive (see the module docstring).

    Parameters
    ----------
    folder : the folder holding the three files (default: gtsam's ``Data``); a path to one of
        the files is accepted too.
    origin : (lat [deg], lon [deg], h [m]) assumed for the local ENU frame's origin.
    """
    folder = default_folder() if folder is None else Path(folder)
    if folder.is_file():
        folder = folder.parent
    paths = {k: folder / k for k in (IMU_FILE, META_FILE, GPS_FILE)}
    for k in (IMU_FILE, GPS_FILE):
        if not paths[k].is_file():
            raise InputError(f"required file {k} missing", folder)

    imu_label = str(paths[IMU_FILE])
    v, lines = U.parse_numeric(paths[IMU_FILE].read_bytes(), imu_label, 8, header_words=("Time",))
    t = v[:, 0]
    U.check_increasing(t, lines, imu_label)
    meta_imu = {}
    if paths[META_FILE].is_file():
        mv, _ = U.parse_numeric(paths[META_FILE].read_bytes(), str(paths[META_FILE]), 12, header_words=("BodyPtx",))
        meta_imu = dict(zip(_META_KEYS, map(float, mv[0])))
    dt_first = meta_imu.get("AverageDeltaT", float(np.median(np.diff(t))))
    dt_col = v[1:, 1]
    bad = np.flatnonzero(np.abs(dt_col - np.diff(t)) > 1e-6)
    if len(bad):
        i = bad[0] + 1
        raise InputError(f"dt {v[i, 1]:.9g} does not match the time step {t[i] - t[i - 1]:.9g}",
                         imu_label, int(lines[i]))
    f_b = v[:, 2:5] * _FLU_TO_FRD
    w_b = v[:, 5:8] * _FLU_TO_FRD
    imu = U.rates_to_imu(t, w_b, f_b, "rectangle", t0=float(t[0] - dt_first))

    gps_label = str(paths[GPS_FILE])
    g, glines = U.parse_numeric(paths[GPS_FILE].read_bytes(), gps_label, 4, header_words=("Time",))
    U.check_increasing(g[:, 0], glines, gps_label)
    import pymap3d
    lat0, lon0, h0 = (float(x) for x in origin)
    lat, lon, h = pymap3d.enu2geodetic(g[:, 1], g[:, 2], g[:, 3], np.radians(lat0), np.radians(lon0), h0,
                                       deg=False)
    lat, lon, h = (np.asarray(x, float) for x in (lat, lon, h))
    tg = g[:, 0].copy()
    n = len(tg)
    gnss = GnssData(tg, lat, lon, h, np.full((n, 3), GPS_STD))
    enu = g[:, 1:4]
    vel_enu = np.column_stack([np.gradient(enu[:, j], tg) for j in range(3)]) if n > 1 else np.zeros((n, 3))
    vel_n = np.column_stack([vel_enu[:, 1], vel_enu[:, 0], -vel_enu[:, 2]])
    truth = Trajectory(tg.copy(), lat.copy(), lon.copy(), h.copy(), vel_n, np.full((n, 3), np.nan),
                       meta={"source": gps_label, "kind": "OXTS positions (the GNSS file itself); velocity by "
                                                          "central differences; no attitude",
                             "local_enu": enu.copy()})
    meta = {"format": "kitti_gtsam", "source": str(folder),
            "time_system": "seconds of day of the KITTI time stamps, week 0", "gps_week": 0,
            "increments": "rectangle: rate x dt of each row (as GTSAM's example)",
            "axes": "OXTS x forward, y left, z up converted to FRD (x, -y, -z)",
            "local_origin": {"lat_deg": lat0, "lon_deg": lon0, "h": h0,
                             "frame": "ENU (X east, Y north, Z up), assumed"},
            "imu_metadata": meta_imu, "antlever": np.zeros(3),
            "missing": ["GNSS velocity", "reference attitude"],
            "notes": ["local frame origin and azimuth assumed (ENU at meta['local_origin'])",
                      "reference = the GNSS positions themselves"],
            "gnss_std_source": f"sqrt(0.07) = {GPS_STD:.3f} m per axis (GTSAM example precision)",
            **U.imu_meta(imu), **U.gnss_meta(tg)}
    return Flight(imu=imu, gnss=gnss, truth=truth, meta=meta)
