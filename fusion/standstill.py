"""Standstill detection, one module for every stage and estimator (memo: zero-velocity
updates): a moving-variance detector on the IMU (:func:`detect_standstill`), its thresholds
from the IMU noise (:func:`thresholds`), flags <-> intervals, trimming of smooth starts and
stops (:func:`trim_intervals`) and confirmation by the GNSS speed (:func:`confirm_by_gnss`).
One vocabulary: ``standstill_*`` options (:class:`StandstillOptions`); the result between
stages is always a (K, 2) array of intervals [t_start, t_end] (``Flight.zupt``).

Detectors built from these pieces:

* :func:`standstill_intervals` (configs; the graph's rule): IMU variance with thresholds
  from the noise model, trimmed, confirmed by GNSS (``Flight.zupt``).
* :func:`imu_gnss_intervals` (recorded logs): IMU variance at fixed thresholds and a slow
  GNSS speed (no trimming), runs of at least 1 s (``Flight.zupt``).
* :func:`imu_still_intervals` (every flight; a config's EKF and the online graph): IMU
  variance alone, no GNSS test, no trimming (``Flight.still``): candidates that an
  estimator with a navigation state gates itself, inside GNSS outages too.

The detector flags sample ``k`` when the trailing ``window`` of rates is quiet, so a run of
flags ``k_a .. k_b`` means the IMU was at rest from the start of sample ``k_a - w + 1`` to the
end of ``k_b``. An interval is dropped when a GNSS epoch inside it moves faster than
``vmax``, or has no GNSS epoch near it (a vibration-free vehicle cruising at constant
velocity is as quiet as a parked one), or is shorter than ``standstill_min``.

A vehicle setting off (or stopping) smoothly passes a variance test for a while, as in
the EKF (its ``zupt_dvmax`` test on the mechanization's velocity). Without a navigation
state the graph uses the IMU alone: at rest the specific force in body axes is constant
(gravity) and the rate is the Earth rate, so each interval is trimmed to the run around
its middle in which the 1 s running means of specific force stay within
``standstill_dvmax / window`` [m/s^2] (the velocity change that a window could hide) of the
interval's central mean, and the running mean rate matches the Earth rate (vertical
component and horizontal magnitude, no heading needed) within ``standstill_rate_sigmas`` x
ARW / sqrt(window) + 3 gyro-bias sigmas [rad/s].

One vocabulary. Wherever a detector is configured its settings are ``standstill_*``
(:class:`StandstillOptions` field names); ``zupt_*`` / ``zaru_*`` name only the
zero-velocity / zero-rate measurement updates and their in-loop gates. The old names keep
working as aliases (a deprecation note in the log):

=========================  ============================  ======================================
where                      old name                      name
=========================  ============================  ======================================
``ekf:`` / ``--set ekf.``  ``zupt_window``               ``standstill_window``
``ekf:`` / ``--set ekf.``  ``zupt_acc_std``              ``standstill_acc_std``
``ekf:`` / ``--set ekf.``  ``zupt_gyro_std``             ``standstill_gyro_std``
``ekf:`` / ``--set ekf.``  ``zupt_factor``               ``standstill_factor``
log set-up ``--set``       ``static_acc_std``            ``standstill_acc_std``
log set-up ``--set``       ``static_gyro_std``           ``standstill_gyro_std``
log set-up ``--set``       ``static_vmax``               ``standstill_vmax``
=========================  ============================  ======================================

Unchanged: ``graph:`` (already ``standstill_*``); the EKF's measurement and gate keys
``zupt``, ``zaru``, ``zupt_std``, ``zaru_std``, ``zupt_dt``, ``zupt_vmax`` (navigation
speed gate), ``zupt_dvmax``, ``zupt_rot_prob``; the log's leveling knobs ``static_min``,
``static_search`` (static alignment, not detection). The detectors keep their own rules
(:func:`standstill_intervals` for a config's graph, :func:`imu_still_intervals` at the
``ekf:`` detector settings for a config's EKF, :func:`imu_gnss_intervals` on a log): the same
names, different defaults.

Why a config's EKF takes the IMU-only intervals and not ``Flight.zupt``: the GNSS
confirmation drops every standstill inside a GNSS outage (no GNSS epoch near it), exactly
where a zero-velocity update helps most; the EKF instead gates each update with its own
navigation speed, velocity change and Earth-rate test (measured: docs/ekf_notes.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from fusion.jitcache import njit

from fusion import earth
from fusion.alignment import gnss_velocity
from fusion.types import GnssData, ImuData


@njit(cache=True, nogil=True)
def _moving_variance_flags(dt, dth, dvl, w, acc_thr2, gyr_thr2, flags):
    """flags[k] = summed per-axis variance of the rates over samples k-w+1..k below both thresholds."""
    n = dt.shape[0]
    s1 = np.zeros(6)
    s2 = np.zeros(6)
    ref = np.zeros(6)            # first sample as offset: conditioning of the running sums
    for a in range(3):
        ref[a] = dvl[0, a] / dt[0]
        ref[3 + a] = dth[0, a] / dt[0]
    x = np.zeros(6)
    for k in range(n):
        for a in range(3):
            x[a] = dvl[k, a] / dt[k] - ref[a]
            x[3 + a] = dth[k, a] / dt[k] - ref[3 + a]
        for a in range(6):
            s1[a] += x[a]
            s2[a] += x[a] * x[a]
        if k >= w:
            for a in range(3):
                y = dvl[k - w, a] / dt[k - w] - ref[a]
                s1[a] -= y
                s2[a] -= y * y
                y = dth[k - w, a] / dt[k - w] - ref[3 + a]
                s1[3 + a] -= y
                s2[3 + a] -= y * y
        if k >= w - 1:
            va = 0.0
            vg = 0.0
            for a in range(3):
                va += (s2[a] - s1[a] * s1[a] / w) / (w - 1.0)
                vg += (s2[3 + a] - s1[3 + a] * s1[3 + a] / w) / (w - 1.0)
            flags[k] = va < acc_thr2 and vg < gyr_thr2


def detect_standstill(imu: ImuData, window: float, acc_std: float, gyro_std: float) -> np.ndarray:
    """Standstill flags per IMU sample: the trailing ``window`` [s] of rates has specific
    force and angular rate standard deviations (root of summed per-axis variances) below
    ``acc_std`` [m/s^2] and ``gyro_std`` [rad/s] (a moving-variance detector)."""
    dt = np.ascontiguousarray(imu.dt, float)
    n = len(dt)
    w = max(2, int(round(window * imu.rate)))
    flags = np.zeros(n, np.bool_)
    if n >= w:
        _moving_variance_flags(dt, np.ascontiguousarray(imu.dtheta, float), np.ascontiguousarray(imu.dvel, float),
                               w, acc_std * acc_std, gyro_std * gyro_std, flags)
    return flags


def noise_thresholds(arw, vrw, rate: float, factor: float = 3.0, acc_std=None, gyro_std=None):
    """Detector thresholds (acc [m/s^2], gyro [rad/s]): ``acc_std`` / ``gyro_std`` when given,
    else ``factor`` x the white-noise level of the samples (``sqrt(3 VRW^2 rate)``,
    ``sqrt(3 ARW^2 rate)``: the root of the three axes' variances) with floors 0.02 m/s^2
    and 2e-4 rad/s. The EKF's and the graph's rule."""
    vrw2 = float(np.mean(np.broadcast_to(np.asarray(vrw, float), (3,)) ** 2))
    arw2 = float(np.mean(np.broadcast_to(np.asarray(arw, float), (3,)) ** 2))
    acc = acc_std if acc_std is not None else max(factor * math.sqrt(3 * vrw2 * rate), 0.02)
    gyr = gyro_std if gyro_std is not None else max(factor * math.sqrt(3 * arw2 * rate), 2e-4)
    return acc, gyr


def flags_from_intervals(t, iv) -> np.ndarray:
    """Per-sample flags at times ``t`` (increasing): inside any interval ``[a, b]`` of ``iv``
    (K, 2), ends included; overlapping intervals are fine. O(N + K log N)."""
    t = np.asarray(t, float)
    iv = np.zeros((0, 2)) if iv is None else np.asarray(iv, float).reshape(-1, 2)
    depth = np.zeros(len(t) + 1, np.int64)
    np.add.at(depth, np.searchsorted(t, iv[:, 0], side="left"), 1)
    np.add.at(depth, np.searchsorted(t, iv[:, 1], side="right"), -1)
    return np.cumsum(depth[:-1]) > 0


def runs_to_intervals(flags, t, min_len: float = 0.0) -> np.ndarray:
    """(K, 2) [start, end] sample times of the runs of true ``flags`` lasting at least ``min_len``
    (lossless with :func:`flags_from_intervals` at the same ``t`` when ``min_len`` is 0)."""
    d = np.diff(np.r_[0, np.asarray(flags, np.int8), 0])
    a = np.flatnonzero(d == 1)
    b = np.flatnonzero(d == -1) - 1
    out = [(t[i], t[j]) for i, j in zip(a, b) if t[j] - t[i] >= min_len]
    return np.asarray(out, float).reshape(-1, 2)


def imu_still_intervals(imu: ImuData, noise, options: "StandstillOptions | None" = None,
                        t_start: float = -np.inf, t_end: float = np.inf) -> np.ndarray:
    """Intervals (of sample end times) in which the IMU alone looks at rest: the trailing-window
    detector at the thresholds of ``noise`` (:func:`thresholds`), no GNSS test, no trimming,
    over the samples ending in ``(t_start, t_end]`` (the detector starts afresh there).

    The candidates of the estimators that gate a standstill with their own navigation state,
    ``Flight.still``: the EKF's zero-velocity / zero-rate updates on a config (its in-loop
    speed, velocity-change and Earth-rate gates, ``fusion.ekf.loop._at_standstill``) and the
    online graph's gated zero-velocity factors inside GNSS outages. No GNSS test: an
    interval inside an outage stays (the gates decide), which the GNSS-confirmed
    :func:`standstill_intervals` cannot keep."""
    o = options or StandstillOptions()
    sel = _window(imu, t_start, t_end) if np.isfinite(t_start) or np.isfinite(t_end) else imu
    if len(sel.t) < 2:
        return np.zeros((0, 2))
    acc, gyr = thresholds(noise, sel.rate, o)
    return runs_to_intervals(detect_standstill(sel, o.standstill_window, acc, gyr), np.asarray(sel.t, float))


def detector_options(opts) -> "StandstillOptions":
    """The :class:`StandstillOptions` of the detector settings (``standstill_window``,
    ``standstill_acc_std``, ``standstill_gyro_std``, ``standstill_factor``) of ``opts``,
    e.g. an :class:`fusion.ekf.filter.EkfOptions`."""
    return StandstillOptions(**{n: getattr(opts, n) for n in DETECTOR_FIELDS})


def imu_gnss_flags(imu: ImuData, gnss, acc_std: float, gyro_std: float, vmax: float,
                   window: float = 1.0) -> np.ndarray:
    """Per-sample standstill flags of a recorded log: a still IMU (:func:`detect_standstill`
    at fixed thresholds) and, when there is GNSS, a GNSS speed below ``vmax`` at the fixes
    on both sides of the sample."""
    st = detect_standstill(imu, window, acc_std, gyro_std)
    if gnss is not None and len(gnss) > 1:
        tv, v = gnss_velocity(gnss)
        sp = np.hypot(v[:, 0], v[:, 1])
        k = np.clip(np.searchsorted(tv, imu.t), 0, len(tv) - 1)
        km = np.clip(k - 1, 0, len(tv) - 1)
        st &= np.maximum(sp[k], sp[km]) < vmax
    return st


def imu_gnss_intervals(imu: ImuData, gnss, options: "StandstillOptions | None" = None) -> np.ndarray:
    """Standstill intervals of a recorded log: :func:`imu_gnss_flags` at ``standstill_acc_std``,
    ``standstill_gyro_std``, ``standstill_vmax`` over ``standstill_window``, runs of at least
    ``standstill_min`` [s] (the other fields are not used). Default: :func:`setup_options`
    (the log set-up's thresholds, ``fusion.overrides.SETUP_DEFAULTS``)."""
    o = options or setup_options()
    return runs_to_intervals(imu_gnss_flags(imu, gnss, o.standstill_acc_std, o.standstill_gyro_std,
                                            o.standstill_vmax, o.standstill_window), imu.t, o.standstill_min)


@dataclass
class StandstillOptions:
    """Settings of :func:`standstill_intervals` (``graph:`` keys of the same names).

    standstill : detect standstills at all; standstill_window [s]; standstill_acc_std
    [m/s^2], standstill_gyro_std [rad/s] : detector thresholds, None: ``standstill_factor``
    x the white-noise level of VRW / ARW with floors 0.02 m/s^2 and 2e-4 rad/s (the EKF's
    rule); standstill_vmax [m/s] : GNSS speed above which an interval is rejected (or 3 x
    the GNSS speed noise when larger), standstill_gnss_slack [s] : GNSS epochs this close
    to an interval count (:func:`confirm_by_gnss`; without any, the interval is dropped);
    standstill_min [s] : shortest interval kept; standstill_dvmax [m/s],
    standstill_rate_sigmas : the trimming of smooth starts and stops (module docstring).
    """
    standstill: bool = True
    standstill_window: float = 1.0
    standstill_acc_std: float | None = None
    standstill_gyro_std: float | None = None
    standstill_factor: float = 3.0
    standstill_vmax: float = 0.1
    standstill_gnss_slack: float = 1.0
    standstill_min: float = 1.0
    standstill_dvmax: float = 0.02
    standstill_rate_sigmas: float = 6.0

    @classmethod
    def names(cls):
        return {f.name for f in fields(cls)}


#: the settings of the moving-variance detector itself (:func:`detect_standstill`, :func:`thresholds`)
DETECTOR_FIELDS = ("standstill_window", "standstill_acc_std", "standstill_gyro_std", "standstill_factor")
#: the log set-up's detector thresholds (:func:`imu_gnss_intervals`; set-up knobs of these
#: names in ``fusion.overrides.SETUP_DEFAULTS``): a still IMU at fixed thresholds, slow GNSS
SETUP_STANDSTILL = dict(standstill_acc_std=0.15,   # [m/s^2], moving variance over 1 s
                        standstill_gyro_std=0.01,  # [rad/s]
                        standstill_vmax=0.5)       # GNSS speed below which a still IMU is at rest [m/s]
#: old option names -> ``standstill_*`` names, per place (module docstring's table)
EKF_ALIASES = {"zupt_window": "standstill_window", "zupt_acc_std": "standstill_acc_std",
               "zupt_gyro_std": "standstill_gyro_std", "zupt_factor": "standstill_factor"}
SETUP_ALIASES = {"static_acc_std": "standstill_acc_std", "static_gyro_std": "standstill_gyro_std",
                 "static_vmax": "standstill_vmax"}


def setup_options(knobs: dict | None = None) -> StandstillOptions:
    """The :class:`StandstillOptions` of a log's detector from the set-up ``knobs``
    (:data:`SETUP_STANDSTILL` names; missing ones at their set-up defaults)."""
    k = {**SETUP_STANDSTILL, **{n: v for n, v in (knobs or {}).items() if n in SETUP_STANDSTILL}}
    return StandstillOptions(**k)


def thresholds(noise, rate: float, o: StandstillOptions):
    """Detector thresholds (acc [m/s^2], gyro [rad/s]) of ``o`` for ``noise``
    (:func:`noise_thresholds`)."""
    return noise_thresholds(noise.arw, noise.vrw, rate, o.standstill_factor, o.standstill_acc_std,
                            o.standstill_gyro_std)


def flags_to_intervals(t_end: np.ndarray, dt: np.ndarray, flags: np.ndarray, w: int) -> np.ndarray:
    """(K, 2) intervals [start, end] of the samples covered by runs of trailing-window flags."""
    f = np.asarray(flags, bool)
    if not f.any():
        return np.zeros((0, 2))
    d = np.diff(np.r_[0, f.astype(np.int8), 0])
    a, b = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    first = np.maximum(a - w + 1, 0)
    starts = t_end[first] - dt[first]
    ends = t_end[b]
    out = np.column_stack([starts, ends])
    # merge overlaps
    merged = [out[0].tolist()]
    for s, e in out[1:]:
        if s <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], e)
        else:
            merged.append([s, e])
    return np.array(merged, float)


