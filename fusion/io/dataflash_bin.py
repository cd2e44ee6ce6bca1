"""ArduPilot DataFlash binary logs (``.bin``), read with pymavlink's ``DFReader``.

pymavlink's :class:`~pymavlink.DFReader.DFReader_binary` parses the log's ``FMT``
messages and indexes the file offset of every message by type; the records of the few
message types used here are then decoded at once with numpy from those offsets (each
``FMT`` struct string as a packed numpy dtype, its multipliers applied), not one Python
object per message.

========  =================================================================================
``IMU``   ``TimeUS`` [us log clock] (``TimeMS`` in old logs), ``I`` instance (the first one
          is used), ``GyrX..Z`` [rad/s], ``AccX..Z`` [m/s^2], body forward-right-down;
          point samples of the filtered sensor -> trapezoidal increments
``GPS``   ``Status`` (>= 3: 3-D fix), ``GMS`` [ms of GPS week], ``GWk``, ``NSats``, ``HDop``,
          ``Lat``/``Lng`` [deg], ``Alt`` [m, MSL], ``Spd`` [m/s], ``GCrs`` [deg], ``VZ``
          [m/s down]; ``GPA`` ``HAcc``/``VAcc``/``SAcc`` [m, m/s] are the accuracies when logged
``XKF1``  the onboard EKF3 (core ``C`` 0; ``NKF1``: EKF2): ``Roll``/``Pitch``/``Yaw`` [deg],
          ``VN``/``VE``/``VD`` [m/s]; ``POS`` ``Lat``/``Lng``/``Alt``: its position.
          Without them ``ATT`` (``Roll``/``Pitch``/``Yaw``) is the reference attitude.
``BARO``  ``Alt`` [m] -> ``meta["aux"]["baro_height"]``
========  =================================================================================

Times are GPS seconds of week when the fixes carry the week (``t = TimeUS / 1e6 +
median(GMS / 1000 - TimeUS / 1e6)``, receiver latency not removed), else the log clock.
The onboard EKF is another estimate, not truth: score on withheld GNSS (``fusion validate``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fusion.errors import InputError
from fusion.io import _logutil as U
from fusion.types import Flight, GnssData, Trajectory

DEG = np.pi / 180.0
HDOP_UERE = 1.5      #: m of horizontal 1-sigma per unit HDOP when GPA is not logged
MIN_POS_STD = 1.0    #: m
#: struct character -> numpy type of DFReader's FORMAT_TO_STRUCT strings
_NP = {"b": "i1", "B": "u1", "h": "<i2", "H": "<u2", "i": "<i4", "I": "<u4", "f": "<f4", "d": "<f8",
       "q": "<i8", "Q": "<u8", "e": "<f2", "4s": "S4", "16s": "S16", "64s": "S64"}


class BinLog:
    """A DataFlash log opened with pymavlink's DFReader; :meth:`table` decodes one message type."""

    def __init__(self, path):
        self.path = str(path)
        if not Path(path).is_file():
            raise InputError("no such file", path)
        try:
            from pymavlink.DFReader import DFReader_binary
        except ImportError:
            raise InputError("reading DataFlash .bin logs needs pymavlink: pip install pymavlink "
                             "(or pip install 'fusion[dataflash]')", path) from None
        try:
            self.r = DFReader_binary(self.path, zero_time_base=False)
        except Exception as e:      # pymavlink raises bare Exceptions on corrupt formats
            raise InputError(f"not a readable DataFlash log ({type(e).__name__}: {e})", path) from None
        self.buf = np.frombuffer(self.r.data_map, np.uint8)

    def has(self, name) -> bool:
        i = self.r.name_to_id.get(name)
        return i is not None and len(self.r.offsets[i]) > 0

    def table(self, name, required: bool = True):
        """All ``name`` messages as ``{column: float array}`` (multipliers applied), or None."""
        from pymavlink.DFReader import FORMAT_TO_STRUCT
        if not self.has(name):
            if required:
                raise InputError(f"no {name} messages in the log", self.path)
            return None
        i = self.r.name_to_id[name]
        fmt = self.r.formats[i]
        dt = np.dtype([(c, _NP[FORMAT_TO_STRUCT[f][0]]) for c, f in zip(fmt.columns, fmt.format)])
        offs = np.asarray(self.r.offsets[i], np.int64)
        offs = offs[offs + fmt.len <= len(self.buf)]             # a message cut off at the end
        rec = self.buf[offs[:, None] + 3 + np.arange(dt.itemsize)].copy().view(dt)[:, 0]
        out = {}
        for c, f in zip(fmt.columns, fmt.format):
            if dt[c].kind == "S":
                continue
            mul = FORMAT_TO_STRUCT[f][1]
            out[c] = rec[c].astype(float) * (mul if mul is not None else 1.0)
        return out


