"""A wheel-speed sensor on a simulated vehicle: the forward speed of the odometer point in the
vehicle frame (:mod:`fusion.odometer`, eq. 1), with a scale error and white noise.

At an IMU interval the reading is the exact speed at the interval's midpoint (the i2Nav
odometer column is the interval mean: the two differ by ``a dt^2 / 24``), times
``1 + scale``, plus ``N(0, std^2)`` while the vehicle moves (a wheel encoder reads exactly 0
at rest, as OB_GINS's demo data do).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fusion import earth
from fusion.odometer import vehicle_velocity

#: the car's default wheel-speed sensor: the rear axle's left wheel, 0.8 m left of and
#: 0.35 m below the IMU, 0.1 % scale error (a calibrated wheel), 2 cm/s noise
CAR_ODOMETER = dict(lever=(0.0, -0.8, 0.35), scale=1e-3, std=0.02)


@dataclass
class OdometerSim:
    """Wheel-speed sensor: ``lever`` (body, m) as :class:`fusion.odometer.OdometerOptions`,
    ``scale`` [-], ``std`` [m/s]. The profiles' vehicles move along the IMU's x axis (the
    mounting angles are zero: ``bodyangle`` 0), and the IMU point has no lateral or
    vertical velocity; a lever arm with ``x = 0`` keeps the NHC nearly exact at the wheel
    (violated only by roll and pitch rates times the offsets, < 1 cm/s on the car)."""
    lever: np.ndarray = field(default_factory=lambda: np.array(CAR_ODOMETER["lever"]))
    scale: float = CAR_ODOMETER["scale"]
    std: float = CAR_ODOMETER["std"]

    @classmethod
    def of(cls, spec) -> "OdometerSim | None":
        """``None``/``False``: none; ``True``: the car's default; a dict of the fields; an OdometerSim."""
        if spec is None or spec is False:
            return None
        if spec is True:
            return cls()
        if isinstance(spec, cls):
            return spec
        return cls(**{**CAR_ODOMETER, **dict(spec)})


def wheel_speed(kin, t_end, dt, sensor: OdometerSim, rng):
    """Measured wheel speed at IMU intervals ending at ``t_end`` (seconds from the start) of
    length ``dt``; returns ``(measured, exact)`` [m/s]."""
    tm = np.clip(np.asarray(t_end, float) - 0.5 * dt, 0.0, kin.duration)
    st = kin.state(tm)
    # kinematics give w_eb_b; eq. (1) wants w_ib_b and subtracts the Earth rate itself
    w_ib = st.w_eb_b + np.einsum("nji,j->ni", st.R_eb, np.array([0.0, 0.0, earth.OMEGA_E]))
    exact = vehicle_velocity(st.R_eb, st.v_e, w_ib, np.asarray(sensor.lever, float), np.eye(3))[:, 0]
    moving = np.abs(exact) > 1e-6
    meas = exact * (1.0 + sensor.scale) + rng.standard_normal(len(exact)) * sensor.std * moving
    return meas, exact
