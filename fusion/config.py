"""Run configuration in SI units: the KF-GINS YAML keys, converted once at the edge.

:func:`fusion.io.kfgins_yaml.load_config` reads a KF-GINS-style YAML file into a
:class:`Config`; estimators only ever see SI values (rad, m, s, rad/s, m/s^2).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np


@dataclass
class ImuNoise:
    """IMU stochastic model (memo appendix B), per axis, SI units.

    arw [rad/sqrt(s)], vrw [m/s/sqrt(s)]: white-noise densities of gyro and accelerometer;
    gb_std [rad/s], ab_std [m/s^2]: bias instability as first-order Gauss-Markov sigma;
    gs_std, as_std [-]: scale-factor Gauss-Markov sigma; corr_time [s]: correlation time.
    """
    arw: np.ndarray
    vrw: np.ndarray
    gb_std: np.ndarray
    ab_std: np.ndarray
    gs_std: np.ndarray
    as_std: np.ndarray
    corr_time: float


@dataclass
class Config:
    """One run: files, processing window, initial state and its uncertainty, IMU noise.

    Angles are radians, positions geodetic (lat, lon [rad], h [m]); ``init_*_std`` are
    standard deviations (position NED [m], velocity NED [m/s], attitude roll/pitch/yaw
    [rad], gyro bias [rad/s], accel bias [m/s^2], scales [-]). ``end_time`` is ``inf`` for
    "to the end of the IMU file" (KF-GINS ``endtime: -1``).
    """
    imu_path: Path
    gnss_path: Optional[Path]
    output_path: Optional[Path]
    imu_columns: int
    imu_rate: float
    start_time: float
    end_time: float
    init_pos: np.ndarray
    init_vel: np.ndarray
    init_att: np.ndarray
    init_pos_std: np.ndarray
    init_vel_std: np.ndarray
    init_att_std: np.ndarray
    init_gyro_bias: np.ndarray
    init_accel_bias: np.ndarray
    init_gyro_scale: np.ndarray
    init_accel_scale: np.ndarray
    init_gyro_bias_std: np.ndarray
    init_accel_bias_std: np.ndarray
    init_gyro_scale_std: np.ndarray
    init_accel_scale_std: np.ndarray
    noise: ImuNoise
    antlever: np.ndarray
    # OB_GINS-style GNSS outages: drop epochs T0 + kP ... T0 + kP + L - 1
    use_outage: bool = False
    outage_time: float = 0.0
    outage_len: float = 0.0
    outage_period: float = 0.0
    # fusion's own extensions (not KF-GINS keys)
    gravity_model: str = "wgs84"
    earth_model: str = "rotating"          # rotating | spherical | flat (memo figs 9, 7, 5)
    source: Optional[Path] = None          # the YAML file this came from
    extra: dict = field(default_factory=dict)
