"""The one pipeline behind the ``fusion`` command, for KF-GINS configs and recorded logs alike.

Stages (each a module of its own)::

    read      fusion.io.kfgins_yaml + fusion.io.i2nav (a config), fusion.io.detect (a log)
    GNSS      fusion.gnssprep      delays, velocity noise, latency, baro heights, outages
    rest      fusion.standstill    standstill intervals -> Flight.zupt (GNSS-confirmed; a config's when first
                                   read, by a graph estimator), Flight.still (IMU only)
    align     fusion.alignment     leveling / gyrocompass / heading fit -> InitialState (logs)
    estimate  navigate | filter | filter_rts | smooth | isam2 | fixed_lag  -> Trajectory
    write     fusion.io.navfile    the .nav and its _std.txt, together

* :func:`load` ``(path, grade=None, overrides=None) -> (Flight, InitialState, Config)``;
* :func:`estimate` ``(name, flight, init, config, **opts) -> Trajectory`` (with
  ``meta["std_table"]``, the rows of the ``_std.txt``);
* :func:`fusion.io.navfile.write_result` ``(out, traj)``;
* :func:`run` all three, as the CLI does.

``overrides`` (``--set KEY=VALUE``) act the same on a config and a log: KF-GINS key names in
the file's units (``initatt=[0,0,90]`` deg, ``imunoise.arw=0.3`` deg/sqrt(h),
``isuseoutage=true``, ``outagetime=30``...), fusion's own names in SI (``init_att``,
``noise.arw`` [rad/sqrt(s)], ``use_outage``, ``outage_time``, ``start_time``...), estimator
options (``ekf.zupt=false``, ``graph.keyframe_dt=0.5``) and, for logs, the set-up knobs of
:data:`SETUP_DEFAULTS`. An unknown key or a bad value is an
:class:`~fusion.errors.OptionError` naming the key and the nearest known names.

Logs are set up from the log alone, never from its onboard reference: IMU noise and initial
sensor-error sigmas from a grade preset (:func:`fusion.sensors.preset`; default
``"consumer"``, the class of PX4 / ArduPilot boards), the window the whole log (or
``start_time`` / ``end_time``), the initial state from :func:`fusion.alignment.align_log`.
GNSS timing and noise from the log: stated receiver delays removed; else the latency behind
the IMU clock estimated (an EKF + RTS on GNSS positions only, then the lag that best matches
the receiver's velocity, :func:`fusion.gnssprep.latency_from_velocity`; 0.20 s on TestLog2).
Without stated accuracies the GNSS velocity sigma is the robust spread of velocity against
differenced positions. A barometric height becomes the EKF's height measurement
(``Flight.heights``; the GNSS vertical sigma is then widened to 20 m for the EKF: these
receivers' heights wander by tens of metres). Standstills (still IMU and slow GNSS) go to
``flight.zupt`` and drive the EKF's zero-velocity updates and the graph's standstill factors.

Graph options of every log (:data:`GRAPH_DEFAULTS`, under the ``graph`` overrides):
``scale_noise`` -- without scale-factor states (off for logs) the grade's scale sigmas count
as IMU noise per keyframe segment; scale states stay off for logs (the measurements behind
both: docs/pipeline.md, "Graph options of a log").

Where a log lacks something an estimator needs (no GNSS velocity, no standstill, a low IMU
rate, no GNSS at all) one message each goes to ``flight.meta["warnings"]`` and to the
``fusion`` logger; the run carries on.

Imports stay lean (no scipy, matplotlib or gtsam until a graph estimator or a ``graph:``
section needs it): ``fusion navigate`` pays only for numpy, numba and the modules it uses.
"""
from __future__ import annotations

import copy
import dataclasses
import logging
import time
from pathlib import Path

import numpy as np

from fusion import earth, gnssprep, standstill, strapdown
from fusion.alignment import align_log
from fusion.attitude import euler_to_dcm, quat_to_dcm
from fusion.config import Config, build_options, canonical_keys, option_aliases, suggest
from fusion.ekf.filter import EkfOptions
from fusion.ekf.run import ekf_measurements, estimate as ekf_estimate, rts_config  # noqa: F401 (ekf_measurements re-exported)
from fusion.errors import InputError, OptionError
from fusion.gnss_screen import screen_gnss
from fusion.io import navfile
from fusion.io.detect import read_log
from fusion.io.inputs import read_gnss_file, read_imu_file
from fusion.io import obgins_yaml
from fusion.io.kfgins_yaml import load_config
from fusion.odometer import calibrate
from fusion.operating_noise import floored, operating_noise
from fusion.overrides import SETUP_DEFAULTS, _finite, apply_overrides, override_names, split_overrides  # noqa: F401
from fusion.sensors import GRADE_DATASHEETS, preset
from fusion.standstill import StandstillOptions
from fusion.types import Deferred, Flight, InitialState, Trajectory

log = logging.getLogger("fusion")

