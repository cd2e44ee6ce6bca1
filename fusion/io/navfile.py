"""One estimation result on disk: the KF-GINS ``.nav`` trajectory and its ``_std.txt``
companion, read and written here and nowhere else.

``OUT.nav`` (11 columns)::

    GPS week  seconds of week  lat [deg]  lon [deg]  h [m]  v_N v_E v_D [m/s]  roll pitch yaw [deg]

``OUT_std.txt`` (:func:`std_path`; one line per covariance step, smoother node or keyframe)::

    t  pos_std N E D [m]  vel_std N E D [m/s]  att_std roll pitch yaw [deg]
       gyro_bias x y z [deg/h]  accel_bias x y z [mGal]  gyro_scale x y z [ppm]
       accel_scale x y z [ppm]  and the std of those four, same units
       [with lever-arm states only: lever x y z [m]  lever_std x y z [m] (body)]

and two last comment lines with the accepted / rejected measurement counts. NaN marks what
an estimator did not compute (e.g. the free-inertial navigation has no covariance).

The two are one result: :func:`write_result` writes both to temporary files and renames
them into place together (SIGINT held off during the renames), so a ``.nav`` never sits
beside a ``_std.txt`` of another run.
"""
from __future__ import annotations

import os
import signal
import threading
from pathlib import Path
from typing import Optional

import numpy as np

from fusion.attitude import wrap_angle
from fusion.errors import InputError, NonFiniteOutputError
from fusion.io.outpath import check_output_path
from fusion.io.tablecheck import check_increasing, read_table
from fusion.io.textparse import CHUNK, atomic_write, format_blocks, format_chunks, parse_table, write_blocks
from fusion.types import StdTable, Trajectory, sensor_table  # noqa: F401 (sensor_table re-exported)

DEG = np.pi / 180.0
SECONDS_PER_WEEK = 604800.0
NAV_FMT = "%d %.6f %.11f %.11f %.5f %.6f %.6f %.6f %.8f %.8f %.8f"   #: ``.nav`` line


# --- .nav -----------------------------------------------------------------------------
def read_nav(path) -> Trajectory:
    """Read a KF-GINS ``.nav`` trajectory (11 columns).

    ``Trajectory.week`` is the first line's GPS week and ``t`` counts seconds from the
    start of that week (so a week rollover keeps ``t`` increasing). Angles become
    radians, yaw wrapped to (-pi, pi].
    """
    vals, lines, probs = read_table(path, (11,), "nav")
    week = vals[:, 0]
    bad = np.flatnonzero((week != np.round(week)) | (week < 0))
    if len(bad):
        probs.add(lines[bad[0]], f"GPS week must be a non-negative integer, got {week[bad[0]]:g}")
    week0 = int(week[0]) if np.isfinite(week[0]) else 0
    t = vals[:, 1] + (week - week0) * SECONDS_PER_WEEK
    check_increasing(t, lines, probs)
    probs.raise_first()
    euler = np.radians(vals[:, 8:11])
    euler[:, 2] = wrap_angle(euler[:, 2])
    return Trajectory(t, np.radians(vals[:, 2]), np.radians(vals[:, 3]), vals[:, 4].copy(),
                      np.ascontiguousarray(vals[:, 5:8]), euler, week=week0, meta={"source": str(path)})


def _col3(a, n, name):
    a = np.asarray(a, float)
    if a.shape != (n, 3):
        raise ValueError(f"{name} must have shape ({n}, 3), got {a.shape}")
    return a


def _refuse_non_finite(path, t, lat, lon, h, vel, euler, offset):
    ok = np.isfinite(t) & np.isfinite(lat) & np.isfinite(lon) & np.isfinite(h) & np.isfinite(vel).all(axis=1) \
        & np.isfinite(euler).all(axis=1)
    if not ok.all():
        i = int(np.argmin(ok))
        raise NonFiniteOutputError(
            f"the estimate is not finite from t = {t[i]:.6f} s (output row {offset + i + 1}); nothing written "
            "(an existing file is left as it was): the estimator diverged, check the inputs and noise settings", path)


def write_nav(path, traj: Trajectory) -> None:
    """Write ``traj`` as a KF-GINS ``.nav`` file (atomically); times past the week end roll
    the week over. The columns are computed and formatted ``CHUNK`` rows at a time. A
    non-finite value anywhere raises :class:`~fusion.errors.NonFiniteOutputError` and
    leaves ``path`` as it was.

    Writes the ``.nav`` alone: a result goes through :func:`write_result` (with its
    ``_std.txt``)."""
    write_blocks(path, _nav_blocks(path, traj), NAV_FMT, 11)


