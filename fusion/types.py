"""The data contract: one input type (:class:`Flight`) and one output type
(:class:`Trajectory`), whichever reader produced or estimator consumed them.

Units are SI and radians throughout; frames per ARCHITECTURE.md (body x forward,
y right, z down; NED local level; ECEF).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np


@dataclass
class ImuData:
    """IMU increments over consecutive intervals.

    Attributes
    ----------
    t : (N,) end time of each interval [s] (seconds of GPS week for i2Nav files).
    dtheta : (N, 3) angle increments ``integral w_ib_b dt`` [rad], body frame.
    dvel : (N, 3) velocity increments ``integral f_b dt`` [m/s], body frame.
    odometer : (N,) optional odometer speed [m/s].
    t0 : start time of the first interval; ``t[0] - dt`` when unknown.
    """
    t: np.ndarray
    dtheta: np.ndarray
    dvel: np.ndarray
    odometer: Optional[np.ndarray] = None
    t0: Optional[float] = None

    def __post_init__(self):
        if self.t0 is None and len(self.t) > 1:
            self.t0 = float(self.t[0] - (self.t[1] - self.t[0]))

    def __len__(self):
        return len(self.t)

    @property
    def dt(self) -> np.ndarray:
        """(N,) interval lengths [s]."""
        return np.diff(np.concatenate([[self.t0], self.t]))

    @property
    def rate(self) -> float:
        """Nominal sample rate [Hz] (median)."""
        return float(1.0 / np.median(self.dt))

    def slice(self, t_start: float = -np.inf, t_end: float = np.inf) -> "ImuData":
        """Samples whose interval ends in ``(t_start, t_end]``; keeps the first one's start."""
        k = np.nonzero((self.t > t_start) & (self.t <= t_end))[0]
        if len(k) == 0:
            raise ValueError(f"no IMU samples in ({t_start}, {t_end}]")
        t0 = self.t[k[0] - 1] if k[0] > 0 else self.t0
        odo = None if self.odometer is None else self.odometer[k]
        return ImuData(self.t[k], self.dtheta[k], self.dvel[k], odo, t0)


@dataclass
class GnssData:
    """GNSS antenna fixes.

    Attributes
    ----------
    t : (M,) epoch times [s].
    lat, lon : (M,) geodetic latitude and longitude [rad]; h : (M,) ellipsoidal height [m].
    pos_std : (M, 3) position standard deviations north, east, down [m].
    vel_n : (M, 3) optional NED velocity [m/s]; vel_std : (M, 3) its standard deviations.
    """
    t: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    pos_std: np.ndarray
    vel_n: Optional[np.ndarray] = None
    vel_std: Optional[np.ndarray] = None

    def __len__(self):
        return len(self.t)

    def select(self, mask) -> "GnssData":
        """The epochs where ``mask`` is true."""
        pick = lambda a: None if a is None else a[mask]  # noqa: E731
        return GnssData(self.t[mask], self.lat[mask], self.lon[mask], self.h[mask], self.pos_std[mask],
                        pick(self.vel_n), pick(self.vel_std))


@dataclass
class Trajectory:
    """A navigation solution or a reference, at times ``t``.

    Position is geodetic (lat, lon [rad], h [m]), velocity NED [m/s], attitude roll,
    pitch, yaw [rad] of ``R_nb``. The optional members are standard deviations (NED
    position [m], NED velocity [m/s], attitude [rad]) and sensor-error estimates
    (gyro bias [rad/s], accelerometer bias [m/s^2], scale factors [-]).
    """
    t: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    vel_n: np.ndarray
    euler: np.ndarray
    week: int = 0
    pos_std: Optional[np.ndarray] = None
    vel_std: Optional[np.ndarray] = None
    att_std: Optional[np.ndarray] = None
    gyro_bias: Optional[np.ndarray] = None
    accel_bias: Optional[np.ndarray] = None
    gyro_scale: Optional[np.ndarray] = None
    accel_scale: Optional[np.ndarray] = None
    meta: dict = field(default_factory=dict)

    def __len__(self):
        return len(self.t)

    def to_dataframe(self):
        """This trajectory as a :class:`pandas.DataFrame`, one column per quantity with its
        unit in the name (:func:`trajectory_columns`; ``gps_week`` as integers).

        pandas is optional; without it this raises ImportError saying how to install it.
        """
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("Trajectory.to_dataframe needs pandas: pip install pandas "
                              "(or pip install 'fusion[pandas]')") from None
        cols = trajectory_columns(self)
        cols["gps_week"] = cols["gps_week"].astype(np.int64)
        return pd.DataFrame(cols)


