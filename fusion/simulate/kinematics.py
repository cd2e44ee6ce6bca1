"""Exact kinematics on the rotating WGS84 Earth: ECEF position, velocity, acceleration,
attitude ``R_eb`` and body rate ``w_eb_b`` as functions of time.

Two sources:

* :class:`NedKinematics` from a local-level :class:`~fusion.simulate.segments.Profile`:
  latitude, longitude and height integrate the memo's (E4) rates
  ``lat' = v_N / (R_m + h)``, ``lon' = v_E / ((R_n + h) cos lat)``, ``h' = -v_D`` (DOP853,
  split at the profile's breakpoints, dense output); velocity and attitude are analytic;
  the ECEF acceleration is ``a_e = R_en (dv_n/dt + w_en_n x v_n)`` with the transport
  rate of (E6), the body rate ``w_nb_b`` comes from the Euler rates (memo C16).
* :class:`EcefKinematics` from callables given directly in ECEF, for paths on which
  latitude and longitude break down, e.g. :func:`polar_crossing` over the North Pole.

Times are seconds from the start of the run.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np
from scipy.integrate import OdeSolution, solve_ivp

from fusion import earth
from fusion.attitude import euler_to_dcm, rot_x, wrap_angle
from fusion.simulate.segments import Profile, _vel


@dataclass
class KinState:
    """Kinematic state at times ``t`` (N,): ECEF ``p_e, v_e, a_e`` (N, 3), ``R_eb`` (N, 3, 3),
    ``w_eb_b`` (N, 3); geodetic ``lat, lon, h``, ``v_n`` and ``euler`` when the source knows them."""
    t: np.ndarray
    p_e: np.ndarray
    v_e: np.ndarray
    a_e: np.ndarray
    R_eb: np.ndarray
    w_eb_b: np.ndarray
    lat: Optional[np.ndarray] = None
    lon: Optional[np.ndarray] = None
    h: Optional[np.ndarray] = None
    v_n: Optional[np.ndarray] = None
    euler: Optional[np.ndarray] = None


class Kinematics:
    """Base class: a trajectory over ``[0, duration]`` with :meth:`state` and breakpoints
    (times where some derivative is discontinuous; quadratures split there)."""
    duration: float = 0.0
    name: str = "custom"
    static: np.ndarray = np.zeros((0, 2))

    def state(self, t) -> KinState:  # pragma: no cover - interface
        raise NotImplementedError

    def breakpoints(self) -> np.ndarray:
        return np.zeros(0)


class EcefKinematics(Kinematics):
    """Kinematics given directly in ECEF by vectorized callables of time ``t`` (N,).

    Parameters
    ----------
    p_e, v_e, a_e : t -> (N, 3) position [m], velocity [m/s], acceleration [m/s^2] in ECEF
        (``v_e = dp_e/dt``, ``a_e = dv_e/dt``, derivatives relative to the Earth).
    R_eb : t -> (N, 3, 3) body-to-ECEF rotation; w_eb_b : t -> (N, 3) body rate relative to
        the Earth in body axes, ``dR_eb/dt = R_eb [w_eb_b x]``.
    duration : length of the run [s]; breakpoints : optional times of non-smoothness.
    """

    def __init__(self, p_e: Callable, v_e: Callable, a_e: Callable, R_eb: Callable, w_eb_b: Callable,
                 duration: float, breakpoints=(), name: str = "ecef", static=None):
        self._f = (p_e, v_e, a_e, R_eb, w_eb_b)
        self.duration = float(duration)
        self._bp = np.asarray(breakpoints, float)
        self.name = name
        self.static = np.zeros((0, 2)) if static is None else np.asarray(static, float).reshape(-1, 2)

    def state(self, t) -> KinState:
        t = np.atleast_1d(np.asarray(t, float))
        p, v, a, R, w = (f(t) for f in self._f)
        return KinState(t, p, v, a, R, w)

    def breakpoints(self):
        return self._bp


class NedKinematics(Kinematics):
    """Exact kinematics of a local-level :class:`Profile` on the WGS84 ellipsoid.

    The position ODE (memo E4) is integrated with DOP853 (``rtol``, ``atol`` on
    lat, lon [rad] and h [m]) separately between consecutive breakpoints, so every piece
    has an analytic right-hand side, in at least 8 steps per piece and steps of at most
    ``max_step`` s; the dense outputs are joined into one solution.
    """

    def __init__(self, profile: Profile, rtol=1e-13, atol=(1e-15, 1e-15, 1e-9), max_step=20.0):
        self.profile = profile
        self.duration = float(profile.duration)
        self.name = profile.name
        self.static = np.asarray(profile.static, float).reshape(-1, 2)
        pr = profile

        a_ell, e2 = earth.A, earth.E2

        def rhs(t, y):                      # memo E4, E5
            lat, _, h = y
            vn, ve, vd = pr.vel_n_scalar(t)
            sl = math.sin(lat)
            wq = 1.0 - e2 * sl * sl
            R_n = a_ell / math.sqrt(wq)
            R_m = R_n * (1.0 - e2) / wq
            return np.array([vn / (R_m + h), ve / ((R_n + h) * math.cos(lat)), -vd])

        edges = np.concatenate([[0.0], pr.breakpoints(), [self.duration]])
        y = np.array([pr.lat0, pr.lon0, pr.h0])
        ts, interp = [np.array([0.0])], []
        nfev = 0
        for a, b in zip(edges[:-1], edges[1:]):
            # steps of at most 1/8 of a transition keep the dense output (7th order) at the
            # accuracy of the steps themselves
            sol = solve_ivp(rhs, (a, b), y, method="DOP853", rtol=rtol, atol=np.asarray(atol),
                            dense_output=True, max_step=min(max_step, (b - a) / 8.0))
            if not sol.success:
                raise RuntimeError(f"position ODE failed on [{a}, {b}]: {sol.message}")
            ts.append(sol.sol.ts[1:])
            interp.extend(sol.sol.interpolants)
            y = sol.y[:, -1]
            nfev += sol.nfev
        self._sol = OdeSolution(np.concatenate(ts), interp)
        self.nfev = nfev
        self.n_steps = len(interp)

    def breakpoints(self):
        return self.profile.breakpoints()

    def position(self, t):
        """Geodetic latitude, longitude [rad] and height [m] at times ``t``."""
        t = np.atleast_1d(np.asarray(t, float))
        y = self._sol(np.clip(t, 0.0, self.duration))
        return y[0], y[1], y[2]

    def state(self, t) -> KinState:
        t = np.atleast_1d(np.asarray(t, float))
        lat, lon, h = self.position(t)
        an = self.profile.angles(t)
        v_n = _vel(an)
        # dv_n/dt from the speed, heading and flight-path rates
        cg, sg, cy, sy = np.cos(an.gamma), np.sin(an.gamma), np.cos(an.yaw), np.sin(an.yaw)
        s, g_d, y_d = an.s, an.gamma_d, an.yaw_d
        dv_n = an.s_d[:, None] * np.stack([cg * cy, cg * sy, -sg], -1) + s[:, None] * np.stack(
            [-sg * g_d * cy - cg * sy * y_d, -sg * g_d * sy + cg * cy * y_d, -cg * g_d], -1)
        w_en_n = earth.transport_rate_n(lat, h, v_n)                        # memo E6
        R_ne = earth.rot_ne(lat, lon)                                       # memo E1
        R_en = np.swapaxes(R_ne, -1, -2)
        p_e = _geodetic_to_ecef(lat, lon, h)
        v_e = np.einsum("nij,nj->ni", R_en, v_n)
        a_e = np.einsum("nij,nj->ni", R_en, dv_n + np.cross(w_en_n, v_n))
        R_nb = euler_to_dcm(an.roll, an.pitch, an.yaw)                      # memo C6
        R_eb = R_en @ R_nb
        # memo C16: body rate relative to NED from the Euler rates
        cr, sr, cp, sp = np.cos(an.roll), np.sin(an.roll), np.cos(an.pitch), np.sin(an.pitch)
        r_d, p_d = an.roll_d, an.pitch_d
        w_nb_b = np.stack([r_d - y_d * sp, p_d * cr + y_d * sr * cp, y_d * cr * cp - p_d * sr], -1)
        w_eb_b = w_nb_b + np.einsum("nji,nj->ni", R_nb, w_en_n)
        euler = np.stack([an.roll, an.pitch, wrap_angle(an.yaw)], -1)
        return KinState(t, p_e, v_e, a_e, R_eb, w_eb_b, lat, wrap_angle(lon), h, v_n, euler)


def _geodetic_to_ecef(lat, lon, h):
    R_m, R_n = earth.radii(lat)
    cl = np.cos(lat)
    return np.stack([(R_n + h) * cl * np.cos(lon), (R_n + h) * cl * np.sin(lon),
                     (R_n * (1.0 - earth.E2) + h) * np.sin(lat)], -1)


def polar_crossing(distance=200e3, speed=250.0, height=3000.0, lon0=0.0, roll_amp=0.0,
                   roll_period=30.0) -> EcefKinematics:
    """Flight along a meridian straight over the North Pole, exact and analytic in ECEF.

    The path is a circle in the meridian plane of longitude ``lon0`` around the centre of
    curvature of the meridian at the pole, ``c = (0, 0, b - a^2/b)``, with radius
    ``a^2/b + height``: at constant speed it keeps the ellipsoidal height constant to a few
    millimetres over +-100 km. The run starts ``distance/2`` before the pole (longitude
    ``lon0``, heading north) and ends ``distance/2`` beyond it (longitude ``lon0 + pi``,
    heading south). Body x along the velocity, z toward the circle's centre (the ellipsoid
    normal at the pole), optionally rolling ``roll_amp sin(2 pi t / roll_period)`` about x.
    """
    rho = earth.A ** 2 / earth.B + height
    c = np.array([0.0, 0.0, earth.B - earth.A ** 2 / earth.B])
    w = speed / rho
    beta0 = np.pi / 2 - 0.5 * distance / rho
    e1 = np.array([np.cos(lon0), np.sin(lon0), 0.0])
    ez = np.array([0.0, 0.0, 1.0])
    n = np.cross(e1, ez)                    # rotation axis: d(r_hat)/dt = w n x r_hat
    om = 2.0 * np.pi / roll_period

    def _beta(t):
        return beta0 + w * np.asarray(t, float)

    def r_hat(t):
        b = _beta(t)[:, None]
        return np.cos(b) * e1 + np.sin(b) * ez

    def t_hat(t):
        b = _beta(t)[:, None]
        return -np.sin(b) * e1 + np.cos(b) * ez

    def p_e(t):
        return c + rho * r_hat(t)

    def v_e(t):
        return rho * w * t_hat(t)

    def a_e(t):
        return -rho * w * w * r_hat(t)

    def roll(t):
        return roll_amp * np.sin(om * np.asarray(t, float)), roll_amp * om * np.cos(om * np.asarray(t, float))

    def R_eb(t):
        x = t_hat(t)
        z = -r_hat(t)
        y = np.broadcast_to(-n, x.shape)
        R_ec = np.stack([x, y, z], -1)                          # columns: body axes before roll
        phi, _ = roll(t)
        return R_ec @ np.swapaxes(rot_x(phi), -1, -2)           # R_cb = rot_x(phi).T

    def w_eb_b(t):
        phi, phi_d = roll(t)
        w_ec_c = np.broadcast_to(np.array([0.0, -w, 0.0]), (len(phi), 3))
        return np.einsum("nij,nj->ni", rot_x(phi), w_ec_c) + np.stack(
            [phi_d, np.zeros_like(phi), np.zeros_like(phi)], -1)

    kin = EcefKinematics(p_e, v_e, a_e, R_eb, w_eb_b, duration=distance / speed, name="polar")
    kin.t_pole = 0.5 * distance / speed
    return kin