#: the estimators of :func:`estimate`
ESTIMATORS = ("navigate", "filter", "filter_rts", "smooth", "isam2", "fixed_lag")
GRAPH_ESTIMATORS = {"smooth": "batch", "isam2": "isam2", "fixed_lag": "fixed_lag"}

#: graph options of every log run (see the module docstring)
GRAPH_DEFAULTS = dict(scale_noise=True, scale_states=False)
#: EKF options of every log run: standstills come from the set-up's detector (still IMU and
#: slow GNSS); MEMS accelerometer biases (20 mg) move the mechanization by ~0.2 m/s per
#: second until the filter has them, so the EKF's own drift test is widened accordingly
EKF_LOG_DEFAULTS = dict(standstill_acc_std=SETUP_DEFAULTS["standstill_acc_std"],
                        standstill_gyro_std=SETUP_DEFAULTS["standstill_gyro_std"], zupt_dvmax=0.3)


def is_config(path) -> bool:
    """A KF-GINS YAML config (by its suffix), else a log."""
    return Path(path).suffix.lower() in (".yaml", ".yml")


def _options(cfg: Config, sections: dict, base_ekf: dict | None = None, base_graph: dict | None = None,
             lines: dict | None = None):
    """The typed ``cfg.ekf``, ``cfg.graph``, ``cfg.standstill`` (one generic loader,
    :func:`fusion.config.build_options`); file:line errors for the config's own sections,
    key errors for overrides."""
    raw = (cfg.extra or {}).get("sections", {})
    src = cfg.source if raw else None
    for sec, base, classes, over in (
            ("ekf", base_ekf, (EkfOptions,), dict(gravity_model=cfg.gravity_model, earth_model=cfg.earth_model)),
            ("graph", base_graph, None, {})):
        file_part, set_part = dict(raw.get(sec, {})), sections.get(sec, {})
        if classes is None:
            if not (file_part or set_part or base):
                cfg.graph, cfg.standstill = None, StandstillOptions()
                continue
            from fusion.graph.smoother import GraphOptions
            classes = (GraphOptions, StandstillOptions)
        # old names -> new ones first (fusion.standstill's table), so that the file, --set and
        # the defaults meet under one name (and sections[sec] keeps the new names)
        aliases = option_aliases(*classes)
        file_part, ln = canonical_keys(file_part, aliases, sec, src, (lines or {}).get(sec, {}))
        set_part, _ = canonical_keys(set_part, aliases, sec)
        if sec in sections:
            sections[sec] = set_part
        objs = build_options(classes, {**(base or {}), **file_part}, sec, src if file_part else None, ln, **over)
        if set_part:                                    # --set on top: checked, key errors
            objs = _apply_set(objs, classes, set_part, sec)
        if sec == "ekf":
            cfg.ekf = objs[0]
        else:
            cfg.graph, cfg.standstill = objs
    cfg.extra.setdefault("sections", {})


def _apply_set(objs, classes, mapping, sec):
    new = build_options(classes, mapping, sec)
    names = [set(mapping) & {f.name for f in dataclasses.fields(c)} for c in classes]
    out = []
    for o, n, nw in zip(objs, names, new):
        o = dataclasses.replace(o)
        for k in n:
            setattr(o, k, getattr(nw, k))
        out.append(o)
    return tuple(out)


# --- load ------------------------------------------------------------------------------------
def _check_window(imu, t_start, t_end, where):
    a, b = float(imu.t0), float(imu.t[-1])
    if not np.isfinite(t_start) or t_start < a - 1.0 or t_start >= b:
        raise InputError(f"starttime {t_start:.3f} is outside the IMU data, which run from {a:.3f} to {b:.3f} s",
                         *where)
    if t_end <= t_start:
        raise InputError(f"endtime {t_end:.3f} is not after starttime {t_start:.3f}", *where)
    if np.isfinite(t_end) and t_end <= a:
        raise InputError(f"endtime {t_end:.3f} is before the IMU data, which run from {a:.3f} to {b:.3f} s",
                         *where)


def _warn_gnss_window(flight, t_start, t_end, msgs):
    g = flight.gnss
    if g is None or not len(g):
        return
    a, b = max(t_start, float(flight.imu.t0)), min(t_end, float(flight.imu.t[-1]))
    inside = (g.t >= a) & (g.t <= b)
    if not inside.any():
        _warn(msgs, f"all {len(g)} GNSS fixes ({g.t[0]:.3f} to {g.t[-1]:.3f} s) lie outside the IMU window "
                    f"({a:.3f} to {b:.3f} s): the run is free-inertial (check the time systems of the two files)")


def _warn(msgs: list, text: str):
    if text not in msgs:
        msgs.append(text)
        log.warning(text)