def _earth_rate_misfit(f, w, lat):
    """Largest of |vertical| and |horizontal| misfit [rad/s] between mean rates ``w`` (N, 3)
    and the Earth rate seen by a body at rest (down = ``-f / |f|``): vertical component
    ``-W sin(lat)``, horizontal magnitude ``W cos(lat)``; needs no heading."""
    d = -f / np.linalg.norm(f, axis=1, keepdims=True)
    wv = np.einsum("ij,ij->i", w, d)
    wh = np.linalg.norm(w - wv[:, None] * d, axis=1)
    W = earth.OMEGA_E
    return np.maximum(np.abs(wv + W * np.sin(lat)), np.abs(wh - W * np.cos(lat)))


def trim_intervals(imu: ImuData, iv: np.ndarray, w: int, acc_tol: float, rate_tol: float, lat: float,
                   rate_dev_tol: float = np.inf) -> np.ndarray:
    """Trim each interval to the samples whose ``w``-sample running means show rest: specific
    force within ``acc_tol`` of the interval's central mean, rate within ``rate_tol`` of the
    Earth rate (:func:`_earth_rate_misfit`; a vehicle pitching slowly on its suspension has
    a steady rate that no variance test sees) and within ``rate_dev_tol`` of the interval's
    central mean rate (no gyro bias in that test, so it is the sharper one). Intervals shorter than two windows are
    tested as one window and kept or dropped whole."""
    t_end = np.asarray(imu.t, float)
    dt = np.asarray(imu.dt, float)
    out = []
    for s, e in iv:
        i0 = int(np.searchsorted(t_end, s + 0.5 * dt[0], side="left"))      # first sample in
        i1 = int(np.searchsorted(t_end, e + 1e-9, side="right"))             # one past the last
        n = i1 - i0
        if n < 1:
            continue
        seg_dt = dt[i0:i1, None]
        f = imu.dvel[i0:i1] / seg_dt
        g = imu.dtheta[i0:i1] / seg_dt
        if n < 2 * w:
            if _earth_rate_misfit(f.mean(0)[None], g.mean(0)[None], lat)[0] <= rate_tol:
                out.append((s, e))
            continue
        q0, q1 = n // 4, n - n // 4
        f_ref = f[q0:q1].mean(0)
        cf = np.vstack([np.zeros((1, 3)), np.cumsum(f - f_ref, axis=0)])
        cg = np.vstack([np.zeros((1, 3)), np.cumsum(g, axis=0)])
        mf = (cf[w:] - cf[:-w]) / w                   # window j covers samples j .. j+w-1
        mg = (cg[w:] - cg[:-w]) / w
        g_ref = g[q0:q1].mean(0)
        bad = ((np.linalg.norm(mf, axis=1) > acc_tol) | (_earth_rate_misfit(mf + f_ref, mg, lat) > rate_tol)
               | (np.linalg.norm(mg - g_ref, axis=1) > rate_dev_tol))
        mid = n // 2 - w // 2
        lo = np.flatnonzero(bad[:mid])
        hi = np.flatnonzero(bad[mid:])
        a = (lo[-1] + w) if len(lo) else 0                 # first sample after the last bad window before the middle
        b = (mid + hi[0] - 1) if len(hi) else n - 1        # last sample before the first bad window after it
        if b > a and not bad[mid]:
            out.append((t_end[i0 + a] - dt[i0 + a], t_end[i0 + b]))
    return np.array(out, float).reshape(-1, 2)


