"""Initial alignment: coarse leveling, analytic gyrocompassing, in-motion heading from
GNSS velocity, and the moving start (memo "Three-dimensional motion", fig. 4; "Rotating
spherical Earth").

* **Leveling** (memo fig. 4): at rest the accelerometers read ``f_b = -R_bn g_n``, so the
  mean specific force gives roll and pitch. An accelerometer bias is indistinguishable
  from a tilt, ``f_x = db_x + g dtheta``: the pitch found is off by ``db_x / g`` (and the
  roll by ``-db_y / g``), whatever the averaging time.
* **Gyrocompassing** (memo "Rotating spherical Earth"): the gyros at rest read the Earth
  rate ``w_ib_b = R_bn (W cos(lat), 0, -W sin(lat))``; its component normal to the
  vertical points north. The heading error of the analytic solution is
  ``-db_E / (W cos(lat))`` for an east gyro bias ``db_E``; the filter refines it
  (:func:`fusion.ekf.run_ekf` with zero-velocity updates).
* **In-motion heading**: a land vehicle moves along its body x axis, so the GNSS course
  ``atan2(v_E, v_N)`` is its heading once the speed is well above the velocity noise.
* **Transfer alignment** (memo appendix A, velocity matching) is the EKF's, run with the
  velocity of a reference navigator as its only measurement: :mod:`fusion.ekf.transfer`.
* **Moving start** (:func:`moving_alignment`): the GNSS velocities (or positions) matched
  to the specific force integrated through the gyro-only attitude (velocity / position
  integration formulas, Wahba's problem, a Gauss-Newton refinement with an accelerometer
  bias prior): the whole attitude of a device mounted askew, roll / pitch through gravity
  whatever the acceleration, yaw as far as the acceleration *changes*, with a covariance
  that says how far (docs/online_real.md, "Moving start: yaw from the data").
* **A recorded log's initial state** (:func:`align_log`): leveling over the static stretch
  at the start (at a start in motion: :func:`moving_alignment` over the shortest window,
  from 3 s growing by 1.5, that gives a yaw sigma below 5 deg), heading by gyrocompassing (navigation /
  tactical grades at a static start) or from GNSS: the horizontal velocity increments of
  the GNSS (``dv_n``) matched to the specific force integrated through a gyro-only
  attitude (``R_nb(t) = Rz(psi0) M(t)``, ``M`` from the levelled start with zero yaw), a
  closed-form 2-D fit ``psi0 = atan2(sum cross, sum dot)`` (:func:`heading_fit`) over the
  first ``heading_window`` seconds of motion. That works for multirotors (whose course is
  not their heading) as well as for aircraft and cars; when the motion has too little
  acceleration the first GNSS course (:func:`in_motion_heading`) carried back to the start
  by the gyros is used. Initial attitude sigma 5 / 5 / 30 deg for a GNSS-derived heading.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from fusion import earth
from fusion.attitude import dcm_to_euler, euler_to_dcm, rotvec_to_dcm, skew
from fusion.types import GnssData, ImuData, InitialState

DEG = np.pi / 180.0
#: grades whose gyros sense the Earth rate well enough to gyrocompass
GYROCOMPASS_GRADES = ("navigation", "tactical")


def mean_rates(imu: ImuData, t_start: float = -np.inf, t_end: float = np.inf):
    """Mean specific force ``f_b`` [m/s^2] and angular rate ``w_ib_b`` [rad/s] over the IMU
    samples ending in ``(t_start, t_end]``."""
    sel = imu.slice(t_start, t_end)
    T = float(np.sum(sel.dt))
    return np.sum(sel.dvel, axis=0) / T, np.sum(sel.dtheta, axis=0) / T


def coarse_level(f_b):
    """Roll and pitch [rad] from the mean specific force at rest (memo fig. 4).

    With ``f_b = -R_bn (0, 0, g) = g (sin(pitch), -sin(roll) cos(pitch), -cos(roll) cos(pitch))``:
    ``roll = atan2(-f_y, -f_z)``, ``pitch = atan2(f_x, sqrt(f_y^2 + f_z^2))``. An x-accelerometer
    bias ``b`` gives a pitch error of ``+b / g``.
    """
    fx, fy, fz = np.asarray(f_b, float)
    return float(np.arctan2(-fy, -fz)), float(np.arctan2(fx, np.hypot(fy, fz)))


def gyrocompass(f_b, w_ib_b):
    """Analytic alignment (roll, pitch, yaw) [rad] from the mean specific force and rate at rest.

    Down in body axes is ``-f_b / |f_b|``; north is the component of the Earth rate normal to
    it; east completes the triad, ``R_nb = [n_b, e_b, d_b]^T``. Heading error
    ``-db_E / (W cos(lat))`` for an east gyro bias ``db_E`` (memo "Rotating spherical Earth").
    """
    f = np.asarray(f_b, float)
    w = np.asarray(w_ib_b, float)
    d = -f / np.linalg.norm(f)
    wh = w - (w @ d) * d
    nrm = np.linalg.norm(wh)
    if nrm == 0.0:
        raise ValueError("no horizontal Earth rate (at a pole, or no rotation): heading is unobservable")
    n = wh / nrm
    e = np.cross(d, n)
    R_nb = np.vstack([n, e, d])
    roll = np.arctan2(R_nb[2, 1], R_nb[2, 2])
    pitch = np.arctan2(-R_nb[2, 0], np.hypot(R_nb[2, 1], R_nb[2, 2]))
    yaw = np.arctan2(R_nb[1, 0], R_nb[0, 0])
    return float(roll), float(pitch), float(yaw)


def static_alignment(imu: ImuData, t_start: float = -np.inf, t_end: float = np.inf, heading: Optional[float] = None):
    """Coarse static alignment over ``(t_start, t_end]``: leveling and, unless a ``heading`` is
    given, analytic gyrocompassing. Returns roll, pitch, yaw [rad]."""
    f, w = mean_rates(imu, t_start, t_end)
    if heading is not None:
        r, p = coarse_level(f)
        return r, p, float(heading)
    return gyrocompass(f, w)


def heading_from_velocity(v_n, min_speed: float = 2.0):
    """Heading (course) [rad] ``atan2(v_E, v_N)`` per row of NED velocities, NaN below
    ``min_speed`` [m/s] (a land vehicle's body x axis follows its velocity)."""
    v = np.atleast_2d(np.asarray(v_n, float))
    yaw = np.arctan2(v[:, 1], v[:, 0])
    yaw[np.hypot(v[:, 0], v[:, 1]) < min_speed] = np.nan
    return yaw


def gnss_velocity(gnss: GnssData):
    """NED velocity at the mid-points of consecutive GNSS fixes (finite differences):
    ``(t_mid, v_n)``; the receiver's velocity when present."""
    if gnss.vel_n is not None:
        return np.asarray(gnss.t, float), np.asarray(gnss.vel_n, float)
    p = earth.geodetic_to_ecef(gnss.lat, gnss.lon, gnss.h)
    dt = np.diff(gnss.t)
    v_e = np.diff(p, axis=0) / dt[:, None]
    lat = 0.5 * (gnss.lat[1:] + gnss.lat[:-1])
    lon = 0.5 * (gnss.lon[1:] + gnss.lon[:-1])
    v_n = np.einsum("nij,nj->ni", earth.rot_ne(lat, lon), v_e)
    return 0.5 * (gnss.t[1:] + gnss.t[:-1]), v_n


def in_motion_heading(gnss: GnssData, min_speed: float = 3.0):
    """First GNSS course at a speed above ``min_speed``: ``(t, yaw)``, or None when the
    vehicle never moves that fast."""
    t, v = gnss_velocity(gnss)
    yaw = heading_from_velocity(v, min_speed)
    ok = np.flatnonzero(np.isfinite(yaw))
    if len(ok) == 0:
        return None
    return float(t[ok[0]]), float(yaw[ok[0]])


# --- a recorded log's initial state ---------------------------------------------------
def gyro_attitude(imu: ImuData, R0, gyro_bias, t_end):
    """Body-to-level attitudes ``M(t)`` at the IMU epochs up to ``t_end`` from ``R0``,
    integrating the bias-compensated gyros only (no Earth / transport rate: MEMS level)."""
    k = np.flatnonzero(imu.t <= t_end)
    R = np.empty((len(k), 3, 3))
    cur = np.array(R0, float)
    dth = imu.dtheta[k] - np.outer(imu.dt[k], gyro_bias)
    steps = rotvec_to_dcm(dth)
    for j in range(len(k)):
        cur = cur @ steps[j]
        R[j] = cur
    return imu.t[k], R


def heading_fit(imu: ImuData, gnss: GnssData, t0, R0_level, gyro_bias, t_a, t_b, dt_win=1.0):
    """Yaw ``psi0`` at ``t0`` from matching GNSS horizontal velocity increments over
    ``dt_win`` windows in ``[t_a, t_b]`` to the specific force rotated by the gyro-only
    attitude started at ``R0_level`` (roll, pitch, zero yaw) at ``t0``:
    ``psi0 = atan2(sum (dv_i x dv_g), sum (dv_i . dv_g))`` (horizontal components).

    Returns ``(psi0, excitation)``: excitation is the summed horizontal |dv| [m/s] of the
    windows (the fit is only as good as the manoeuvres), or ``(None, 0)``.
    """
    tv, v = gnss_velocity(gnss)
    sel = (imu.t > t0) & (imu.t <= t_b)
    if not sel.any():
        return None, 0.0
    sub = imu.slice(t0, t_b)
    tm, M = gyro_attitude(sub, R0_level, gyro_bias, t_b)
    fn = np.einsum("nij,nj->ni", M, sub.dvel)          # specific-force increments, level frame (yaw 0)
    cum = np.vstack([np.zeros(3), np.cumsum(fn, 0)])
    tc = np.r_[sub.t0, sub.t]
    edges = np.arange(max(t_a, tv[0]), min(t_b, tv[-1]) - dt_win + 1e-9, dt_win)
    if len(edges) < 3:
        return None, 0.0
    vg = np.stack([np.interp(edges, tv, v[:, i]) for i in range(2)], -1)
    vg2 = np.stack([np.interp(edges + dt_win, tv, v[:, i]) for i in range(2)], -1)
    dvg = vg2 - vg
    ci = np.stack([np.interp(edges, tc, cum[:, i]) for i in range(2)], -1)
    ci2 = np.stack([np.interp(edges + dt_win, tc, cum[:, i]) for i in range(2)], -1)
    dvi = ci2 - ci                                       # horizontal: gravity has no share
    dot = np.sum(dvi[:, 0] * dvg[:, 0] + dvi[:, 1] * dvg[:, 1])
    cross = np.sum(dvi[:, 0] * dvg[:, 1] - dvi[:, 1] * dvg[:, 0])
    return float(np.arctan2(cross, dot)), float(np.sum(np.hypot(dvg[:, 0], dvg[:, 1])))


def align_log(imu: ImuData, g: GnssData | None, zupt, t_start: float, t_end: float, grade: str, knobs: dict,
              noise, init_std: dict, gnss_rate: float = 5.0, warn=lambda text: None, lever=(0.0, 0.0, 0.0)):
    """The initial state of a recorded log from the log alone (never its onboard reference).

    Parameters
    ----------
    imu, g : the IMU and the prepared GNSS (:mod:`fusion.gnssprep`; None without GNSS).
    zupt : (K, 2) standstill intervals (:func:`fusion.standstill.imu_gnss_intervals`).
    t_start, t_end : the processing window [s]; grade : the IMU grade (gyrocompassing for
        :data:`GYROCOMPASS_GRADES`); knobs : the set-up knobs
        (:data:`fusion.pipeline.SETUP_DEFAULTS`: ``static_min``, ``static_search``,
        ``level_window``, ``move_speed``, ``move_hold``, ``heading_window``,
        ``heading_dt``, ``heading_min_dv``); noise : the grade's
        :class:`~fusion.config.ImuNoise`; init_std : its turn-on sensor-error sigmas;
        gnss_rate : the GNSS rate [Hz]; warn : called with each warning text.

    Steps: roll / pitch by :func:`coarse_level` over the first static stretch beginning
    within ``static_search`` of the start and lasting ``static_min`` (else over the first
    ``level_window`` s, a rough start in motion); the state at the first GNSS fix at or
    after that; heading by :func:`gyrocompass` (static start, :data:`GYROCOMPASS_GRADES`),
    else :func:`heading_fit` over the first ``heading_window`` s of motion (GNSS speed above
    ``move_speed`` for ``move_hold`` s), else the first GNSS course carried back by the
    gyros, else 0 with a 180 deg sigma. At a static start the gyro bias is the static mean
    rate (the Earth rate removed when the heading is known) and its sigma
    ``sqrt(gb_std^2 + ARW^2 / T + W_E^2)``.

    Returns ``(InitialState, info)``: ``info`` says how (``static_start``, ``heading``,
    ``heading_fit``, ``static_gyro_bias``, ...).
    """
    info: dict = {}
    first = zupt[(zupt[:, 1] - np.maximum(zupt[:, 0], t_start) >= knobs["static_min"])
                 & (zupt[:, 0] <= t_start + knobs["static_search"])]
    if len(first) and first[0, 1] - max(first[0, 0], t_start) >= knobs["static_min"]:
        s0, s1 = max(float(first[0, 0]), t_start), float(first[0, 1])
        f_b, w_b = mean_rates(imu, s0, s1)
        roll, pitch = coarse_level(f_b)
        info["static_start"] = (s0, s1)
        t_init = s0
    else:
        if not len(zupt):
            warn("no standstill in the log: no zero-velocity updates, no static leveling")
        else:
            warn("no standstill at the start: roll / pitch from the mean specific force over the first "
                 f"{knobs['level_window']:g} s (a rough start in motion)")
        s0 = t_start
        f_b, w_b = mean_rates(imu, s0, s0 + knobs["level_window"])
        roll, pitch = coarse_level(f_b)
        t_init = s0
        w_b = None

    # initial GNSS epoch: the first fix at or after the start
    fix = None
    if g is not None:
        j = int(np.searchsorted(g.t, t_init - 1e-9))
        if j >= len(g):
            warn("no GNSS fix after the start time: free-inertial")
        else:
            fix = j
            t_init = float(max(t_init, g.t[j]))

    yaw_std = 30 * DEG
    heading = None
    gyro_bias = np.zeros(3)
    rp_std = 5 * DEG if "static_start" not in info else 2 * DEG
    rp_std = np.array([rp_std, rp_std])
    if "static_start" not in info and fix is not None:
        # a start in motion: the attitude from GNSS / specific-force matching (moving_alignment)
        ms = _moving_start(imu, g, t_init, t_end, knobs, np.asarray(init_std["accel_bias"], float),
                           np.asarray(init_std["gyro_bias"], float), lever, np.asarray(init_std["gyro_scale"], float))
        if ms is not None:
            first, ma = ms
            # tilt from the first window when gravity fixed it there (less gyro drift), else the last
            tilt = first if max(first.att_std[:2]) <= MOVING_YAW_MAX_STD else ma
            roll, pitch = float(tilt.euler[0]), float(tilt.euler[1])
            rp_std = np.maximum(tilt.att_std[:2], MIN_ATT_STD)
            info["tilt"] = dict(method="GNSS velocity-increment matching", window=tilt.window,
                                domain=tilt.domain, attitude=tuple(map(float, tilt.euler)),
                                att_std=tuple(map(float, tilt.att_std)), excitation=tilt.excitation)
            if ma.att_std[2] <= MOVING_YAW_MAX_STD or (ma.window >= knobs["heading_window"] - 1e-9
                                                      and ma.att_std[2] <= MOVING_YAW_FALLBACK_STD):
                heading, yaw_std = float(ma.euler[2]), float(min(max(ma.att_std[2], MIN_ATT_STD), np.pi))
                info["heading"] = f"GNSS velocity-increment matching ({ma.window:g} s)"
                info["yaw_alignment"] = dict(window=ma.window, yaw=heading, yaw_std=yaw_std, n=ma.n,
                                             residual=ma.residual, excitation=ma.excitation)
                # the GNSS span the alignment used, under the name fusion.validate reads (its
                # outages must not overlap it: it shortens heading_window when they would)
                info["heading_fit"] = dict(t_move=float(t_init), window=(float(t_init), float(t_init + ma.window)),
                                           excitation=ma.excitation, yaw=heading)
    if w_b is not None:
        T = float(info["static_start"][1] - info["static_start"][0])
        if grade in GYROCOMPASS_GRADES:
            roll, pitch, heading = gyrocompass(f_b, w_b)
            info["heading"] = "gyrocompass"
            yaw_std = 5 * DEG
        # with heading unknown the Earth rate (<= 15 deg/h) stays in the bias: far below MEMS bias
        gyro_bias = np.array(w_b, float)
        if heading is not None and fix is not None:
            lat = g.lat[fix]
            R_bn = euler_to_dcm(roll, pitch, heading).T
            gyro_bias = gyro_bias - R_bn @ np.array([np.cos(lat), 0.0, -np.sin(lat)]) * earth.OMEGA_E
        info["static_gyro_bias"] = gyro_bias.copy()
        info["static_duration"] = T
    if heading is None and g is not None and len(g) > 2:
        tv, v = gnss_velocity(g)
        sp = np.hypot(v[:, 0], v[:, 1])
        # moving: GNSS speed above move_speed for move_hold seconds on end (early fixes jump)
        fast = (sp > knobs["move_speed"]) & (tv >= t_init)
        hold = max(1, int(round(knobs["move_hold"] * float(gnss_rate))))
        run = np.convolve(fast.astype(int), np.ones(hold, int), "full")[hold - 1:]
        mv = np.flatnonzero(run[:len(fast)] >= hold)
        if len(mv):
            t_mv = float(tv[mv[0]])
            R0 = euler_to_dcm(roll, pitch, 0.0)
            # the gyro bias for the fit: the longest standstill before the motion measures it best
            before = zupt[(zupt[:, 0] >= t_init - 1.0) & (zupt[:, 1] <= t_mv)]
            if w_b is not None and len(before):
                L = before[:, 1] - before[:, 0]
                a, b = before[int(np.argmax(L))]
                if b - a > info["static_duration"]:
                    gyro_bias = mean_rates(imu, a, b)[1]
                    info["static_gyro_bias"] = gyro_bias.copy()
                    info["gyro_bias_from"] = (float(a), float(b))
                    info["static_duration"] = float(b - a)
            t_a = max(t_init, t_mv - 5.0)
            t_b = min(t_mv + knobs["heading_window"], float(imu.t[-1]), t_end)
            psi, exc = heading_fit(imu, g, t_init, R0, gyro_bias, t_a, t_b, knobs["heading_dt"])
            info["heading_fit"] = dict(t_move=t_mv, window=(t_a, t_b), excitation=exc, yaw=psi)
            if psi is not None and exc >= knobs["heading_min_dv"]:
                heading = psi
                info["heading"] = "GNSS velocity-increment fit"
            else:
                c = in_motion_heading(g.select(g.t >= t_init - 1e-9), min_speed=max(3.0, knobs["move_speed"]))
                if c is not None:
                    tc, course = c
                    _, M = gyro_attitude(imu.slice(t_init, tc), R0, gyro_bias, tc)
                    dyaw = float(dcm_to_euler(M[-1])[2]) if len(M) else 0.0
                    heading = course - dyaw
                    info["heading"] = "GNSS course, carried back by the gyros"
    if heading is None:
        heading = 0.0
        yaw_std = np.pi
        info["heading"] = "unknown (0)"
        warn("heading unobservable from this log (MEMS gyros cannot gyrocompass and GNSS never shows "
             "motion): starting at yaw 0 with a 180 deg sigma; give 'init_att' to do better")
    heading = float(np.arctan2(np.sin(heading), np.cos(heading)))

    if fix is not None:
        pos = np.array([g.lat[fix], g.lon[fix], g.h[fix]], float)
        pos_std = np.asarray(g.pos_std[fix], float)
        if g.vel_n is not None:
            vel = np.asarray(g.vel_n[fix], float)
            vel_std = np.asarray(g.vel_std[fix] if g.vel_std is not None else np.full(3, 0.3), float)
        else:
            tv, v = gnss_velocity(g)
            vel = np.array([np.interp(t_init, tv, v[:, i]) for i in range(3)])
            vel_std = np.full(3, 1.0)
        if "static_start" in info:          # at rest: the GNSS velocity is noise
            vel, vel_std = np.zeros(3), np.full(3, 0.05)
    else:
        pos, pos_std = np.zeros(3), np.full(3, 1e3)
        vel, vel_std = np.zeros(3), np.full(3, 1.0)
    gb_std = np.asarray(init_std["gyro_bias"], float)
    if "static_start" in info:
        # the static mean measures the turn-on bias: left are drift, noise over T, Earth rate
        T = info["static_duration"]
        earth_left = 0.0 if info.get("heading") == "gyrocompass" else earth.OMEGA_E
        gb_std = np.sqrt(noise.gb_std ** 2 + noise.arw ** 2 / T + earth_left ** 2)
    init = InitialState(float(t_init), float(pos[0]), float(pos[1]), float(pos[2]), vel,
                        np.array([roll, pitch, heading]), pos_std, vel_std, np.r_[rp_std, yaw_std],
                        gb_std, np.asarray(init_std["accel_bias"], float), np.asarray(init_std["gyro_scale"], float),
                        np.asarray(init_std["accel_scale"], float), gyro_bias, np.zeros(3), np.zeros(3), np.zeros(3))
    return init, info
# --- in-motion alignment: velocity-increment matching ---------------------------------------
#: seconds of motion at the start that :func:`moving_alignment` first uses in the log set-up
MOVING_ALIGN_WINDOW = 3.0
#: the set-up takes the moving alignment's yaw once its sigma is below this (else it widens
#: the window, up to ``heading_window``): the EKF's linearization holds and the fixed lag's
#: marginalization hold (2 deg) is released within seconds
MOVING_YAW_MAX_STD = 5.0 * DEG
#: ... or, over the whole ``heading_window``, below this (the GNSS course's 30 deg sigma:
#: beyond it the set-up's older fallbacks, the 2-D heading fit and the course, take over)
MOVING_YAW_FALLBACK_STD = 30.0 * DEG
#: factor by which the moving alignment's window grows until yaw is observable (the shortest
#: window that makes it so, within 50 %: the set-up stays as causal as the data allow)
MOVING_WINDOW_GROWTH = 1.5
#: floor of the alignment's attitude sigmas (camera / IMU mounting, unmodelled errors)
MIN_ATT_STD = 0.2 * DEG


def _moving_start(imu, g, t0, t_end, knobs, accel_bias_std, gyro_bias_std, lever, gyro_scale_std=0.0):
    """:func:`moving_alignment` from ``t0`` over :data:`MOVING_ALIGN_WINDOW` s, the window
    grown by :data:`MOVING_WINDOW_GROWTH` while the yaw sigma exceeds :data:`MOVING_YAW_MAX_STD`, up to the set-up's
    ``heading_window`` (the strictly causal ``heading_window=3`` keeps the first, yaw sigma
    and all). The sigmas include the drift of the gyro-only attitude through an unknown gyro
    bias, ``gyro_bias_std * T / 2`` (its mean over the window), and through a gyro scale
    error, ``gyro_scale_std * A / 2`` about each body axis with ``A`` the summed ``|dtheta|``
    of the window (1 % of a multirotor's 300 deg of spin is 3 deg). Returns ``(first, last)``:
    the first window's result and the one whose yaw is used, each with ``window`` [s] set;
    None when the first has too few fixes."""
    T, first, best = MOVING_ALIGN_WINDOW, None, None
    t_last = min(float(imu.t[-1]), t_end)
    T_max = max(MOVING_ALIGN_WINDOW, float(knobs["heading_window"]))
    while True:
        T = min(T, T_max)
        ma = moving_alignment(imu, g, t0, min(t0 + T, t_last), accel_bias_std=accel_bias_std, lever=lever)
        if ma is not None:
            drift = np.asarray(gyro_bias_std, float) * T / 2
            turned = np.sum(np.abs(imu.slice(t0, min(t0 + T, t_last)).dtheta), axis=0)
            scale = np.asarray(gyro_scale_std, float) * turned / 2
            ma.cov = ma.cov + np.diag(drift ** 2) + ma.R_nb @ np.diag(scale ** 2) @ ma.R_nb.T
            ma.att_std = np.sqrt(np.diag(ma.cov))
            ma.window, best = T, ma
            first = first or ma
            if ma.att_std[2] <= MOVING_YAW_MAX_STD:
                break
        elif first is None:
            return None
        if T >= T_max - 1e-9 or t0 + T >= t_last:
            break
        T *= MOVING_WINDOW_GROWTH
    return first, best


@dataclass
class MovingAlignment:
    """The result of :func:`moving_alignment`.

    ``R_nb`` the attitude at ``t0``; ``euler`` its roll, pitch, yaw [rad]; ``cov`` (3, 3) the
    covariance of the nav-frame rotation error (north, east, down: roll, pitch, yaw when
    level) with the accelerometer bias marginalized; ``att_std`` its square-root diagonal;
    ``accel_bias`` the bias estimate [m/s^2] (prior-dominated over a few seconds);
    ``domain`` ``"velocity"`` (receiver velocities) or ``"position"``; ``window`` [s] the
    span the log set-up used (:func:`_moving_start`); ``n`` the GNSS
    epochs used; ``residual`` the RMS fit residual per axis [m/s or m]; ``excitation`` the
    RMS of the detrended horizontal GNSS side [m/s or m]: the horizontal signal left once
    the unknown initial velocity (and position) is profiled out, what yaw is fitted to.
    """
    R_nb: np.ndarray
    euler: np.ndarray
    cov: np.ndarray
    att_std: np.ndarray
    accel_bias: np.ndarray
    domain: str
    n: int
    residual: float
    excitation: float
    window: float = 0.0


def _body_integrals(sub: ImuData, gyro_bias):
    """Gyro-only attitude ``M`` (body at the slice's start to body) at the IMU epochs and the
    specific-force integrals in the start body frame: ``V = int M f dt``, ``S = int V dt``,
    with ``BV = int M dt``, ``BS = int BV dt`` (what a constant accelerometer bias adds).
    Each increment is rotated by the attitude at its start with the first-order rotation
    term ``dv + dtheta x dv / 2``. Returns epochs (N+1,) and the arrays at them."""
    dth = sub.dtheta - np.outer(sub.dt, np.asarray(gyro_bias, float))
    M = np.concatenate([np.eye(3)[None], gyro_attitude(sub, np.eye(3), gyro_bias, sub.t[-1])[1]])
    dv = sub.dvel + 0.5 * np.cross(dth, sub.dvel)
    Mp = M[:-1]
    u = np.einsum("nij,nj->ni", Mp, dv)
    dt = sub.dt
    V = np.vstack([np.zeros(3), np.cumsum(u, 0)])
    BV = np.concatenate([np.zeros((1, 3, 3)), np.cumsum(Mp * dt[:, None, None], 0)])
    S = np.vstack([np.zeros(3), np.cumsum(0.5 * (V[1:] + V[:-1]) * dt[:, None], 0)])
    BS = np.concatenate([np.zeros((1, 3, 3)), np.cumsum(0.5 * (BV[1:] + BV[:-1]) * dt[:, None, None], 0)])
    return np.r_[sub.t0, sub.t], M, V, S, BV, BS, dth / np.maximum(dt, 1e-9)[:, None]


def _interp_rows(t, tc, a):
    """Linear interpolation of the rows of ``a`` (N, ...) at epochs ``tc`` to times ``t``."""
    flat = a.reshape(len(a), -1)
    return np.stack([np.interp(t, tc, flat[:, i]) for i in range(flat.shape[1])], -1).reshape((len(t),) + a.shape[1:])


def _detrend(tau, x, degree):
    """``x`` (K, ...) minus its least-squares polynomial of ``degree`` in ``tau``: profiling out
    the unknown initial velocity (degree 0) or position and velocity (degree 1)."""
    A = np.vander(tau, degree + 1)
    flat = x.reshape(len(x), -1)
    coef = np.linalg.lstsq(A, flat, rcond=None)[0]
    return (flat - A @ coef).reshape(x.shape)


def _wahba(s, q):
    """``R`` minimizing ``sum |R s_k - q_k|^2`` (Wahba's problem; SVD solution, Markley 1988)."""
    U, _, Vt = np.linalg.svd(q.T @ s)
    d = np.sign(np.linalg.det(U @ Vt))
    return U @ np.diag([1.0, 1.0, d]) @ Vt


def moving_alignment(imu: ImuData, gnss: GnssData, t0: float, t1: float, gyro_bias=(0.0, 0.0, 0.0),
                     lever=(0.0, 0.0, 0.0), accel_bias_std=0.196, corr_time: float = 1.0,
                     iterations: int = 3) -> Optional[MovingAlignment]:
    """Attitude ``R_nb(t0)`` of a vehicle in motion from ``[t0, t1]`` alone (causal), by
    matching the GNSS to the integrated specific force (the velocity / position integration
    formulas of optimization-based in-motion alignment, Wu & Pan 2013).

    In the local-level frame ``n0`` at ``t0`` (Earth-fixed), ``R_n0b(t) = (I - [w_ie x] tau)
    R M(t)`` with ``M`` the gyro-only attitude and ``R = R_nb(t0)``; the navigation equation
    ``p'' = R_n0b f + g - 2 w_ie x p'`` integrated once and twice gives (first order in
    ``w_ie``, the transport rate absent in an Earth-fixed frame)::

        R (V_k + M_k (w_k x l)) = v_k - v_0 - g tau_k + 2 w_ie x (p_k - p_0) - w_ie x g tau_k^2 / 2
        R (S_k + M_k l)         = p_k - p_0 - v_0 tau_k - g tau_k^2 / 2
                                  + 2 w_ie x int (p - p_0) dtau - w_ie x g tau_k^3 / 6

    (``V``, ``S`` the single and double integrals of ``M f``; ``l`` the antenna lever arm).
    The receiver velocities are used when present (``domain="velocity"``), else the
    positions, never differenced. The unknown ``v_0`` (and ``p_0``) enter linearly and are
    profiled out by detrending both sides; what remains is Wahba's problem
    ``min sum |R s_k - q_k|^2`` (SVD). Gravity fixes roll and pitch; yaw comes from the
    *changes* of the horizontal acceleration (a constant acceleration leaves the rotation
    about the specific force free: yaw = -g / a x roll error on a straight road), and the
    covariance says so. Then a few Gauss-Newton steps with an accelerometer bias ``b`` (body
    frame, prior ``accel_bias_std``): residual ``R (s_k - B_k b) - q_k``. The covariance of
    the rotation error is that of the normal equations with the residual variance
    estimated from the fit and one independent sample per ``corr_time`` seconds (GNSS
    errors are correlated over about a second), the bias marginalized.

    Returns a :class:`MovingAlignment`, or None with fewer than 5 GNSS epochs in the window.
    """
    if gnss is None or len(gnss) < 5:
        return None
    try:
        sub = imu.slice(t0, t1)
    except ValueError:
        return None
    tc, M, V, S, BV, BS, rate = _body_integrals(sub, gyro_bias)
    k = np.flatnonzero((gnss.t >= tc[0]) & (gnss.t <= tc[-1]))
    if len(k) < 5:
        return None
    tk = gnss.t[k]
    tau = tk - tk[0]
    lat0, lon0, h0 = float(gnss.lat[k[0]]), float(gnss.lon[k[0]]), float(gnss.h[k[0]])
    g_n = np.array([0.0, 0.0, float(earth.normal_gravity(lat0, h0))])
    w_ie = earth.earth_rate_n(lat0)
    p_e = earth.geodetic_to_ecef(gnss.lat[k], gnss.lon[k], gnss.h[k])
    p = (p_e - p_e[0]) @ earth.rot_ne(lat0, lon0).T
    l_b = np.asarray(lever, float)
    Mk = _interp_rows(tk, tc, M)
    if gnss.vel_n is not None:
        domain, degree = "velocity", 0
        w_k = _interp_rows(tk, tc[1:], rate)              # rate at the fix (nearest interval, interpolated)
        s = _interp_rows(tk, tc, V) + np.einsum("nij,nj->ni", Mk, np.cross(w_k, l_b))
        B = _interp_rows(tk, tc, BV)
        q = (np.asarray(gnss.vel_n[k], float) - np.outer(tau, g_n) + 2 * np.cross(w_ie, p)
             - np.outer(tau ** 2 / 2, np.cross(w_ie, g_n)))
    else:
        domain, degree = "position", 1
        s = _interp_rows(tk, tc, S) + np.einsum("nij,j->ni", Mk, l_b)
        B = _interp_rows(tk, tc, BS)
        ip = np.vstack([np.zeros(3), np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(tau)[:, None], 0)])
        q = (p - np.outer(tau ** 2 / 2, g_n) + 2 * np.cross(w_ie, ip)
             - np.outer(tau ** 3 / 6, np.cross(w_ie, g_n)))
    s, q, B = _detrend(tau, s, degree), _detrend(tau, q, degree), _detrend(tau, B, degree)
    R = _wahba(s, q)
    n = len(k)
    dof = max(1, 3 * n - 3 * (degree + 1) - 3)
    sig2 = max(float(np.sum((s @ R.T - q) ** 2)) / dof, 1e-12)
    # one independent sample per corr_time: the information of n correlated epochs shrinks
    thin = max(1.0, (n - 1) / max(tau[-1], 1e-9) * corr_time)
    prior = np.diag(np.r_[np.zeros(3), np.full(3, 1.0) / np.broadcast_to(np.asarray(accel_bias_std, float), 3) ** 2])
    b = np.zeros(3)
    for _ in range(iterations):
        sb = s - np.einsum("nij,j->ni", B, b)
        Rs = sb @ R.T
        r = (Rs - q).reshape(-1)
        J = np.concatenate([-skew(Rs), -np.einsum("ij,njk->nik", R, B)], axis=2).reshape(-1, 6)
        H = J.T @ J / (sig2 * thin) + prior
        gvec = J.T @ r / (sig2 * thin) + prior @ np.r_[np.zeros(3), b]
        dx = -np.linalg.solve(H, gvec)
        R = rotvec_to_dcm(dx[:3]) @ R
        b = b + dx[3:]
    cov = np.linalg.inv(H)[:3, :3]
    res = float(np.sqrt(np.mean(((s - np.einsum("nij,j->ni", B, b)) @ R.T - q) ** 2)))
    exc = float(np.sqrt(np.mean(np.sum(q[:, :2] ** 2, 1))))
    return MovingAlignment(R, np.array(dcm_to_euler(R), float), cov, np.sqrt(np.diag(cov)), b, domain, n,
                           res, exc)


def velocity_matching_attitude(imu: ImuData, gnss: GnssData, t0: float, t1: float, gyro_bias=(0.0, 0.0, 0.0)):
    """Roll, pitch, yaw [rad] at ``t0`` and the excitation of :func:`moving_alignment` over
    ``[t0, t1]`` (a start in motion: leveling there takes the acceleration for a tilt,
    10 deg of pitch on the comma2k19 highway start); None when it has too few fixes."""
    ma = moving_alignment(imu, gnss, t0, t1, gyro_bias=gyro_bias)
    if ma is None:
        return None
    return float(ma.euler[0]), float(ma.euler[1]), float(ma.euler[2]), ma.excitation