def load(path, grade: str | None = None, overrides: dict | None = None, allow_unknown_keys: bool = False):
    """Read a KF-GINS YAML config or any recorded log and prepare it for the estimators.

    Parameters
    ----------
    path : a ``.yaml`` / ``.yml`` config (:func:`fusion.io.kfgins_yaml.load_config`), or a log
        (:func:`fusion.io.detect.read_log`).
    grade : IMU grade preset of a log (:data:`fusion.sensors.GRADE_DATASHEETS`; default
        ``"consumer"``); a config has its own noise (``grade`` ignored).
    overrides : ``{key: value}`` (``--set``; see the module docstring and
        :func:`override_names`).
    allow_unknown_keys : unknown top-level config keys warn instead of failing.

    Returns
    -------
    ``(flight, init, config)``: the :class:`~fusion.types.Flight` (GNSS prepared and in
    the outages dropped, ``zupt`` standstill intervals, ``heights``, ``meta["warnings"]``,
    ``meta["setup"]``), the :class:`~fusion.types.InitialState` and the
    :class:`~fusion.config.Config` (typed ``ekf`` / ``graph`` / ``standstill`` options).

    Raises
    ------
    InputError, OptionError : bad files, keys or values (``fusion`` exits with status 2).
    """
    if is_config(path):
        return _load_config(path, overrides, allow_unknown_keys)
    return _load_log(path, grade or "consumer", overrides)


def _load_config(path, overrides, allow_unknown_keys):
    reader = obgins_yaml.load_config if obgins_yaml.looks_like_obgins(path) else load_config
    cfg = reader(path, unknown="warn" if allow_unknown_keys else "error")
    fields, sections, _ = split_overrides(overrides, log=False)
    apply_overrides(cfg, fields)
    _options(cfg, sections, lines=cfg.extra.get("section_lines"))
    msgs: list = []
    imu = read_imu_file(cfg)
    _check_window(imu, cfg.start_time, cfg.end_time, (cfg.source, None))
    gnss = read_gnss_file(cfg.gnss_path) if cfg.gnss_path is not None else None
    complete_initial_state(cfg, imu, gnss, warn=lambda text: _warn(msgs, text))   # OB_GINS: no initpos
    n_out = 0
    if gnss is not None and cfg.use_outage:
        gnss, n_out = gnssprep.drop_outages(gnss, cfg.outage_time, cfg.outage_len, cfg.outage_period)
    flight = Flight(imu, gnss, meta=dict(antlever=np.asarray(cfg.antlever, float), source=str(cfg.source),
                                         warnings=msgs, setup={}, gnss_outage_epochs=n_out, input="config"))
    _warn_gnss_window(flight, cfg.start_time, cfg.end_time, msgs)
    t1 = cfg.end_time if np.isfinite(cfg.end_time) and cfg.end_time > 0 else np.inf
    # the graph's standstills (IMU still, trimmed, confirmed by the GNSS as loaded): computed
    # when first read (a graph estimator, validate), not in a run of the EKF alone
    flight.zupt = Deferred(standstill.standstill_intervals, imu, copy.deepcopy(cfg.noise), gnss,
                           copy.deepcopy(cfg.standstill), t_start=cfg.start_time, t_end=t1,
                           lat=float(np.asarray(cfg.init_pos, float)[0]),
                           gyro_bias_std=np.maximum(np.max(cfg.noise.gb_std), np.max(cfg.init_gyro_bias_std)))
    # the IMU-only rest candidates at the EKF's detector settings, over the EKF's window: its
    # zero-velocity / zero-rate updates (in-loop gates), the online graph's gated factors
    flight.still = standstill.imu_still_intervals(imu, cfg.noise, standstill.detector_options(cfg.ekf),
                                                  t_start=cfg.start_time, t_end=t1)
    return flight, InitialState.from_config(cfg), cfg


def complete_initial_state(cfg: Config, imu, gnss, warn=lambda text: None) -> None:
    """Fill a config's missing initial state from the data, in place (``start_time`` too).

    ``extra["init_from_data"] == "gnss"`` (no ``initpos``): OB_GINS's rule, the first GNSS
    fix at or after ``starttime``, the IMU at the antenna minus ``R_nb(initatt) l``;
    ``"align"`` (no ``initatt``): :func:`fusion.alignment.align_log` on the data (leveling
    at the first standstill, heading by GNSS-velocity fit), with the config's noise.
    """
    how = (cfg.extra or {}).get("init_from_data")
    if how is None:
        return
    if gnss is None or not len(gnss):
        raise InputError("no GNSS fix to start from (initpos / initatt missing)", cfg.source)
    if how == "gnss":
        j = int(np.searchsorted(gnss.t, cfg.start_time - 1e-9))
        if j >= len(gnss):
            raise InputError(f"no GNSS fix after starttime {cfg.start_time:.3f} (initpos missing)", cfg.source)
        p_ant = earth.geodetic_to_ecef(gnss.lat[j], gnss.lon[j], gnss.h[j])
        R_en = earth.rot_ne(gnss.lat[j], gnss.lon[j]).T
        p = p_ant - R_en @ euler_to_dcm(*cfg.init_att) @ np.asarray(cfg.antlever, float)
        lat, lon, h = earth.ecef_to_geodetic(p)
        cfg.init_pos = np.array([float(lat), float(lon), float(h)])
        cfg.init_pos_std = np.maximum(np.asarray(gnss.pos_std[j], float), 1e-3)
        cfg.start_time = float(gnss.t[j])
        return
    k = SETUP_DEFAULTS
    zupt = standstill.imu_gnss_intervals(imu, gnss, standstill.setup_options(k))
    istd = dict(gyro_bias=cfg.noise.gb_std, accel_bias=cfg.noise.ab_std, gyro_scale=np.zeros(3),
                accel_scale=np.zeros(3))
    init, _ = align_log(imu, gnss, zupt, cfg.start_time, cfg.end_time, "consumer", k, cfg.noise, istd,
                        gnss_rate=1.0 / max(float(np.median(np.diff(gnss.t))), 1e-3) if len(gnss) > 1 else 1.0,
                        warn=warn)
    init.to_config(cfg)