#: the units of the exported columns: seconds per GPS week; deg, deg/h, mGal, ppm in SI
_SECONDS_PER_WEEK = 604800.0
_DEG, _DEGH, _MGAL, _PPM = np.pi / 180, np.pi / 180 / 3600, 1e-5, 1e-6


def trajectory_columns(traj) -> dict:
    """Named columns of ``traj`` (a :class:`Trajectory`) at the edges' units: ``{"name[unit]": (N,) array}``.

    GPS week and seconds of week (``t`` past the week end rolls the week over), geodetic
    position [deg, m], NED velocity [m/s], roll/pitch/yaw [deg], then whatever the
    trajectory carries: position/velocity/attitude standard deviations [m, m/s, deg],
    gyro bias [deg/h], accelerometer bias [mGal], scale factors [ppm].
    """
    t = np.asarray(traj.t, float)
    dweek = np.floor(t / _SECONDS_PER_WEEK)
    cols = {"gps_week": traj.week + dweek, "t_gps_sow[s]": t - dweek * _SECONDS_PER_WEEK,
            "lat[deg]": np.degrees(traj.lat), "lon[deg]": np.degrees(traj.lon), "h[m]": np.asarray(traj.h, float)}
    vel = np.asarray(traj.vel_n, float)
    eul = np.degrees(np.asarray(traj.euler, float))
    cols.update({f"vel_{a}[m/s]": vel[:, i] for i, a in enumerate("NED")})
    cols.update({f"{a}[deg]": eul[:, i] for i, a in enumerate(("roll", "pitch", "yaw"))})
    extra = [("pos_std", "NED", "m", 1.0), ("vel_std", "NED", "m/s", 1.0), ("att_std", ("roll", "pitch", "yaw"),
             "deg", _DEG), ("gyro_bias", "xyz", "deg/h", _DEGH), ("accel_bias", "xyz", "mGal", _MGAL),
             ("gyro_scale", "xyz", "ppm", _PPM), ("accel_scale", "xyz", "ppm", _PPM)]
    for name, axes, unit, scale in extra:
        a = getattr(traj, name, None)
        if a is not None:
            a = np.asarray(a, float) / scale
            cols.update({f"{name}_{ax}[{unit}]": a[:, i] for i, ax in enumerate(axes)})
    return cols


class Deferred:
    """A value computed on first use: ``Deferred(fn, *args, **kwargs)`` given to a
    :class:`Flight` field that accepts one (``zupt``) makes the field ``fn(*args, **kwargs)``
    from its first access on; a stage whose result only some estimators use costs nothing
    in a run that does not read it (the pipeline's graph standstills on a config). The
    value is computed once: shallow copies of the flight share it."""

    __slots__ = ("fn", "args", "kwargs", "value", "done")

    def __init__(self, fn, *args, **kwargs):
        self.fn, self.args, self.kwargs, self.value, self.done = fn, args, kwargs, None, False

    def __call__(self):
        if not self.done:
            self.value, self.done = self.fn(*self.args, **self.kwargs), True
            self.fn = self.args = self.kwargs = None          # the inputs are no longer held
        return self.value


class _Computed:
    """A dataclass field that may hold a :class:`Deferred`, evaluated (once) when read."""

    def __set_name__(self, owner, name):
        self.slot = "_" + name

    def __get__(self, obj, owner=None):
        if obj is None:
            return None                            # the dataclass default
        v = obj.__dict__.get(self.slot)
        if isinstance(v, Deferred):
            v = obj.__dict__[self.slot] = v()
        return v

    def __set__(self, obj, value):
        obj.__dict__[self.slot] = value

    @staticmethod
    def pending(obj, name: str) -> bool:
        """Whether field ``name`` of ``obj`` holds a :class:`Deferred` not yet evaluated."""
        return isinstance(obj.__dict__.get("_" + name), Deferred)


