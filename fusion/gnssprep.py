"""GNSS preparation, a stage of its own between the readers and the estimators: fixes moved
to their time of validity, velocity noise from the fixes themselves, the receiver's
latency behind the IMU clock, barometric heights, OB_GINS outages.

Every function takes the data and returns new data (and what it found, for the set-up
report); none runs an estimator (the latency estimate takes the smoothed trajectory an
estimator produced: :func:`latency_from_velocity`).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from fusion import earth
from fusion.types import GnssData


def finite_fixes(g: GnssData | None) -> GnssData | None:
    """The fixes with finite latitude, longitude and height (None when there are none)."""
    if g is None or not len(g):
        return None
    ok = np.isfinite(g.lat) & np.isfinite(g.lon) & np.isfinite(g.h)
    g = g.select(ok)
    return g if len(g) else None


def in_window(g: GnssData | None, t_start: float, t_end: float) -> GnssData | None:
    """Finite fixes in ``(t_start - 1 ns, t_end]`` (None when there are none)."""
    if g is None or not len(g):
        return None
    ok = np.isfinite(g.lat) & np.isfinite(g.lon) & np.isfinite(g.h) & (g.t > t_start - 1e-9) & (g.t <= t_end)
    g = g.select(ok)
    return g if len(g) else None


def drop_outages(g: GnssData | None, t0: float, length: float, period: float):
    """OB_GINS outages: the epochs T0 + kP ... T0 + kP + L - 1 dropped
    (:func:`outage_mask`). Returns ``(gnss, number dropped)``."""
    if g is None:
        return None, 0
    drop = outage_mask(g.t, t0, length, period)
    n = int(np.count_nonzero(drop))
    return g.select(~drop), n


def undelay(g: GnssData, meta: dict):
    """Fixes moved to their time of validity when the log states the receiver delays
    (InertialNav ``timing.txt``: ``pos_delay_ms``, ``vel_delay_ms``): positions at
    ``t - pos_delay``, velocities interpolated to those epochs from ``t - vel_delay``.

    Returns ``(gnss, dict(pos=, vel=) [s] or None)``."""
    tim = meta.get("timing") or {}
    dp = float(tim.get("pos_delay_ms", 0.0) or 0.0) / 1000.0
    dv = float(tim.get("vel_delay_ms", dp * 1000.0) or 0.0) / 1000.0
    if dp == 0.0 and dv == 0.0:
        return g, None
    t = np.asarray(g.t, float) - dp
    vel = g.vel_n
    if vel is not None:
        tv = np.asarray(g.t, float) - dv
        vel = np.stack([np.interp(t, tv, g.vel_n[:, i]) for i in range(3)], -1)
    return dataclasses.replace(g, t=t, vel_n=vel), dict(pos=dp, vel=dv)


def velocity_noise(g: GnssData, meta: dict, window: float = 1.0, min_speed: float | None = None):
    """When the log states no velocity accuracy, the GNSS velocity sigma per NED axis from the
    fixes themselves: the robust spread (1.4826 MAD) of the reported velocity, averaged over
    ``window``, against the position difference over the same window (never below the
    reader's default). A receiver whose vertical velocity disagrees with its own heights
    gets a wide vertical sigma instead of vetoing whole 3-D updates.

    ``min_speed`` [m/s]: the spread over the windows whose mean reported horizontal speed
    exceeds it only (the floor in motion: at rest the spread is half what it is in flight,
    PX4 0.13 / 0.09 / 0.36 m/s against 0.26 / 0.33 / 0.50; docs/live.md), and None with
    fewer than 20 such windows. Returns ``(gnss, the (3,) spread [m/s] or None)``."""
    if g.vel_n is None or len(g) < 20 or "default" not in str(meta.get("gnss_std_source", "")):
        return g, None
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
    if min_speed is not None:
        r = r[np.hypot(vm[:, 0], vm[:, 1]) > min_speed]
        if len(r) < 20:
            return g, None
    mad = 1.4826 * np.median(np.abs(r - np.median(r, 0)), 0)
    std = np.maximum(np.asarray(g.vel_std if g.vel_std is not None else np.full((len(g), 3), 0.3), float),
                     mad[None, :])
    return dataclasses.replace(g, vel_std=std), mad.copy()


def baro_heights(aux: dict | None, g: GnssData | None, meta: dict, t_start: float, t_end: float,
                 std: float = 1.0, rate: float = 5.0):
    """Barometric heights as the height measurement (autopilot practice: GNSS heights of
    these receivers wander by tens of metres): ``(t, h, std)`` in ``(t_start, t_end]``, the
    baro offset to the mean GNSS height over the first 10 s of fixes after ``t_start``,
    the log's stated baro delay (``timing.hgt_delay_ms``) removed, at most ``rate``
    heights per second.

    ``aux`` : the log's ``meta["aux"]["baro_height"]`` (``t``, ``value``). Returns
    ``(heights or None, dict(offset=, delay=, n=) or None)``."""
    if aux is None or g is None or len(g) < 2:
        return None, None
    tb = np.asarray(aux["t"], float)
    hb = np.asarray(aux["value"], float)
    ok = np.isfinite(tb) & np.isfinite(hb)
    tb, hb = tb[ok], hb[ok]
    if len(tb) < 2:
        return None, None
    delay = float((meta.get("timing") or {}).get("hgt_delay_ms", 0.0) or 0.0) / 1000.0
    tb = tb - delay
    keep = np.r_[True, np.diff(np.floor(tb * rate)) > 0]
    tb, hb = tb[keep], hb[keep]
    t0 = max(t_start, float(g.t[0]))
    sel = (g.t >= t0) & (g.t <= t0 + 10.0)
    if not sel.any():
        return None, None
    off = float(np.mean(g.h[sel]) - np.mean(np.interp(g.t[sel], tb, hb)))
    w = (tb > t_start) & (tb <= t_end)
    return (tb[w], hb[w] + off, np.full(int(w.sum()), float(std))), dict(offset=off, delay=delay, n=int(w.sum()))


def latency_from_velocity(g: GnssData, traj, lags=np.arange(-0.1, 0.61, 0.02), min_speed: float = 3.0):
    """GNSS latency behind the IMU clock [s]: the lag at which the receiver's velocity best
    matches ``traj``'s (a trajectory smoothed from GNSS positions only, so its velocity
    follows the IMU's timing), by the median squared velocity residual over the epochs
    above ``min_speed``. None with too little motion or no clear minimum inside ``lags``."""
    sp = np.hypot(g.vel_n[:, 0], g.vel_n[:, 1])
    k = (sp > min_speed) & (g.t > traj.t[0] + 2.0) & (g.t < traj.t[-1] - 2.0)
    if k.sum() < 50:
        return None
    cost = []
    for lag in lags:
        v = np.stack([np.interp(g.t[k] - lag, traj.t, traj.vel_n[:, i]) for i in range(3)], -1)
        r = g.vel_n[k] - v
        cost.append(float(np.median(np.sum(r * r, 1))))
    j = int(np.argmin(cost))
    if j == 0 or j == len(lags) - 1:
        return None
    return float(lags[j])


@dataclasses.dataclass
class LatencyFit:
    """The result of :func:`latency_regression`: ``latency`` [s] and its sigma ``std`` [s],
    ``n`` epochs used, ``resid_std`` (3,) the robust spread of the velocity residual at the
    fitted latency [m/s] (NED; GNSS velocity noise plus the reference's error), ``excitation``
    the RMS of the centred reference acceleration [m/s^2] (what makes the latency observable)."""
    latency: float
    std: float
    n: int
    resid_std: np.ndarray
    excitation: float


def _acceleration(traj, h: float = 0.1):
    """``(t, a)``: the reference's acceleration [m/s^2], central differences of its velocity over
    ``+-h`` s (a full-rate trajectory's velocity carries the IMU's vibration)."""
    t = np.asarray(traj.t, float)
    v = np.asarray(traj.vel_n, float)
    vp = np.stack([np.interp(t + h, t, v[:, i]) for i in range(3)], -1)
    vm = np.stack([np.interp(t - h, t, v[:, i]) for i in range(3)], -1)
    return t, (vp - vm) / (2 * h)


def _centre(t, x, window, degree):
    """``x`` (K, 3) minus its least-squares polynomial of ``degree`` in ``t``, over each
    ``window`` s of epochs (all of them when None)."""
    if window is None and degree == 0:
        return x - x.mean(0)
    if window is None:
        groups = np.zeros(len(t), int)
    else:
        groups = np.floor((t - t[0]) / window).astype(int)
    out = np.empty_like(x)
    for gid in np.unique(groups):
        m = groups == gid
        tt = t[m] - t[m].mean()
        A = np.vander(tt, min(degree, max(int(m.sum()) - 1, 0)) + 1)
        coef = np.linalg.lstsq(A, x[m], rcond=None)[0]
        out[m] = x[m] - A @ coef
    return out


def latency_regression(g: GnssData, traj, latency0: float = 0.0, min_speed: float = 3.0, corr_time: float = 1.0,
                       min_fixes: int = 20, iterations: int = 4, clip: float = 5.0,
                       margin: float = 2.0, window: float | None = None, degree: int = 0) -> LatencyFit | None:
    """GNSS (velocity) latency behind the IMU clock [s] with its sigma, by regressing the
    receiver's velocity on ``traj``'s (a trajectory on the IMU's timing, e.g. smoothed from GNSS
    positions only): ``v_gnss(t_k) = v(t_k - tau) + c + e_k``, linearized about the current
    ``tau``, ``r_k(tau + d) = r_k(tau) + d a(t_k - tau)``, so the Gauss-Newton step is
    ``d = -sum a~ . r~ / sum |a~|^2`` (``~``: the mean over the epochs removed, which takes a
    constant velocity offset ``c`` out), and ``sigma^2 = s^2 m / sum |a~|^2`` with ``s^2`` the
    residual variance and ``m = max(1, rate corr_time)`` (GNSS errors correlated over
    ``corr_time``: one independent epoch per ``corr_time``). Epochs above ``min_speed`` and
    ``margin`` s inside ``traj`` (a smoother's last seconds are its filter's, whose velocity
    lags); residuals beyond ``clip`` robust sigmas dropped. A latency needs
    *changes* of acceleration (a constant one is the offset ``c``): the sigma says how much
    the data show. With ``window`` [s] the offset is a polynomial of ``degree`` in time over
    each window of epochs instead (a reference smoothed from fixes that carry the latency
    themselves errs slowly in turns: removed so; the parameters counted in ``s^2``). None with
    fewer than ``min_fixes`` epochs or no acceleration change."""
    if g is None or g.vel_n is None or traj is None or len(traj.t) < 3:
        return None
    ta, acc = _acceleration(traj)
    return _regress(g, g.vel_n, np.asarray(traj.t, float), np.asarray(traj.vel_n, float), acc, latency0, min_speed,
                    corr_time, min_fixes, iterations, clip, margin, window, degree)


def position_latency_regression(g: GnssData, traj, latency0: float = 0.0, min_speed: float = 3.0,
                                corr_time: float = 1.0, min_fixes: int = 20, iterations: int = 4, clip: float = 5.0,
                                margin: float = 2.0, window: float = 5.0, degree: int = 1) -> LatencyFit | None:
    """GNSS *position* latency behind the IMU clock [s] with its sigma: :func:`latency_regression`
    with positions, ``p_gnss(t_k) = p(t_k - tau) + c(t) + e_k``, regressed on the velocity of
    ``traj`` (a trajectory on the IMU's timing smoothed from the GNSS velocities only, whose
    positions drift: the offset ``c`` a polynomial over each ``window``; the antenna lever arm,
    slowly turning with the attitude, goes into it too). Positions in the local level frame of
    the first fix. Needs the fixes' velocity for the speed gate (``min_speed``)."""
    if g is None or g.vel_n is None or traj is None or len(traj.t) < 3:
        return None
    lat0, lon0 = float(g.lat[0]), float(g.lon[0])
    R = earth.rot_ne(lat0, lon0)
    p0 = earth.geodetic_to_ecef(g.lat[:1], g.lon[:1], g.h[:1])[0]
    pg = (earth.geodetic_to_ecef(g.lat, g.lon, g.h) - p0) @ R.T
    pr = (earth.geodetic_to_ecef(traj.lat, traj.lon, traj.h) - p0) @ R.T
    return _regress(g, pg, np.asarray(traj.t, float), pr, np.asarray(traj.vel_n, float), latency0, min_speed,
                    corr_time, min_fixes, iterations, clip, margin, window, degree)


def _regress(g, meas, t_ref, x_ref, dx_ref, tau, min_speed, corr_time, min_fixes, iterations, clip, margin, window,
             degree):
    """The latency regression of :func:`latency_regression` for any quantity ``x``: ``meas``
    (M, 3) at the fix epochs against ``x_ref`` (reference) with its rate ``dx_ref``."""
    sp = np.hypot(g.vel_n[:, 0], g.vel_n[:, 1])
    k = ((sp > min_speed) & (g.t > t_ref[0] + margin) & (g.t < t_ref[-1] - margin)
         & np.all(np.isfinite(meas), axis=1))
    if k.sum() < min_fixes:
        return None
    tk, xg = g.t[k], meas[k]
    keep = np.ones(len(tk), bool)
    tau = float(tau)

    def at(x, tt):
        return np.stack([np.interp(tt, t_ref, x[:, i]) for i in range(3)], -1)

    for _ in range(iterations):
        r = xg - at(x_ref, tk - tau)
        a = at(dx_ref, tk - tau)
        rc = _centre(tk[keep], r[keep], window, degree)
        ac = _centre(tk[keep], a[keep], window, degree)
        saa = float(np.sum(ac * ac))
        if not saa > 0:
            return None
        tau -= float(np.sum(ac * rc)) / saa
        # robust residual spread at the new latency; outliers (a glitch, a slip) out
        r = xg - at(x_ref, tk - tau)
        med = np.median(r[keep], 0)
        mad = np.maximum(1.4826 * np.median(np.abs(r[keep] - med), 0), 1e-6)
        keep = np.all(np.abs(r - med) <= clip * mad, axis=1)
        if keep.sum() < min_fixes:
            return None
    ac = _centre(tk[keep], at(dx_ref, tk - tau)[keep], window, degree)
    rc = _centre(tk[keep], r[keep], window, degree)
    n = int(keep.sum())
    n_par = 3 * (degree + 1) * (1 if window is None else len(np.unique(np.floor((tk[keep] - tk[keep][0]) / window))))
    s2 = float(np.sum(rc * rc)) / max(1, 3 * n - n_par - 1)
    rate = (n - 1) / max(float(tk[keep][-1] - tk[keep][0]), 1e-9)
    m = max(1.0, rate * corr_time)
    saa = float(np.sum(ac * ac))
    return LatencyFit(float(tau), float(np.sqrt(s2 * m / saa)), n, mad.copy(), float(np.sqrt(saa / n)))


def shift(g: GnssData, latency: float) -> GnssData:
    """The fixes moved ``latency`` [s] earlier (to the IMU clock)."""
    return dataclasses.replace(g, t=g.t - latency)


def outage_mask(t_gnss, t0: float, length: float, period: float, eps: float = 1e-3) -> np.ndarray:
    """Epochs removed by the OB_GINS outage convention: ``t0 + kP <= t < t0 + kP + L``.

    OB_GINS (``isuseoutage``, ``outagetime``, ``outagelen``, ``outageperiod``) skips, at
    1 Hz, the epochs ``T0 + kP ... T0 + kP + L - 1``, k = 0, 1, ...
    """
    rel = np.asarray(t_gnss, float) - t0
    if period <= 0 or length <= 0:
        return np.zeros(rel.shape, bool)
    k = np.floor((rel + eps) / period)
    return (rel >= -eps) & (rel - k * period < length - eps)


def outage_windows(t0: float, length: float, period: float, t_end: float, interval: float = 1.0):
    """The GNSS gaps of the OB_GINS convention, as (start, end) pairs.

    With epochs ``T0 + kP ... T0 + kP + L - 1`` removed (1 Hz, ``interval`` in general)
    the gap of outage k runs from the last epoch kept, ``T0 + kP - interval``, to the
    first epoch back, ``T0 + kP + L``; one window for each ``T0 + kP <= t_end``.
    """
    if period <= 0:
        raise ValueError("outage period must be positive")
    k = np.arange(0, int(np.floor((t_end - t0) / period + 1e-9)) + 1) if t_end >= t0 else np.arange(0)
    starts = t0 + k * period
    return [(float(s - interval), float(s + length)) for s in starts]
