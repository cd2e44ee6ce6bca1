"""Vehicle profiles built from smooth segments: speed, heading (through the yaw rate),
flight-path angle, angle of attack and bank, all analytic functions of time.

A profile is parametrized (in a local-level sense) by

* speed ``s(t)`` along the velocity vector,
* heading ``psi(t)`` of the velocity (the integral of a yaw-rate channel ``r(t)``),
* flight-path angle ``gamma(t)`` (positive climbing), so ``v_n = s (cos g cos psi,
  cos g sin psi, -sin g)``,
* pitch ``theta = gamma + alpha(t)`` (angle of attack ``alpha``),
* roll ``phi = c(t) atan(a_lat / g) - (1 - c(t)) k a_lat + phi_0(t)`` with the lateral acceleration
  ``a_lat = s cos(gamma) r``: a coordinated turn (``tan(bank) = V psi_dot / g``) where the
  coordination weight ``c = 1`` (airborne), a body leaning out of the turn by ``k`` rad per
  m/s^2 where ``c = 0`` (wheels on the ground), plus an optional roll offset ``phi_0``
  (a cambered road, a parked vehicle's tilt, wing rock).

Every channel is a constant plus a sum of smooth steps ``d P((t - t0) / tau)``. The step
``P`` has ``P' = (8/3) sin^4(pi u)``: it is C^4, so velocity and attitude are C^4, specific
force and body rates C^3 (the bank follows the yaw rate). Transition ends are *breakpoints*;
quadratures and the position ODE split there and stay exact to rounding.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fusion import earth

TWO_PI = 2.0 * np.pi


def step(u):
    """The smooth unit step ``P(u)``: 0 for u <= 0, 1 for u >= 1, ``P' = (8/3) sin^4(pi u)``."""
    u = np.clip(u, 0.0, 1.0)
    return u - 2.0 / (3.0 * np.pi) * np.sin(TWO_PI * u) + 1.0 / (12.0 * np.pi) * np.sin(2 * TWO_PI * u)


def step_d1(u):
    """``P'(u) = 1 - 4/3 cos(2 pi u) + 1/3 cos(4 pi u)`` inside (0, 1), zero outside."""
    inside = (u > 0.0) & (u < 1.0)
    uc = np.clip(u, 0.0, 1.0)
    return np.where(inside, 1.0 - 4.0 / 3.0 * np.cos(TWO_PI * uc) + 1.0 / 3.0 * np.cos(2 * TWO_PI * uc), 0.0)


def step_d2(u):
    """``P''(u)`` inside (0, 1), zero outside."""
    inside = (u > 0.0) & (u < 1.0)
    uc = np.clip(u, 0.0, 1.0)
    return np.where(inside, 8.0 * np.pi / 3.0 * np.sin(TWO_PI * uc) - 4.0 * np.pi / 3.0 * np.sin(2 * TWO_PI * uc), 0.0)


def step_integral(u):
    """``I(u) = integral_0^u P``: 0 for u <= 0, ``u - 1/2`` for u >= 1."""
    uc = np.clip(u, 0.0, 1.0)
    inner = (0.5 * uc * uc + (np.cos(TWO_PI * uc) - 1.0) / (3.0 * np.pi ** 2)
             - (np.cos(2 * TWO_PI * uc) - 1.0) / (48.0 * np.pi ** 2))
    return np.where(u >= 1.0, np.maximum(u, 1.0) - 0.5, inner)


