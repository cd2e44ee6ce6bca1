"""Paul Riseborough's InertialNav / APM text logs (a zip archive or a folder of ``*.txt``).

The format is the input of InertialNav's replay harness (``main_closed_loop_float.cpp``):
whitespace-separated numbers, one record per line, times in milliseconds of the autopilot's
clock. Members (``IMU.txt`` is required, the rest optional):

=================  ==========================================================================
``IMU.txt``        ``t t gx gy gz ax ay az``: gyro [rad/s] and accelerometer (specific force)
                   [m/s^2], body forward-right-down, point samples (not averages)
``GPS.txt``        ``t status t 0 0 0 lat lon alt alt gndspd course velD 0``: status 3 = 3D fix,
                   lat/lon [deg], alt [m], ground speed [m/s], course (radians in the PX4 logs,
                   degrees in ``quad106``: detected, see below), down velocity [m/s]
``GPSraw.txt``     ``t lat lon alt velN velE velD`` (same epochs as GPS.txt): NED velocity [m/s]
``GPOSonboard.txt`` ``t lat lon hgt velN velE velD``: the autopilot's own position/velocity estimate
``ATT.txt``        ``t t roll pitch yaw 0 0``: the autopilot's attitude [deg]
``MAG.txt``        ``t t mx my mz offx offy offz``: magnetometer and its offsets [milligauss]
``NTUN.txt``       10 columns; column 8 (1-based) equivalent airspeed [m/s], column 9 baro height [m]
``timing.txt``     9 numbers: align, start, end time [s], velocity, position, height, magnetometer
                   and airspeed delays [ms], EAS-to-TAS ratio
=================  ==========================================================================

Conversions
-----------
* Time: ms / 1000 -> s of the log clock, GPS week 0 (the logs carry no GPS time).
* IMU: rates -> increments over the sample intervals with the trapezoid rule, as InertialNav
  does (``dAngIMU = 0.5 (w_k + w_{k-1}) dt``); axes already FRD (accelerometer z ~ -9.8 at rest).
* GNSS: fixes with status >= 3; NED velocity from ``GPSraw.txt`` when present, else from
  ground speed, course and ``velD``. The course unit is detected: degrees if any
  ``|course| > 2 pi``, else radians (``meta["gps_course_unit"]``). The logs carry no
  accuracy: the defaults of :mod:`fusion.io._logutil` (2.5 m N/E, 5 m D, 0.3 m/s) are used.
  Heights are the receiver's altitude; in ``quad106`` they start at 0 (relative), noted in meta.
* Reference (``Flight.truth``): ``GPOSonboard.txt`` position/velocity with ``ATT.txt`` attitude
  interpolated to its epochs. Without GPOSonboard, an attitude-only reference at the ATT
  epochs whose position and velocity are NaN (``ref_position="nan"``) or the GNSS fixes
  linearly interpolated (``ref_position="gnss"``).
* Magnetometer (offset-corrected, gauss), airspeed and baro height go to ``meta["aux"]``.
"""
from __future__ import annotations

import numpy as np

from fusion.io import _logutil as U
from fusion.types import Flight, GnssData, Trajectory

DEG = np.pi / 180.0
TIMING_KEYS = ("align_time", "start_time", "end_time", "vel_delay_ms", "pos_delay_ms", "hgt_delay_ms",
               "mag_delay_ms", "tas_delay_ms", "eas2tas")


def _table(src, name, ncols):
    label = src.label(name)
    vals, lines = U.parse_numeric(src.read(name), label, ncols)
    U.check_increasing(vals[:, 0], lines, label)
    return vals, lines


def read_inertialnav(path, *, ref_position: str = "nan") -> Flight:
    """Read an InertialNav log (zip archive or folder) into a :class:`~fusion.types.Flight`.

    Parameters
    ----------
    path : the ``.zip`` archive or the folder holding ``IMU.txt`` and friends.
    ref_position : for an attitude-only reference (no ``GPOSonboard.txt``): ``"nan"`` leaves
        its position and velocity NaN, ``"gnss"`` fills them with the GNSS fixes interpolated.

    Raises
    ------
    InputError naming the member (``archive.zip!IMU.txt``), the line and the problem.
    """
    if ref_position not in ("nan", "gnss"):
        raise ValueError(f"ref_position must be 'nan' or 'gnss', got {ref_position!r}")
    src = U.Members(path)
    try:
        return _read(src, path, ref_position)
    finally:
        src.close()


