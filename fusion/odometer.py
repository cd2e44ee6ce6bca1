"""Odometer (wheel speed) and non-holonomic constraints: the options and the vehicle-frame
velocity model shared by the EKF and the graph.

A land vehicle's wheels roll without slipping sideways or leaving the road: at the
odometer point, in the *vehicle* frame ``v`` (x forward along the wheels, y right, z down),
the velocity is ``(s, 0, 0)`` with ``s`` the wheel speed (Shin 2001; Niu et al. 2007;
OB_GINS's odometer preintegration uses the same model). With the IMU body frame ``b``
mounted at the angles ``bodyangle`` (roll, pitch, yaw of ``b`` in ``v``, so
``R_vb = euler_to_dcm(bodyangle)``, OB_GINS's ``C_b^v``) and the odometer point at the
lever arm ``l_b`` from the IMU (body axes), the velocity of that point is

    v_v = R_vb (R_eb^T v_e + w_eb_b x l_b),     w_eb_b = w_ib_b - R_eb^T w_ie      (1)

The odometer measures ``e_1 . v_v`` (times ``1 + k``, ``k`` its scale error); the
non-holonomic constraint (NHC) states ``e_2 . v_v = e_3 . v_v = 0``.

The odometer speed is the 8th column of an i2Nav IMU file (``ImuData.odometer``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from fusion import earth
from fusion.attitude import euler_to_dcm
from fusion.errors import OptionError


def _vec3(name, x, nonneg=False):
    try:
        a = np.broadcast_to(np.asarray(x, float), (3,)).copy()
    except (ValueError, TypeError):
        raise OptionError(name, f"needs 3 numbers, got {x!r}") from None
    if not np.all(np.isfinite(a)):
        raise OptionError(name, f"must be finite, got {list(a)}")
    if nonneg and np.any(a < 0):
        raise OptionError(name, f"must not be negative, got {list(a)}")
    return a


@dataclass
class OdometerOptions:
    """Odometer and NHC aiding (SI units, radians).

    use_odometer : the wheel speed (``ImuData.odometer``) as a forward-velocity measurement.
    std : its noise [m/s] (one sample).
    nhc : zero lateral and vertical velocity of the odometer point (cars).
    nhc_std : their noise [m/s] (lateral, vertical; one number for both).
    lever : the odometer point from the IMU, body axes [m] (OB_GINS ``odolever``).
    bodyangle : roll, pitch, yaw of the IMU body in the vehicle frame [rad]
        (``R_vb = euler_to_dcm(bodyangle)``; OB_GINS ``bodyangle``).
    scale_std : odometer scale-factor uncertainty [-] (OB_GINS ``srw`` in ppm): not a state;
        counted as extra noise ``(scale_std * speed)^2`` on the forward row.
    dt : EKF update interval [s] (at most one update per covariance step). The graph uses
        one factor per keyframe.
    calibrate : before the run, estimate the mounting pitch and yaw and the scale factor
        from a GNSS-aided EKF pass without the odometer (:func:`calibrate`); they replace
        ``bodyangle[1:]`` and correct the speed (``fusion.pipeline.estimate``).
    """
    use_odometer: bool = True
    std: float = 0.05
    nhc: bool = True
    nhc_std: tuple = (0.1, 0.1)
    lever: np.ndarray = field(default_factory=lambda: np.zeros(3))
    bodyangle: np.ndarray = field(default_factory=lambda: np.zeros(3))
    scale_std: float = 0.0
    dt: float = 0.1
    calibrate: bool = False
    #: the calibrated scale error [-] (the speed is divided by ``1 + scale``); set by calibrate
    scale: float = 0.0

    def __post_init__(self):
        self.validate()

    def validate(self) -> "OdometerOptions":
        """Check every value; an :class:`~fusion.errors.OptionError` naming the bad one."""
        for name in ("use_odometer", "nhc", "calibrate"):
            v = getattr(self, name)
            if not isinstance(v, (bool, np.bool_)):
                raise OptionError(f"odometer.{name}", f"must be true or false, got {v!r}")
        if not (isinstance(self.scale, (int, float, np.floating)) and abs(self.scale) < 0.5):
            raise OptionError("odometer.scale", f"must be a number within +-0.5, got {self.scale!r}")
        for name in ("std", "scale_std", "dt"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not np.isfinite(v):
                raise OptionError(f"odometer.{name}", f"needs a finite number, got {v!r}")
            if v < 0 or (name in ("std", "dt") and v <= 0):
                raise OptionError(f"odometer.{name}", f"must be {'positive' if name != 'scale_std' else 'non-negative'}"
                                                      f", got {v!r}")
        ns = np.broadcast_to(np.asarray(self.nhc_std, float), (2,)) if np.size(self.nhc_std) in (1, 2) else None
        if ns is None or not np.all(np.isfinite(ns)) or np.any(ns <= 0):
            raise OptionError("nhc.std", f"needs one or two positive numbers [m/s], got {self.nhc_std!r}")
        self.nhc_std = (float(ns[0]), float(ns[1]))
        self.lever = _vec3("odometer.lever", self.lever)
        self.bodyangle = _vec3("odometer.bodyangle", self.bodyangle)
        if np.any(np.abs(self.bodyangle) > np.pi):
            raise OptionError("odometer.bodyangle", "must be within +-180 deg")
        return self

    @property
    def R_vb(self) -> np.ndarray:
        """Body to vehicle rotation ``R_vb`` (OB_GINS ``C_b^v``)."""
        return euler_to_dcm(*self.bodyangle)

    @property
    def active(self) -> bool:
        return bool(self.use_odometer or self.nhc)


def vehicle_velocity(R_eb, v_e, w_ib_b, lever_b, R_vb, omega_e: Optional[float] = None):
    """Eq. (1): the odometer point's velocity in the vehicle frame, vectorized over
    leading axes (``R_eb`` (..., 3, 3), ``v_e``, ``w_ib_b`` (..., 3)) [m/s]."""
    w_ie = np.array([0.0, 0.0, earth.OMEGA_E if omega_e is None else omega_e])
    R_be = np.swapaxes(np.asarray(R_eb, float), -1, -2)
    w_eb = np.asarray(w_ib_b, float) - np.einsum("...ij,j->...i", R_be, w_ie)
    v_b = np.einsum("...ij,...j->...i", R_be, np.asarray(v_e, float)) + np.cross(w_eb, np.asarray(lever_b, float))
    return np.einsum("ij,...j->...i", np.asarray(R_vb, float), v_b)


def calibrate(t, R_eb, v_e, w_ib_b, speed, lever_b, aided, min_speed: float = 3.0, max_rate: float = 0.05):
    """Mounting pitch and yaw and scale error of an odometer from an aided navigation
    solution: where the vehicle moves straight (speed above ``min_speed``, body rate below
    ``max_rate``) and ``aided`` (near a GNSS fix), the odometer point's body velocity
    ``u = R_eb^T v_e + w_eb x l`` (eq. 1 without ``R_vb``) points along the vehicle's x axis:
    ``R_vb^T e_1 = (cos p cos y, -sin y, sin p cos y)`` for ``bodyangle = (0, p, y)``, so
    ``y = -asin(u_y / |u|)``, ``p = atan2(u_z, u_x)`` (medians), and the scale error is the
    median of ``speed / |u| - 1``. Roll about the direction of travel is not observable this
    way (it is irrelevant to the velocity). Returns ``(pitch, yaw, scale, samples)``, or
    None with fewer than 50 samples."""
    vv = vehicle_velocity(R_eb, v_e, w_ib_b, lever_b, np.eye(3))
    n = np.linalg.norm(vv, axis=-1)
    ok = aided & (n > min_speed) & (np.linalg.norm(w_ib_b, axis=-1) < max_rate) & np.isfinite(speed) \
        & (np.asarray(speed) > min_speed)
    if np.count_nonzero(ok) < 50:
        return None
    u = vv[ok] / n[ok, None]
    yaw = float(np.median(-np.arcsin(np.clip(u[:, 1], -1, 1))))
    pitch = float(np.median(np.arctan2(u[:, 2], u[:, 0])))
    scale = float(np.median(np.asarray(speed)[ok] / n[ok] - 1.0))
    return pitch, yaw, scale, int(np.count_nonzero(ok))
