"""Simulated GNSS antenna fixes and standstill intervals from exact kinematics.

The antenna sits at the body-frame lever arm ``l_b`` from the IMU:
``p_ant = p_e + R_eb l_b`` and ``v_ant = v_e + R_eb (w_eb_b x l_b)``; its NED velocity
is resolved in the NED frame at the antenna. Noise is white, given as NED standard
deviations; outages drop epochs, glitches add a position/velocity jump for a while.
"""
from __future__ import annotations

import numpy as np

from fusion import earth
from fusion.simulate.kinematics import Kinematics
from fusion.types import GnssData


def gnss_epochs(t_start: float, t_end: float, rate: float = 1.0, t_offset: float = 0.0):
    """Run times of GNSS epochs on whole multiples of ``1/rate`` of absolute time in [t_start, t_end]."""
    k0 = np.ceil((t_offset + t_start) * rate - 1e-9)
    k1 = np.floor((t_offset + t_end) * rate + 1e-9)
    return np.arange(k0, k1 + 1) / rate - t_offset


def antenna(kin: Kinematics, t, antlever):
    """Exact antenna ``lat, lon, h`` and NED velocity at run times ``t``."""
    st = kin.state(t)
    l_b = np.asarray(antlever, float)
    p_ant = st.p_e + np.einsum("nij,j->ni", st.R_eb, l_b)
    v_ant = st.v_e + np.einsum("nij,nj->ni", st.R_eb, np.cross(st.w_eb_b, l_b))
    lat, lon, h = (np.atleast_1d(x) for x in earth.ecef_to_geodetic(p_ant))
    v_n = np.einsum("nij,nj->ni", earth.rot_ne(lat, lon), v_ant)
    return lat, lon, h, v_n, p_ant, v_ant


def gnss_fixes(kin: Kinematics, t, antlever, pos_std=(0.02, 0.02, 0.04), vel_std=(0.02, 0.02, 0.04),
               rng=None, outages=(), glitches=(), t_offset: float = 0.0) -> GnssData:
    """GNSS fixes of the antenna at run times ``t`` as :class:`~fusion.types.GnssData`.

    Parameters
    ----------
    kin : the kinematics; t : (M,) run times [s]; antlever : (3,) lever arm, body [m].
    pos_std, vel_std : NED standard deviations [m], [m/s], reported in the data; white
        noise of that size is added when ``rng`` is given (``None``: error-free fixes).
    outages : ``(start, end)`` run-time windows [s] without fixes (``start <= t < end``).
    glitches : dicts ``{"t": start, "duration": s, "dpos": NED m, "dvel": NED m/s}``
        added to the fixes in ``[t, t + duration)`` (the reported std is unchanged).
    t_offset : added to ``t`` for the output times (seconds of week).

    Returns
    -------
    GnssData; its times are ``t_offset + t`` of the epochs kept.
    """
    t = np.asarray(t, float)
    lat, lon, h, v_n, _, _ = antenna(kin, t, antlever)
    M = len(t)
    ps = np.broadcast_to(np.asarray(pos_std, float), (M, 3)).copy()
    vs = np.broadcast_to(np.asarray(vel_std, float), (M, 3)).copy()
    dpos = np.zeros((M, 3))
    dvel = np.zeros((M, 3))
    if rng is not None:
        dpos += rng.standard_normal((M, 3)) * ps
        dvel += rng.standard_normal((M, 3)) * vs
    for g in glitches:
        sel = (t >= g["t"]) & (t < g["t"] + g.get("duration", 1.0))
        dpos[sel] += np.asarray(g.get("dpos", (0.0, 0.0, 0.0)), float)
        dvel[sel] += np.asarray(g.get("dvel", (0.0, 0.0, 0.0)), float)
    R_m, R_n = earth.radii(lat)
    lat = lat + dpos[:, 0] / (R_m + h)
    lon = lon + dpos[:, 1] / ((R_n + h) * np.cos(lat))
    h = h - dpos[:, 2]
    v_n = v_n + dvel
    keep = np.ones(M, bool)
    for a, b in outages:
        keep &= ~((t >= a) & (t < b))
    g = GnssData(t + t_offset, lat, lon, h, ps, v_n, vs)
    return g.select(keep)


def standstill(kin: Kinematics, t_offset: float = 0.0) -> np.ndarray:
    """(K, 2) zero-velocity intervals ``[start, end]`` of ``kin`` (absolute times)."""
    st = np.asarray(getattr(kin, "static", np.zeros((0, 2))), float).reshape(-1, 2)
    return st + t_offset