def _load_log(path, grade, overrides):
    """A log's stages: GNSS preparation, standstills, alignment, then the config (grade
    noise, overrides, typed options), baro heights, outages and the GNSS latency."""
    if grade not in _grades():
        raise OptionError("grade", f"unknown grade {grade!r}{suggest(grade, _grades())}")
    return setup_log(read_log(path), path, grade, overrides)


def setup_log(flight: Flight, path, grade: str = "consumer", overrides: dict | None = None):
    """The set-up stages of :func:`load` for a log already read (``path`` names it in
    messages): ``(flight, init, config)``. The live estimator (:mod:`fusion.live`) runs them
    on the data received before its start."""
    fields, sections, knob_ov = split_overrides(overrides, log=True)
    knobs = {**SETUP_DEFAULTS, **knob_ov}
    if grade not in _grades():
        raise OptionError("grade", f"unknown grade {grade!r}{suggest(grade, _grades())}")
    msgs: list = []
    info: dict = {}
    flight.meta["warnings"], flight.meta["setup"], flight.meta["input"] = msgs, info, "log"
    imu = flight.imu
    model = preset(grade)
    noise, istd = model.to_noise(), model.init_std()
    t_start, t_end = _log_window(imu, fields, path)
    fields = {k: v for k, v in fields.items() if k not in ("start_time", "end_time")}

    g = _log_gnss(flight, info, msgs)
    _warn_gnss_window(flight, t_start, t_end, msgs)
    rate = float(flight.meta.get("imu_rate_median", imu.rate))
    if rate < knobs["low_imu_rate"]:
        _warn(msgs, f"IMU rate {rate:.0f} Hz is low: coning / sculling terms from two samples are coarse and "
                    f"vibration aliases; expect attitude noise")
    # standstills (IMU still and GNSS slow), then the alignment
    flight.zupt = zupt = standstill.imu_gnss_intervals(imu, g, standstill.setup_options(knobs))
    info["standstills"] = zupt.copy()
    init, ainfo = align_log(imu, g, zupt, t_start, t_end, grade, knobs, noise, istd,
                            gnss_rate=float(flight.meta.get("gnss_rate_median", 5.0)),
                            warn=lambda text: _warn(msgs, text))
    info.update(ainfo)
    # the IMU's white noise in operation (vibration), measured; a floor under the preset's
    # with the operating_noise knob (docs/online_real.md: what it does to each estimator)
    op = operating_noise(imu, t_start, t_end)
    info["operating_noise"] = dict(arw=op["arw"].copy(), vrw=op["vrw"].copy(), applied=bool(knobs["operating_noise"]))
    cfg = _log_config(path, flight, init, t_end, rate, floored(noise, op) if knobs["operating_noise"] else noise,
                      grade)
    apply_overrides(cfg, fields)
    _options(cfg, sections, base_ekf=EKF_LOG_DEFAULTS, base_graph=GRAPH_DEFAULTS)
    # the raw mappings the typed options came from (for older callers reading them)
    cfg.extra["sections"] = {"graph": {**GRAPH_DEFAULTS, **sections["graph"]}, "ekf": dict(sections["ekf"])}
    if knobs["baro"]:
        _log_baro(flight, cfg, knobs, info)
    info["t_init"] = cfg.start_time
    # at-rest detector: the bench noise, not the operating floor (vibration is not rest)
    flight.still = standstill.imu_still_intervals(imu, noise if knobs["operating_noise"] else cfg.noise)
    init = InitialState.from_config(cfg)
    if flight.gnss is not None and cfg.use_outage:
        flight.gnss, n_out = gnssprep.drop_outages(flight.gnss, cfg.outage_time, cfg.outage_len,
                                                   cfg.outage_period)
        flight.meta["gnss_outage_epochs"] = n_out
    _log_latency(flight, init, cfg, knobs["gnss_latency"], info)
    return flight, init, cfg


def _log_window(imu, fields, path):
    """``(t_start, t_end)`` of a log run: the whole log, or the ``start_time`` /
    ``end_time`` overrides (an error when outside the data)."""
    t_start = _finite(*fields["start_time"][:2]) if "start_time" in fields else float(imu.t0)
    t_end = _finite(*fields["end_time"][:2]) if "end_time" in fields else np.inf
    t_end = np.inf if t_end < 0 else t_end
    _check_window(imu, t_start, t_end, (path, None))
    return max(t_start, float(imu.t0)), t_end


