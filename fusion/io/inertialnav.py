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
``ATT.txt``        ``t t a b c 0 0``: the autopilot's attitude, in one of two layouts (below)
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
* ``ATT.txt`` layouts (no header, 7 fields in both; told apart by content, ``meta["att_layout"]``):

  - ``euler_deg``: ``a b c`` = roll, pitch, yaw [deg], ZYX, yaw from north (InertialNav's own
    layout; ``InputFilesPX4_flow``, ``quad106``).
  - ``quat_wxy_deg``: ``a b c`` = (qw, qx, qy) x 180/pi of the body-to-NED quaternion
    (``f450_glitch_log``: the first three fields of PX4 sdlog2's ATT message ``qw qx qy qz Roll
    Pitch Yaw ...``, exported as if they were roll / pitch / yaw in rad; it reads "56 deg roll"
    at rest, i.e. qw = 0.978). qz is not in the file: its size is ``sqrt(1 - qw^2 - qx^2 - qy^2)``,
    its sign is fixed per stretch between the places it can change (minima of |qz| below 0.05,
    sign jumps of the stored quaternion) by the gyros, else by continuity.

  Detection: the rotation of each candidate attitude over 0.3 s is compared with the gyros'
  integral over the same span (moving spans, a constant gyro bias removed): the median
  residual over the median rotation (``meta["att_layout_check"]``: PX4 flow 0.07, quad106
  0.03, F450 0.07 as a quaternion and 0.91 as Euler angles). ``quat_wxy_deg`` needs every row
  with ``|(a, b, c)| <= 180/pi`` and a mismatch < 0.5 and < half the Euler reading's; the Euler
  reading is rejected (InputError naming ATT.txt and the line of the worst span) when it moves
  and its mismatch is > 0.5, or when an angle is out of range. Without motion to check,
  roll / pitch / yaw is assumed (noted in the check).
* Reference (``Flight.truth``): ``GPOSonboard.txt`` position/velocity with ``ATT.txt`` attitude
  interpolated to its epochs. Without GPOSonboard, an attitude-only reference at the ATT
  epochs whose position and velocity are NaN (``ref_position="nan"``) or the GNSS fixes
  linearly interpolated (``ref_position="gnss"``).
* Magnetometer (offset-corrected, gauss), airspeed and baro height go to ``meta["aux"]``.
"""
from __future__ import annotations

import numpy as np

from fusion.attitude import dcm_to_euler, dcm_to_rotvec, euler_to_dcm, quat_to_dcm
from fusion.errors import InputError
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


R2D = 180.0 / np.pi
QZ_SPLIT = 0.05          # |qz| below which its sign may change between samples
# ATT.txt column layouts (fields 3-5, 1-based; fields 6-7 are zeros in all three logs)
ATT_LAYOUTS = {
    "euler_deg": "roll, pitch, yaw [deg] (ZYX, yaw from north): InertialNav's layout "
                 "(InputFilesPX4_flow, quad106)",
    "quat_wxy_deg": "qw, qx, qy of the body-to-NED quaternion times 180/pi: the first three fields of "
                    "PX4 sdlog2's ATT message (qw qx qy qz Roll Pitch Yaw ...) exported as if they were "
                    "roll, pitch, yaw in rad; qz is not in the file, its size follows from |q| = 1 and its "
                    "sign from the gyros (f450_glitch_log)",
}


def _gyro_pairs(ta, imu_t, gyro, lag):
    """Epoch pairs (k, j) ~``lag`` s apart and the gyro-integrated rotation between them."""
    cum = np.vstack([np.zeros(3), np.cumsum(0.5 * (gyro[1:] + gyro[:-1]) * np.diff(imu_t)[:, None], axis=0)])
    j = np.searchsorted(ta, ta + lag)
    k = np.nonzero((j < len(ta)) & (ta >= imu_t[0]))[0]     # both epochs inside the IMU span
    j = j[k]
    k, j = k[ta[j] <= imu_t[-1]], j[ta[j] <= imu_t[-1]]
    c = np.column_stack([np.interp(ta, imu_t, cum[:, i]) for i in range(3)])
    return k, j, c[j] - c[k], ta[j] - ta[k]


def _pair_residual(R, k, j, G):
    """|rotation between the ATT epochs - the gyro's| per pair [rad]."""
    A = dcm_to_rotvec(np.einsum("nji,njk->nik", R[k], R[j]))
    return np.linalg.norm(A - G, axis=1)


def _mismatch(R, pairs, moving):
    """Median pair residual over the median gyro rotation on moving pairs (~0 when ATT is the
    attitude the gyros turn, ~1 or more when it is not)."""
    k, j, G, dt = (x[moving] for x in pairs)
    d = dcm_to_rotvec(np.einsum("nji,njk->nik", R[k], R[j])) - G
    d += dt[:, None] * (-(d * dt[:, None]).sum(0) / np.sum(dt * dt))     # less a constant gyro bias (LS)
    r = np.linalg.norm(d, axis=1)
    return float(np.median(r) / np.median(np.linalg.norm(G, axis=1))), r