@dataclass
class Channel:
    """``x(t) = base + sum_i d_i P((t - t0_i) / tau_i)``, with derivatives and integral."""
    base: float = 0.0
    t0: list = field(default_factory=list)
    tau: list = field(default_factory=list)
    d: list = field(default_factory=list)

    def add(self, t0: float, tau: float, d: float):
        """Append a smooth step of size ``d`` starting at ``t0`` and lasting ``tau``."""
        if tau <= 0:
            raise ValueError(f"transition length must be positive, got {tau}")
        if d != 0.0:
            self.t0.append(float(t0))
            self.tau.append(float(tau))
            self.d.append(float(d))

    def _eval(self, t, kind):
        """Sum of the steps' ``kind`` (value/d1/d2/integral) contributions at ``t``.

        Vectorized over time: each transition touches only the contiguous slice of the
        sorted times inside it (a loop over transitions, not samples).
        """
        t = np.asarray(t, float)
        out = np.zeros(t.shape)
        if not self.d:
            return out
        flat = t.ravel()
        if flat.size <= 4:                  # few points (the ODE right-hand side): dense form
            d, tau = np.asarray(self.d), np.asarray(self.tau)
            u = (flat[:, None] - np.asarray(self.t0)) / tau
            fn, scale = {"value": (step, d), "d1": (step_d1, d / tau), "d2": (step_d2, d / tau ** 2),
                         "integral": (step_integral, d * tau)}[kind]
            return (fn(u) @ scale).reshape(t.shape)
        if np.any(np.diff(flat) < 0):
            order = np.argsort(flat, kind="stable")
            res = np.empty_like(flat)
            res[order] = self._eval(flat[order], kind).ravel()
            return res.reshape(t.shape)
        res = out.ravel()
        fn = {"value": step, "d1": step_d1, "d2": step_d2, "integral": step_integral}[kind]
        for t0, tau, d in zip(self.t0, self.tau, self.d):
            i0, i1 = np.searchsorted(flat, [t0, t0 + tau], side="right")
            if i1 > i0:
                u = (flat[i0:i1] - t0) / tau
                scale = {"value": d, "d1": d / tau, "d2": d / tau ** 2, "integral": d * tau}[kind]
                res[i0:i1] += scale * fn(u)
            if kind == "value":
                res[i1:] += d
            elif kind == "integral":
                res[i1:] += d * (flat[i1:] - t0 - 0.5 * tau)
        return res.reshape(t.shape)

    def scalar(self, t: float, integral: bool = False) -> float:
        """``x(t)`` (or ``integral_0^t (x - base)``) at one time, in plain floats (ODE right-hand side)."""
        acc = 0.0 if integral else self.base
        for t0, tau, d in zip(self.t0, self.tau, self.d):
            u = (t - t0) / tau
            if u <= 0.0:
                continue
            if u >= 1.0:
                acc += d * (t - t0 - 0.5 * tau) if integral else d
            elif integral:
                acc += d * tau * (0.5 * u * u + (math.cos(TWO_PI * u) - 1.0) / (3.0 * math.pi ** 2)
                                  - (math.cos(2 * TWO_PI * u) - 1.0) / (48.0 * math.pi ** 2))
            else:
                acc += d * (u - 2.0 / (3.0 * math.pi) * math.sin(TWO_PI * u)
                            + 1.0 / (12.0 * math.pi) * math.sin(2 * TWO_PI * u))
        return acc

    def value(self, t):
        """``x(t)``."""
        return self.base + self._eval(t, "value")

    def d1(self, t):
        """``dx/dt``."""
        return self._eval(t, "d1")

    def d2(self, t):
        """``d^2x/dt^2``."""
        return self._eval(t, "d2")

    def integral(self, t):
        """``integral_0^t (x - base)``: each step contributes ``d tau I(u)`` (steps start at t >= 0)."""
        return self._eval(t, "integral")

    def breakpoints(self):
        """Start and end times of every transition."""
        t0, tau = np.asarray(self.t0), np.asarray(self.tau)
        return np.concatenate([t0, t0 + tau])


@dataclass
class Angles:
    """Speed, Euler angles and flight-path angle with the first derivatives, at times ``t``."""
    s: np.ndarray
    s_d: np.ndarray
    yaw: np.ndarray
    yaw_d: np.ndarray
    gamma: np.ndarray
    gamma_d: np.ndarray
    pitch: np.ndarray
    pitch_d: np.ndarray
    roll: np.ndarray
    roll_d: np.ndarray


