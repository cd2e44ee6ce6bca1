"""Run the estimators on a recorded log without a YAML config.

:func:`setup_from_log` reads any log :func:`fusion.io.detect.read_log` knows and builds a
:class:`~fusion.config.Config` (SI) from the log alone -- never from its onboard reference:

* IMU noise and initial sensor-error sigmas from a grade preset
  (:func:`fusion.sensors.preset`; default ``"consumer"``, the right class for PX4 /
  ArduPilot boards with MPU6000-class MEMS);
* window = the whole log (or ``start_time`` / ``end_time`` overrides);
* initial position / velocity from the first GNSS fix at or after the start (velocity from
  differenced positions when the receiver gives none);
* roll / pitch by coarse leveling (:func:`fusion.alignment.coarse_level`) over the static
  stretch at the start when there is one (moving-variance detector + GNSS speed), else
  over the first second (a rough start in motion);
* heading: gyrocompassing (:func:`fusion.alignment.gyrocompass`) at a static start for the
  ``navigation`` / ``tactical`` grades. MEMS gyros cannot sense the Earth rate, so for the
  others the heading comes from GNSS: the horizontal velocity increments of the GNSS
  (``dv_n``) are matched to the specific force integrated through a gyro-only attitude
  (``R_nb(t) = Rz(psi0) M(t)``, ``M`` from the levelled start with zero yaw), a closed-form
  2-D fit ``psi0 = atan2(sum cross, sum dot)`` over the first ``heading_window`` seconds of
  motion. That works for multirotors (whose course is not their heading) as well as for
  aircraft and cars; when the motion has too little acceleration the first GNSS course
  (:func:`fusion.alignment.in_motion_heading`) carried back to the start by the gyros is
  used. Initial attitude sigma 5 / 5 / 30 deg for a GNSS-derived heading.

GNSS timing and noise, from the log: the receiver delays a log states (InertialNav
``timing.txt``) are removed; when it states none the latency behind the IMU clock is
estimated (:func:`estimate_gnss_latency`: a positions-only EKF + RTS, then the lag that best
matches the receiver's velocity; 0.20 s on TestLog2). Without stated accuracies the GNSS
velocity sigma per axis is the robust spread of velocity against differenced positions
(never below the reader's default). A barometric height in the log becomes the EKF's height
measurement (offset to GNSS at the start; the GNSS vertical sigma is then widened to 20 m:
these receivers' heights wander by tens of metres). Standstills (still IMU and slow GNSS)
go to ``flight.zupt`` for the graph and drive the EKF's zero-velocity updates.

Graph options for every log (:data:`GRAPH_DEFAULTS`, merged under a ``"graph"`` override):
``scale_noise`` -- without scale-factor states (``scale_states`` off for logs, see
:data:`GRAPH_DEFAULTS`) the grade's scale sigmas count as IMU noise per keyframe segment
(:func:`fusion.graph.preintegration.scale_noise_mats`). With
the consumer preset's datasheet ARW / VRW alone the IMU factors were far stiffer than these
sensors are (on the PX4 fixed-wing log the batch left the GNSS fixes by up to 11 m in turns,
5.6 m RMS; with it 1.1 m RMS, the EKF + RTS with its scale states 1.5 m).

Where the log lacks something an estimator needs (no GNSS velocity, no standstill, a low
IMU rate, no GNSS at all) one message each goes to ``flight.meta["warnings"]`` and is
issued once with :func:`warnings.warn`; the run carries on.

:func:`run_log` runs one estimator (``navigate``, ``filter``, ``smooth``, ``online``) and
writes the ``.nav`` (:func:`fusion.io.i2nav.write_nav`; logs without GPS time keep their
own clock in seconds with week 0).
"""
from __future__ import annotations

import copy
import dataclasses
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from fusion import earth
from fusion.alignment import coarse_level, gnss_velocity, gyrocompass, in_motion_heading, mean_rates
from fusion.attitude import dcm_to_euler, euler_to_dcm, rotvec_to_dcm
from fusion.config import Config

DEG = np.pi / 180.0
ESTIMATORS = ("navigate", "filter", "smooth", "online")
#: grades whose gyros sense the Earth rate well enough to gyrocompass
GYROCOMPASS_GRADES = ("navigation", "tactical")