def _nav_blocks(path, traj: Trajectory, offset: int = 0):
    """The ``.nav`` columns of ``traj`` as (11, m) blocks of ``CHUNK`` rows (``path`` and
    ``offset``, the first row's number, for the non-finite error)."""
    n = len(traj.t)
    t = np.asarray(traj.t, float)
    lat, lon, h = np.asarray(traj.lat, float), np.asarray(traj.lon, float), np.asarray(traj.h, float)
    euler_all = _col3(traj.euler, n, "euler")
    vel_all = _col3(traj.vel_n, n, "vel_n")
    for a in range(0, n, CHUNK):
        s = slice(a, a + CHUNK)
        _refuse_non_finite(path, t[s], lat[s], lon[s], h[s], vel_all[s], euler_all[s], offset + a)
        ts = t[s]
        dweek = np.floor(ts / SECONDS_PER_WEEK)
        euler = np.degrees(euler_all[s])
        yaw = np.mod(euler[:, 2], 360.0)
        yaw[yaw >= 360.0 - 5e-9] = 0.0          # would print as 360.00000000
        yield np.array([traj.week + dweek, ts - dweek * SECONDS_PER_WEEK, np.degrees(lat[s]), np.degrees(lon[s]),
                        h[s], *vel_all[s].T, euler[:, 0], euler[:, 1], yaw], dtype=np.float64)


def nav_text(traj: Trajectory, path="<stream>", offset: int = 0) -> bytes:
    """The ``.nav`` rows of ``traj`` as bytes, exactly as :func:`write_nav` writes them (for
    a file written part by part, e.g. the live fixed lag's smoothed output)."""
    return b"".join(bytes(c) for c in format_blocks(_nav_blocks(path, traj, offset), NAV_FMT, 11))


# --- _std.txt -------------------------------------------------------------------------
def std_path(out_path) -> Path:
    """The companion standard-deviation file of ``out_path`` (``OUT.nav`` -> ``OUT_std.txt``)."""
    p = Path(out_path)
    return p.with_name(p.stem + "_std.txt")