@dataclass
class Flight:
    """Everything a recorded (or simulated) flight gives an estimator.

    ``zupt`` is an optional (K, 2) array of standstill intervals [t_start, t_end] (the one
    form standstills take between stages: :mod:`fusion.standstill` finds them, every
    estimator uses them), confirmed by a slow GNSS; ``still`` the (K, 2) intervals in which
    the IMU alone looks at rest, GNSS outages included
    (:func:`fusion.standstill.imu_still_intervals`): the candidates of estimators that gate a
    standstill with their own navigation state (the EKF on a config, the online graph's
    factors in outages); ``heights`` optional height measurements ``(t, h, std)`` [s, m, m]
    (a barometer offset to GNSS, :func:`fusion.gnssprep.baro_heights`); ``meta`` holds the
    source, lever arm ``antlever`` (body, m) and anything a reader knows (sensor grade,
    time system, ``gps_week``). ``zupt`` may be given as a :class:`Deferred`, computed when
    first read (:meth:`pending` tells whether it has been).
    """
    imu: ImuData
    gnss: Optional[GnssData] = None
    truth: Optional[Trajectory] = None
    zupt: Optional[np.ndarray] = _Computed()
    meta: dict = field(default_factory=dict)
    heights: Optional[tuple] = None
    still: Optional[np.ndarray] = None

    def pending(self, name: str = "zupt") -> bool:
        """Whether field ``name`` still holds its :class:`Deferred` (not computed yet)."""
        return _Computed.pending(self, name)


def _vec3(x) -> np.ndarray:
    return np.broadcast_to(np.asarray(x, float), (3,)).copy()


@dataclass
class InitialState:
    """The initial state of every estimator (strapdown, EKF, graph): navigation state,
    sensor-error estimates and their standard deviations (SI, rad).

    ``t`` [s] the time of the state; ``lat``, ``lon`` [rad], ``h`` [m]; ``v_n`` NED [m/s];
    ``euler`` roll, pitch, yaw of ``R_nb`` [rad]. ``pos_std``/``vel_std`` are NED [m, m/s],
    ``att_std`` roll/pitch/yaw [rad] (taken as north/east/down tilt std), sensor-error std
    per body axis: ``gb_std`` [rad/s], ``ab_std`` [m/s^2], ``gs_std``, ``as_std`` [-]. The
    estimates ``gyro_bias``, ``accel_bias``, ``gyro_scale``, ``accel_scale`` are removed
    from the raw increments as KF-GINS's ``imuCompensate`` does
    (:meth:`compensate`).
    """
    t: float
    lat: float
    lon: float
    h: float
    v_n: np.ndarray
    euler: np.ndarray
    pos_std: np.ndarray
    vel_std: np.ndarray
    att_std: np.ndarray
    gb_std: np.ndarray
    ab_std: np.ndarray
    gs_std: np.ndarray
    as_std: np.ndarray
    gyro_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gyro_scale: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_scale: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def t0(self) -> float:
        """Alias of ``t`` (the strapdown's name of the initial time)."""
        return self.t

    @property
    def pos(self) -> np.ndarray:
        """(lat, lon, h) [rad, rad, m]."""
        return np.array([self.lat, self.lon, self.h], float)

    @classmethod
    def from_truth(cls, flight, pos_std, vel_std, att_std) -> "InitialState":
        """A simulated ``flight``'s true first state with the given NED sigmas [m, m/s, rad]
        and its error model's turn-on sensor-error sigmas (``meta["error_model"]``)."""
        tr, ini = flight.truth, flight.meta["error_model"].init_std()
        return cls(float(flight.imu.t0), tr.lat[0], tr.lon[0], tr.h[0], tr.vel_n[0], tr.euler[0],
                   np.asarray(pos_std, float), np.broadcast_to(np.asarray(vel_std, float), (3,)).copy(),
                   np.asarray(att_std, float), ini["gyro_bias"], ini["accel_bias"], ini["gyro_scale"],
                   ini["accel_scale"])

    @classmethod
    def from_config(cls, cfg, t: Optional[float] = None) -> "InitialState":
        """A :class:`~fusion.config.Config`'s initial state (``init_*``) at its
        ``start_time`` (or ``t``)."""
        p = np.asarray(cfg.init_pos, float)
        return cls(float(cfg.start_time if t is None else t), float(p[0]), float(p[1]), float(p[2]),
                   np.asarray(cfg.init_vel, float), np.asarray(cfg.init_att, float),
                   np.asarray(cfg.init_pos_std, float), np.asarray(cfg.init_vel_std, float),
                   np.asarray(cfg.init_att_std, float), np.asarray(cfg.init_gyro_bias_std, float),
                   np.asarray(cfg.init_accel_bias_std, float), np.asarray(cfg.init_gyro_scale_std, float),
                   np.asarray(cfg.init_accel_scale_std, float), np.asarray(cfg.init_gyro_bias, float),
                   np.asarray(cfg.init_accel_bias, float), np.asarray(cfg.init_gyro_scale, float),
                   np.asarray(cfg.init_accel_scale, float))

    def to_config(self, cfg) -> None:
        """Write this state into ``cfg``'s ``init_*`` fields and ``start_time`` (in place)."""
        cfg.start_time = float(self.t)
        cfg.init_pos = self.pos
        cfg.init_vel, cfg.init_att = np.asarray(self.v_n, float), np.asarray(self.euler, float)
        cfg.init_pos_std, cfg.init_vel_std = np.asarray(self.pos_std, float), np.asarray(self.vel_std, float)
        cfg.init_att_std = np.asarray(self.att_std, float)
        cfg.init_gyro_bias, cfg.init_accel_bias = np.asarray(self.gyro_bias, float), np.asarray(self.accel_bias, float)
        cfg.init_gyro_scale, cfg.init_accel_scale = (np.asarray(self.gyro_scale, float),
                                                     np.asarray(self.accel_scale, float))
        cfg.init_gyro_bias_std, cfg.init_accel_bias_std = (np.asarray(self.gb_std, float),
                                                           np.asarray(self.ab_std, float))
        cfg.init_gyro_scale_std, cfg.init_accel_scale_std = (np.asarray(self.gs_std, float),
                                                             np.asarray(self.as_std, float))

    def compensate(self, imu: ImuData) -> ImuData:
        """``imu`` with this state's sensor-error estimates removed (KF-GINS ``imuCompensate``):
        ``dtheta = (dtheta - b_g dt) / (1 + s_g)``, ``dvel = (dvel - b_a dt) / (1 + s_a)``;
        ``imu`` itself when they are all zero."""
        bg, ba = np.asarray(self.gyro_bias, float), np.asarray(self.accel_bias, float)
        sg, sa = np.asarray(self.gyro_scale, float), np.asarray(self.accel_scale, float)
        if not (np.any(bg) or np.any(ba) or np.any(sg) or np.any(sa)):
            return imu
        dt = imu.dt[:, None]
        return ImuData(imu.t, (imu.dtheta - bg * dt) / (1.0 + sg), (imu.dvel - ba * dt) / (1.0 + sa),
                       imu.odometer, imu.t0)