def _time(tab, path, name):
    if "TimeUS" in tab:
        return tab["TimeUS"] * 1e-6
    if "TimeMS" in tab:
        return tab["TimeMS"] * 1e-3
    raise InputError(f"{name} messages have no TimeUS/TimeMS column", path)


def _first_instance(tab, key="I"):
    if key not in tab:
        return tab
    k = tab[key] == np.min(tab[key])
    return {c: v[k] for c, v in tab.items()}


def _gnss(log, missing):
    g = log.table("GPS", required=False)
    if g is None:
        missing.append("GNSS")
        return None, 0.0, 0, {}
    g = _first_instance(g)
    g = {k: v[g["Status"] >= 3] for k, v in g.items()}
    if not len(g["Status"]):
        missing.append("GNSS (no 3D fix)")
        return None, 0.0, 0, {}
    tl = _time(g, log.path, "GPS")
    offset, week = 0.0, 0
    if "GMS" in g and "GWk" in g and np.all(g["GWk"] > 0):
        offset = float(np.median(g["GMS"] / 1000.0 - tl))
        week = int(np.median(g["GWk"]))
    t = tl + offset
    keep = U.strictly_increasing(t)
    g, t = {k: v[keep] for k, v in g.items()}, t[keep]
    n = len(t)
    crs = g["GCrs"] * DEG
    vel = np.column_stack([g["Spd"] * np.cos(crs), g["Spd"] * np.sin(crs), g["VZ"]])
    sh = np.maximum(MIN_POS_STD, HDOP_UERE * g["HDop"])
    pos_std, vel_std = np.column_stack([sh, sh, 2 * sh]), np.full((n, 3), U.DEFAULT_VEL_STD)
    src = f"from HDOP: N = E = max({MIN_POS_STD} m, {HDOP_UERE} m * HDOP), D = 2 N; velocity default"
    gpa = log.table("GPA", required=False)
    if gpa is not None:
        gpa = _first_instance(gpa)
        ta = _time(gpa, log.path, "GPA") + offset
        if len(ta) > 1 and np.all(np.diff(ta) > 0):
            hacc, vacc, sacc = (np.interp(t, ta, gpa[k]) for k in ("HAcc", "VAcc", "SAcc"))
            ok = (hacc > 0) & (vacc > 0) & (sacc > 0)
            pos_std[ok] = np.column_stack([hacc, hacc, vacc])[ok] / np.array([np.sqrt(2), np.sqrt(2), 1.0])
            vel_std[ok] = np.maximum(sacc[ok], 0.05)[:, None]
            src = "GPA HAcc / sqrt 2 (N, E), VAcc (D), SAcc (velocity) where logged, else HDOP"
    gnss = GnssData(t, g["Lat"] * DEG, g["Lng"] * DEG, g["Alt"].copy(), pos_std, vel, vel_std)
    meta = {**U.gnss_meta(t), "gnss_std_source": src, "gnss_velocity_source": "Spd, GCrs [deg], VZ (down)",
            "gnss_height_datum": "MSL (receiver Alt)", "gnss_sats": g["NSats"].astype(int)}
    return gnss, offset, week, meta


