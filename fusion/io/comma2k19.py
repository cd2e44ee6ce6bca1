"""comma2k19 segments (comma.ai's commute dataset): numpy arrays saved without extension.

Layout of a segment folder (``segment/`` of the example, or ``<route>/<n>/``)::

    processed_log/IMU/accelerometer/{t,value}   boot time [s]; (N,3) m/s^2, axes forward-right-down
    processed_log/IMU/gyro/{t,value}            rad/s, Android bias-corrected (gyro_uncalibrated: raw)
    processed_log/GNSS/live_gnss_ublox/{t,value} [lat deg, lon deg, speed m/s, UTC ms, altitude m,
                                                  bearing deg]  (the dataset README says UTC in s: it is ms)
    processed_log/CAN/speed/{t,value}           vehicle speed [m/s]
    global_pose/frame_times                     boot time [s] of the 20 Hz video frames
    global_pose/frame_gps_times                 (week, time of week [s]) of the same frames
    global_pose/frame_positions, frame_velocities   ECEF [m], [m/s] of the camera
    global_pose/frame_orientations              Hamilton quaternion (w, x, y, z)

Conventions established from the data
-------------------------------------
* ``frame_orientations`` is ``q_eb``: its rotation matrix ``R(q)`` (:func:`fusion.attitude.quat_to_dcm`)
  maps device-frame coordinates (x forward, y right, z down) to ECEF. Evidence on the example:
  ``R(q)^T v_e`` is 99.8 % forward (mean (16.8, 0.24, -1.1) m/s at 17 m/s), the device z axis
  points to local down (0.997), and the yaw from ``R_ne R(q)`` is 1.4 deg against a velocity
  course of 2.1 deg. The transpose hypothesis gives 36 deg roll, 30 deg pitch: wrong.
  (The README's "rotate from ECEF to the camera frame" is the passive reading of the same.)
* The IMU axes are already forward-right-down: mean specific force (-0.57, -0.13, -9.66).
* ``bearing`` of live_gnss_ublox is degrees from north (2.14 deg vs 2.12 deg velocity course);
  ``altitude`` is ellipsoidal (31.6 m pose height vs 33.4 m; the geoid is -32 m there).
* GNSS epochs: the logged (receive) times ``t`` are 0.20 s after the UTC stamps, with 0.18-0.24 s
  of jitter; the UTC stamps alone agree worse with the pose (2.1 m vs 1.5 m horizontal RMS), so
  the epochs are the UTC stamps plus the median receive latency (:func:`_fix_epochs`): the receive
  times' time base without their jitter (pose residual about its mean 0.23 m instead of 0.28 m;
  the along-track jitter spoiled the velocity-matching yaw of a moving start).

Conversions
-----------
* Time: GPS seconds of week (``gps_time=True``): boot time + the constant offset of
  ``frame_gps_times - frame_times``; week in ``meta["gps_week"]``. Else boot time, week 0.
* IMU: point samples (phone sensors) -> trapezoid increments; gyro ``"calibrated"`` (default) or
  ``"uncalibrated"``. CAN speed interpolated to the IMU times as ``ImuData.odometer``.
* GNSS: no accuracy in the log: defaults 2.5 m N/E, 5 m D. No velocity vector (speed and
  bearing only, kept in ``meta["gnss_speed"]``, ``meta["gnss_bearing"]``).
* Reference: the global pose: ECEF position -> geodetic, velocity -> NED (``R_ne``), attitude
  ``R_nb = R_ne R(q)`` -> roll, pitch, yaw. It is the camera's pose (lever arm to the IMU unknown,
  both inside the same device).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fusion.attitude import dcm_to_euler, quat_to_dcm
from fusion.earth import ecef_to_geodetic, rot_ne
from fusion.errors import InputError
from fusion.io import _logutil as U
from fusion.types import Flight, GnssData, Trajectory


def find_segment(path) -> Path:
    """The segment folder at or directly below ``path`` (the one holding ``processed_log``)."""
    p = Path(path)
    if (p / "processed_log").is_dir():
        return p
    if (p / "segment" / "processed_log").is_dir():
        return p / "segment"
    subs = [d for d in p.iterdir() if d.is_dir() and (d / "processed_log").is_dir()] if p.is_dir() else []
    if len(subs) == 1:
        return subs[0]
    raise InputError("not a comma2k19 segment: no processed_log folder", path)


def _load(seg, rel, ndim=None, required=True):
    f = seg / rel
    if not f.is_file():
        if required:
            raise InputError(f"required array {rel} missing", seg)
        return None
    try:
        a = np.load(f, allow_pickle=False)
    except Exception as e:  # ValueError / EOFError / UnpicklingError on truncated or foreign files
        raise InputError(f"not a readable .npy array ({type(e).__name__}: {e})", f) from None
    if ndim is not None and a.ndim != ndim:
        raise InputError(f"expected a {ndim}-d array, got shape {a.shape}", f)
    return np.asarray(a, float)


def _series(seg, rel, width):
    t = _load(seg, f"{rel}/t", 1)
    v = _load(seg, f"{rel}/value")
    v = v.reshape(len(v), -1) if v.ndim else v
    if len(v) != len(t) or v.shape[1] != width:
        raise InputError(f"value has shape {v.shape}, expected ({len(t)}, {width}) to match t", seg / rel)
    ok = np.isfinite(t) & np.isfinite(v).all(axis=1)
    t, v = t[ok], v[ok]
    keep = U.strictly_increasing(t)
    return t[keep], v[keep]


#: largest spread [s] of (receive time - UTC stamp) about its median for the UTC stamps to be used
_MAX_JITTER = 0.5


def _fix_epochs(t_recv, utc):
    """GNSS epochs [boot s]: the receiver's UTC stamps (an exact 0.1 s grid) plus the median
    of ``receive time - UTC stamp`` (the logging latency, 0.205 s on the example), so the
    epochs keep the receive times' mean (the pose agrees best with it) without their jitter
    (0.18-0.24 s on the example: 0.3-1 m along track at 20 m/s). The receive times when the
    stamps are not increasing or the spread exceeds :data:`_MAX_JITTER`.

    Returns ``(t, note)``.
    """
    d = t_recv - utc
    ok = np.all(np.isfinite(utc)) and np.all(np.diff(utc) > 0)
    if ok and len(d):
        lat = float(np.median(d))
        if np.max(np.abs(d - lat)) <= _MAX_JITTER:
            return utc + lat, (f"GNSS epochs: UTC stamps + the median logging latency (receive times "
                               f"jitter {np.std(d) * 1e3:.0f} ms RMS about it)")
    return t_recv, "GNSS epochs: receive times (UTC stamps unusable)"


def read_comma2k19(path, *, gyro: str = "calibrated", gps_time: bool = True) -> Flight:
    """Read a comma2k19 segment into a :class:`~fusion.types.Flight` (see the module docstring)."""
    if gyro not in ("calibrated", "uncalibrated"):
        raise ValueError(f"gyro must be 'calibrated' or 'uncalibrated', got {gyro!r}")
    seg = find_segment(path)
    missing, notes = [], ["IMU-to-camera lever arm unknown (same device), zero assumed"]

    ta, acc = _series(seg, "processed_log/IMU/accelerometer", 3)
    tw, w = _series(seg, "processed_log/IMU/" + ("gyro" if gyro == "calibrated" else "gyro_uncalibrated"), 3)
    if len(ta) < 2:
        raise InputError("fewer than 2 accelerometer samples", seg / "processed_log/IMU/accelerometer")
    if len(tw) != len(ta) or np.any(tw != ta):
        w = U.interp(tw, w, ta)
        ok = np.isfinite(w).all(axis=1)
        ta, acc, w = ta[ok], acc[ok], w[ok]
        notes.append("gyro interpolated to the accelerometer times")

    offset, week, time_system = 0.0, 0, "boot time [s], week 0"
    ft = _load(seg, "global_pose/frame_times", 1, required=False)
    fg = _load(seg, "global_pose/frame_gps_times", 2, required=False)
    if gps_time and ft is not None and fg is not None and len(ft) == len(fg) and len(ft):
        week = int(np.median(fg[:, 0]))
        offset = float(np.median(fg[:, 1] + (fg[:, 0] - week) * U.SECONDS_PER_WEEK - ft))
        time_system = f"GPS seconds of week: boot time + {offset:.6f} s (global_pose frame_gps_times - frame_times)"

    odo, odo_note = None, None
    if (seg / "processed_log/CAN/speed/t").is_file():
        ts, sp = _series(seg, "processed_log/CAN/speed", 1)
        odo = np.interp(ta, ts, sp[:, 0])
        odo_note = "CAN speed interpolated to IMU times (held at the ends)"
    else:
        missing.append("odometer")
    t = ta + offset
    imu = U.rates_to_imu(t, w, acc, "trapezoid", odometer=odo)

    gnss, gmeta = None, {}
    if (seg / "processed_log/GNSS/live_gnss_ublox/t").is_file():
        tg, g = _series(seg, "processed_log/GNSS/live_gnss_ublox", 6)
        tg, tnote = _fix_epochs(tg, g[:, 3] / 1000.0)
        notes.append(tnote)
        n = len(tg)
        gnss = GnssData(tg + offset, np.radians(g[:, 0]), np.radians(g[:, 1]), g[:, 4].copy(),
                        np.tile([U.DEFAULT_POS_STD_H, U.DEFAULT_POS_STD_H, U.DEFAULT_POS_STD_V], (n, 1)))
        gmeta = {**U.gnss_meta(tg), "gnss_std_source": U.DEFAULT_STD_NOTE, "gnss_height_datum": "ellipsoidal",
                 "gnss_speed": g[:, 2].copy(), "gnss_bearing": np.radians(g[:, 5]),
                 "gnss_utc": g[:, 3] / 1000.0, "gnss_receiver": "u-blox (live_gnss_ublox)"}
        missing.append("GNSS velocity (speed and bearing only)")
    else:
        missing.append("GNSS")

    truth = None
    if ft is not None:
        pe = _load(seg, "global_pose/frame_positions", 2)
        ve = _load(seg, "global_pose/frame_velocities", 2)
        q = _load(seg, "global_pose/frame_orientations", 2)
        for name, a, wdt in (("frame_positions", pe, 3), ("frame_velocities", ve, 3), ("frame_orientations", q, 4)):
            if a.shape != (len(ft), wdt):
                raise InputError(f"shape {a.shape}, expected ({len(ft)}, {wdt}) to match frame_times",
                                 seg / "global_pose" / name)
        keep = U.strictly_increasing(ft)
        ft, pe, ve, q = ft[keep], pe[keep], ve[keep], q[keep]
        lat, lon, h = ecef_to_geodetic(pe)
        R_ne = rot_ne(lat, lon)
        vel_n = np.einsum("nij,nj->ni", R_ne, ve)
        R_nb = R_ne @ quat_to_dcm(q / np.linalg.norm(q, axis=1, keepdims=True))
        eul = np.column_stack(dcm_to_euler(R_nb))
        truth = Trajectory(ft + offset, lat, lon, h, vel_n, eul, week=week,
                           meta={"source": str(seg / "global_pose"),
                                 "kind": "comma2k19 global pose (post-processed INS/GNSS/vision, camera)",
                                 "quaternion": "q_eb: R(q) maps device FRD to ECEF"})
    else:
        missing += ["reference position", "reference velocity", "reference attitude"]

    meta = {"format": "comma2k19", "source": str(seg), "time_system": time_system, "gps_week": week,
            "log_to_gps_offset": offset, "increments": "trapezoid over sample intervals from point-sampled rates",
            "gyro": gyro, "antlever": np.zeros(3), "missing": missing,
            "notes": notes + ([odo_note] if odo_note else []), **U.imu_meta(imu), **gmeta}
    return Flight(imu=imu, gnss=gnss, truth=truth, meta=meta)