def gnss_speed(gnss: GnssData):
    """(t, speed, speed noise) of the GNSS: its velocity (noise: norm of ``vel_std``), or
    position differences (noise: sqrt(2) x norm of ``pos_std`` / interval)."""
    if gnss is None or (len(gnss) < 2 and gnss.vel_n is None):
        return np.zeros(0), np.zeros(0), np.zeros(0)
    t, v = gnss_velocity(gnss)
    if gnss.vel_n is not None:
        vs = gnss.vel_std if gnss.vel_std is not None else np.full((len(gnss), 3), 0.05)
        noise = np.linalg.norm(np.asarray(vs, float), axis=1)
    else:
        ps = np.linalg.norm(np.asarray(gnss.pos_std, float), axis=1)
        noise = np.sqrt(ps[1:] ** 2 + ps[:-1] ** 2) / np.diff(gnss.t)
    return np.asarray(t, float), np.linalg.norm(np.asarray(v, float), axis=1), noise


def confirm_by_gnss(iv: np.ndarray, gnss: GnssData, vmax: float, slack: float) -> np.ndarray:
    """Keep the intervals that the GNSS confirms: at least one GNSS speed sample within
    ``slack`` [s] of the interval and all of those below ``max(vmax, 3 x speed noise)``.

    A vibration-free vehicle cruising straight at constant speed is as quiet as a parked
    one, so an interval without GNSS (inside an outage) is not used: the IMU alone cannot
    tell. The slack catches a vehicle that was still moving just before the quiet window.
    """
    ts, sp, noise = gnss_speed(gnss)
    lim = np.maximum(vmax, 3.0 * noise)
    keep = []
    for s, e in iv:
        near = (ts >= s - slack) & (ts <= e + slack)
        keep.append(bool(np.any(near)) and not np.any(sp[near] > lim[near]))
    return iv[np.asarray(keep, bool)]


