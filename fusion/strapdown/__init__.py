"""The strapdown INS mechanization (memo figs. 5, 7 and 9).

Three Earth models, selected by ``earth_model``:

* ``"rotating"`` (default, the real one, memo fig. 9 in spirit): the rotating WGS84 Earth,
  mechanized in ECEF. Velocity rate ``dv_e/dt = R_eb f_b + g_e - 2 w_ie x v_e`` with
  ``g_e`` *gravity* (gravitation + centrifugal, :func:`fusion.earth.gravity_ecef`) from
  ``gravity_model`` ("wgs84", "grs80", "zonal");
* ``"spherical"`` (fig. 7): a non-rotating sphere of radius ``R`` with gravitation
  ``GM_s/r^2`` toward the centre, ``GM_s = g R^2``, mechanized in the Earth-fixed (here
  inertial) frame; horizontal errors oscillate at the Schuler period ``2 pi sqrt(R/g)``;
* ``"flat"`` (fig. 5): a flat non-rotating Earth, the start's NED frame is inertial, gravity
  is a constant ``g0`` down. The state is kept in ECEF coordinates of the tangent plane
  (``p_e = p_0 + R_en0 x_ned``); lat/lon/h are reported through that fixed tangent-plane
  mapping, velocity and attitude in the fixed start NED.

The integration uses IMU *increments* (``dtheta``, ``dvel`` over each interval) with the
two-sample coning and sculling corrections of Savage (1998), "Strapdown inertial
navigation integration algorithm design", parts 1-2 (the same as KF-GINS), plus, by
default, Savage's exact rotation compensation of the velocity increment (its
``dth x (dth x dv) / 6`` term is what limits KF-GINS's algorithm to mm-level over 20 min
of car driving), the e-frame rotation over the interval on attitude and on the
specific-force increment, and gravity and Coriolis at an extrapolated mid-interval state
(see :func:`._kernels.mechanize`). On the clean synthetic A15 drive (../shared/benchmarks)
free-inertial navigation stays within 0.07 mm horizontal of truth over 1200 s with the
generator's gravity and Earth rate; ``corrections="two-sample"`` (KF-GINS's algorithm)
gives 2.3 mm, like KF-GINS itself.

The inner loop is a numba kernel (``cache=True``). :func:`propagate` runs it over a chunk of
samples from a :class:`StrapdownState` and returns the end state and per-sample outputs,
so a filter can propagate between measurement epochs and correct the state in between;
:func:`navigate` is free-inertial navigation from an initial state to a :class:`Trajectory`.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from fusion import earth
from fusion.attitude import dcm_to_quat, euler_to_dcm, quat_to_dcm
from fusion.types import ImuData, Trajectory
from fusion import earth_kernels as _ek
from fusion.strapdown import _kernels as _k

EARTH_MODELS = ("rotating", "spherical", "flat")
VERTICAL_MODES = ("free", "hold")
#: algorithm levels of the kernel: coning/sculling and rotation-compensation terms
CORRECTIONS = {"none": 0, "two-sample": 1, "savage": 2}

__all__ = ["EARTH_MODELS", "VERTICAL_MODES", "CORRECTIONS", "Mechanization", "StrapdownState", "StrapdownOutputs",
           "propagate", "navigate", "gravity", "geodetic"]

_GRAVITY_CODE = _ek.GRAVITY_CODES


@dataclass
class Mechanization:
    """The Earth model a state is mechanized in; built by :meth:`StrapdownState.from_nav`.

    Attributes
    ----------
    earth_model : "rotating" | "spherical" | "flat".
    gravity_model : "wgs84" | "grs80" | "zonal" (rotating); also picks ``g`` of the
        teaching models.
    vertical : "free" or "hold" (height and vertical velocity reset to ``hold_value`` and
        ``hold_v_down`` after every step: the memo's external-altitude stabilization).
    omega_e : Earth rate [rad/s] of the rotating model (0 for the others).
    corrections : "savage" (default): two-sample coning and sculling plus the exact
        rotation compensation of the velocity increment (Savage 1998 part 2);
        "two-sample": the two-sample corrections with the first-order rotation term only
        (exactly KF-GINS's algorithm); "none": no coning or sculling terms.
    radius, g : the sphere's radius [m] and surface gravitation [m/s^2] (spherical), or
        ``g`` the constant gravity of the flat model.
    origin_e : (3,) ECEF tangent point of the flat model (its NED origin).
    R_ne0 : (3, 3) fixed NED of the flat model.
    hold_value : height (rotating), radius (spherical) or depth below the origin (flat)
        held when ``vertical == "hold"``; ``hold_v_down`` the held down velocity.
    """
    earth_model: str = "rotating"
    gravity_model: str = "wgs84"
    vertical: str = "free"
    omega_e: float = earth.OMEGA_E
    corrections: str = "savage"
    radius: float = float("nan")
    g: float = float("nan")
    origin_e: np.ndarray = field(default_factory=lambda: np.zeros(3))
    R_ne0: np.ndarray = field(default_factory=lambda: np.eye(3))
    hold_value: float = 0.0
    hold_v_down: float = 0.0

    def __post_init__(self):
        if self.earth_model not in EARTH_MODELS:
            raise ValueError(f"unknown earth_model {self.earth_model!r}; choose one of {EARTH_MODELS}")
        if self.gravity_model not in _GRAVITY_CODE:
            raise ValueError(f"unknown gravity_model {self.gravity_model!r}; choose one of {earth.GRAVITY_MODELS}")
        if self.corrections not in CORRECTIONS:
            raise ValueError(f"unknown corrections {self.corrections!r}; choose one of {tuple(CORRECTIONS)}")
        if self.vertical not in VERTICAL_MODES:
            raise ValueError(f"unknown vertical mode {self.vertical!r}; choose one of {VERTICAL_MODES}")

    @property
    def schuler_period(self) -> float:
        """``2 pi sqrt(R/g)`` of the sphere [s] (spherical model only; memo appendix D)."""
        return float(2.0 * np.pi * np.sqrt(self.radius / self.g))

    def kernel_args(self):
        """(omega, gravity code, gravity params, hold code, hold params) for the kernel."""
        gprm = np.zeros(5)
        hprm = np.zeros(8)
        hprm[0], hprm[1] = self.hold_value, self.hold_v_down
        if self.earth_model == "rotating":
            omega, gk, hk = self.omega_e, _GRAVITY_CODE[self.gravity_model], _k.HOLD_ELLIPSOID
            gprm[4] = self.omega_e
        elif self.earth_model == "spherical":
            omega, gk, hk = 0.0, _ek.G_CENTRAL, _k.HOLD_SPHERE
            gprm[0] = self.g * self.radius ** 2
        else:
            omega, gk, hk = 0.0, _ek.G_CONSTANT, _k.HOLD_FLAT
            down_e = np.asarray(self.R_ne0, float)[2]
            gprm[1:4] = self.g * down_e
            hprm[2:5] = self.origin_e
            hprm[5:8] = down_e
        if self.vertical == "free":
            hk = _k.HOLD_FREE
        return float(omega), int(gk), gprm, int(hk), hprm

    def output_kind(self) -> int:
        return {"rotating": 0, "spherical": 1, "flat": 2}[self.earth_model]


def _unit_sphere(lat, lon):
    return np.array([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)])


@dataclass
class StrapdownState:
    """Navigation state between IMU samples, in the mechanization's e-frame (ECEF for all
    three models; non-rotating for the teaching ones).

    Attributes
    ----------
    t : time [s] the state refers to (end of the last integrated interval).
    p_e, v_e : (3,) position [m] and velocity [m/s] in e coordinates (velocity relative to
        the Earth).
    q_eb : (4,) attitude quaternion (Hamilton, scalar first) of ``R_eb``.
    dtheta_prev, dvel_prev : (3,) the last interval's increments, for the two-sample
        coning/sculling terms; None at the start (the first step then uses its own).
    mech : the :class:`Mechanization` (Earth model and its constants).
    """
    t: float
    p_e: np.ndarray
    v_e: np.ndarray
    q_eb: np.ndarray
    dtheta_prev: Optional[np.ndarray] = None
    dvel_prev: Optional[np.ndarray] = None
    mech: Mechanization = field(default_factory=Mechanization)

    @property
    def R_eb(self) -> np.ndarray:
        """Body -> e rotation matrix."""
        return quat_to_dcm(self.q_eb)

    def copy(self) -> "StrapdownState":
        c = lambda a: None if a is None else np.array(a, float)  # noqa: E731
        return dataclasses.replace(self, p_e=c(self.p_e), v_e=c(self.v_e), q_eb=c(self.q_eb),
                                   dtheta_prev=c(self.dtheta_prev), dvel_prev=c(self.dvel_prev))

    @classmethod
    def from_nav(cls, t, lat, lon, h, v_n, euler, earth_model: str = "rotating",
                 gravity_model: str = "wgs84", vertical: str = "free", omega_e: float = earth.OMEGA_E,
                 corrections: str = "savage", sphere_radius: Optional[float] = None,
                 sphere_g: Optional[float] = None) -> "StrapdownState":
        """State from a geodetic position, NED velocity and roll/pitch/yaw of ``R_nb`` [rad].

        The spherical model's radius defaults to the Gaussian mean radius ``sqrt(R_m R_n)``
        of the ellipsoid at ``lat`` and its ``g`` to the normal gravity there at ``h = 0``
        (84.4 min Schuler period at 45 deg); the flat model's ``g0`` is the normal gravity at
        the start. ``lat``/``lon`` are spherical coordinates for the spherical model.
        """
        lat, lon, h = float(lat), float(lon), float(h)
        v_n = np.asarray(v_n, float).reshape(3)
        R_nb = euler_to_dcm(*np.asarray(euler, float).reshape(3))
        gm_name = "wgs84" if gravity_model == "zonal" else gravity_model
        kw = dict(earth_model=earth_model, gravity_model=gravity_model, vertical=vertical, corrections=corrections)
        if earth_model == "rotating":
            mech = Mechanization(omega_e=float(omega_e), hold_value=h, hold_v_down=v_n[2], **kw)
            p_e = earth.geodetic_to_ecef(lat, lon, h)
            R_ne = earth.rot_ne(lat, lon)
        elif earth_model == "spherical":
            R = float(np.sqrt(np.prod(earth.radii(lat)))) if sphere_radius is None else float(sphere_radius)
            g = float(earth.normal_gravity(lat, 0.0, gm_name)) if sphere_g is None else float(sphere_g)
            mech = Mechanization(omega_e=0.0, radius=R, g=g, hold_value=R + h, hold_v_down=v_n[2], **kw)
            p_e = (R + h) * _unit_sphere(lat, lon)
            R_ne = earth.rot_ne(lat, lon)
        elif earth_model == "flat":
            R_ne = earth.rot_ne(lat, lon)
            p_e = earth.geodetic_to_ecef(lat, lon, h)
            g0 = float(earth.normal_gravity(lat, h, gm_name))
            mech = Mechanization(omega_e=0.0, g=g0, origin_e=p_e.copy(), R_ne0=R_ne.copy(), hold_value=0.0,
                                 hold_v_down=v_n[2], **kw)
        else:
            raise ValueError(f"unknown earth_model {earth_model!r}; choose one of {EARTH_MODELS}")
        R_eb = R_ne.T @ R_nb
        return cls(float(t), np.asarray(p_e, float).reshape(3), R_ne.T @ v_n, dcm_to_quat(R_eb), None, None, mech)

    def nav(self):
        """(lat, lon, h, v_n, euler) of the state, as :meth:`StrapdownOutputs.nav`."""
        out = StrapdownOutputs(np.array([self.t]), self.p_e[None], self.v_e[None], self.q_eb[None], self.mech)
        lat, lon, h, v_n, eul = out.nav()
        return float(lat[0]), float(lon[0]), float(h[0]), v_n[0], eul[0]


@dataclass
class StrapdownOutputs:
    """Per-sample states after each integrated interval: times ``t`` (N,), ``p_e`` (N, 3),
    ``v_e`` (N, 3), ``q_eb`` (N, 4), in the frame of ``mech``."""
    t: np.ndarray
    p_e: np.ndarray
    v_e: np.ndarray
    q_eb: np.ndarray
    mech: Mechanization

    def __len__(self):
        return len(self.t)

    def nav(self):
        """Geodetic lat, lon [rad], h [m], NED velocity (N, 3), roll/pitch/yaw (N, 3) [rad].

        Vectorized (one compiled loop, no Python per row); see :func:`._kernels.nav_outputs`.
        """
        n = len(self.t)
        pos, vel, eul = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
        m = self.mech
        radius = m.radius if m.earth_model == "spherical" else 0.0
        _k.nav_outputs(np.ascontiguousarray(self.p_e, float), np.ascontiguousarray(self.v_e, float),
                       np.ascontiguousarray(self.q_eb, float), m.output_kind(),
                       np.ascontiguousarray(m.R_ne0, float), float(radius), pos, vel, eul)
        return pos[:, 0], pos[:, 1], pos[:, 2], vel, eul

    def to_trajectory(self, **meta) -> Trajectory:
        lat, lon, h, v_n, eul = self.nav()
        m = self.mech
        info = dict(source="strapdown", earth_model=m.earth_model, gravity_model=m.gravity_model,
                    vertical=m.vertical)
        info.update(meta)
        return Trajectory(np.asarray(self.t, float), lat, lon, h, v_n, eul, meta=info)


def _as_arrays(imu):
    if isinstance(imu, ImuData):
        return (np.asarray(imu.t, float), np.asarray(imu.dtheta, float), np.asarray(imu.dvel, float),
                imu.t0)
    t, dth, dvl = imu[:3]
    return np.asarray(t, float), np.asarray(dth, float), np.asarray(dvl, float), None


def propagate(state: StrapdownState, imu, store: bool = True):
    """Integrate IMU increments from ``state``: the strapdown kernel over one chunk.

    Parameters
    ----------
    state : the state at ``state.t``; not modified.
    imu : :class:`ImuData` (or a tuple ``(t, dtheta, dvel)``) whose samples all end after
        ``state.t``, in time order. The first interval runs from ``state.t`` to ``t[0]``;
        if it started earlier (``imu.t0 < state.t``) its increments are scaled to the part
        after ``state.t``.
    store : keep the state after every sample (else only the end state is returned).

    Returns
    -------
    state : :class:`StrapdownState` at ``t[-1]``.
    outputs : :class:`StrapdownOutputs` (N samples, or 0 when ``store`` is false).
    """
    t, dth, dvl, t0 = _as_arrays(imu)
    n = len(t)
    new = state.copy()
    if n == 0:
        return new, StrapdownOutputs(t, np.empty((0, 3)), np.empty((0, 3)), np.empty((0, 4)), state.mech)
    if t[0] <= state.t:
        raise ValueError(f"IMU chunk starts at {t[0]!r}, not after the state time {state.t!r}")
    dt = np.diff(t, prepend=state.t)
    if np.any(dt <= 0.0):
        raise ValueError("IMU times must increase strictly")
    dth = np.ascontiguousarray(dth, float)
    dvl = np.ascontiguousarray(dvl, float)
    if t0 is not None and t0 < state.t - 1e-9 * max(1.0, abs(state.t)):
        # partial first interval: keep the share of the increment after state.t
        frac = dt[0] / (t[0] - t0)
        dth = dth.copy()
        dvl = dvl.copy()
        dth[0] *= frac
        dvl[0] *= frac
    has_prev = new.dtheta_prev is not None and new.dvel_prev is not None
    if not has_prev:
        new.dtheta_prev, new.dvel_prev = np.zeros(3), np.zeros(3)
    m = state.mech
    omega, gk, gprm, hk, hprm = m.kernel_args()
    rows = n if store else 0
    out_p, out_v, out_q = np.empty((rows, 3)), np.empty((rows, 3)), np.empty((rows, 4))
    _k.mechanize(dt, dth, dvl, new.p_e, new.v_e, new.q_eb, new.dtheta_prev, new.dvel_prev, has_prev,
                 omega, gk, gprm, hk, hprm, CORRECTIONS[m.corrections], out_p, out_v, out_q)
    new.t = float(t[-1])
    return new, StrapdownOutputs(t if store else t[:0], out_p, out_v, out_q, m)


def _init_get(init, key, *alts):
    for k in (key,) + alts:
        if isinstance(init, dict) and k in init:
            return init[k]
        if hasattr(init, k):
            return getattr(init, k)
    raise KeyError(f"initial state has no {key!r}")


def navigate(imu: ImuData, init, earth_model: str = "rotating", gravity_model: str = "wgs84",
             vertical: str = "free", **kwargs) -> Trajectory:
    """Free-inertial navigation from an initial state: one trajectory row per IMU epoch.

    Parameters
    ----------
    imu : the IMU increments; samples ending at or before the initial time are skipped.
    init : a :class:`StrapdownState`, or a mapping / object with ``t0`` (or ``t``), ``lat``,
        ``lon`` [rad], ``h`` [m], ``v_n`` (3,) [m/s] and ``euler`` (3,) roll, pitch, yaw [rad].
    earth_model, gravity_model, vertical : see :class:`Mechanization`.
    kwargs : passed to :meth:`StrapdownState.from_nav` (``omega_e``, ``corrections``,
        ``sphere_radius``, ``sphere_g``).
    """
    if isinstance(init, StrapdownState):
        state = init
    else:
        t0 = float(_init_get(init, "t0", "t"))
        state = StrapdownState.from_nav(t0, _init_get(init, "lat"), _init_get(init, "lon"), _init_get(init, "h"),
                                        _init_get(init, "v_n", "vel_n"), _init_get(init, "euler"),
                                        earth_model=earth_model, gravity_model=gravity_model,
                                        vertical=vertical, **kwargs)
    t = np.asarray(imu.t, float)
    k0 = int(np.searchsorted(t, state.t, side="right"))
    if k0 >= len(t):
        raise ValueError(f"no IMU samples after the initial time {state.t!r}")
    if k0 > 0:
        imu = ImuData(t[k0:], np.asarray(imu.dtheta)[k0:], np.asarray(imu.dvel)[k0:], None, float(t[k0 - 1]))
    _, out = propagate(state, imu)
    return out.to_trajectory()


def gravity(p_e, model: str = "wgs84", omega_e: float = earth.OMEGA_E) -> np.ndarray:
    """The kernel's gravity ``g_e`` (..., 3) at ECEF points (same as :func:`fusion.earth.gravity_ecef`)."""
    p = np.ascontiguousarray(np.asarray(p_e, float).reshape(-1, 3))
    gprm = np.zeros(5)
    gprm[4] = omega_e
    out = np.empty_like(p)
    _ek.gravity_array(p, _GRAVITY_CODE[model], gprm, out)
    return out.reshape(np.shape(p_e))


def geodetic(p_e):
    """The kernel's ECEF -> geodetic (lat, lon [rad], h [m]) over (..., 3) points."""
    p = np.ascontiguousarray(np.asarray(p_e, float).reshape(-1, 3))
    out = np.empty_like(p)
    _ek.geodetic_array(p, out)
    shp = np.shape(p_e)[:-1]
    return out[:, 0].reshape(shp), out[:, 1].reshape(shp), out[:, 2].reshape(shp)