@dataclass
class Profile:
    """A local-level vehicle profile over ``[0, duration]`` starting at ``lat0, lon0, h0``.

    Times are seconds from the start. ``static`` lists the (K, 2) intervals where the
    vehicle is at rest (zero velocity and no rotation relative to the Earth).
    """
    lat0: float
    lon0: float
    h0: float
    yaw0: float
    duration: float
    speed: Channel
    yaw_rate: Channel
    gamma: Channel
    alpha: Channel
    coord: Channel
    roll_offset: Channel = field(default_factory=Channel)
    roll_gain: float = 0.0
    g_ref: float = 9.80665
    static: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    name: str = "custom"

    def angles(self, t) -> Angles:
        """Speed, attitude and their rates at times ``t`` (memo eq. C5 angles)."""
        t = np.asarray(t, float)
        s, s_d = self.speed.value(t), self.speed.d1(t)
        r, r_d = self.yaw_rate.value(t), self.yaw_rate.d1(t)
        yaw = self.yaw0 + self.yaw_rate.base * t + self.yaw_rate.integral(t)
        gam, gam_d = self.gamma.value(t), self.gamma.d1(t)
        al, al_d = self.alpha.value(t), self.alpha.d1(t)
        c, c_d = self.coord.value(t), self.coord.d1(t)
        cg, sg = np.cos(gam), np.sin(gam)
        a = s * cg * r                                     # lateral (centripetal) acceleration
        a_d = s_d * cg * r - s * sg * gam_d * r + s * cg * r_d
        q = a / self.g_ref
        bank = np.arctan(q)
        bank_d = a_d / self.g_ref / (1.0 + q * q)
        k = self.roll_gain
        roll = c * bank - (1.0 - c) * k * a + self.roll_offset.value(t)
        roll_d = c_d * (bank + k * a) + c * bank_d - (1.0 - c) * k * a_d + self.roll_offset.d1(t)
        return Angles(s, s_d, yaw, r, gam, gam_d, gam + al, gam_d + al_d, roll, roll_d)

    def vel_n_scalar(self, t: float):
        """``(v_N, v_E, v_D)`` at one time, plain floats (for the position ODE)."""
        s = self.speed.scalar(t)
        yaw = self.yaw0 + self.yaw_rate.base * t + self.yaw_rate.scalar(t, integral=True)
        g = self.gamma.scalar(t)
        cg = math.cos(g)
        return s * cg * math.cos(yaw), s * cg * math.sin(yaw), -s * math.sin(g)

    def vel_n(self, t):
        """NED velocity ``s (cos g cos psi, cos g sin psi, -sin g)`` [m/s], shape (..., 3)."""
        an = self.angles(t)
        return _vel(an)

    def breakpoints(self):
        """Sorted unique transition start/end times inside (0, duration)."""
        b = np.concatenate([ch.breakpoints() for ch in (self.speed, self.yaw_rate, self.gamma, self.alpha,
                                                        self.coord, self.roll_offset)])
        b = np.unique(np.round(b, 12))
        return b[(b > 0.0) & (b < self.duration)]

    def height(self, t):
        """Ellipsoidal height ``h0 + integral s sin(gamma)`` [m] (``h' = -v_D`` exactly)."""
        t = np.atleast_1d(np.asarray(t, float))
        edges = np.unique(np.concatenate([[0.0], self.breakpoints(), [self.duration], t]))
        edges = edges[(edges >= 0) & (edges <= max(t.max(), 0.0))]
        # panels no longer than 1 s between consecutive edges
        fine = [edges[:1]]
        for a, b in zip(edges[:-1], edges[1:]):
            n = max(1, int(np.ceil((b - a) / 1.0)))
            fine.append(np.linspace(a, b, n + 1)[1:])
        e = np.concatenate(fine)
        x, w = np.polynomial.legendre.leggauss(10)
        a, b = e[:-1, None], e[1:, None]
        tn = 0.5 * (a + b) + 0.5 * (b - a) * x
        an = self.angles(tn)
        dh = 0.5 * (b[:, 0] - a[:, 0]) * ((an.s * np.sin(an.gamma)) @ w)
        cum = np.concatenate([[0.0], np.cumsum(dh)])
        return self.h0 + np.interp(t, e, cum)