def _log_gnss(flight, info, msgs):
    """GNSS preparation of a log (:mod:`fusion.gnssprep`): finite fixes, stated delays
    removed, velocity noise from the fixes; one warning for what is missing. Returns the
    prepared fixes (None without any); ``flight.gnss`` is set to them."""
    g = flight.gnss
    if g is not None and len(g):
        g = g.select(np.isfinite(g.lat) & np.isfinite(g.lon) & np.isfinite(g.h))
        g, delay = gnssprep.undelay(g, flight.meta)
        if delay is not None:
            info["gnss_delay"] = delay
        g, vstd = gnssprep.velocity_noise(g, flight.meta)
        if vstd is not None:
            info["gnss_vel_std"] = vstd
        flight.gnss = g
    if g is None or len(g) == 0:
        _warn(msgs, "no GNSS in the log: free-inertial from the initial position override (or 0, 0, 0), "
                    "heading from gyrocompassing or the 'init_att' override")
        return None
    if g.vel_n is None:
        _warn(msgs, "no GNSS velocity in the log: initial velocity and heading from differenced positions; "
                    "the estimators use positions only")
    return g


def _log_config(path, flight, init, t_end, rate, noise, grade) -> Config:
    """The :class:`~fusion.config.Config` of a log: the alignment's initial state, the
    grade's noise, the reader's lever arm."""
    antlever = np.asarray(flight.meta.get("antlever", np.zeros(3)), float)
    z3 = np.zeros(3)
    cfg = Config(imu_path=Path(path), gnss_path=None, output_path=None, imu_columns=7, imu_rate=rate,
                 start_time=init.t, end_time=t_end, init_pos=z3, init_vel=z3, init_att=z3, init_pos_std=z3,
                 init_vel_std=z3, init_att_std=z3, init_gyro_bias=z3, init_accel_bias=z3, init_gyro_scale=z3,
                 init_accel_scale=z3, init_gyro_bias_std=z3, init_accel_bias_std=z3, init_gyro_scale_std=z3,
                 init_accel_scale_std=z3, noise=noise, antlever=antlever, source=Path(path),
                 extra={"grade": grade, "sections": {}})
    init.to_config(cfg)
    return cfg


def _log_baro(flight, cfg, knobs, info):
    """The log's barometric heights as ``flight.heights`` (:func:`fusion.gnssprep.baro_heights`)."""
    heights, binfo = gnssprep.baro_heights((flight.meta.get("aux") or {}).get("baro_height"), flight.gnss,
                                           flight.meta, cfg.start_time, cfg.end_time, knobs["baro_std"],
                                           knobs["baro_rate"])
    if heights is not None:
        flight.heights = heights
        flight.meta["gnss_down_std_with_heights"] = float(knobs["gnss_down_std_with_baro"])
        info["baro"] = binfo


def _log_latency(flight, init, cfg, lat, info):
    """The GNSS latency removed when the log states no delays: ``lat`` [s], or estimated
    (``"auto"``, :func:`_estimate_latency`)."""
    if flight.gnss is None or flight.gnss.vel_n is None or "gnss_delay" in info:
        return
    if lat == "auto":
        lat = _estimate_latency(flight, init, cfg)
        info["gnss_latency_estimated"] = lat
    lat = float(lat or 0.0)
    if lat:
        flight.gnss = gnssprep.shift(flight.gnss, lat)
        info["gnss_delay"] = dict(pos=lat, vel=lat)


def _grades():
    return tuple(GRADE_DATASHEETS)


def _estimate_latency(flight, init, cfg):
    """GNSS latency behind the IMU clock [s] from the log itself: the EKF + RTS with GNSS
    positions only (its velocity then follows the IMU's timing), then
    :func:`fusion.gnssprep.latency_from_velocity`. None with too little motion."""
    g = flight.gnss
    if g is None or g.vel_n is None or len(g) < 50:
        return None
    f2 = dataclasses.replace(flight, gnss=dataclasses.replace(g, vel_n=None, vel_std=None))
    try:
        tr = estimate("filter_rts", f2, init, rts_config(cfg))   # the RTS whatever the smoother option
    except Exception:                                    # noqa: BLE001 - a helper estimate only
        return None
    return gnssprep.latency_from_velocity(g, tr)


# --- estimate --------------------------------------------------------------------------------
def _is_log(flight) -> bool:
    """A flight set up from a recorded log (its standstills and GNSS window from the set-up)."""
    return flight.meta.get("input") == "log"


#: the EKF entry under its former name here
run_filter_on = ekf_estimate


def _week(flight) -> int:
    return int(flight.meta.get("gps_week", flight.meta.get("week", 0)) or 0)