def _read(src, path, ref_position):
    missing, notes, aux = [], [], {}

    # IMU
    v, _ = _table(src, "IMU.txt", 8)
    t = v[:, 0] / 1000.0
    imu = U.rates_to_imu(t, v[:, 2:5], v[:, 5:8], "trapezoid")

    # GNSS
    gnss = None
    gmeta = {}
    if src.has("GPS.txt"):
        g, _ = _table(src, "GPS.txt", 14)
        fix = g[:, 1] >= 3
        raw = None
        if src.has("GPSraw.txt"):
            r, rl = _table(src, "GPSraw.txt", 7)
            if len(r) != len(g) or np.any(r[:, 0] != g[:, 0]):
                # align by time stamp
                idx = np.searchsorted(r[:, 0], g[:, 0])
                ok = (idx < len(r)) & (r[np.minimum(idx, len(r) - 1), 0] == g[:, 0])
                raw = np.full((len(g), 7), np.nan)
                raw[ok] = r[idx[ok]]
            else:
                raw = r
        course = g[:, 11]
        unit = "deg" if np.nanmax(np.abs(course)) > 2 * np.pi + 1e-3 else "rad"
        crs = course * (DEG if unit == "deg" else 1.0)
        vel = np.column_stack([g[:, 10] * np.cos(crs), g[:, 10] * np.sin(crs), g[:, 12]])
        if raw is not None:
            have = np.isfinite(raw[:, 4:7]).all(axis=1)
            vel[have] = raw[have, 4:7]
            gmeta["gnss_velocity_source"] = "GPSraw.txt NED velocity"
        else:
            gmeta["gnss_velocity_source"] = f"GPS.txt ground speed, course [{unit}] and velD"
        gmeta["gps_course_unit"] = unit
        g, vel = g[fix], vel[fix]
        if len(g) == 0:
            missing.append("GNSS (no 3D fix)")
        else:
            tg = g[:, 0] / 1000.0
            n = len(tg)
            gnss = GnssData(tg, g[:, 6] * DEG, g[:, 7] * DEG, g[:, 8].copy(),
                            np.tile([U.DEFAULT_POS_STD_H, U.DEFAULT_POS_STD_H, U.DEFAULT_POS_STD_V], (n, 1)),
                            np.ascontiguousarray(vel), np.full((n, 3), U.DEFAULT_VEL_STD))
            gmeta.update(U.gnss_meta(tg))
            gmeta["gnss_std_source"] = U.DEFAULT_STD_NOTE
            if abs(g[0, 8]) < 5.0:
                notes.append("GPS heights start near 0 m: relative to the start, not ellipsoidal")
                gmeta["gnss_height_datum"] = "relative"
            else:
                gmeta["gnss_height_datum"] = "receiver altitude (MSL or ellipsoidal, not stated)"
    else:
        missing.append("GNSS")

    # reference
    att = None
    if src.has("ATT.txt"):
        a, _ = _table(src, "ATT.txt", 7)
        att = (a[:, 0] / 1000.0, a[:, 2:5] * DEG)
    else:
        missing.append("reference attitude")
    truth = None
    if src.has("GPOSonboard.txt"):
        p, _ = _table(src, "GPOSonboard.txt", 7)
        tp = p[:, 0] / 1000.0
        eul = U.interp_angles(att[0], att[1], tp) if att is not None else np.full((len(tp), 3), np.nan)
        truth = Trajectory(tp, p[:, 1] * DEG, p[:, 2] * DEG, p[:, 3].copy(), np.ascontiguousarray(p[:, 4:7]), eul,
                           meta={"source": src.label("GPOSonboard.txt"),
                                 "kind": "onboard autopilot estimate (GPOSonboard + ATT)"})
        if gnss is not None:
            dh = U.interp(tp, p[:, 3], gnss.t) - gnss.h
            if np.isfinite(dh).any():
                gmeta["reference_minus_gnss_height"] = float(np.nanmedian(dh))
    elif att is not None:
        ta, eul = att
        truth = U.attitude_reference(ta, eul, gnss, ref_position, "onboard attitude (ATT) only", missing,
                                     src.label("ATT.txt"))
    else:
        missing += ["reference position", "reference velocity"]

    # auxiliaries
    if src.has("MAG.txt"):
        m, _ = _table(src, "MAG.txt", 8)
        aux["mag"] = {"t": m[:, 0] / 1000.0, "value": 1e-3 * (m[:, 2:5] - m[:, 5:8]), "unit": "gauss, body FRD"}
    if src.has("NTUN.txt"):
        nt, _ = _table(src, "NTUN.txt", 10)
        aux["airspeed"] = {"t": nt[:, 0] / 1000.0, "value": nt[:, 7].copy(), "unit": "m/s equivalent airspeed"}
        aux["baro_height"] = {"t": nt[:, 0] / 1000.0, "value": nt[:, 8].copy(), "unit": "m"}
    timing = None
    if src.has("timing.txt"):
        tv, _ = U.parse_numeric(src.read("timing.txt"), src.label("timing.txt"), 1)
        if len(tv) >= 9:
            timing = dict(zip(TIMING_KEYS, map(float, tv[:9, 0])))
    if gnss is not None and gnss.vel_n is None:
        missing.append("GNSS velocity")

    meta = {"format": "inertialnav", "source": str(path), "time_system": "log clock [s] (ms / 1000), week 0",
            "gps_week": 0, "increments": "trapezoid over sample intervals from point-sampled rates",
            "antlever": np.zeros(3), "missing": missing, "notes": notes + ["lever arm unknown, zero assumed"],
            "aux": aux, **U.imu_meta(imu), **gmeta}
    if timing:
        meta["timing"] = timing
    return Flight(imu=imu, gnss=gnss, truth=truth, meta=meta)
