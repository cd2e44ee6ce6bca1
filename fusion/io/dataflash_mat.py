"""ArduPilot DataFlash logs converted to MATLAB arrays (``TestLog2.mat``, Mission Planner's
"create matlab file"), read with :func:`scipy.io.loadmat`.

Each message type is an array ``NAME`` (one row per message) with a ``NAME_label`` cell
array naming its columns (first column ``LineNo``). Used here:

========  ================================================================================
``IMU``   ``TimeMS`` [ms log clock], ``GyrX..Z`` [rad/s], ``AccX..Z`` [m/s^2], body FRD;
          each sample is the mean over the preceding 20 ms (ArduPilot averages the
          1 kHz sensor samples between its 50 Hz updates)
``GPS``   ``Status`` (3 = 3D), ``TimeMS`` [GPS time of week, ms], ``Week``, ``NSats``,
          ``HDop``, ``Lat``/``Lng`` [deg], ``RelAlt``, ``Alt`` [m, MSL as reported by the
          receiver], ``Spd`` [m/s], ``GCrs`` [deg], ``VZ`` [m/s, positive down: it
          correlates with -d(Alt)/dt], ``T`` [ms log clock]
``ATT``   ``TimeMS``, ``Roll``, ``Pitch``, ``Yaw`` [deg]: the onboard DCM attitude
``NTUN``  ``Arspd`` [m/s], ``Alt`` [m baro]; ``MAG`` ``MagX..Z`` and ``OfsX..Z`` [milligauss]
``PARM``  parameter names and values -> ``meta["params"]``
========  ================================================================================

Conversions
-----------
* Time: the GPS messages carry GPS week and time of week, so times are GPS seconds of week
  (``gps_time=True``): ``t = TimeMS / 1000 + offset`` with ``offset`` the median of
  ``TOW - T`` over the fixes (a constant shift of the log clock; the receiver latency is not
  removed). ``Trajectory.week`` and ``meta["gps_week"]`` hold the week. ``gps_time=False``
  keeps the log clock (s) and week 0.
* IMU: interval means -> increments ``w dt`` over the intervals ending at each sample.
* GNSS: status >= 3; velocity NED ``(Spd cos GCrs, Spd sin GCrs, VZ)``; no accuracy in the
  log, so 1-sigma ``N = E = max(1 m, 1.5 m * HDOP)``, ``D = 2 N``, velocity 0.3 m/s
  (``meta["gnss_std_source"]``). Height is ``Alt`` (MSL; no geoid model is applied).
* Reference: ``ATT`` only. Its position and velocity are NaN (``ref_position="nan"``) or the
  GNSS fixes interpolated (``"gnss"``); ``meta["missing"]`` says which.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fusion.errors import InputError
from fusion.io import _logutil as U
from fusion.types import Flight, GnssData

DEG = np.pi / 180.0
HDOP_UERE = 1.5      #: m of horizontal 1-sigma per unit HDOP
MIN_POS_STD = 1.0    #: m


class _Mat:
    def __init__(self, path):
        from scipy.io import loadmat
        self.path = str(path)
        if not Path(path).is_file():
            raise InputError("no such file", path)
        try:
            self.m = loadmat(path)
        except Exception as e:  # scipy raises ValueError/TypeError/MatReadError on bad files
            raise InputError(f"not a readable MATLAB file ({type(e).__name__}: {e})", path) from None

    def has(self, name):
        return name in self.m and f"{name}_label" in self.m

    def table(self, name, cols, required=True):
        """Columns ``cols`` (by label) of message array ``name`` as a dict of float arrays."""
        if not self.has(name):
            if required:
                raise InputError(f"required array {name} (and {name}_label) missing", self.path)
            return None
        labels = [str(np.ravel(x)[0]) if np.size(x) else "" for x in np.ravel(self.m[f"{name}_label"])]
        a = np.asarray(self.m[name])
        if a.ndim != 2 or a.shape[1] != len(labels):
            raise InputError(f"array {name} has shape {a.shape} but {name}_label names {len(labels)} columns",
                             self.path)
        out = {}
        for c in cols:
            if c not in labels:
                raise InputError(f"array {name} has no column {c!r} (columns: {', '.join(labels)})", self.path)
            out[c] = a[:, labels.index(c)].astype(float)
        bad = [c for c in cols if not np.isfinite(out[c]).all()]
        if bad:
            i = int(np.flatnonzero(~np.isfinite(out[bad[0]]))[0])
            raise InputError(f"array {name} row {i + 1}: column {bad[0]} is not finite", self.path)
        return out

    def params(self):
        if "PARM" not in self.m:
            return {}
        out = {}
        for row in np.asarray(self.m["PARM"]):
            try:
                out[str(np.ravel(row[0])[0])] = float(np.ravel(row[1])[0])
            except (IndexError, TypeError, ValueError):
                continue
        return out


def _increasing(t, path, name):
    bad = np.flatnonzero(~(np.diff(t) > 0))
    if len(bad):
        raise InputError(f"array {name} row {bad[0] + 2}: time {t[bad[0] + 1]:.3f} s does not increase", path)


def read_dataflash_mat(path, *, gps_time: bool = True, ref_position: str = "nan") -> Flight:
    """Read a DataFlash ``.mat`` log into a :class:`~fusion.types.Flight` (see module docstring)."""
    if ref_position not in ("nan", "gnss"):
        raise ValueError(f"ref_position must be 'nan' or 'gnss', got {ref_position!r}")
    mat = _Mat(path)
    missing, notes, aux = [], ["lever arm unknown, zero assumed"], {}

    imu_t = mat.table("IMU", ["TimeMS", "GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ"])
    ti_log = imu_t["TimeMS"] / 1000.0
    _increasing(ti_log, mat.path, "IMU")

    g = mat.table("GPS", ["Status", "TimeMS", "Week", "NSats", "HDop", "Lat", "Lng", "Alt", "Spd", "GCrs", "VZ", "T"],
                  required=False)
    offset, week = 0.0, 0
    time_system = "log clock [s] (TimeMS / 1000), week 0"
    gnss, gmeta = None, {}
    if g is not None:
        fix = g["Status"] >= 3
        g = {k: v[fix] for k, v in g.items()}
        if len(g["T"]) == 0:
            missing.append("GNSS (no 3D fix)")
            g = None
    else:
        missing.append("GNSS")
    if g is not None:
        if gps_time and np.all(g["Week"] > 0):
            offset = float(np.median(g["TimeMS"] - g["T"])) / 1000.0
            week = int(np.median(g["Week"]))
            time_system = ("GPS seconds of week: log clock + median(GPS TOW - log time) of the fixes "
                           f"({offset:.3f} s); receiver latency not removed")
        tg = g["T"] / 1000.0 + offset
        keep = U.strictly_increasing(tg)
        g = {k: v[keep] for k, v in g.items()}
        tg = tg[keep]
        n = len(tg)
        sh = np.maximum(MIN_POS_STD, HDOP_UERE * g["HDop"])
        crs = g["GCrs"] * DEG
        vel = np.column_stack([g["Spd"] * np.cos(crs), g["Spd"] * np.sin(crs), g["VZ"]])
        gnss = GnssData(tg, g["Lat"] * DEG, g["Lng"] * DEG, g["Alt"].copy(), np.column_stack([sh, sh, 2 * sh]),
                        vel, np.full((n, 3), U.DEFAULT_VEL_STD))
        gmeta = {**U.gnss_meta(tg),
                 "gnss_std_source": (f"from HDOP: N = E = max({MIN_POS_STD} m, {HDOP_UERE} m * HDOP), D = 2 N; "
                                     f"velocity default {U.DEFAULT_VEL_STD} m/s"),
                 "gnss_velocity_source": "Spd, GCrs [deg], VZ (down)", "gnss_height_datum": "MSL (receiver Alt)",
                 "gnss_sats": g["NSats"].astype(int), "gnss_hdop": g["HDop"].copy()}

    t = ti_log + offset
    imu = U.rates_to_imu(t, np.column_stack([imu_t["GyrX"], imu_t["GyrY"], imu_t["GyrZ"]]),
                         np.column_stack([imu_t["AccX"], imu_t["AccY"], imu_t["AccZ"]]), "rectangle")

    truth = None
    a = mat.table("ATT", ["TimeMS", "Roll", "Pitch", "Yaw"], required=False)
    if a is not None:
        ta = a["TimeMS"] / 1000.0 + offset
        keep = U.strictly_increasing(ta)
        ta = ta[keep]
        eul = np.column_stack([a["Roll"], a["Pitch"], a["Yaw"]])[keep] * DEG
        truth = U.attitude_reference(ta, U.interp_angles(ta, eul, ta), gnss, ref_position,
                                     "onboard DCM attitude (ATT) only", missing, f"{mat.path}:ATT", week)
    else:
        missing += ["reference attitude", "reference position", "reference velocity"]

    nt = mat.table("NTUN", ["TimeMS", "Arspd", "Alt"], required=False) if mat.has("NTUN") else None
    if nt is not None:
        aux["airspeed"] = {"t": nt["TimeMS"] / 1000.0 + offset, "value": nt["Arspd"], "unit": "m/s"}
        aux["baro_height"] = {"t": nt["TimeMS"] / 1000.0 + offset, "value": nt["Alt"], "unit": "m"}
    mg = mat.table("MAG", ["TimeMS", "MagX", "MagY", "MagZ", "OfsX", "OfsY", "OfsZ"], required=False) \
        if mat.has("MAG") else None
    if mg is not None:
        m = np.column_stack([mg["MagX"] + mg["OfsX"], mg["MagY"] + mg["OfsY"], mg["MagZ"] + mg["OfsZ"]])
        aux["mag"] = {"t": mg["TimeMS"] / 1000.0 + offset, "value": 1e-3 * m,
                      "unit": "gauss, body FRD (raw + offsets, ArduPilot convention)"}

    meta = {"format": "dataflash_mat", "source": str(path), "time_system": time_system, "gps_week": week,
            "log_to_gps_offset": offset, "increments": "rectangle: ArduPilot IMU samples are 20 ms means",
            "antlever": np.zeros(3), "missing": missing, "notes": notes, "aux": aux,
            "params": mat.params(), **U.imu_meta(imu), **gmeta}
    return Flight(imu=imu, gnss=gnss, truth=truth, meta=meta)
