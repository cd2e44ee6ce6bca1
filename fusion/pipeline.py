"""End-to-end jobs behind the ``fusion`` command: files in, files out.

Imports stay lean (no scipy, matplotlib or gtsam): ``fusion navigate`` pays only for
numpy, numba and the modules it uses.
"""
from __future__ import annotations

import time

import numpy as np


def _compensate_imu(imu, cfg):
    """Remove the config's initial IMU error estimates, as KF-GINS's ``imuCompensate``:
    ``dtheta = (dtheta - b_g dt) / (1 + s_g)``, ``dvel = (dvel - b_a dt) / (1 + s_a)``."""
    bg, ba = np.asarray(cfg.init_gyro_bias, float), np.asarray(cfg.init_accel_bias, float)
    sg, sa = np.asarray(cfg.init_gyro_scale, float), np.asarray(cfg.init_accel_scale, float)
    if not (np.any(bg) or np.any(ba) or np.any(sg) or np.any(sa)):
        return imu
    from fusion.types import ImuData
    dt = imu.dt[:, None]
    return ImuData(imu.t, (imu.dtheta - bg * dt) / (1.0 + sg), (imu.dvel - ba * dt) / (1.0 + sa),
                   imu.odometer, imu.t0)


def read_inputs(cfg):
    """The IMU and GNSS files of a config, GNSS outages (OB_GINS keys) dropped.

    Returns ``(imu, gnss or None, number of GNSS epochs dropped)``.
    """
    from fusion.io.inputs import read_gnss_file, read_imu_file      # eco: rate CSV, RTKLIB .pos, NMEA
    from fusion.metrics import outage_mask
    imu = read_imu_file(cfg)
    gnss = read_gnss_file(cfg.gnss_path) if cfg.gnss_path is not None else None
    n_out = 0
    if gnss is not None and cfg.use_outage:
        drop = outage_mask(gnss.t, cfg.outage_time, cfg.outage_len, cfg.outage_period)
        n_out = int(np.count_nonzero(drop))
        gnss = gnss.select(~drop)
    return imu, gnss, n_out


def navigate(config_path, out_path, quiet: bool = False):
    """Free-inertial navigation over a KF-GINS-style config's time window.

    Reads the config (:func:`fusion.io.kfgins_yaml.load_config`) and its IMU file
    (:func:`fusion.io.i2nav.read_imu`), starts from ``init_pos``/``init_vel``/``init_att``
    at ``start_time``, integrates the samples ending in ``(start_time, end_time]`` with the
    strapdown mechanization (:func:`fusion.strapdown.navigate`; the config's
    ``earth_model`` and ``gravity_model``, the initial IMU bias and scale estimates
    removed) and writes the trajectory as a ``.nav`` file (:func:`fusion.io.i2nav.write_nav`).

    Returns the :class:`~fusion.types.Trajectory`. Unless ``quiet``, prints one line:
    samples, wall time, samples per second and the output path.
    """
    t_wall = time.perf_counter()
    from fusion.io.kfgins_yaml import load_config
    from fusion.io.i2nav import write_nav
    from fusion import strapdown

    cfg = load_config(config_path)
    from fusion.io.inputs import read_imu_file                       # eco: i2Nav or rate CSV
    imu = read_imu_file(cfg)
    imu = imu.slice(cfg.start_time, cfg.end_time)
    imu = _compensate_imu(imu, cfg)
    init = dict(t0=float(cfg.start_time), lat=float(cfg.init_pos[0]), lon=float(cfg.init_pos[1]),
                h=float(cfg.init_pos[2]), v_n=np.asarray(cfg.init_vel, float),
                euler=np.asarray(cfg.init_att, float))
    traj = strapdown.navigate(imu, init, earth_model=cfg.earth_model, gravity_model=cfg.gravity_model)
    write_nav(out_path, traj)
    wall = time.perf_counter() - t_wall
    if not quiet:
        n = len(traj.t)
        print(f"navigate: {n} IMU samples in {wall:.2f} s ({n / wall:,.0f} samples/s), "
              f"{cfg.earth_model} Earth, {cfg.gravity_model} gravity -> {out_path}")
    return traj
