"""``fusion filter CONFIG.yaml --out OUT.nav [--smooth]``: the EKF from a KF-GINS config.

Outputs
-------
``OUT.nav``
    the trajectory at IMU rate (RTS-smoothed with ``smooth``), KF-GINS ``.nav`` format.
``OUT_std.txt`` (next to it, ``OUT`` without its suffix)
    one line per covariance step (forward; at most ``std_rate`` [Hz], default 10) or
    smoother node (smoothed)::

        t  pos_std N E D [m]  vel_std N E D [m/s]  att_std roll pitch yaw [deg]
           gyro_bias x y z [deg/h]  accel_bias x y z [mGal]  gyro_scale x y z [ppm]
           accel_scale x y z [ppm]  and the std of those four, same units
           [with ``estimate_lever`` only: lever x y z [m]  lever_std x y z [m] (body)]

    and a last comment line with the accepted / rejected measurement counts.

Optional ``ekf:`` section in the YAML: any :class:`~fusion.ekf.filter.EkfOptions` field
(e.g. ``zupt: false``, ``cov_every: 20``, ``gate_prob: 0``, ``estimate_lever: true`` with
``lever_std: 0.3``: the config's ``antlever`` is then the initial lever-arm estimate).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

DEG = np.pi / 180.0


def std_path(out_path) -> Path:
    """The companion standard-deviation file of ``out_path``."""
    p = Path(out_path)
    return p.with_name(p.stem + "_std.txt")


def write_std(path, t, std, x, accepted, rejected):
    """Write the companion file (see the module docstring); ``std`` (K, 21) and ``x`` (K, 12),
    or (K, 24) and (K, 15) with the lever-arm states (six more columns)."""
    conv = np.concatenate([np.ones(6), np.full(3, 1 / DEG)])
    sens = np.concatenate([np.full(3, 3600 / DEG), np.full(3, 1e5), np.full(6, 1e6)])
    cols = [np.asarray(t, float)]
    cols += list((std[:, :9] * conv).T)
    cols += list((x[:, :12] * sens).T)
    cols += list((std[:, 9:21] * sens).T)
    names = ["t[s]"] + [f"{q}_{a}[{u}]" for q, u, ax in STD_GROUPS for a in ax]
    if std.shape[1] > 21:                       # lever-arm states
        cols += list(x[:, 12:15].T)
        cols += list(std[:, 21:24].T)
        names += [f"{q}_{a}[m]" for q in ("lever", "lever_std") for a in "xyz"]
    fmt = "%.6f" + " %.6e" * (len(cols) - 1)
    # first line: the column names, uncommented, so pandas.read_csv(path, sep=r"\s+", comment="#") reads it
    from fusion.io._textparse import _format_chunks, atomic_write
    with atomic_write(path) as fh:
        fh.write((" ".join(names) + "\n").encode())
        for chunk in _format_chunks(cols, fmt):
            fh.write(chunk)
        fh.write(("# accepted " + " ".join(f"{k}={v}" for k, v in accepted.items()) + "\n").encode())
        fh.write(("# rejected " + " ".join(f"{k}={v}" for k, v in rejected.items()) + "\n").encode())


#: the companion file's column groups after ``t``: (name, unit, axes)
STD_GROUPS = [("pos_std", "m", "NED"), ("vel_std", "m/s", "NED"), ("att_std", "deg", ("roll", "pitch", "yaw")),
              ("bg", "deg/h", "xyz"), ("ba", "mGal", "xyz"), ("sg", "ppm", "xyz"), ("sa", "ppm", "xyz"),
              ("bg_std", "deg/h", "xyz"), ("ba_std", "mGal", "xyz"), ("sg_std", "ppm", "xyz"),
              ("sa_std", "ppm", "xyz")]


def run_filter(config_path, out_path, smooth: bool = False, quiet: bool = False, std_rate: float = 10.0):
    """Run the EKF (and optionally the RTS smoother) on a KF-GINS-style config.

    Reads the config (:func:`fusion.io.kfgins_yaml.load_config`: initial state and its
    ``init_*_std``, IMU noise, ``antlever``, the OB_GINS outage keys ``isuseoutage``,
    ``outagetime`` T0, ``outagelen`` L, ``outageperiod`` P which drop the GNSS epochs in
    [T0 + kP, T0 + kP + L)), the IMU and GNSS files, runs :func:`fusion.ekf.run_ekf` over
    ``(starttime, endtime]`` and writes ``out_path`` (.nav at IMU rate) and
    :func:`std_path` (std, sensor errors, measurement counts; forward: at most ``std_rate``
    lines per second, 0 for every covariance step; smoothed: every smoother node).

    Returns the forward :class:`~fusion.ekf.filter.EkfResult` (with ``.smoothed`` set to
    the :class:`~fusion.ekf.rts.SmoothedResult` when ``smooth``).
    """
    t_wall = time.perf_counter()
    from fusion.io.i2nav import write_nav
    from fusion.io.kfgins_yaml import load_config
    from fusion.ekf.filter import EkfOptions, InitialState, Measurements, run_ekf
    from fusion.pipeline import read_inputs

    cfg = load_config(config_path)
    from fusion.errors import OptionError, section_error
    try:
        opts = EkfOptions.from_dict(cfg.extra.get("sections", {}).get("ekf", {}), gravity_model=cfg.gravity_model,
                                    earth_model=cfg.earth_model)
    except OptionError as err:
        raise section_error(err, cfg, "ekf") from None
    imu, gnss, n_out = read_inputs(cfg)
    meas = Measurements.build(gnss)
    init = InitialState.from_config(cfg)
    res = run_ekf(imu, init, cfg.noise, meas, lever=cfg.antlever, options=opts, t_end=cfg.end_time,
                  store_nodes=smooth)
    res.meta["gnss_outage_epochs"] = n_out
    if smooth:
        from fusion.ekf.rts import smooth as rts_smooth
        sm = rts_smooth(res)
        res.smoothed = sm
        traj = sm.trajectory(with_std=False)
        write_std(std_path(out_path), sm.node_t, sm.node_std, sm.node_x, res.accepted, res.rejected)
    else:
        res.smoothed = None
        traj = res.trajectory(with_std=False)
        # the std file at <= std_rate: first covariance step in each 1/std_rate bin
        k = np.unique(np.floor(res.cov_t * std_rate + 1e-6), return_index=True)[1] if std_rate else slice(None)
        write_std(std_path(out_path), res.cov_t[k], res.cov_std[k], res.cov_x[k], res.accepted, res.rejected)
    write_nav(out_path, traj)
    wall = time.perf_counter() - t_wall
    if not quiet:
        n = len(res.t)
        acc = ", ".join(f"{k} {v}" for k, v in res.accepted.items() if v)
        print(f"filter{' + RTS' if smooth else ''}: {n} IMU samples in {wall:.2f} s ({n / wall:,.0f} samples/s); "
              f"updates: {acc or 'none'}; rejected: {res.n_rejected}"
              + (f"; {n_out} GNSS epochs dropped (outages)" if n_out else "") + f" -> {out_path}")
    return res