def _vel(an: Angles):
    cg = np.cos(an.gamma)
    return an.s[..., None] * np.stack([cg * np.cos(an.yaw), cg * np.sin(an.yaw), -np.sin(an.gamma)], -1)


class ProfileBuilder:
    """Compose a :class:`Profile` from segments, one after the other.

    Each segment starts at the cursor; with ``wait=True`` (default) the cursor moves to
    its end, with ``wait=False`` the next segment starts at the same time (overlap).
    The vehicle starts at rest at ``lat0, lon0, h0`` [rad, m] heading ``yaw0``, with pitch
    ``pitch0`` (the angle-of-attack channel) and roll ``roll0`` (the roll offset);
    ``roll_gain`` is the ground lean ``k`` [rad per m/s^2], ``airborne`` starts coordinated.
    """

    def __init__(self, lat0, lon0, h0, yaw0, roll_gain=0.0, airborne=False, pitch0=0.0, roll0=0.0,
                 name="custom"):
        self.lat0, self.lon0, self.h0, self.yaw0 = float(lat0), float(lon0), float(h0), float(yaw0)
        self.t = 0.0
        self.busy = 0.0                    # end of the latest transition scheduled
        self.s = self.gamma_v = self.rate = 0.0
        self.alpha_v, self.roll_v = float(pitch0), float(roll0)
        self.c = 1.0 if airborne else 0.0
        self.speed, self.yaw_rate, self.gamma = Channel(), Channel(), Channel()
        self.alpha, self.roll_offset = Channel(base=self.alpha_v), Channel(base=self.roll_v)
        self.coord = Channel(base=self.c)
        self.roll_gain = float(roll_gain)
        self.static = []
        self.name = name
        self.g_ref = float(earth.normal_gravity(self.lat0, self.h0))

    def _advance(self, tau, wait):
        self.busy = max(self.busy, self.t + tau)
        if wait:
            self.t += tau
        return self

    def hold(self, T):
        """Keep everything constant for ``T`` s (a standstill when the speed is zero)."""
        if self.s == 0.0 and self.t >= self.busy:
            if self.static and abs(self.static[-1][1] - self.t) < 1e-9:
                self.static[-1][1] = self.t + T
            else:
                self.static.append([self.t, self.t + T])
        self.t += T
        return self

    def settle(self):
        """Move the cursor to the end of every transition scheduled so far."""
        self.t = max(self.t, self.busy)
        return self

    def speed_to(self, v, T, wait=True):
        """Smooth speed change to ``v`` [m/s] over ``T`` s."""
        self.speed.add(self.t, T, v - self.s)
        self.s = float(v)
        return self._advance(T, wait)

    def gamma_to(self, g, T, wait=True):
        """Smooth flight-path (or road-grade) angle change to ``g`` [rad] over ``T`` s."""
        self.gamma.add(self.t, T, g - self.gamma_v)
        self.gamma_v = float(g)
        return self._advance(T, wait)

    def alpha_to(self, a, T, wait=True):
        """Smooth angle-of-attack change to ``a`` [rad] over ``T`` s (pitch = gamma + alpha)."""
        self.alpha.add(self.t, T, a - self.alpha_v)
        self.alpha_v = float(a)
        return self._advance(T, wait)

    def roll_to(self, r, T, wait=True):
        """Smooth change of the roll offset to ``r`` [rad] over ``T`` s (added to the roll law)."""
        self.roll_offset.add(self.t, T, r - self.roll_v)
        self.roll_v = float(r)
        return self._advance(T, wait)

    def coord_to(self, c, T, wait=True):
        """Blend the roll law: 1 = coordinated (airborne) bank, 0 = ground lean."""
        self.coord.add(self.t, T, c - self.c)
        self.c = float(c)
        return self._advance(T, wait)

    def turn(self, dpsi, rate, tau=3.0, wait=True):
        """Heading change ``dpsi`` [rad] at yaw rate ``|rate|`` with smooth ramps of ``tau`` s.

        The yaw rate rises to ``rate`` over ``tau``, holds, and falls back to zero; the
        heading changes by exactly ``dpsi`` over ``|dpsi| / rate + tau`` s. Airborne the
        bank follows ``tan(bank) = V psi_dot / g`` (roll-in and roll-out with the ramps).
        """
        R = abs(rate) * np.sign(dpsi)
        if dpsi == 0.0:
            return self
        t_hold = abs(dpsi) / abs(rate)
        self.yaw_rate.add(self.t, tau, R)
        self.yaw_rate.add(self.t + t_hold, tau, -R)
        return self._advance(t_hold + tau, wait)

    def s_turn(self, dpsi, rate, tau=3.0):
        """An S-turn: ``+dpsi/2``, ``-dpsi``, ``+dpsi/2`` back to the original heading."""
        return self.turn(dpsi / 2, rate, tau).turn(-dpsi, rate, tau).turn(dpsi / 2, rate, tau)

    def profile(self, duration=None) -> Profile:
        """The :class:`Profile` up to ``duration`` (default: the cursor or last transition)."""
        T = max(self.t, self.busy) if duration is None else float(duration)
        st = np.array([[a, min(b, T)] for a, b in self.static if a < T], float).reshape(-1, 2)
        return Profile(self.lat0, self.lon0, self.h0, self.yaw0, T, self.speed, self.yaw_rate, self.gamma,
                       self.alpha, self.coord, self.roll_offset, self.roll_gain, self.g_ref, st, self.name)