def _window(imu: ImuData, t_start: float, t_end: float) -> ImuData:
    """``imu.slice(t_start, t_end)``, as views (no copy) when the samples form one run."""
    k = np.flatnonzero((imu.t > t_start) & (imu.t <= t_end))
    if len(k) == 0 or k[-1] - k[0] + 1 != len(k):
        return imu.slice(t_start, t_end)
    a, b = int(k[0]), int(k[-1]) + 1
    t0 = imu.t[a - 1] if a > 0 else imu.t0
    odo = None if imu.odometer is None else imu.odometer[a:b]
    return ImuData(imu.t[a:b], imu.dtheta[a:b], imu.dvel[a:b], odo, t0)


def standstill_intervals(imu: ImuData, noise, gnss: GnssData | None = None,
                         options: StandstillOptions | None = None, t_start: float = -np.inf,
                         t_end: float = np.inf, lat: float = 0.0, gyro_bias_std=None) -> np.ndarray:
    """Standstill intervals (K, 2) [s] of ``imu`` within ``[t_start, t_end]``.

    IMU-variance detection (:func:`detect_standstill`, thresholds from
    ``noise`` as in the EKF), then rejection of intervals in which the GNSS speed exceeds
    ``standstill_vmax`` and of intervals shorter than ``standstill_min``. ``lat`` [rad]:
    latitude of the run (the Earth-rate test of :func:`trim_intervals`); ``gyro_bias_std``
    [rad/s]: the gyro-bias uncertainty of that test (default: ``noise.gb_std``; pass the
    initial bias sigma when it is larger).
    """
    o = options or StandstillOptions()
    if not o.standstill:
        return np.zeros((0, 2))
    sel = _window(imu, t_start, t_end) if np.isfinite(t_start) or np.isfinite(t_end) else imu
    if len(sel) < 2:
        return np.zeros((0, 2))
    rate = sel.rate
    acc, gyr = thresholds(noise, rate, o)
    flags = detect_standstill(sel, o.standstill_window, acc, gyr)
    w = max(2, int(round(o.standstill_window * rate)))
    iv = flags_to_intervals(np.asarray(sel.t, float), np.asarray(sel.dt, float), flags, w)
    if len(iv):
        arw = float(np.sqrt(np.mean(np.broadcast_to(np.asarray(noise.arw, float), (3,)) ** 2)))
        gb = float(np.max(np.asarray(noise.gb_std if gyro_bias_std is None else gyro_bias_std, float)))
        rate_tol = o.standstill_rate_sigmas * max(arw, 1e-7) / np.sqrt(o.standstill_window) + 3.0 * gb
        iv = trim_intervals(sel, iv, w, o.standstill_dvmax / o.standstill_window, rate_tol, lat,
                            o.standstill_rate_sigmas * max(arw, 1e-7) / np.sqrt(o.standstill_window))
    if len(iv) and gnss is not None and len(gnss):
        iv = confirm_by_gnss(iv, gnss, o.standstill_vmax, o.standstill_gnss_slack)
    if len(iv):
        iv = iv[(iv[:, 1] - iv[:, 0]) >= o.standstill_min - 1e-9]
    return iv.reshape(-1, 2)