#: set-up knobs (overridable through ``overrides`` with these names)
SETUP_DEFAULTS = dict(
    static_min=2.0,          # shortest static stretch at the start used for leveling [s]
    static_search=30.0,      # a static stretch beginning this soon after the start is "at the start" [s]
    static_vmax=0.5,         # GNSS speed below which a still IMU is a standstill [m/s]
    static_acc_std=0.15,     # standstill detector thresholds (moving variance, 1 s window) [m/s^2]
    static_gyro_std=0.01,    # ... [rad/s]
    level_window=1.0,        # leveling window when not static [s]
    move_speed=2.0,          # GNSS speed that counts as moving [m/s] ...
    move_hold=3.0,           # ... for this long [s]
    heading_window=30.0,     # heading fit over this much motion [s]
    heading_dt=1.0,          # velocity-increment windows of the fit [s]
    heading_min_dv=5.0,      # least summed |dv| for the fit to be trusted [m/s]
    low_imu_rate=100.0,      # below this IMU rate [Hz] warn about coning / sculling
    gnss_latency="auto",     # GNSS delay [s] behind the IMU clock; "auto": estimated when the log states none
    baro=True,               # use the log's barometric height (offset to GNSS at the start) as height
    baro_std=1.0,            # its sigma [m]
    baro_rate=5.0,           # at most this many baro heights per second
    gnss_down_std_with_baro=20.0,  # GNSS vertical sigma [m] when the baro gives the height
)

#: graph options of every log run (``"graph"`` overrides are merged in): a grade preset's
#: scale-factor sigmas counted as IMU noise, since the graph has no scale states (MEMS
#: scale errors of a few per cent over turns of 60 deg/s are 100 x the preset's ARW over a
#: 0.2 s keyframe interval; without it the IMU factors outweigh the GNSS and the Huber
#: loss then down-weights the fixes the track departs from)
#: Scale-factor states stay off for logs: on the PX4 fixed-wing log (fixed lag 10 s) they
#: alone left the fixes by 1.67 m RMS (6.7 m max; the consumer preset's white noise then no
#: longer covers the misalignments: scale estimates of 2-4 %), with ``scale_noise`` as well
#: 1.26 / 4.5 m against 1.31 / 5.2 m without, at 5 x the update p99 (38 ms vs 7 ms).
GRAPH_DEFAULTS = dict(scale_noise=True, scale_states=False)


def _warn(msgs: list, text: str, quiet: bool = False):
    if text not in msgs:
        msgs.append(text)
        if not quiet:
            warnings.warn(text, UserWarning, stacklevel=3)


def _standstill(imu, gnss, acc_std, gyro_std, vmax):
    """Per-sample standstill flags: still IMU and (when there is GNSS) a slow GNSS speed."""
    from fusion.ekf.filter import detect_standstill
    st = detect_standstill(imu, 1.0, acc_std, gyro_std)
    if gnss is not None and len(gnss) > 1:
        tv, v = gnss_velocity(gnss)
        sp = np.hypot(v[:, 0], v[:, 1])
        k = np.clip(np.searchsorted(tv, imu.t), 0, len(tv) - 1)
        km = np.clip(k - 1, 0, len(tv) - 1)
        st &= np.maximum(sp[k], sp[km]) < vmax
    return st


def intervals(flags, t, min_len: float = 0.0) -> np.ndarray:
    """(K, 2) [start, end] times of the runs of true ``flags`` lasting at least ``min_len``."""
    d = np.diff(np.r_[0, np.asarray(flags, np.int8), 0])
    a = np.flatnonzero(d == 1)
    b = np.flatnonzero(d == -1) - 1
    out = [(t[i], t[j]) for i, j in zip(a, b) if t[j] - t[i] >= min_len]
    return np.asarray(out, float).reshape(-1, 2)


def _gyro_attitude(imu, R0, gyro_bias, t_end):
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