def _reference(log, offset, week, gnss, missing):
    """The onboard estimate: EKF3/EKF2 attitude and velocity with the POS position, or ATT."""
    ekf = next((n for n in ("XKF1", "NKF1") if log.has(n)), None)
    pos = log.table("POS", required=False)
    if ekf is not None:
        e = _first_instance(log.table(ekf), "C")
        t = _time(e, log.path, ekf) + offset
        keep = U.strictly_increasing(t)
        t = t[keep]
        eul = np.column_stack([e["Roll"], e["Pitch"], e["Yaw"]])[keep] * DEG
        vel = np.column_stack([e["VN"], e["VE"], e["VD"]])[keep]
        kind = f"onboard EKF ({ekf}: attitude, velocity"
        if pos is not None:
            tp = _time(pos, log.path, "POS") + offset
            kp = U.strictly_increasing(tp)
            lat, lon, h = (U.interp(tp[kp], pos[k][kp] * s, t) for k, s in (("Lat", DEG), ("Lng", DEG), ("Alt", 1.0)))
            kind += "; POS position)"
        else:
            lat = lon = h = np.full(len(t), np.nan)
            missing.append("reference position")
            kind += ")"
        return Trajectory(t, lat, lon, h, vel, eul, week=week, meta={"source": f"{log.path}:{ekf}", "kind": kind})
    a = log.table("ATT", required=False)
    if a is None:
        missing += ["reference attitude", "reference position", "reference velocity"]
        return None
    t = _time(a, log.path, "ATT") + offset
    keep = U.strictly_increasing(t)
    eul = np.column_stack([a["Roll"], a["Pitch"], a["Yaw"]])[keep] * DEG
    return U.attitude_reference(t[keep], eul, gnss, "nan", "onboard attitude (ATT) only", missing,
                                f"{log.path}:ATT", week)


def read_dataflash_bin(path, *, gps_time: bool = True) -> Flight:
    """Read an ArduPilot DataFlash ``.bin`` log into a :class:`~fusion.types.Flight`
    (module docstring); ``gps_time=False`` keeps the log clock and week 0."""
    log = BinLog(path)
    missing, notes, aux = [], ["lever arm unknown, zero assumed"], {}
    imu_t = _first_instance(log.table("IMU"))
    ti = _time(imu_t, log.path, "IMU")
    bad = np.flatnonzero(~(np.diff(ti) > 0))
    if len(bad):
        raise InputError(f"IMU message {bad[0] + 2}: time {ti[bad[0] + 1]:.6f} s does not increase", path)
    gnss, offset, week, gmeta = _gnss(log, missing)
    if not gps_time and gnss is not None:
        gnss = GnssData(gnss.t - offset, gnss.lat, gnss.lon, gnss.h, gnss.pos_std, gnss.vel_n, gnss.vel_std)
        offset, week = 0.0, 0
    time_system = (f"GPS seconds of week: log clock + median(GMS - TimeUS) of the fixes ({offset:.3f} s); receiver "
                   "latency not removed") if week else "log clock [s] (TimeUS / 1e6), week 0"
    imu = U.rates_to_imu(ti + offset, np.column_stack([imu_t["GyrX"], imu_t["GyrY"], imu_t["GyrZ"]]),
                         np.column_stack([imu_t["AccX"], imu_t["AccY"], imu_t["AccZ"]]), "trapezoid")
    truth = _reference(log, offset, week, gnss, missing)
    baro = log.table("BARO", required=False)
    if baro is not None:
        baro = _first_instance(baro)
        aux["baro_height"] = {"t": _time(baro, log.path, "BARO") + offset, "value": baro["Alt"], "unit": "m"}
    meta = {"format": "dataflash_bin", "source": str(path), "time_system": time_system, "gps_week": week,
            "log_to_gps_offset": offset, "increments": "trapezoid: IMU messages are filtered point samples",
            "antlever": np.zeros(3), "missing": missing, "notes": notes, "aux": aux, **U.imu_meta(imu), **gmeta}
    return Flight(imu=imu, gnss=gnss, truth=truth, meta=meta)
