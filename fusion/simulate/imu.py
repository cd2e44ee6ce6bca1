"""Exact IMU from exact kinematics: gyro and accelerometer truth, and their increments.

Truth signals (memo eq. 4, ``f = a - g`` in the inertial sense):

* gyro ``w_ib_b = w_eb_b + R_be w_ie_e``,
* accelerometer ``f_b = R_be (a_e + 2 w_ie_e x v_e - g_e)`` with ``g_e`` the normal
  gravity (gravitation + centrifugal) of the chosen model.

Increments follow the i2Nav / real-IMU convention: ``dtheta_k = integral w_ib_b dt`` and
``dvel_k = integral f_b dt`` over each interval, ``f_b`` in the body frame as it rotates.
They are computed by Gauss-Legendre quadrature on every interval (split at the
kinematics' breakpoints), vectorized over time, exact to rounding for smooth motion.
"""
from __future__ import annotations

import numpy as np

from fusion import earth
from fusion.attitude import dcm_to_euler
from fusion.simulate.kinematics import KinState, Kinematics
from fusion.types import ImuData, Trajectory


def gravity_e(st: KinState, model: str = "wgs84"):
    """Normal gravity ``g_e`` (N, 3) at the states' positions (from lat/h when known)."""
    if st.lat is not None and model in ("wgs84", "grs80"):
        g = earth.normal_gravity(st.lat, st.h, model)
        return g[:, None] * earth.rot_ne(st.lat, st.lon)[:, 2, :]
    return earth.gravity_ecef(st.p_e, model)


def imu_truth(st: KinState, gravity_model: str = "wgs84"):
    """Gyro ``w_ib_b`` [rad/s] and specific force ``f_b`` [m/s^2], (N, 3) each."""
    w_ie = earth.W_IE_E
    w_ib_b = st.w_eb_b + np.einsum("nji,j->ni", st.R_eb, w_ie)
    f_e = st.a_e + 2.0 * np.cross(w_ie, st.v_e) - gravity_e(st, gravity_model)
    f_b = np.einsum("nji,nj->ni", st.R_eb, f_e)
    return w_ib_b, f_b


def _quad(kin, a, L, x, w, gravity_model):
    """Integrals of (w_ib_b, f_b) over intervals [a_k, a_k + L_k] with nodes x, weights w on [0, 1].

    The lengths are passed, not the ends: ``b - a`` of times ~1e3 s would carry ~1e-13 s of
    rounding, 2e-11 of a 5 ms interval.
    """
    L = np.broadcast_to(np.asarray(L, float), a.shape)[:, None]
    tn = (a[:, None] + L * x).ravel()
    wi, fi = imu_truth(kin.state(tn), gravity_model)
    m = len(a)
    return L * np.einsum("knc,n->kc", wi.reshape(m, len(x), 3), w), L * np.einsum("knc,n->kc", fi.reshape(m, len(x), 3), w)


def gauss_legendre01(nodes: int):
    """Gauss-Legendre nodes and weights on [0, 1] (weights sum to 1)."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    return 0.5 * (x + 1.0), 0.5 * w


def exact_increments(kin: Kinematics, rate: float, n: int | None = None, t_start: float = 0.0,
                     nodes: int = 5, gravity_model: str = "wgs84", chunk: int = 20000):
    """Exact increments of ``n`` consecutive IMU intervals of ``1/rate`` s from ``t_start``.

    Returns
    -------
    t : (n,) interval end times [s, run time]; dtheta, dvel : (n, 3) ``integral w_ib_b``
    [rad] and ``integral f_b`` [m/s] by ``nodes``-point Gauss-Legendre quadrature. An
    interval holding a breakpoint is integrated as sub-intervals split there.
    """
    dt = 1.0 / rate
    if n is None:
        n = int(np.floor((kin.duration - t_start) * rate + 1e-9))
    k = np.arange(n)
    a_all = t_start + k * dt
    b_all = t_start + (k + 1) * dt
    x, w = gauss_legendre01(nodes)
    dth = np.empty((n, 3))
    dv = np.empty((n, 3))
    for i in range(0, n, chunk):
        sl = slice(i, min(i + chunk, n))
        dth[sl], dv[sl] = _quad(kin, a_all[sl], dt, x, w, gravity_model)
    # intervals containing a breakpoint: integrate the smooth pieces separately
    bp = np.asarray(kin.breakpoints(), float)
    kb = np.floor((bp - t_start) / dt).astype(int)
    ok = (kb >= 0) & (kb < n)
    bp, kb = bp[ok], kb[ok]
    inside = (bp > a_all[kb] + 1e-9 * dt) & (bp < b_all[kb] - 1e-9 * dt)
    bp, kb = bp[inside], kb[inside]
    if len(kb):
        sub_a, sub_L, sub_k = [], [], []
        for kk in np.unique(kb):            # a loop over the few split intervals, not samples
            o = np.concatenate([[0.0], np.sort(bp[kb == kk]) - a_all[kk], [dt]])   # offsets; sum(L) = dt
            sub_a.append(a_all[kk] + o[:-1]); sub_L.append(np.diff(o)); sub_k.append(np.full(len(o) - 1, kk))
        sa, sL, sk = np.concatenate(sub_a), np.concatenate(sub_L), np.concatenate(sub_k)
        ith, iv = _quad(kin, sa, sL, x, w, gravity_model)
        uk = np.unique(sk)
        dth[uk] = 0.0
        dv[uk] = 0.0
        np.add.at(dth, sk, ith)
        np.add.at(dv, sk, iv)
    return b_all, dth, dv


def exact_imu(kin: Kinematics, rate: float = 200.0, n: int | None = None, t_start: float = 0.0,
              t_offset: float = 0.0, nodes: int = 5, gravity_model: str = "wgs84") -> ImuData:
    """Error-free :class:`~fusion.types.ImuData` of ``kin`` (times ``t_offset + run time``)."""
    t, dth, dv = exact_increments(kin, rate, n, t_start, nodes, gravity_model)
    return ImuData(t + t_offset, dth, dv, t0=t_offset + t_start)


def truth_trajectory(kin: Kinematics, t, t_offset: float = 0.0, week: int = 0) -> Trajectory:
    """Exact :class:`~fusion.types.Trajectory` of ``kin`` at run times ``t``.

    ``meta`` holds the ECEF ``p_e``, ``v_e`` (N, 3) and ``R_eb`` (N, 3, 3) arrays.
    """
    t = np.atleast_1d(np.asarray(t, float))
    st = kin.state(t)
    if st.lat is None:
        lat, lon, h = (np.atleast_1d(x) for x in earth.ecef_to_geodetic(st.p_e))
        R_ne = earth.rot_ne(lat, lon)
        v_n = np.einsum("nij,nj->ni", R_ne, st.v_e)
        euler = np.stack(dcm_to_euler(R_ne @ st.R_eb), -1)
    else:
        lat, lon, h, v_n, euler = st.lat, st.lon, st.h, st.v_n, st.euler
    return Trajectory(np.asarray(t, float) + t_offset, lat, lon, h, v_n, euler, week=week,
                      meta={"p_e": st.p_e, "v_e": st.v_e, "R_eb": st.R_eb, "source": f"fusion.simulate:{kin.name}"})
