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
        unit in the name (:func:`fusion.io.export.to_dataframe`; pandas is optional)."""
        from fusion.io.export import to_dataframe
        return to_dataframe(self)


@dataclass
class Flight:
    """Everything a recorded (or simulated) flight gives an estimator.

    ``zupt`` is an optional (K, 2) array of standstill intervals [t_start, t_end];
    ``meta`` holds the source, lever arm ``antlever`` (body, m) and anything a reader
    knows (sensor grade, time system).
    """
    imu: ImuData
    gnss: Optional[GnssData] = None
    truth: Optional[Trajectory] = None
    zupt: Optional[np.ndarray] = None
    meta: dict = field(default_factory=dict)