def heading_fit(imu, gnss, t0, R0_level, gyro_bias, t_a, t_b, dt_win=1.0):
    """Yaw ``psi0`` at ``t0`` from matching GNSS horizontal velocity increments over
    ``dt_win`` windows in ``[t_a, t_b]`` to the specific force rotated by the gyro-only
    attitude started at ``R0_level`` (roll, pitch, zero yaw) at ``t0``.

    Returns ``(psi0, excitation)``: excitation is the summed horizontal |dv| [m/s] of the
    windows (the fit is only as good as the manoeuvres), or ``(None, 0)``.
    """
    tv, v = gnss_velocity(gnss)
    sel = (imu.t > t0) & (imu.t <= t_b)
    if not sel.any():
        return None, 0.0
    sub = imu.slice(t0, t_b)
    tm, M = _gyro_attitude(sub, R0_level, gyro_bias, t_b)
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


def _undelay(g, meta, info):
    """GNSS fixes moved to their time of validity when the log states the receiver delays
    (InertialNav ``timing.txt``: ``pos_delay_ms``, ``vel_delay_ms``): positions at
    ``t - pos_delay``, velocities interpolated to those epochs from ``t - vel_delay``."""
    tim = meta.get("timing") or {}
    dp = float(tim.get("pos_delay_ms", 0.0) or 0.0) / 1000.0
    dv = float(tim.get("vel_delay_ms", dp * 1000.0) or 0.0) / 1000.0
    if dp == 0.0 and dv == 0.0:
        return g
    t = np.asarray(g.t, float) - dp
    vel = g.vel_n
    if vel is not None:
        tv = np.asarray(g.t, float) - dv
        vel = np.stack([np.interp(t, tv, g.vel_n[:, i]) for i in range(3)], -1)
    info["gnss_delay"] = dict(pos=dp, vel=dv)
    return dataclasses.replace(g, t=t, vel_n=vel)


def _velocity_noise(g, meta, info, window: float = 1.0):
    """When the log states no velocity accuracy, the GNSS velocity sigma per NED axis from the
    fixes themselves: the robust spread (1.4826 MAD) of the reported velocity, averaged over
    ``window``, against the position difference over the same window (never below the
    reader's default). A receiver whose vertical velocity disagrees with its own heights
    gets a wide vertical sigma instead of vetoing whole 3-D updates."""
    if g.vel_n is None or len(g) < 20 or "default" not in str(meta.get("gnss_std_source", "")):
        return g
    rate = float(meta.get("gnss_rate_median", 1.0 / max(np.median(np.diff(g.t)), 1e-3)))
    n = max(1, int(round(window * rate)))
    p = earth.geodetic_to_ecef(g.lat, g.lon, g.h)
    R = earth.rot_ne(g.lat[0], g.lon[0])
    pn = (p - p[0]) @ R.T
    dt = g.t[n:] - g.t[:-n]
    ok = dt > 0.5 * window
    dv = (pn[n:] - pn[:-n])[ok] / dt[ok, None]
    c = np.cumsum(np.vstack([np.zeros(3), g.vel_n]), 0)
    vm = ((c[n + 1:] - c[1:-n]) / n)[ok]             # mean reported velocity over the window's fixes
    r = vm - dv
    mad = 1.4826 * np.median(np.abs(r - np.median(r, 0)), 0)
    std = np.maximum(np.asarray(g.vel_std if g.vel_std is not None else np.full((len(g), 3), 0.3), float),
                     mad[None, :])
    info["gnss_vel_std"] = mad.copy()
    return dataclasses.replace(g, vel_std=std)


def _baro_heights(flight, cfg, info, knobs):
    """Barometric heights as the height measurement (autopilot practice: GNSS heights of
    these receivers wander by tens of metres): ``cfg.extra["heights"] = (t, h, std)``, the
    baro offset to the mean GNSS height over the first 10 s of fixes, the log's stated baro
    delay removed. The EKF then widens the GNSS vertical sigma to ``gnss_down_std_with_baro``
    (the graph estimators do not use these heights and keep the GNSS vertical)."""
    aux = (flight.meta.get("aux") or {}).get("baro_height")
    g = flight.gnss
    if not knobs["baro"] or aux is None or g is None or len(g) < 2:
        return
    tb = np.asarray(aux["t"], float)
    hb = np.asarray(aux["value"], float)
    ok = np.isfinite(tb) & np.isfinite(hb)
    tb, hb = tb[ok], hb[ok]
    if len(tb) < 2:
        return
    delay = float((flight.meta.get("timing") or {}).get("hgt_delay_ms", 0.0) or 0.0) / 1000.0
    tb = tb - delay
    keep = np.r_[True, np.diff(np.floor(tb * knobs["baro_rate"])) > 0]
    tb, hb = tb[keep], hb[keep]
    t0 = max(cfg.start_time, float(g.t[0]))
    sel = (g.t >= t0) & (g.t <= t0 + 10.0)
    if not sel.any():
        return
    off = float(np.mean(g.h[sel]) - np.mean(np.interp(g.t[sel], tb, hb)))
    w = (tb > cfg.start_time) & (tb <= cfg.end_time)
    cfg.extra["heights"] = (tb[w], hb[w] + off, np.full(int(w.sum()), float(knobs["baro_std"])))
    cfg.extra["gnss_down_std_with_heights"] = float(knobs["gnss_down_std_with_baro"])
    info["baro"] = dict(offset=off, delay=delay, n=int(w.sum()))