D2R = np.pi / 180.0


def flight_profile(duration=None) -> Profile:
    """An aircraft sortie from China Lake (Armitage Field, 35.685 N, 117.692 W, 696 m).

    Align at rest, taxi with two ground turns, hold short, take-off roll to 75 m/s,
    rotation and climb (7 deg) to ~1000 m with acceleration to 110 m/s, level cruise with
    coordinated turns (90 deg, 180 deg), an S-turn and a climbing turn, descent at -3 deg,
    flare to touchdown at exactly the field height, rollout, taxi in and stop (about 15 min).
    A longer ``duration`` extends the final standstill; a shorter one cuts the sortie.
    """
    b = ProfileBuilder(35.685 * D2R, -117.692 * D2R, 696.0, 30.0 * D2R, roll_gain=0.0, name="flight")
    b.hold(60.0)                                              # stationary alignment
    b.speed_to(8.0, 6.0).hold(15.0)                           # taxi out
    b.turn(90 * D2R, 10 * D2R, tau=2.0).hold(20.0)
    b.turn(-90 * D2R, 10 * D2R, tau=2.0).hold(8.0)
    b.speed_to(0.0, 6.0).hold(20.0)                           # hold short of the runway
    b.speed_to(8.0, 5.0).turn(90 * D2R, 10 * D2R, tau=2.0).hold(3.0)   # line up
    b.speed_to(0.0, 4.0).hold(10.0)
    b.speed_to(75.0, 32.0)                                    # take-off roll, ~2.3 m/s^2
    b.alpha_to(8 * D2R, 3.0)                                  # rotation
    b.gamma_to(7 * D2R, 6.0, wait=False).coord_to(1.0, 6.0, wait=False)
    b.alpha_to(4 * D2R, 10.0, wait=False).speed_to(110.0, 45.0, wait=False)
    b.hold(45.0)                                              # climb
    b.gamma_to(0.0, 8.0, wait=False).alpha_to(2.5 * D2R, 8.0).settle()
    b.hold(25.0)
    b.turn(90 * D2R, 3 * D2R, tau=4.0).hold(25.0)             # coordinated turns (~30 deg bank)
    b.turn(-180 * D2R, 3 * D2R, tau=4.0).hold(20.0)
    b.s_turn(120 * D2R, 4 * D2R, tau=4.0).hold(20.0)
    b.gamma_to(3 * D2R, 6.0, wait=False).turn(120 * D2R, 2.5 * D2R, tau=4.0)   # climbing turn
    b.gamma_to(0.0, 6.0).hold(20.0)
    # descent: slow to 75 m/s, -3 deg, then a hold computed to flare to exactly the field height
    gd, sd, tflare = -3 * D2R, 75.0, 10.0
    b.speed_to(sd, 30.0, wait=False).gamma_to(gd, 10.0, wait=False).alpha_to(5 * D2R, 10.0).settle()
    h_now = b.profile().height(b.t)[0]
    u, w = np.polynomial.legendre.leggauss(20)
    u = 0.5 * (u + 1.0)
    dh_flare = 0.5 * tflare * np.sum(w * sd * np.sin(gd * (1.0 - step(u))))
    t_hold = (b.h0 - h_now - dh_flare) / (sd * np.sin(gd))
    if t_hold < 0:
        raise RuntimeError("descent hold came out negative; the profile's climb is too short")
    b.hold(t_hold)
    b.gamma_to(0.0, tflare)                                   # flare to touchdown
    b.coord_to(0.0, 2.0, wait=False).alpha_to(0.0, 4.0).speed_to(15.0, 25.0)   # derotation, rollout
    b.speed_to(8.0, 4.0).turn(90 * D2R, 8 * D2R, tau=2.0).hold(20.0)          # taxi in
    b.speed_to(0.0, 6.0).hold(30.0)
    if duration is not None and duration > b.t:
        b.hold(duration - b.t)
    return b.profile(duration)