def _quat_from_wxy(c, pairs):
    """Full quaternions from (qw, qx, qy): |qz| from the norm, its sign per stretch between the
    places it can change (|qz| minima below QZ_SPLIT, sign jumps of the stored quaternion)
    from the gyros, else from continuity."""
    n = len(c)
    zm = np.sqrt(np.clip(1.0 - np.sum(c * c, axis=1), 0.0, None))
    jump = np.r_[False, np.linalg.norm(np.diff(c, axis=0), axis=1) > 0.3]
    locmin = np.r_[False, (zm[1:-1] <= zm[:-2]) & (zm[1:-1] <= zm[2:]), False] & (zm < QZ_SPLIT)
    seg = np.cumsum(jump | locmin)
    k, j, G, dt = pairs             # gyro bias ignored: a few deg/s is < 1 deg over the 0.3 s pairs
    same = seg[k] == seg[j]
    qp = np.column_stack([c, zm])
    qm = np.column_stack([c, -zm])
    rp = _pair_residual(quat_to_dcm(qp), k[same], j[same], G[same])
    rm = _pair_residual(quat_to_dcm(qm), k[same], j[same], G[same])
    sk = seg[k[same]]
    nseg = seg[-1] + 1
    dp = np.bincount(sk, rm - rp, minlength=nseg)          # > 0: + fits the gyros better
    tot = np.bincount(sk, rm + rp, minlength=nseg)
    cnt = np.bincount(sk, minlength=nseg)
    sign = np.ones(n)
    start = np.r_[0, np.nonzero(np.diff(seg))[0] + 1]
    prev = None
    for s, a in enumerate(start):
        b = start[s + 1] if s + 1 < len(start) else n
        if cnt[s] >= 3 and abs(dp[s]) > 0.1 * tot[s]:
            sg = 1.0 if dp[s] > 0 else -1.0
        elif prev is not None:                              # continuity with the stretch before
            d = [min(np.linalg.norm(np.r_[c[a], g * zm[a]] - prev), np.linalg.norm(np.r_[c[a], g * zm[a]] + prev))
                 for g in (1.0, -1.0)]
            sg = 1.0 if d[0] <= d[1] else -1.0
        else:
            sg = 1.0
        sign[a:b] = sg
        prev = np.r_[c[b - 1], sg * zm[b - 1]]
    return np.column_stack([c, sign * zm])


def _read_att(a, lines, label, imu_t, gyro):
    """Euler angles [rad] from ATT.txt in whichever layout it holds (ATT_LAYOUTS), with an
    ``info`` dict (layout, gyro mismatch of each candidate)."""
    ta = a[:, 0] / 1000.0
    c = a[:, 2:5] / R2D
    info = {}
    pairs = _gyro_pairs(ta, imu_t, gyro, 0.3) if len(ta) > 10 else None
    moving = None
    if pairs is not None:
        moving = np.linalg.norm(pairs[2], axis=1) > 3.0 / R2D
        if moving.sum() < 20:
            moving = None
    R_e = euler_to_dcm(c[:, 0], c[:, 1], c[:, 2])
    cand = bool(np.all(np.sum(c * c, axis=1) <= 1.0 + 1e-4))
    if moving is not None:
        info["gyro_mismatch_euler"], r_e = _mismatch(R_e, pairs, moving)
    if cand and moving is not None:
        q = _quat_from_wxy(c, pairs)
        R_q = quat_to_dcm(q)
        info["gyro_mismatch_quat"], _ = _mismatch(R_q, pairs, moving)
        if info["gyro_mismatch_quat"] < 0.5 and info["gyro_mismatch_quat"] < 0.5 * info["gyro_mismatch_euler"]:
            info["layout"] = "quat_wxy_deg"
            return ta, np.column_stack(dcm_to_euler(R_q)), info
    if moving is not None and info["gyro_mismatch_euler"] > 0.5:
        worst = pairs[0][moving][np.argmax(r_e)]
        raise InputError(
            "fields 3-5 are neither roll/pitch/yaw [deg] nor (qw, qx, qy) x 180/pi of the attitude the "
            f"gyros turn (rotation over 0.3 s differs from the gyros' by {info['gyro_mismatch_euler']:.0%} "
            "median as roll/pitch/yaw" + (f", {info['gyro_mismatch_quat']:.0%} as a quaternion" if cand else "")
            + f"); worst at t = {ta[worst]:.3f} s", label, None if lines is None else int(lines[worst]))
    bad = np.nonzero((np.abs(a[:, 2]) > 180.0) | (np.abs(a[:, 3]) > 90.0) | (np.abs(a[:, 4]) > 360.0))[0]
    if len(bad):
        i = bad[0]
        raise InputError(f"roll/pitch/yaw {a[i, 2]:.3f} {a[i, 3]:.3f} {a[i, 4]:.3f} deg out of range",
                         label, None if lines is None else int(lines[i]))
    info["layout"] = "euler_deg"
    if moving is None:
        info["note"] = "too little motion to check the layout against the gyros: roll/pitch/yaw assumed"
    return ta, c.copy(), info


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
        a, al = _table(src, "ATT.txt", 7)
        ta, eul, ainfo = _read_att(a, al, src.label("ATT.txt"), t, v[:, 2:5])
        att = (ta, eul)
        gmeta["att_layout"] = ainfo["layout"]
        gmeta["att_layout_check"] = {k: x for k, x in ainfo.items() if k != "layout"}
        if ainfo["layout"] != "euler_deg":
            notes.append("ATT.txt holds " + ATT_LAYOUTS[ainfo["layout"]])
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