def estimate_gnss_latency(flight, cfg, lags=np.arange(-0.1, 0.61, 0.02), min_speed: float = 3.0):
    """GNSS latency behind the IMU clock [s] from the log itself: the EKF + RTS with GNSS
    positions only (the velocity then follows the IMU's timing), and the lag at which the
    receiver's velocity best matches that smoothed velocity (epochs above ``min_speed``).
    None when the log has too little motion or no clear minimum inside ``lags``."""
    g = flight.gnss
    if g is None or g.vel_n is None or len(g) < 50:
        return None
    f2 = dataclasses.replace(flight, gnss=dataclasses.replace(g, vel_n=None, vel_std=None))
    try:
        _, tr = run_ekf_on_log(f2, cfg, smooth=True)
    except Exception:                                    # noqa: BLE001 - a helper estimate only
        return None
    sp = np.hypot(g.vel_n[:, 0], g.vel_n[:, 1])
    k = (sp > min_speed) & (g.t > tr.t[0] + 2.0) & (g.t < tr.t[-1] - 2.0)
    if k.sum() < 50:
        return None
    cost = []
    for lag in lags:
        v = np.stack([np.interp(g.t[k] - lag, tr.t, tr.vel_n[:, i]) for i in range(3)], -1)
        r = g.vel_n[k] - v
        cost.append(float(np.median(np.sum(r * r, 1))))
    j = int(np.argmin(cost))
    if j == 0 or j == len(lags) - 1:
        return None
    return float(lags[j])


def _set_override(cfg: Config, key: str, value):
    if key.startswith("noise."):
        name = key.split(".", 1)[1]
        if not hasattr(cfg.noise, name):
            raise ValueError(f"unknown IMU noise field {name!r}")
        setattr(cfg.noise, name, value if name == "corr_time" else np.broadcast_to(
            np.asarray(value, float), (3,)).copy())
    elif key in ("ekf", "graph"):
        cfg.extra.setdefault("sections", {}).setdefault(key, {}).update(dict(value))
    elif hasattr(cfg, key):
        cur = getattr(cfg, key)
        setattr(cfg, key, np.broadcast_to(np.asarray(value, float), np.shape(cur)).copy()
                if isinstance(cur, np.ndarray) else value)
    else:
        raise ValueError(f"unknown override {key!r} (Config fields, 'noise.<field>', 'ekf', 'graph' "
                         f"or set-up knobs {tuple(SETUP_DEFAULTS)})")