@dataclass
class StdTable:
    """The rows of a result's ``_std.txt`` (:mod:`fusion.io.navfile`) (SI, rad): ``t`` (K,), ``std`` (K, 21) NED position,
    velocity, attitude std then sensor-error std (24 with lever-arm states), ``x`` (K, 12)
    gyro bias, accel bias, gyro scale, accel scale estimates (15 with the lever arm),
    ``accepted`` / ``rejected`` measurement counts per kind."""
    t: np.ndarray
    std: np.ndarray
    x: np.ndarray
    accepted: dict = field(default_factory=dict)
    rejected: dict = field(default_factory=dict)


def sensor_table(traj: Trajectory, t_rows, accepted=None, rejected=None) -> StdTable:
    """A :class:`StdTable` sampled from ``traj`` at the first epoch after each of ``t_rows``:
    its std and sensor-error members where it has them, NaN where not."""
    idx = np.unique(np.clip(np.searchsorted(traj.t, np.asarray(t_rows, float), side="right"), 0, len(traj.t) - 1))
    K = len(idx)
    none = np.full((len(traj.t), 3), np.nan)
    x = np.column_stack([a[idx] if a is not None else none[idx] for a in
                         (traj.gyro_bias, traj.accel_bias, traj.gyro_scale, traj.accel_scale)])
    std = np.full((K, 21), np.nan)
    for j, a in enumerate((traj.pos_std, traj.vel_std, traj.att_std)):
        if a is not None:
            std[:, 3 * j:3 * j + 3] = np.asarray(a)[idx]
    return StdTable(traj.t[idx], std, x, dict(accepted or {}), dict(rejected or {}))