def calibrate_odometer(flight: Flight, init: InitialState, config: Config):
    """``(config with the odometer calibrated, calibration dict)``: a GNSS-aided EKF pass
    without the odometer, then :func:`fusion.odometer.calibrate` on its states within 1 s of
    a GNSS fix the run sees (mounting pitch and yaw, scale error); the config unchanged
    (``None``) when the data do not allow it (no odometer, fewer than 50 straight samples)."""
    odo = config.odometer
    imu, g = flight.imu, flight.gnss
    if imu.odometer is None or g is None or not len(g):
        return config, None
    res = ekf_estimate(flight, init, dataclasses.replace(config, odometer=None))
    k = np.clip(np.searchsorted(imu.t, res.t - 1e-9), 0, len(imu.t) - 1)
    w = imu.dtheta[k] / imu.dt[k, None]
    gt = np.asarray(g.t, float)
    j = np.clip(np.searchsorted(gt, res.t), 1, max(len(gt) - 1, 1))
    near = np.minimum(np.abs(gt[j] - res.t), np.abs(gt[j - 1] - res.t)) if len(gt) > 1 else np.abs(gt[0] - res.t)
    cal = calibrate(res.t, quat_to_dcm(res.q_eb), res.v_e, w, imu.odometer[k], odo.lever, near < 1.0)
    if cal is None:
        log.warning("odometer calibration: too few straight, GNSS-aided samples; bodyangle and scale kept")
        return config, None
    pitch, yaw, scale, n = cal
    new = dataclasses.replace(odo, bodyangle=np.array([odo.bodyangle[0], pitch, yaw]), scale=scale, calibrate=False)
    info = dict(pitch_deg=float(np.degrees(pitch)), yaw_deg=float(np.degrees(yaw)), scale=scale, samples=n)
    log.info("odometer calibration: mounting pitch %.3f deg, yaw %.3f deg, scale error %.4f (%d samples)",
             info["pitch_deg"], info["yaw_deg"], scale, n)
    return dataclasses.replace(config, odometer=new), info


def estimate(name: str, flight: Flight, init: InitialState, config: Config, **opts) -> Trajectory:
    """Run one estimator on a prepared flight (:func:`load`).

    name : ``"navigate"`` free-inertial (:func:`fusion.strapdown.navigate`, the initial
        sensor-error estimates removed, :meth:`InitialState.compensate`); ``"filter"`` the
        EKF (:func:`fusion.ekf.run_ekf`), ``"filter_rts"`` with the RTS pass
        (:func:`fusion.ekf.rts.rts_smooth`); ``"smooth"`` the batch factor graph,
        ``"isam2"``, ``"fixed_lag"`` the online graphs with causal output
        (:func:`fusion.graph.run.estimate`).
    opts : ``std_rate`` (EKF forward: at most this many ``_std.txt`` rows per second, 10;
        0: every covariance step), ``lag`` [s] (fixed lag), ``graph_options`` (replace
        ``config.graph``), ``consume`` (graph: drop ``flight.imu`` once used), ``progress``.

    Returns the :class:`~fusion.types.Trajectory` with ``meta["std_table"]`` (a
    :class:`fusion.io.navfile.StdTable`, the ``_std.txt`` rows) and ``meta["summary"]``.
    """
    if name not in ESTIMATORS:
        raise OptionError("estimator", f"unknown estimator {name!r}{suggest(name, ESTIMATORS)}")
    odo_cal = None
    if name != "navigate" and getattr(config, "odometer", None) is not None and config.odometer.calibrate:
        config, odo_cal = calibrate_odometer(flight, init, config)
    if name == "navigate":
        traj = _navigate(flight, init, config)
    elif name in ("filter", "filter_rts"):
        traj = _filter(flight, init, config, smooth=name == "filter_rts", std_rate=opts.get("std_rate", 10.0))
    else:
        from fusion.graph.run import estimate as graph_estimate
        go = opts.get("graph_options") or config.graph
        if go is None:
            from fusion.graph.smoother import GraphOptions
            go = GraphOptions()
        go = dataclasses.replace(go)
        est = GRAPH_ESTIMATORS[name]
        if est != "batch":
            go.output = "causal"
        if opts.get("lag") is not None:
            go.lag = float(opts["lag"])
        fl = copy.copy(flight)
        if _is_log(flight):
            fl.gnss = gnssprep.in_window(flight.gnss, config.start_time, config.end_time)
        if est == "batch":      # gross GNSS outliers out first: the batch has no innovation gate
            fl.gnss = screen_gnss(fl.gnss, fl.imu, lever=config.antlever).gnss
        traj = graph_estimate(fl, init, config, go, est, consume=opts.get("consume", False))
        if opts.get("consume"):
            flight.imu = None
        st = traj.meta["stats"]
        st["gnss_outage_epochs"] = flight.meta.get("gnss_outage_epochs", 0)
        st["standstills"] = flight.zupt if flight.zupt is not None else np.zeros((0, 2))
    traj.week = _week(flight)
    traj.meta.update(warnings=list(flight.meta.get("warnings", [])), setup=flight.meta.get("setup", {}))
    if odo_cal is not None:
        traj.meta["odometer_calibration"] = odo_cal
    return traj