def setup_from_log(path, grade: str = "consumer", overrides: dict | None = None, quiet: bool = False):
    """Read the log at ``path`` and build a :class:`~fusion.config.Config` from it alone.

    Parameters
    ----------
    path : any log :func:`fusion.io.detect.read_log` reads.
    grade : IMU grade preset (:data:`fusion.sensors.GRADE_DATASHEETS`).
    overrides : ``{name: value}`` in SI: :class:`Config` fields (``start_time``,
        ``end_time``, ``antlever``, ``init_att``, ``init_att_std``, ...), ``"noise.<field>"``
        of :class:`ImuNoise`, ``"ekf"`` / ``"graph"`` option mappings, or the set-up knobs of
        :data:`SETUP_DEFAULTS`.

    Returns
    -------
    ``(flight, config)``: ``flight.meta["warnings"]`` lists what the log lacks,
    ``flight.meta["setup"]`` how the start was found (static stretch, heading method, ...),
    ``flight.zupt`` the detected standstill intervals.
    """
    from fusion.io.detect import read_log
    from fusion.sensors import preset
    ov = dict(overrides or {})
    knobs = {k: ov.pop(k, v) for k, v in SETUP_DEFAULTS.items()}
    flight = read_log(path)
    msgs: list = []
    flight.meta["warnings"] = msgs
    info: dict = {}
    flight.meta["setup"] = info
    imu = flight.imu
    model = preset(grade)
    noise = model.to_noise()
    istd = model.init_std()

    t_start = float(ov.pop("start_time", imu.t0))
    t_start = max(t_start, float(imu.t0))
    t_end = float(ov.pop("end_time", np.inf))

    g = flight.gnss
    if g is not None and len(g):
        ok = np.isfinite(g.lat) & np.isfinite(g.lon) & np.isfinite(g.h)
        g = g.select(ok)
        g = _undelay(g, flight.meta, info)
        g = _velocity_noise(g, flight.meta, info)
        flight.gnss = g
    if g is None or len(g) == 0:
        g = None
        _warn(msgs, "no GNSS in the log: free-inertial from the initial position override (or 0, 0, 0), "
                    "heading from gyrocompassing or the 'init_att' override", quiet)
    elif g.vel_n is None:
        _warn(msgs, "no GNSS velocity in the log: initial velocity and heading from differenced positions; "
                    "the estimators use positions only", quiet)
    rate = float(flight.meta.get("imu_rate_median", imu.rate))
    if rate < knobs["low_imu_rate"]:
        _warn(msgs, f"IMU rate {rate:.0f} Hz is low: coning / sculling terms from two samples are coarse and "
                    f"vibration aliases; expect attitude noise", quiet)

    # standstills (IMU still and GNSS slow)
    static = _standstill(imu, g, knobs["static_acc_std"], knobs["static_gyro_std"], knobs["static_vmax"])
    zupt = intervals(static, imu.t, 1.0)
    flight.zupt = zupt
    info["standstills"] = zupt.copy()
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
            _warn(msgs, "no standstill in the log: no zero-velocity updates, no static leveling", quiet)
        else:
            _warn(msgs, "no standstill at the start: roll / pitch from the mean specific force over the first "
                        f"{knobs['level_window']:g} s (a rough start in motion)", quiet)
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
            _warn(msgs, "no GNSS fix after the start time: free-inertial", quiet)
        else:
            fix = j
            t_init = float(max(t_init, g.t[j]))

    yaw_std = 30 * DEG
    heading = None
    gyro_bias = np.zeros(3)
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
        hold = max(1, int(round(knobs["move_hold"] * float(flight.meta.get("gnss_rate_median", 5.0)))))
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
                    _, M = _gyro_attitude(imu.slice(t_init, tc), R0, gyro_bias, tc)
                    dyaw = float(dcm_to_euler(M[-1])[2]) if len(M) else 0.0
                    heading = course - dyaw
                    info["heading"] = "GNSS course, carried back by the gyros"
    if heading is None:
        heading = 0.0
        yaw_std = np.pi
        info["heading"] = "unknown (0)"
        _warn(msgs, "heading unobservable from this log (MEMS gyros cannot gyrocompass and GNSS never shows "
                    "motion): starting at yaw 0 with a 180 deg sigma; give 'init_att' to do better", quiet)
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
    rp_std = 5 * DEG if "static_start" not in info else 2 * DEG
    gb_std = np.asarray(istd["gyro_bias"], float)
    if "static_start" in info:
        # the static mean measures the turn-on bias: left are drift, noise over T, Earth rate
        T = info["static_duration"]
        earth_left = 0.0 if info.get("heading") == "gyrocompass" else earth.OMEGA_E
        gb_std = np.sqrt(noise.gb_std ** 2 + noise.arw ** 2 / T + earth_left ** 2)
    antlever = np.asarray(flight.meta.get("antlever", np.zeros(3)), float)
    cfg = Config(
        imu_path=Path(path), gnss_path=None, output_path=None, imu_columns=7, imu_rate=rate,
        start_time=t_init, end_time=t_end,
        init_pos=pos, init_vel=vel, init_att=np.array([roll, pitch, heading]),
        init_pos_std=pos_std, init_vel_std=vel_std, init_att_std=np.array([rp_std, rp_std, yaw_std]),
        init_gyro_bias=gyro_bias, init_accel_bias=np.zeros(3), init_gyro_scale=np.zeros(3),
        init_accel_scale=np.zeros(3), init_gyro_bias_std=gb_std,
        init_accel_bias_std=np.asarray(istd["accel_bias"], float),
        init_gyro_scale_std=np.asarray(istd["gyro_scale"], float),
        init_accel_scale_std=np.asarray(istd["accel_scale"], float),
        noise=noise, antlever=antlever, source=Path(path),
        extra={"grade": grade, "sections": {"graph": dict(GRAPH_DEFAULTS)}})
    for k, v in ov.items():
        _set_override(cfg, k, v)
    _baro_heights(flight, cfg, info, knobs)
    info["t_init"] = cfg.start_time
    lat = knobs["gnss_latency"]
    if flight.gnss is not None and flight.gnss.vel_n is not None and "gnss_delay" not in info:
        if lat == "auto":
            lat = estimate_gnss_latency(flight, cfg)
            info["gnss_latency_estimated"] = lat
        lat = float(lat or 0.0)
        if lat:
            flight.gnss = dataclasses.replace(flight.gnss, t=flight.gnss.t - lat)
            info["gnss_delay"] = dict(pos=lat, vel=lat)
    return flight, cfg


