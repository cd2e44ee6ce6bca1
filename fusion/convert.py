"""``fusion convert LOG --to i2nav DIR [--outage T0 LEN PERIOD]``: a recorded log as the
i2Nav files KF-GINS and OB_GINS read.

DIR receives

``imu.txt``
    IMU increments (seconds, dtheta x y z [rad], dv x y z [m/s], body forward-right-down),
    every sample of the log. KF-GINS integrates fixed-rate data: an interval longer than
    1.5 nominal intervals (a logging dropout) is split into equal sub-intervals carrying
    equal shares of its increments (the constant-rate reading of that interval), so the
    file has no gaps (``meta["split_intervals"]`` counts them).
``gnss.txt``
    the fixes fusion's set-up uses (stated receiver delays and the estimated latency
    removed, velocity noise from the log), 13 columns with NED velocity and its std where
    the log has velocity, else 7.
``config.yaml``
    a KF-GINS config (:func:`fusion.io.kfgins_yaml.write_config`) with the initial state,
    its uncertainty and the initial gyro bias from fusion's alignment, the grade's IMU
    noise, the lever arm, ``starttime`` at the aligned epoch; with ``outage`` the OB_GINS
    keys ``isuseoutage``/``outagetime``/``outagelen``/``outageperiod`` (``T0`` counted from
    ``starttime``, written as GNSS time); the EKF options of a log run as fusion's ``ekf:``
    section (KF-GINS ignores it).

What KF-GINS's formats cannot carry is left out and said in the config's header: a
barometric height (``--set baro=false`` makes the log run match) and the standstill
intervals found with the GNSS speed (the config run detects standstills from the IMU).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fusion.errors import InputError
from fusion.io.i2nav import write_gnss, write_imu
from fusion.io.kfgins_yaml import write_config
from fusion.io.textparse import atomic_write
from fusion.logsetup import setup_from_log
from fusion.pipeline import EKF_LOG_DEFAULTS
from fusion.types import ImuData

TARGETS = ("i2nav",)
#: an interval longer than this many nominal intervals is split (the config reader's gap limit)
SPLIT_ABOVE = 1.4


def set_up(path, grade, overrides, quiet):
    """The one adapter to fusion's set-up from a log: ``(flight, config, ekf option dict)``
    with the flight's GNSS already prepared (delays, latency, noise)."""
    flight, cfg = setup_from_log(path, grade, overrides, quiet=quiet)
    ekf = dict(EKF_LOG_DEFAULTS)
    ekf.update(cfg.extra.get("sections", {}).get("ekf", {}))
    return flight, cfg, ekf


def split_gaps(imu, rate: float):
    """``imu`` without gaps: each interval longer than ``SPLIT_ABOVE / rate`` becomes
    ``round(dt * rate)`` equal sub-intervals with equal shares of its increments.
    Returns (ImuData, number of intervals split)."""
    dt = imu.dt
    k = np.where(dt * rate > SPLIT_ABOVE, np.maximum(np.round(dt * rate), 2), 1).astype(np.int64)
    if np.all(k == 1):
        return imu, 0
    idx = np.repeat(np.arange(len(dt)), k)
    start = np.r_[imu.t0, imu.t[:-1]]
    j = np.arange(len(idx)) - np.repeat(np.cumsum(k) - k, k) + 1          # 1..k within each interval
    t = start[idx] + dt[idx] * j / k[idx]
    t[np.cumsum(k) - 1] = imu.t                                           # the original epochs exactly
    share = (1.0 / k[idx])[:, None]
    odo = None if imu.odometer is None else imu.odometer[idx]
    return ImuData(t, imu.dtheta[idx] * share, imu.dvel[idx] * share, odo, imu.t0), int(np.count_nonzero(k > 1))


def _ekf_section(ekf: dict) -> str:
    import yaml
    return "\n# fusion's EKF options of a log run (ignored by KF-GINS)\n" + yaml.safe_dump(
        {"ekf": {k: (list(v) if isinstance(v, tuple) else v) for k, v in ekf.items()}}, default_flow_style=None)


def convert(path, out_dir, to: str = "i2nav", grade: str = "consumer", overrides=None, outage=None,
            quiet: bool = False) -> dict:
    """Write ``path``'s log as i2Nav files and a KF-GINS config in ``out_dir`` (module docstring).

    Parameters
    ----------
    outage : optional ``(T0, LEN, PERIOD)`` [s]: GNSS withheld in ``[T0 + kP, T0 + kP + L)``
        after the aligned start (OB_GINS keys in the config).

    Returns a dict of the written paths and counts.
    """
    import dataclasses
    if to not in TARGETS:
        raise InputError(f"unknown target {to!r}; choose one of {', '.join(TARGETS)}")
    flight, cfg, ekf = set_up(path, grade, overrides, quiet)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rate = float(cfg.imu_rate)
    imu, n_split = split_gaps(flight.imu, rate)
    write_imu(out / "imu.txt", imu)
    g = flight.gnss
    gnss_path = None
    n_gnss = 0
    if g is not None and len(g):
        g = g.select((g.t > cfg.start_time - 1e-9) & (g.t <= cfg.end_time))
        if g.vel_n is not None and g.vel_std is None:
            g = dataclasses.replace(g, vel_std=np.full((len(g), 3), 0.3))
        if len(g):
            gnss_path = out / "gnss.txt"
            write_gnss(gnss_path, g)
            n_gnss = len(g)
    c = dataclasses.replace(cfg, imu_path=out / "imu.txt", gnss_path=gnss_path, output_path=out / "result.nav",
                            imu_columns=8 if imu.odometer is not None else 7)
    if outage is not None:
        t0, length, period = (float(x) for x in outage)
        if not (length > 0 and period > length):
            raise InputError(f"--outage needs LEN > 0 and PERIOD > LEN, got {length:g} {period:g}")
        c = dataclasses.replace(c, use_outage=True, outage_time=cfg.start_time + t0, outage_len=length,
                                outage_period=period)
    cfg_path = out / "config.yaml"
    write_config(cfg_path, c)
    lost = []
    if cfg.extra.get("heights") is not None:
        lost.append("the barometric heights of the log run (no KF-GINS format; --set baro=false to compare)")
    if ekf.get("zupt", True) and flight.zupt is not None and len(flight.zupt):
        lost.append(f"{len(flight.zupt)} standstill intervals found with the GNSS speed (the config run detects "
                    "standstills from the IMU alone)")
    head = (f"# converted by fusion convert from {Path(path).name} ({grade} grade); initial state from fusion's "
            f"alignment (heading: {flight.meta.get('setup', {}).get('heading')})\n")
    head += "".join(f"# not carried over: {x}\n" for x in lost)
    if n_split:
        head += f"# {n_split} IMU dropouts split into equal sub-intervals\n"
    text = head + cfg_path.read_text() + _ekf_section(ekf)
    with atomic_write(cfg_path) as fh:
        fh.write(text.encode())
    if not quiet:
        print(f"convert: {len(imu)} IMU samples ({n_split} dropouts split), {n_gnss} GNSS fixes"
              f"{' with velocity' if g is not None and g.vel_n is not None else ''}, start {cfg.start_time:.3f} s"
              + (f", outages {outage}" if outage else "") + f" -> {out}/imu.txt, gnss.txt, config.yaml")
    return dict(imu=out / "imu.txt", gnss=gnss_path, config=cfg_path, n_imu=len(imu), n_gnss=n_gnss,
                split_intervals=n_split, lost=lost)
