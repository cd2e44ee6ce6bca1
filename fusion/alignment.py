"""Initial alignment: coarse leveling, analytic gyrocompassing, in-motion heading from
GNSS velocity, and velocity-matching transfer alignment (memo "Three-dimensional motion",
fig. 4; "Rotating spherical Earth"; appendix A).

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
* **Transfer alignment** (memo appendix A, velocity matching): the filter run with the
  velocity of a reference navigator as its only measurement.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from fusion import earth
from fusion.types import GnssData, ImuData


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


def transfer_alignment(imu: ImuData, init, noise, ref_t, ref_v_n, vel_std=0.05, options=None,
                       t_end: float = np.inf, lever=(0.0, 0.0, 0.0)):
    """Velocity-matching transfer alignment (memo appendix A): the EKF with the velocity of a
    reference navigator (``ref_t`` (K,), ``ref_v_n`` (K, 3) NED [m/s], noise ``vel_std``)
    as its only measurement, from the coarse state ``init``
    (:class:`fusion.ekf.InitialState`, with its uncertainty). Heading becomes observable
    with accelerations (memo eq. 3); tilts at once through gravity. Returns the
    :class:`fusion.ekf.EkfResult`.
    """
    from fusion.ekf import EkfOptions, Measurements, run_ekf
    ref_v_n = np.asarray(ref_v_n, float)
    std = np.broadcast_to(np.asarray(vel_std, float), ref_v_n.shape)
    meas = Measurements.build(velocities=(np.asarray(ref_t, float), ref_v_n, std))
    o = options or EkfOptions(zupt=False, zaru=False)
    return run_ekf(imu, init, noise, meas, lever=lever, options=o, t_end=t_end)


# --- in-motion alignment: velocity-increment matching ---------------------------------------
#: seconds of motion at the start that :func:`velocity_matching_attitude` uses in the log set-up
MOVING_ALIGN_WINDOW = 3.0


def _gnss_velocity_at(gnss: GnssData, t, half: float = 0.5):
    """NED velocity [m/s] at times ``t``: the receiver's, interpolated, or without one the
    slope of a quadratic fit to the positions within ``half`` [s] (differencing 10 Hz
    positions would multiply their noise by ~14)."""
    t = np.atleast_1d(np.asarray(t, float))
    if gnss.vel_n is not None:
        return np.stack([np.interp(t, gnss.t, gnss.vel_n[:, i]) for i in range(3)], -1)
    p = earth.geodetic_to_ecef(gnss.lat, gnss.lon, gnss.h)
    R_ne = earth.rot_ne(gnss.lat[0], gnss.lon[0])
    out = np.full((len(t), 3), np.nan)
    for n, tk in enumerate(t):
        m = np.abs(gnss.t - tk) <= half
        if m.sum() < 3:
            continue
        A = np.column_stack([np.ones(m.sum()), gnss.t[m] - tk, (gnss.t[m] - tk) ** 2])
        out[n] = R_ne @ np.linalg.lstsq(A, p[m], rcond=None)[0][1]
    return out


def velocity_matching_attitude(imu: ImuData, gnss: GnssData, t0: float, t1: float, gyro_bias=(0.0, 0.0, 0.0),
                               window: float = 1.0, step: float = 0.25):
    """Attitude ``R_nb`` at ``t0`` of a vehicle in motion, from ``[t0, t1]`` alone (causal).

    Over windows ``[a, a + window]`` the GNSS velocity increments equal the specific force
    integrated in the nav frame plus gravity (memo eq. 4, Earth and transport rates dropped:
    MEMS level): ``dv_n - g_n window = R_nb(t0) u``, ``u = sum M(t) dv_b`` with ``M`` the
    gyro-only attitude relative to the body at ``t0``. ``R_nb(t0)`` is the rotation that best
    maps the ``u`` onto the ``w = dv_n - g_n window`` -- Wahba's problem, solved by the SVD of
    ``sum u w'`` (Markley 1988). Gravity fixes roll and pitch whatever the vehicle's
    acceleration (leveling a moving vehicle takes its acceleration for a tilt: 10 deg of
    pitch on the comma2k19 highway start); the horizontal increments give the yaw, as well
    as the manoeuvres allow (``excitation``).

    Returns ``(roll, pitch, yaw, excitation)`` [rad, rad, rad, m/s]: excitation the summed
    horizontal |dv| of the windows; None when fewer than two windows fit.
    """
    from fusion.attitude import dcm_to_euler, rotvec_to_dcm
    sub = imu.slice(t0, t1)
    if len(sub.t) < 2 or gnss is None or len(gnss) < 3:
        return None
    steps = rotvec_to_dcm(sub.dtheta - np.outer(sub.dt, np.asarray(gyro_bias, float)))
    M = np.empty_like(steps)
    cur = np.eye(3)
    for j in range(len(steps)):          # gyro-only attitude (a product: sequential)
        cur = cur @ steps[j]
        M[j] = cur
    cum = np.vstack([np.zeros(3), np.cumsum(np.einsum("nij,nj->ni", M, sub.dvel), 0)])
    tc = np.r_[t0, sub.t]
    lo, hi = max(t0, float(gnss.t[0])), min(t1, float(gnss.t[-1]))
    a = np.arange(lo, hi - window + 1e-9, step)
    if len(a) < 2:
        return None
    b = a + window
    u = np.stack([np.interp(b, tc, cum[:, i]) - np.interp(a, tc, cum[:, i]) for i in range(3)], -1)
    j = int(np.searchsorted(gnss.t, t0))
    g_n = np.array([0.0, 0.0, float(earth.normal_gravity(gnss.lat[min(j, len(gnss) - 1)],
                                                          gnss.h[min(j, len(gnss) - 1)]))])
    dv = _gnss_velocity_at(gnss, b) - _gnss_velocity_at(gnss, a)
    ok = np.all(np.isfinite(dv), axis=1)
    if ok.sum() < 2:
        return None
    w = dv[ok] - g_n * window
    Us, _, Vt = np.linalg.svd(u[ok].T @ w)
    d = np.sign(np.linalg.det(Vt.T @ Us.T))
    R_nb = Vt.T @ np.diag([1.0, 1.0, d]) @ Us.T
    roll, pitch, yaw = dcm_to_euler(R_nb)
    return float(roll), float(pitch), float(yaw), float(np.sum(np.hypot(dv[ok, 0], dv[ok, 1])))
