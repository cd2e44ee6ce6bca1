"""The i2Nav text formats of KF-GINS and OB_GINS: IMU increments, GNSS positions, ``.nav``.

All three are whitespace-separated numbers, one epoch per line, times in seconds of
the GPS week:

* IMU file (7 or 8 columns): ``t  dtheta_x dtheta_y dtheta_z [rad]  dv_x dv_y dv_z [m/s]
  [odometer speed m/s]``, body frame forward-right-down, increments over the interval
  ending at ``t``.
* GNSS file (7 or 13 columns): ``t  lat lon [deg]  h [m, ellipsoidal]  std_N std_E std_D [m]``
  and optionally ``vN vE vD [m/s]  std_vN std_vE std_vD [m/s]``.
* ``.nav`` trajectory (11 columns): ``week  t  lat lon [deg]  h [m]  vN vE vD [m/s]
  roll pitch yaw [deg]``, yaw written in [0, 360) like KF-GINS.

Readers skip blank lines and lines starting with ``#`` or ``%`` and raise
:class:`~fusion.errors.InputError` naming the file, the 1-based line and the problem
(non-numeric or non-finite field, wrong column count, time not increasing, an IMU gap,
a non-positive GNSS standard deviation, no data, and physically impossible values: an IMU
sample beyond :data:`MAX_RATE_DEG_S` or :data:`MAX_ACCEL`, a latitude outside +-90 deg, a
longitude outside +-360 deg, a height or speed beyond :data:`MAX_HEIGHT` / :data:`MAX_SPEED`).
A last row that seems cut inside its last number (no line end, a shorter last field than
the row before) is read with a warning. Writers are atomic: an error never leaves a
half-written file nor touches an existing one; :func:`write_nav` refuses a non-finite
row (:class:`~fusion.errors.NonFiniteOutputError`): no estimator ever writes NaN.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from fusion.errors import InputError
from fusion.io.navfile import read_nav, write_nav  # noqa: F401 (re-exported: the .nav format's home is navfile)
from fusion.io.tablecheck import check_finite, check_increasing, check_positive, check_range, read_table
from fusion.io.textparse import write_columns
from fusion.types import GnssData, ImuData

SECONDS_PER_WEEK = 604800.0

IMU_FMT = "%.6f" + " %.12e" * 6                    #: 7-column IMU line
IMU_ODO_FMT = IMU_FMT + " %.6f"                    #: 8-column IMU line (odometer)
NAV_FMT = "%d %.6f %.11f %.11f %.5f %.6f %.6f %.6f %.8f %.8f %.8f"   #: ``.nav`` line
_GNSS_POS_FMT = "%.6f %.11f %.11f %.5f"

#: Physical limits of an IMU sample: the mean angular rate [deg/s] and specific force
#: [m/s^2] over its interval. Gyro ranges of navigation, tactical and MEMS IMUs end at
#: 300-4000 deg/s and accelerometer ranges at 10-200 g (~100-2000 m/s^2); a sample beyond
#: 1e4 of either is a corrupt record (gun-hardened IMUs beyond 1000 g are not supported).
MAX_RATE_DEG_S = 1e4
MAX_ACCEL = 1e4
MAX_HEIGHT = 1e7          #: |ellipsoidal height| of a GNSS fix [m] (LEO and below)
MAX_SPEED = 2e4           #: |GNSS velocity| [m/s] (orbital speed is 7.8 km/s)


# --- the IMU's physical checks -----------------------------------------------------
_ROWS = 1 << 16   #: rows per block of :func:`_within`


def _within(vals, bound) -> bool:
    """True if every field is finite and ``|vals[:, j]| <= bound[j]``: one vectorised pass
    over the table, ``_ROWS`` rows at a time into one reused buffer (NaN fails the test)."""
    bound = np.asarray(bound, float)
    buf = np.empty((min(_ROWS, len(vals)), vals.shape[1]))
    ok = np.empty(buf.shape, bool)
    for a in range(0, len(vals), _ROWS):
        blk = vals[a:a + _ROWS]
        m = len(blk)
        np.abs(blk, out=buf[:m])
        np.less_equal(buf[:m], bound, out=ok[:m])
        if not ok[:m].all():
            return False
    return True


def _imu_bound(ncol, nominal):
    """Per-column bound on |field| under which no IMU sample is non-finite or beyond
    :data:`MAX_RATE_DEG_S` / :data:`MAX_ACCEL` over ``nominal`` seconds, with a 1e-12
    margin so that a sample at the limit itself goes to the exact check."""
    big = np.finfo(float).max
    rate = MAX_RATE_DEG_S * nominal * np.pi / 180 * (1 - 1e-12)
    accel = MAX_ACCEL * nominal * (1 - 1e-12)
    return np.array([big, rate, rate, rate, accel, accel, accel, big][:ncol])


def _check_imu_physical(vals, nominal, lines, probs):
    """Problem at the first IMU sample whose mean rate or specific force over the nominal
    interval exceeds :data:`MAX_RATE_DEG_S` / :data:`MAX_ACCEL`."""
    for cols, limit, what, unit, scale in ((slice(1, 4), MAX_RATE_DEG_S, "angular rate", "deg/s", 180 / np.pi),
                                          (slice(4, 7), MAX_ACCEL, "specific force", "m/s^2", 1.0)):
        inc = np.abs(vals[:, cols])
        bad = np.flatnonzero((inc.max(axis=1) * scale > limit * nominal) & np.isfinite(inc).all(axis=1))
        if len(bad):
            i = bad[0]
            j = int(np.argmax(inc[i]))
            probs.add(lines[i], f"{what} {inc[i, j] * scale / nominal:.3g} {unit} (field {cols.start + j + 1}: "
                                f"{vals[i, cols.start + j]:.6g} over {nominal:.6g} s) is beyond any IMU "
                                f"({limit:g} {unit}): a corrupt sample")


def _col3(a, n, name):
    a = np.asarray(a, float)
    if a.shape != (n, 3):
        raise ValueError(f"{name} must have shape ({n}, 3), got {a.shape}")
    return a


# --- IMU ------------------------------------------------------------------------------
def read_imu(path, columns: Optional[int] = None, rate: Optional[float] = None, *,
             max_gap: Optional[float] = 1.5) -> ImuData:
    """Read an i2Nav IMU increments file.

    Parameters
    ----------
    path : the text file (7 columns, or 8 with odometer speed).
    columns : expected column count (KF-GINS ``imudatalen``); None accepts 7 or 8.
    rate : nominal sample rate [Hz] (KF-GINS ``imudatarate``); None uses the median
        interval. The file's median interval must agree with it within 10 %.
    max_gap : an interval longer than ``max_gap`` nominal intervals is an error;
        None accepts gaps.

    Returns
    -------
    ImuData with ``t0 = t[0] - 1/rate``.
    """
    if columns is not None and columns not in (7, 8):
        raise ValueError(f"IMU column count must be 7 or 8, got {columns}")
    if rate is not None and not rate > 0:
        raise ValueError(f"IMU rate must be positive, got {rate}")
    vals, lines, probs = read_table(path, (columns,) if columns else (7, 8), "IMU", finite=False)
    t = vals[:, 0]
    dt = check_increasing(t, lines, probs, "IMU epoch")
    med = float(np.median(dt)) if len(dt) else np.nan
    nominal = 1.0 / rate if rate else med
    # one vectorised pass: a table within the bounds has no non-finite field and no impossible
    # sample; any other goes through the exact checks, and the earliest problem wins
    clean = not probs.found and nominal > 0 and _within(vals, _imu_bound(vals.shape[1], nominal))
    if not clean:
        check_finite(vals, lines, probs)
        if nominal > 0:
            _check_imu_physical(vals, nominal, lines, probs)
    probs.raise_first()
    if len(t) < 2 and rate is None:
        raise InputError("a single IMU sample and no rate: cannot tell its interval", path)
    if len(dt):
        if abs(med / nominal - 1.0) > 0.1:
            raise InputError(f"median IMU interval {med:.6g} s ({1 / med:.6g} Hz) does not match "
                             f"the rate {rate:g} Hz", path)
        if max_gap is not None:
            gaps = np.flatnonzero(dt > max_gap * nominal)
            if len(gaps):
                i = gaps[0]
                raise InputError(f"gap of {dt[i]:.6g} s in the IMU data after line {lines[i]} "
                                 f"(nominal interval {nominal:.6g} s)", path, int(lines[i + 1]))
    odo = np.ascontiguousarray(vals[:, 7]) if vals.shape[1] == 8 else None
    return ImuData(t.copy(), np.ascontiguousarray(vals[:, 1:4]), np.ascontiguousarray(vals[:, 4:7]),
                   odo, float(t[0] - nominal))


def write_imu(path, imu: ImuData) -> None:
    """Write ``imu`` as an i2Nav IMU file (8 columns when it has odometer speed)."""
    n = len(imu.t)
    cols = [np.asarray(imu.t, float), *_col3(imu.dtheta, n, "dtheta").T, *_col3(imu.dvel, n, "dvel").T]
    if imu.odometer is not None:
        cols.append(np.asarray(imu.odometer, float).reshape(n))
    write_columns(path, cols, IMU_ODO_FMT if imu.odometer is not None else IMU_FMT)


# --- GNSS -----------------------------------------------------------------------------
def read_gnss(path) -> GnssData:
    """Read an i2Nav GNSS position file (7 columns) or its velocity extension (13).

    Latitude and longitude are converted to radians; every standard deviation must be
    positive.
    """
    vals, lines, probs = read_table(path, (7, 13), "GNSS")
    check_increasing(vals[:, 0], lines, probs)
    std_cols = [4, 5, 6] + ([10, 11, 12] if vals.shape[1] == 13 else [])
    check_positive(vals, std_cols, lines, probs, "standard deviation")
    check_range(vals, 1, -90.0, 90.0, lines, probs, "latitude", "deg")
    check_range(vals, 2, -360.0, 360.0, lines, probs, "longitude", "deg")
    check_range(vals, 3, -MAX_HEIGHT, MAX_HEIGHT, lines, probs, "height", "m")
    if vals.shape[1] == 13:
        for c, name in ((7, "north"), (8, "east"), (9, "down")):
            check_range(vals, c, -MAX_SPEED, MAX_SPEED, lines, probs, f"{name} velocity", "m/s")
    probs.raise_first()
    c = lambda a, b: np.ascontiguousarray(vals[:, a:b])  # noqa: E731
    vel, vel_std = (c(7, 10), c(10, 13)) if vals.shape[1] == 13 else (None, None)
    return GnssData(vals[:, 0].copy(), np.radians(vals[:, 1]), np.radians(vals[:, 2]), vals[:, 3].copy(),
                    c(4, 7), vel, vel_std)


def write_gnss(path, gnss: GnssData) -> None:
    """Write ``gnss`` as an i2Nav GNSS file (13 columns when it has velocity)."""
    n = len(gnss.t)
    pos_std = _col3(gnss.pos_std, n, "pos_std")
    cols = [gnss.t, np.degrees(gnss.lat), np.degrees(gnss.lon), gnss.h, *pos_std.T]
    stds = [pos_std]
    if gnss.vel_n is not None:
        if gnss.vel_std is None:
            raise ValueError("GNSS velocity needs vel_std to be written")
        vel_std = _col3(gnss.vel_std, n, "vel_std")
        cols += [*_col3(gnss.vel_n, n, "vel_n").T, *vel_std.T]
        stds.append(vel_std)
    # micrometre decimals, or exponent notation if that would round a std to (near) zero
    std_fmt = " %.6e" * 3 if any(np.any(s < 1e-3) for s in stds) else " %.6f" * 3
    fmt = _GNSS_POS_FMT + std_fmt + ("" if gnss.vel_n is None else " %.6f" * 3 + std_fmt)
    write_columns(path, cols, fmt)