def _gnss_in_window(flight, cfg):
    g = flight.gnss
    if g is None or not len(g):
        return None
    ok = np.isfinite(g.lat) & np.isfinite(g.lon) & np.isfinite(g.h) & (g.t > cfg.start_time - 1e-9) \
        & (g.t <= cfg.end_time)
    g = g.select(ok)
    return g if len(g) else None


def default_ekf_options(cfg):
    """EKF options for a log run: standstill detection at the set-up's thresholds, GNSS gating."""
    from fusion.ekf.filter import EkfOptions
    # standstills come from the set-up's detector (still IMU and slow GNSS); MEMS accelerometer
    # biases (20 mg) move the mechanization by ~0.2 m/s per second until the filter has them,
    # so the EKF's own drift test is widened accordingly
    base = dict(zupt_acc_std=SETUP_DEFAULTS["static_acc_std"], zupt_gyro_std=SETUP_DEFAULTS["static_gyro_std"],
                zupt_dvmax=0.3)
    base.update(cfg.extra.get("sections", {}).get("ekf", {}))
    return EkfOptions.from_dict(base, gravity_model=cfg.gravity_model, earth_model=cfg.earth_model)


def static_flags(flight, cfg):
    """Per-IMU-sample standstill flags from ``flight.zupt`` (the set-up's detector)."""
    t = flight.imu.t
    st = np.zeros(len(t), bool)
    for a, b in (flight.zupt if flight.zupt is not None else np.zeros((0, 2))):
        st |= (t >= a) & (t <= b)
    return st


def run_ekf_on_log(flight, cfg, smooth: bool = False):
    """The EKF (and RTS with ``smooth``) on a set-up log: ``(EkfResult, Trajectory)``."""
    from fusion.ekf.filter import InitialState, Measurements, run_ekf
    g = _gnss_in_window(flight, cfg)
    heights = cfg.extra.get("heights")
    if heights is not None and g is not None:
        ps = np.array(g.pos_std, float)
        ps[:, 2] = np.maximum(ps[:, 2], cfg.extra.get("gnss_down_std_with_heights", 0.0))
        g = dataclasses.replace(g, pos_std=ps)
    meas = Measurements.build(g, heights=heights)
    init = InitialState.from_config(cfg)
    opts = default_ekf_options(cfg)
    static = None
    if opts.zupt:
        # flags for the filter's own window: the samples ending in (start, end]
        t_all = np.asarray(flight.imu.t, float)
        k0 = int(np.searchsorted(t_all, init.t + 1e-9, side="left"))
        k1 = int(np.searchsorted(t_all, cfg.end_time + 1e-9, side="right"))
        static = static_flags(flight, cfg)[k0:k1]
    res = run_ekf(flight.imu, init, cfg.noise, meas, lever=cfg.antlever, options=opts, t_end=cfg.end_time,
                  store_nodes=smooth, static=static)
    if smooth:
        from fusion.ekf.rts import smooth as rts_smooth
        res.smoothed = rts_smooth(res)
        traj = res.smoothed.trajectory(with_std=False)
    else:
        traj = res.trajectory(with_std=False)
    traj.meta.update(accepted=res.accepted, rejected=res.rejected)
    return res, traj


