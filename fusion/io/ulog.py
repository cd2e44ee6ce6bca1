"""PX4 ULog files (``.ulg``), read with `pyulog <https://github.com/PX4/pyulog>`_.

Topics used (``multi_id`` 0 unless asked otherwise):

* IMU: ``vehicle_imu`` (``delta_angle`` [rad], ``delta_velocity`` [m/s], ``*_dt`` [us]) when
  it is logged continuously (its intervals cover >= 90 % of its span; PX4 often logs it
  at 2 Hz only, then it is useless), else ``sensor_combined``: ``gyro_rad`` [rad/s] and
  ``accelerometer_m_s2`` [m/s^2], body FRD, each the mean over ``*_integral_dt`` (us as an
  integer in PX4 >= 1.10, s as a float in older logs) ending at ``timestamp`` (the
  accelerometer at ``timestamp + accelerometer_timestamp_relative``). Means become
  increments over the intervals between logged samples (``w (t[k] - t[k-1])``), so a
  dropped sample leaves no hole in the integration (``meta["imu_gaps"]`` counts them).
* GNSS: ``vehicle_gps_position`` or ``sensor_gps``, fixes with ``fix_type >= 3``:
  lat/lon [1e-7 deg or deg], height ``alt_ellipsoid`` [mm] when non-zero else ``alt`` (MSL),
  NED velocity ``vel_{n,e,d}_m_s``, 1-sigma ``eph`` (N and E), ``epv`` (D),
  ``s_variance_m_s`` (velocity, per axis; PX4 logs the speed accuracy under this name).
* Reference (EKF2): ``vehicle_local_position`` (``x y z`` NED [m] from ``ref_lat/ref_lon/ref_alt``,
  ``vx vy vz``) at its epochs, ``vehicle_attitude`` ``q`` (Hamilton, scalar first, body FRD to
  NED, i.e. ``q_nb``; checked: its yaw equals ``vehicle_local_position.heading`` and its
  roll/pitch the accelerometer leveling) interpolated to them, and ``vehicle_global_position``
  lat/lon/alt when logged. Without a global reference (``xy_global`` false or ``ref_lat``/
  ``ref_lon`` zero) the horizontal position is NaN; PX4's azimuthal-equidistant local frame
  is inverted otherwise. Components whose ``*_valid`` flag is false are NaN. The local NED
  position is kept in ``truth.meta["local_position_n"]``.

A truncated file reads up to where it ends (pyulog's behaviour) with a warning: a complete
log ends at a message boundary, a cut one inside its last message (:func:`cut_inside_message`,
``meta["truncated"]``). A file that is not a ULog, or one without IMU data, raises
:class:`~fusion.errors.InputError`.

Time: ``timestamp`` [us since boot] / 1e6. With ``gps_time=True`` and GNSS fixes carrying
``time_utc_usec``, all times are shifted to GPS seconds of week by the median of
(GPS time of the fix - its timestamp) (latency not removed; leap seconds from a table).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fusion.attitude import dcm_to_euler, quat_to_dcm
from fusion.errors import InputError
from fusion.io import _logutil as U
from fusion.types import Flight, GnssData, ImuData, Trajectory

PX4_EARTH_RADIUS = 6371000.0   #: CONSTANTS_RADIUS_OF_EARTH of PX4's map projection [m]
ULOG_MAGIC = b"ULog\x01\x12\x35"


def _open(path):
    try:
        from pyulog import ULog
    except ImportError as e:  # pragma: no cover - dependency
        raise ImportError("reading ULog files needs pyulog (pip install pyulog)") from e
    p = Path(path)
    if not p.is_file():
        raise InputError("no such file", path)
    with open(p, "rb") as fh:
        head = fh.read(16)
    if not head.startswith(ULOG_MAGIC):
        raise InputError("not a ULog file (bad magic bytes)", path)
    try:
        return ULog(str(p))
    except Exception as e:  # pyulog raises assorted errors on truncated/corrupt files
        raise InputError(f"corrupt or truncated ULog ({type(e).__name__}: {e})", path) from None


def cut_inside_message(path) -> int:
    """Bytes missing from the last message of a ULog (0 for a file that ends at a message
    boundary, as a complete log does). Walks the message headers (uint16 size, uint8 type,
    then ``size`` bytes) after the 16-byte file header."""
    data = Path(path).read_bytes()
    n, i = len(data), 16
    while i + 3 <= n:
        i += 3 + (data[i] | (data[i + 1] << 8))
    return max(i - n, 0) if i != n else 0


def _topic(ulog, name, multi_id=0):
    for d in ulog.data_list:
        if d.name == name and d.multi_id == multi_id:
            return d.data
    return None


def _vec(d, base, n=3):
    return np.column_stack([np.asarray(d[f"{base}[{i}]"], float) for i in range(n)])


def _seconds_dt(x):
    """``*_integral_dt`` to seconds: integers (PX4 >= 1.10) are us, floats below 1 are s."""
    x = np.asarray(x)
    if np.issubdtype(x.dtype, np.integer) or np.nanmedian(x) > 1.0:
        return x.astype(float) * 1e-6
    return x.astype(float)


def _imu(ulog, imu, multi_id, path):
    """(t [s], dtheta, dvel, t0, source, note) from vehicle_imu or sensor_combined."""
    vi = _topic(ulog, "vehicle_imu", multi_id)
    if imu in ("auto", "vehicle_imu") and vi is not None and len(vi["timestamp"]) > 2:
        t = np.asarray(vi.get("timestamp_sample", vi["timestamp"]), float) * 1e-6
        dt = _seconds_dt(vi["delta_angle_dt"])
        span = t[-1] - t[0]
        cover = float(np.sum(dt[1:]) / span) if span > 0 else 0.0
        if cover >= 0.9 or imu == "vehicle_imu":
            keep = U.strictly_increasing(t)
            return (t[keep], _vec(vi, "delta_angle")[keep], _vec(vi, "delta_velocity")[keep],
                    float(t[keep][0] - dt[keep][0]), "vehicle_imu delta angles/velocities", None)
        note = f"vehicle_imu logged too sparsely ({cover:.0%} coverage): sensor_combined used"
    else:
        note = None
    if imu == "vehicle_imu":
        raise InputError(f"no vehicle_imu topic (multi_id {multi_id})", path)
    sc = _topic(ulog, "sensor_combined", 0)
    if sc is None or len(sc["timestamp"]) < 2:
        raise InputError("no IMU data: neither vehicle_imu nor sensor_combined is logged", path)
    t = np.asarray(sc["timestamp"], float) * 1e-6
    keep = U.strictly_increasing(t)
    t = t[keep]
    w = _vec(sc, "gyro_rad")[keep]
    f = _vec(sc, "accelerometer_m_s2")[keep]
    dt0 = _seconds_dt(sc["gyro_integral_dt"])[keep][0]
    imu_data = U.rates_to_imu(t, w, f, "rectangle", t0=float(t[0] - dt0))
    return (t, imu_data.dtheta, imu_data.dvel, imu_data.t0,
            "sensor_combined interval-mean rates x logged intervals", note)


def _gnss(ulog):
    d = None
    for name in ("vehicle_gps_position", "sensor_gps"):
        d = _topic(ulog, name, 0)
        if d is not None and len(d["timestamp"]):
            break
        d = None
    if d is None:
        return None, {}, None
    fix = np.asarray(d["fix_type"]) >= 3
    if not fix.any():
        return None, {"gnss_note": "no 3D fix"}, None
    sel = lambda k: np.asarray(d[k])[fix]  # noqa: E731
    t = sel("timestamp").astype(float) * 1e-6
    if "latitude_deg" in d:
        lat, lon = sel("latitude_deg").astype(float), sel("longitude_deg").astype(float)
        h_ell = sel("altitude_ellipsoid_m").astype(float) if "altitude_ellipsoid_m" in d else None
        h_msl = sel("altitude_msl_m").astype(float)
    else:
        lat, lon = sel("lat") * 1e-7, sel("lon") * 1e-7
        h_ell = sel("alt_ellipsoid") * 1e-3 if "alt_ellipsoid" in d else None
        h_msl = sel("alt") * 1e-3
    if h_ell is not None and np.all(h_ell != 0):
        h, datum = h_ell, "ellipsoidal (alt_ellipsoid)"
        undulation = float(np.median(h_ell - h_msl))
    else:
        h, datum, undulation = h_msl, "MSL (alt)", None
    eph, epv = sel("eph").astype(float), sel("epv").astype(float)
    sv = sel("s_variance_m_s").astype(float) if "s_variance_m_s" in d else np.full(len(t), U.DEFAULT_VEL_STD)
    vel = np.column_stack([sel("vel_n_m_s"), sel("vel_e_m_s"), sel("vel_d_m_s")]).astype(float)
    keep = U.strictly_increasing(t)
    if "vel_ned_valid" in d and not np.all(sel("vel_ned_valid")):
        vel_ok = sel("vel_ned_valid").astype(bool)
        keep = keep[vel_ok[keep]]
    utc = sel("time_utc_usec").astype(float)[keep] if "time_utc_usec" in d else None
    pos_std = np.column_stack([eph, eph, epv])[keep]
    gn = GnssData(t[keep], np.radians(lat[keep]), np.radians(lon[keep]), h[keep].copy(),
                  np.maximum(pos_std, 0.01), vel[keep],
                  np.repeat(np.maximum(sv[keep], 0.01)[:, None], 3, axis=1))
    meta = {**U.gnss_meta(gn.t), "gnss_std_source": "eph (N, E), epv (D), s_variance_m_s (velocity)",
            "gnss_height_datum": datum, "gnss_velocity_source": "vel_n/e/d_m_s"}
    if undulation is not None:
        meta["geoid_undulation"] = undulation
    return gn, meta, utc


def _reproject(x, y, lat0, lon0):
    """PX4 ``map_projection_reproject``: local north/east [m] -> lat, lon [rad] (azimuthal equidistant)."""
    xr, yr = x / PX4_EARTH_RADIUS, y / PX4_EARTH_RADIUS
    c = np.hypot(xr, yr)
    sc, cc = np.sin(c), np.cos(c)
    s0, c0 = np.sin(lat0), np.cos(lat0)
    safe = np.where(c > 0, c, 1.0)
    lat = np.where(c > 0, np.arcsin(np.clip(cc * s0 + xr * sc * c0 / safe, -1, 1)), lat0)
    lon = np.where(c > 0, lon0 + np.arctan2(yr * sc, c * c0 * cc - xr * s0 * sc), lon0)
    return lat, lon


def _reference(ulog, geoid):
    att = _topic(ulog, "vehicle_attitude", 0)
    lp = _topic(ulog, "vehicle_local_position", 0)
    gp = _topic(ulog, "vehicle_global_position", 0)
    missing = []
    if att is None and lp is None:
        return None, ["reference position", "reference velocity", "reference attitude"]
    if lp is not None:
        t = np.asarray(lp["timestamp"], float) * 1e-6
    else:
        t = np.asarray(att["timestamp"], float) * 1e-6
    keep = U.strictly_increasing(t)
    t = t[keep]
    n = len(t)
    eul = np.full((n, 3), np.nan)
    if att is not None:
        ta = np.asarray(att["timestamp"], float) * 1e-6
        ka = U.strictly_increasing(ta)
        q = U.interp_quat(ta[ka], _vec(att, "q", 4)[ka], t)
        ok = np.isfinite(q).all(axis=1)
        eul[ok] = np.column_stack(dcm_to_euler(quat_to_dcm(q[ok])))
    else:
        missing.append("reference attitude")
    lat = lon = h = np.full(n, np.nan)
    vel = np.full((n, 3), np.nan)
    meta = {"kind": "PX4 EKF2 estimate (vehicle_local_position, vehicle_attitude)"}
    if lp is not None:
        g = lambda k: np.asarray(lp[k], float)[keep] if k in lp else None  # noqa: E731
        flag = lambda k: (np.asarray(lp[k])[keep].astype(bool) if k in lp else np.ones(n, bool))  # noqa: E731
        pos_n = np.column_stack([g("x"), g("y"), g("z")])
        pos_n[~flag("xy_valid"), :2] = np.nan
        pos_n[~flag("z_valid"), 2] = np.nan
        vel = np.column_stack([g("vx"), g("vy"), g("vz")])
        vel[~flag("v_xy_valid"), :2] = np.nan
        vel[~flag("v_z_valid"), 2] = np.nan
        meta["local_position_n"] = pos_n
        ref_lat, ref_lon, ref_alt = np.radians(g("ref_lat")), np.radians(g("ref_lon")), g("ref_alt")
        xy_glob = flag("xy_global") & (ref_lat != 0) & (ref_lon != 0)
        z_glob = flag("z_global") & (ref_alt != 0)
        lat, lon = np.full(n, np.nan), np.full(n, np.nan)
        if xy_glob.any():
            la, lo = _reproject(pos_n[:, 0], pos_n[:, 1], ref_lat, ref_lon)
            lat[xy_glob], lon[xy_glob] = la[xy_glob], lo[xy_glob]
        h = np.where(z_glob, ref_alt - pos_n[:, 2], np.nan)
        if geoid is not None:
            h = h + geoid
            meta["height"] = "ref_alt - z (MSL) + GNSS geoid undulation"
    else:
        missing.append("reference velocity")
    if gp is not None and len(gp["timestamp"]):
        tg = np.asarray(gp["timestamp"], float) * 1e-6
        kg = U.strictly_increasing(tg)
        lat = np.radians(U.interp(tg[kg], np.asarray(gp["lat"], float)[kg], t))
        lon = np.radians(U.interp(tg[kg], np.unwrap(np.asarray(gp["lon"], float)[kg], period=360), t))
        if "alt_ellipsoid" in gp and np.all(np.asarray(gp["alt_ellipsoid"]) != 0):
            h = U.interp(tg[kg], np.asarray(gp["alt_ellipsoid"], float)[kg], t)
        else:
            h = U.interp(tg[kg], np.asarray(gp["alt"], float)[kg], t) + (geoid or 0.0)
        meta["kind"] = "PX4 EKF2 estimate (vehicle_global_position, vehicle_local_position, vehicle_attitude)"
    if not np.isfinite(lat).any():
        missing.append("reference horizontal position")
    if not np.isfinite(h).any():
        missing.append("reference height")
    if not np.isfinite(vel[:, :2]).any():
        missing.append("reference horizontal velocity")
    return Trajectory(t, lat, lon, h, vel, eul, meta=meta), missing


def read_ulog(path, *, imu: str = "auto", multi_id: int = 0, gps_time: bool = True) -> Flight:
    """Read a PX4 ULog into a :class:`~fusion.types.Flight` (see the module docstring).

    Parameters
    ----------
    imu : ``"auto"`` (continuous ``vehicle_imu`` if logged, else ``sensor_combined``),
        ``"vehicle_imu"`` or ``"sensor_combined"``.
    multi_id : instance of ``vehicle_imu``.
    gps_time : shift times to GPS seconds of week when the GNSS carries UTC time.
    """
    if imu not in ("auto", "vehicle_imu", "sensor_combined"):
        raise ValueError(f"imu must be 'auto', 'vehicle_imu' or 'sensor_combined', got {imu!r}")
    ulog = _open(path)
    missing, notes = [], ["lever arm unknown, zero assumed"]
    cut = cut_inside_message(path)
    if cut:
        import warnings
        msg = f"truncated log: the file ends inside its last message ({cut} bytes missing); read up to there"
        notes.append(msg)
        warnings.warn(f"{path}: {msg}", UserWarning, stacklevel=2)
    t, dth, dv, t0, imu_src, note = _imu(ulog, imu, multi_id, path)
    if note:
        notes.append(note)
    gnss, gmeta, utc = _gnss(ulog)
    if gnss is None:
        missing.append("GNSS")
    truth, tmiss = _reference(ulog, gmeta.get("geoid_undulation"))
    missing += tmiss

    offset, week, time_system = 0.0, 0, "boot time [s] (timestamp / 1e6), week 0"
    if gps_time and gnss is not None and utc is not None and np.any(utc > 0):
        ok = utc > 0
        wk, sow = U.utc_to_gps(utc[ok] * 1e-6)
        week = int(np.median(wk))
        offset = float(np.median(sow + (wk - week) * U.SECONDS_PER_WEEK - gnss.t[ok]))
        time_system = (f"GPS seconds of week: boot time + median(GPS time of fix - timestamp) ({offset:.3f} s); "
                       "latency not removed")
    imu_data = ImuData(t + offset, np.ascontiguousarray(dth), np.ascontiguousarray(dv), None, t0 + offset)
    if gnss is not None:
        gnss.t = gnss.t + offset
    if truth is not None:
        truth.t = truth.t + offset
        truth.week = week
        truth.meta["source"] = str(path)

    info = {k: v for k, v in ulog.msg_info_dict.items() if isinstance(v, (str, int, float))}
    meta = {"format": "ulog", "source": str(path), "time_system": time_system, "gps_week": week,
            "log_to_gps_offset": offset, "increments": imu_src, "antlever": np.zeros(3),
            "missing": missing, "notes": notes, "info": info,
            "params": dict(ulog.initial_parameters), "dropouts": len(ulog.dropouts), "truncated": bool(cut),
            **U.imu_meta(imu_data), **gmeta}
    return Flight(imu=imu_data, gnss=gnss, truth=truth, meta=meta)