def car_profile(duration=None) -> Profile:
    """A ground-vehicle drive from Wuhan (30.528 N, 114.356 E, 20 m), about 10 min.

    Repeats a block of stop-and-go, 90 deg and U-turns, speed changes from 5 to 20 m/s and
    road grades of 1.5-3 deg; the body leans out of the turns by 0.5 deg per m/s^2.
    ``duration`` cuts (or repeats) the drive to that length.
    """
    T = 600.0 if duration is None else float(duration)
    b = ProfileBuilder(30.528 * D2R, 114.356 * D2R, 20.0, 80.0 * D2R, roll_gain=0.5 * D2R, name="car")
    b.hold(30.0)
    while b.t < T:
        b.speed_to(12.0, 8.0).hold(10.0)
        b.turn(90 * D2R, 12 * D2R, tau=2.0).hold(10.0)
        b.gamma_to(2.5 * D2R, 6.0, wait=False).speed_to(18.0, 7.0).hold(20.0)
        b.gamma_to(-1.5 * D2R, 8.0, wait=False).turn(-90 * D2R, 8 * D2R, tau=2.5).hold(15.0)
        b.gamma_to(0.0, 6.0, wait=False).speed_to(0.0, 9.0).hold(12.0)     # stop
        b.speed_to(6.0, 5.0).turn(180 * D2R, 15 * D2R, tau=2.0).hold(5.0)  # U-turn
        b.speed_to(20.0, 10.0).hold(15.0)
        b.s_turn(40 * D2R, 6 * D2R, tau=2.5)
        b.gamma_to(3.0 * D2R, 5.0, wait=False).hold(10.0).gamma_to(0.0, 5.0).hold(5.0)
        b.speed_to(8.0, 8.0).turn(-90 * D2R, 12 * D2R, tau=2.0).speed_to(0.0, 6.0).hold(15.0)
    return b.profile(T)


PROFILES = {"flight": flight_profile, "car": car_profile}