def run_log(path, estimator: str, out_path, grade: str = "consumer", overrides: dict | None = None,
            smooth: bool = False, lag: float | None = None, quiet: bool = False):
    """Set up from the log (:func:`setup_from_log`), run ``estimator``, write ``out_path`` (.nav).

    estimator : ``"navigate"`` free-inertial (:func:`fusion.strapdown.navigate`, gyro bias from
        a static start removed); ``"filter"`` the EKF (RTS-smoothed with ``smooth``);
        ``"smooth"`` the batch factor graph; ``"online"`` iSAM2 with causal output, or the
        fixed-lag smoother with ``lag`` [s].

    Returns the written :class:`~fusion.types.Trajectory` (``meta``: ``warnings``,
    ``setup``, measurement counts where the estimator gives them).
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r}; choose one of {ESTIMATORS}")
    t_wall = time.perf_counter()
    flight, cfg = setup_from_log(path, grade, overrides, quiet=quiet)
    if estimator == "navigate":
        from fusion.strapdown import navigate
        from fusion.types import ImuData
        imu = flight.imu
        imu = ImuData(imu.t, imu.dtheta - np.outer(imu.dt, cfg.init_gyro_bias), imu.dvel, None, imu.t0)
        imu = imu.slice(-np.inf, cfg.end_time)
        p = cfg.init_pos
        traj = navigate(imu, dict(t=cfg.start_time, lat=p[0], lon=p[1], h=p[2], v_n=cfg.init_vel,
                                  euler=cfg.init_att), earth_model=cfg.earth_model, gravity_model=cfg.gravity_model)
        label = "navigate (free inertial)"
    elif estimator == "filter":
        res, traj = run_ekf_on_log(flight, cfg, smooth=smooth)
        label = "filter" + (" + RTS" if smooth else "")
    else:
        from fusion.graph.smoother import smooth as graph_smooth
        gopt = dict(cfg.extra.get("sections", {}).get("graph", {}))
        if estimator == "smooth":
            est = "batch"
        else:
            est = "isam2" if lag is None else "fixed_lag"
            gopt.setdefault("output", "causal")
            if lag is not None:
                gopt["lag"] = float(lag)
        fl = copy.copy(flight)
        fl.gnss = _gnss_in_window(flight, cfg)
        if est == "batch":     # gross GNSS outliers removed first (fusion.gnss_screen): the batch has no gating
            from fusion.gnss_screen import screen_gnss
            fl.gnss = screen_gnss(fl.gnss, fl.imu, lever=cfg.antlever, quiet=quiet).gnss
        from fusion.graph.run import options_from_dict
        traj = graph_smooth(fl, cfg, options_from_dict(gopt)[0], estimator=est)
        label = f"graph {est}"
    traj.week = int(flight.meta.get("gps_week", 0) or 0)
    traj.meta.update(warnings=list(flight.meta["warnings"]), setup=flight.meta["setup"])
    from fusion.io.i2nav import write_nav
    write_nav(out_path, traj)
    if estimator in ("smooth", "online"):
        from fusion.graph.run import write_companion
        write_companion(out_path, traj)
    if not quiet:
        wall = time.perf_counter() - t_wall
        s = flight.meta["setup"]
        extra = ""
        if "accepted" in traj.meta:
            extra = "; updates " + ", ".join(f"{k} {v}" for k, v in traj.meta["accepted"].items() if v) + \
                    f"; rejected {sum(traj.meta['rejected'].values())}"
        print(f"{label} on {Path(path).name} ({grade} grade): start {s['t_init']:.3f} s, heading from "
              f"{s.get('heading')}; {len(traj.t)} epochs in {wall:.2f} s{extra} -> {out_path}", file=sys.stderr)
    return traj