def write_std(path, t, std, x, accepted, rejected):
    """Write a companion file (see the module docstring); ``std`` (K, 21) and ``x`` (K, 12),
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
    # first line: the column names, uncommented, so that
    # pandas.read_csv(path, sep=r"\s+", comment="#") reads it; the counts are comments
    with atomic_write(path) as fh:
        fh.write((" ".join(names) + "\n").encode())
        for chunk in format_chunks(cols, fmt):
            fh.write(chunk)
        fh.write(("# accepted " + " ".join(f"{k}={v}" for k, v in accepted.items()) + "\n").encode())
        fh.write(("# rejected " + " ".join(f"{k}={v}" for k, v in rejected.items()) + "\n").encode())


#: the companion file's column groups after ``t``: (name, unit, axes)
STD_GROUPS = [("pos_std", "m", "NED"), ("vel_std", "m/s", "NED"), ("att_std", "deg", ("roll", "pitch", "yaw")),
              ("bg", "deg/h", "xyz"), ("ba", "mGal", "xyz"), ("sg", "ppm", "xyz"), ("sa", "ppm", "xyz"),
              ("bg_std", "deg/h", "xyz"), ("ba_std", "mGal", "xyz"), ("sg_std", "ppm", "xyz"),
              ("sa_std", "ppm", "xyz")]


def write_table(path, table: StdTable) -> None:
    """:func:`write_std` of a :class:`StdTable`."""
    write_std(path, table.t, table.std, table.x, table.accepted, table.rejected)


# --- the pair -------------------------------------------------------------------------
def check_output(out_path) -> None:
    """Fail before any work when ``out_path`` or its companion cannot receive a result file
    (:func:`fusion.io.outpath.check_output_path`: a folder, device or FIFO, a read-only
    folder)."""
    out = Path(out_path)
    for p in (out, std_path(out)):
        check_output_path(p)


def write_result(out_path, traj: Trajectory, table: StdTable | None = None) -> Path:
    """Write one result: ``out_path`` (.nav) and :func:`std_path` (``table``, or
    ``traj.meta["std_table"]``) together.

    Both are written to temporary files in the output folder first; only when both are
    complete are they renamed into place (SIGINT held off between the renames), so an
    interrupted or failed run leaves the previous pair untouched. Without a table the
    stale companion of an earlier run is removed (it would not describe this ``.nav``).
    Returns the companion's path (or None).
    """
    out = Path(out_path)
    comp = std_path(out)
    check_output(out)
    table = table if table is not None else traj.meta.get("std_table")
    tag = f"{os.getpid()}.part"
    tmp_nav = out.with_name(f".{out.name}.{tag}")
    tmp_std = comp.with_name(f".{comp.name}.{tag}")
    try:
        write_nav(tmp_nav, traj)
        if table is not None:
            write_table(tmp_std, table)
        main = threading.current_thread() is threading.main_thread() and hasattr(signal, "pthread_sigmask")
        if main:
            old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        try:
            if table is not None:
                os.replace(tmp_std, comp)
            elif comp.exists():
                comp.unlink()
            os.replace(tmp_nav, out)
        finally:
            if main:
                signal.pthread_sigmask(signal.SIG_SETMASK, old)
    except OSError as e:
        raise InputError(f"cannot write the result: {e.strerror or e}", out) from None
    finally:
        for p in (tmp_nav, tmp_std):
            if p.exists():
                p.unlink()
    return comp if table is not None else None


#: units of the companion files: deg/h, mGal, ppm -> rad/s, m/s^2, 1; deg -> rad
_R2D, _DEGH, _MGAL, _PPM = 180.0 / np.pi, np.pi / 180.0 / 3600.0, 1e-5, 1e-6


def _numeric_table(path, ncols, header=False):
    tab = parse_table(Path(path), max(ncols), header=header)
    if tab.bad_line:
        raise InputError(f"field {tab.bad_field} is not a number: {tab.bad_text!r}", path, tab.bad_line)
    if len(tab) == 0:
        raise InputError("no data lines", path)
    n = int(tab.ncols[0])
    if n not in ncols or np.any(tab.ncols != n):
        raise InputError(f"expected {' or '.join(map(str, ncols))} columns, got {n}", path, int(tab.lines[0]))
    return tab.values[:, :n]


def read_companion(nav_path) -> tuple[Optional[dict], list]:
    """Standard deviations and sensor-error estimates written next to a ``.nav`` result.

    Returns (dict or None, notes). The dict has ``files`` and, each on its own time base,
    ``std_t`` with ``pos_std`` [m], ``vel_std`` [m/s], ``att_std`` [rad] (K, 3); ``sens_t``
    with ``gyro_bias`` [rad/s], ``accel_bias`` [m/s^2], ``gyro_scale``, ``accel_scale``
    [-] and their ``*_std`` (when the file has them).
    """
    p = Path(nav_path)
    notes, out = [], {"files": []}
    ours = p.with_name(p.stem + "_std.txt")
    kf_std = kf_err = None
    if p.name.endswith("Navresult.nav"):
        prefix = p.name[: -len("Navresult.nav")]
        kf_std, kf_err = p.with_name(prefix + "STD.txt"), p.with_name(prefix + "IMU_ERR.txt")

    def sens(v, c0, into, std=False):
        sfx = "_std" if std else ""
        into["gyro_bias" + sfx] = v[:, c0:c0 + 3] * _DEGH
        into["accel_bias" + sfx] = v[:, c0 + 3:c0 + 6] * _MGAL
        into["gyro_scale" + sfx] = v[:, c0 + 6:c0 + 9] * _PPM
        into["accel_scale" + sfx] = v[:, c0 + 9:c0 + 12] * _PPM

    try:
        if ours.is_file():
            v = _numeric_table(ours, (34,), header=True)
            out.update(std_t=v[:, 0], pos_std=v[:, 1:4], vel_std=v[:, 4:7], att_std=v[:, 7:10] / _R2D,
                       sens_t=v[:, 0])
            sens(v, 10, out)
            sens(v, 22, out, std=True)
            out["files"].append(str(ours))
        else:
            if kf_std is not None and kf_std.is_file():
                v = _numeric_table(kf_std, (22,))
                out.update(std_t=v[:, 0], pos_std=v[:, 1:4], vel_std=v[:, 4:7], att_std=v[:, 7:10] / _R2D)
                sens_std = {}
                sens(v, 10, sens_std, std=True)
                out["_sens_std"] = (v[:, 0], sens_std)
                out["files"].append(str(kf_std))
            if kf_err is not None and kf_err.is_file():
                v = _numeric_table(kf_err, (13,))
                out["sens_t"] = v[:, 0]
                sens(v, 1, out)
                out["files"].append(str(kf_err))
    except InputError as e:
        notes.append(f"companion file ignored: {e}")
        return None, notes
    ss = out.pop("_sens_std", None)
    if ss is not None and "sens_t" in out:           # KF-GINS std on the sensor-error time base
        t_std, d = ss
        for k, a in d.items():
            out[k] = np.column_stack([np.interp(out["sens_t"], t_std, a[:, j]) for j in range(3)])
    return (out if out["files"] else None), notes