def _navigate(flight, init, config):
    imu = init.compensate(flight.imu.slice(init.t, config.end_time))
    traj = strapdown.navigate(imu, init, earth_model=config.earth_model, gravity_model=config.gravity_model)
    t_rows = np.arange(traj.t[0], traj.t[-1] + 1e-9, 1.0) if len(traj.t) else traj.t
    traj.gyro_bias = np.broadcast_to(np.asarray(init.gyro_bias, float), (len(traj.t), 3))
    traj.accel_bias = np.broadcast_to(np.asarray(init.accel_bias, float), (len(traj.t), 3))
    traj.gyro_scale = np.broadcast_to(np.asarray(init.gyro_scale, float), (len(traj.t), 3))
    traj.accel_scale = np.broadcast_to(np.asarray(init.accel_scale, float), (len(traj.t), 3))
    traj.meta["std_table"] = navfile.sensor_table(traj, t_rows)
    traj.meta["summary"] = (f"{len(traj.t)} IMU samples, {config.earth_model} Earth, {config.gravity_model} "
                            f"gravity")
    return traj


def _filter(flight, init, config, smooth, std_rate):
    res = ekf_estimate(flight, init, config, smooth)
    if smooth:
        sm = res.smoothed
        traj = sm.trajectory(with_std=False)
        table = navfile.StdTable(sm.node_t, sm.node_std, sm.node_x, res.accepted, res.rejected)
    else:
        traj = res.trajectory(with_std=False)
        # the std file at <= std_rate: first covariance step in each 1/std_rate bin
        k = np.unique(np.floor(res.cov_t * std_rate + 1e-6), return_index=True)[1] if std_rate else slice(None)
        table = navfile.StdTable(res.cov_t[k], res.cov_std[k], res.cov_x[k], res.accepted, res.rejected)
    traj.meta.update(accepted=res.accepted, rejected=res.rejected, std_table=table, ekf_result=res)
    acc = ", ".join(f"{k} {v}" for k, v in res.accepted.items() if v)
    traj.meta["summary"] = f"{len(res.t)} IMU samples; updates: {acc or 'none'}; rejected: {res.n_rejected}"
    it = (getattr(res.smoothed, "meta", None) or {}).get("iterations") if smooth else None
    if it:
        traj.meta["summary"] += f"; smoothed by the iterated smoother (IEKS, {it} iterations)"
    return traj


# --- run: load, estimate, write ----------------------------------------------------------------
LABELS = dict(navigate="navigate (free inertial)", filter="filter", filter_rts="filter + RTS",
              smooth="batch smoother", isam2="iSAM2 (causal)", fixed_lag="fixed-lag (causal)")


class _Progress:
    """Stage progress (tqdm) on stderr when it is a terminal: read, estimate, write."""

    def __init__(self, name: str, enabled):
        import sys
        self.bar = None
        if enabled is None:
            enabled = sys.stderr.isatty()
        if enabled:
            try:
                from tqdm import tqdm
            except ImportError:                       # progress is a nicety, never a failure
                return
            self.bar = tqdm(total=3, desc=f"fusion {name}", unit="stage", leave=False, file=sys.stderr,
                            bar_format="{desc}: {n_fmt}/{total_fmt} {postfix} [{elapsed}]")

    def stage(self, text: str, done: bool = True):
        if self.bar is not None:
            self.bar.set_postfix_str(text)
            if done:
                self.bar.update(1)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def run(path, name: str, out_path, grade: str | None = None, overrides: dict | None = None,
        allow_unknown_keys: bool = False, quiet: bool = False, progress: bool | None = None,
        **opts) -> Trajectory:
    """:func:`load`, :func:`estimate` and :func:`fusion.io.navfile.write_result`: the job of
    one ``fusion`` command. Prints one summary line (stdout) unless ``quiet``; ``progress``
    (tqdm on stderr) by default only when stderr is a terminal (never with ``quiet``).
    Returns the written trajectory (``meta["t_wall"]``)."""
    t_wall = time.perf_counter()
    if name not in ESTIMATORS:
        raise OptionError("estimator", f"unknown estimator {name!r}{suggest(name, ESTIMATORS)}")
    navfile.check_output(out_path)
    log.info("%s: reading %s", name, path)
    bar = _Progress(name, False if quiet else progress)
    try:
        bar.stage("reading", done=False)
        flight, init, cfg = load(path, grade, overrides, allow_unknown_keys)
        log.info("%s: %d IMU samples, %d GNSS fixes, start %.3f s", name, len(flight.imu),
                 0 if flight.gnss is None else len(flight.gnss), init.t)
        bar.stage(f"{LABELS[name]}")
        traj = estimate(name, flight, init, cfg, consume=True, **opts)
        bar.stage("writing")
    finally:
        bar.close()
    log.info("%s: writing %s and %s", name, out_path, navfile.std_path(out_path))
    n_out = flight.meta.get("gnss_outage_epochs", 0)
    del flight
    if name in GRAPH_ESTIMATORS:
        from fusion.graph.smoother import release_heap
        release_heap()
    navfile.write_result(out_path, traj)
    wall = time.perf_counter() - t_wall
    traj.meta["t_wall"] = wall
    if "stats" in traj.meta:
        traj.meta["stats"]["t_wall"] = wall
    if not quiet:
        print(summary_line(name, path, traj, wall, n_out, cfg, opts) + f" -> {out_path}")
    return traj



def run_filter(config_path, out_path, smooth: bool = False, quiet: bool = False, std_rate: float = 10.0,
               overrides: dict | None = None, grade: str | None = None):
    """The EKF (and the RTS pass with ``smooth``) on a config or a log, written to
    ``out_path`` (.nav at IMU rate) and its ``_std.txt``: :func:`run` with ``"filter"`` /
    ``"filter_rts"``. Returns the forward :class:`~fusion.ekf.filter.EkfResult`
    (``.smoothed`` set when ``smooth``)."""
    traj = run(config_path, "filter_rts" if smooth else "filter", out_path, grade=grade, overrides=overrides,
               quiet=quiet, std_rate=std_rate)
    return traj.meta["ekf_result"]


def run_graph(config_path, out_path, estimator: str = "batch", lag: float | None = None, quiet: bool = False,
              options=None, overrides: dict | None = None, grade: str | None = None) -> Trajectory:
    """The factor graph on a config or a log, written to ``out_path`` with its ``_std.txt``:
    :func:`run` with ``estimator`` "batch", "isam2" or "fixed_lag" (``lag`` [s] overrides the
    config's ``graph: lag``; ``options`` a :class:`~fusion.graph.GraphOptions` replacing the
    config's ``graph:`` section). Returns the written :class:`~fusion.types.Trajectory`."""
    names = {"batch": "smooth", "isam2": "isam2", "fixed_lag": "fixed_lag"}
    if estimator not in names:
        raise ValueError(f"unknown estimator {estimator!r}; choose one of {tuple(names)}")
    return run(config_path, names[estimator], out_path, grade=grade, overrides=overrides, quiet=quiet, lag=lag,
               graph_options=options)


def summary_line(name, path, traj, wall, n_out, cfg, opts) -> str:
    """The one line a ``fusion`` command prints."""
    n = len(traj.t)
    label = LABELS[name]
    if name == "fixed_lag":
        lag = opts.get("lag") or (cfg.graph.lag if cfg.graph is not None else 10.0)
        label = f"fixed-lag {lag:g} s (causal)"
    msg = f"{label}: "
    if name in GRAPH_ESTIMATORS:
        st = traj.meta["stats"]
        zs = st["standstills"]
        msg += (f"{n} IMU samples, {st['keyframes']} keyframes in {wall:.2f} s ({n / max(wall, 1e-9):,.0f} samples/s)"
                + (f"; {len(zs)} standstills ({float(np.sum(zs[:, 1] - zs[:, 0])):.0f} s)" if len(zs) else "")
                + (f"; recoveries {len(st['recoveries'])}" if st.get("recoveries") else ""))
        if name != "smooth":
            la = st["latency"]
            msg += (f"\n  update latency [ms]: mean {la['mean']:.3f}, p50 {la['p50']:.3f}, p99 {la['p99']:.3f}, "
                    f"max {la['max']:.3f}")
        if traj.gyro_scale is not None and len(traj.t):
            f = lambda a: " ".join(f"{x * 1e6:.0f}" for x in a)  # noqa: E731
            msg += (f"\n  scale factors at the end [ppm]: accel {f(traj.accel_scale[-1])}, "
                    f"gyro {f(traj.gyro_scale[-1])}")
    else:
        msg += f"{traj.meta.get('summary', f'{n} epochs')} in {wall:.2f} s ({n / max(wall, 1e-9):,.0f} samples/s)"
    if n_out:
        msg += f"; {n_out} GNSS epochs dropped (outages)"
    s = traj.meta.get("setup") or {}
    if "t_init" in s:
        msg += f"; {Path(path).name}: start {s['t_init']:.3f} s, heading from {s.get('heading')}"
    return msg


# --- kept for existing callers ---------------------------------------------------------------
def read_inputs(cfg):
    """The IMU and GNSS files of a config, GNSS outages (OB_GINS keys) dropped:
    ``(imu, gnss or None, number of GNSS epochs dropped)``. (Older helper; :func:`load`
    is the pipeline's reader.)"""
    imu = read_imu_file(cfg)
    gnss = read_gnss_file(cfg.gnss_path) if cfg.gnss_path is not None else None
    n_out = 0
    if gnss is not None and cfg.use_outage:
        gnss, n_out = gnssprep.drop_outages(gnss, cfg.outage_time, cfg.outage_len, cfg.outage_period)
    return imu, gnss, n_out


def navigate(config_path, out_path, quiet: bool = False):
    """``fusion navigate CONFIG``: :func:`run` with ``"navigate"`` (thin wrapper, kept for
    existing callers). Returns the :class:`~fusion.types.Trajectory`."""
    return run(config_path, "navigate", out_path, quiet=quiet)

