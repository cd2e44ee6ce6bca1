"""``--set KEY=VALUE``: one vocabulary for configs and logs, every key and value checked.

* KF-GINS key names in the file's units: ``initatt=[0,0,90]`` [deg], ``imunoise.arw=0.3``
  [deg/sqrt(h)], ``initgyrbias`` [deg/h], ``isuseoutage=true``, ``outagetime=30`` [s], ...
  (:data:`KFGINS_NAMES`, the units of :mod:`fusion.io.kfgins_yaml`);
* fusion's own :class:`~fusion.config.Config` names in SI: ``init_att`` [rad],
  ``noise.arw`` [rad/sqrt(s)], ``start_time``, ``use_outage``, ``outage_time``, ...
  (:data:`FUSION_NAMES`);
* estimator options ``ekf.<option>`` / ``graph.<option>`` (or whole ``ekf`` / ``graph``
  mappings), checked by :func:`fusion.config.build_options`;
* for logs, the set-up knobs of :data:`SETUP_DEFAULTS`;
* odometer / NHC aiding ``odometer.<key>`` / ``nhc.<key>`` in the config's units
  (:data:`ODOMETER_KEYS`: ``odometer.std=0.05`` [m/s], ``odometer.srw`` [ppm],
  ``odometer.lever`` [m], ``odometer.bodyangle`` [deg], ``odometer.dt`` [s],
  ``odometer.isuseodo``, ``nhc.std`` [m/s], ``nhc.enable``): a key of a block switches it on
  (unless ``isuseodo`` / ``enable`` is false).

An unknown key or a bad value is an :class:`~fusion.errors.OptionError` naming the key and
the nearest known names (:func:`difflib.get_close_matches`).
"""
from __future__ import annotations

import logging

import numpy as np

from fusion.config import Config, suggest
from fusion.earth import GRAVITY_MODELS
from fusion.errors import OptionError
from fusion.io.kfgins_yaml import _INIT_ERR, _INIT_ERR_STD, _NOISE, DEG, EARTH_MODELS, HOUR
from fusion.odometer import OdometerOptions
from fusion.standstill import SETUP_ALIASES, SETUP_STANDSTILL

#: set-up knobs of a log (overridable through ``overrides`` with these names; the old
#: ``static_acc_std``, ``static_gyro_std``, ``static_vmax`` are aliases of the
#: ``standstill_*`` ones, :data:`fusion.standstill.SETUP_ALIASES`)
SETUP_DEFAULTS = dict(
    static_min=2.0,          # shortest static stretch at the start used for leveling [s]
    static_search=30.0,      # a static stretch beginning this soon after the start is "at the start" [s]
    # the standstill detector (fusion.standstill.imu_gnss_intervals; StandstillOptions names):
    # standstill_vmax GNSS speed [m/s] below which a still IMU is a standstill,
    # standstill_acc_std [m/s^2] / standstill_gyro_std [rad/s] moving-variance thresholds (1 s window)
    **SETUP_STANDSTILL,
    level_window=1.0,        # leveling window when not static [s]
    move_speed=2.0,          # GNSS speed that counts as moving [m/s] ...
    move_hold=3.0,           # ... for this long [s]
    heading_window=30.0,     # heading fit over this much motion [s]
    heading_dt=1.0,          # velocity-increment windows of the fit [s]
    heading_min_dv=5.0,      # least summed |dv| for the fit to be trusted [m/s]
    low_imu_rate=100.0,      # below this IMU rate [Hz] warn about coning / sculling
    gnss_latency="auto",     # GNSS delay [s] behind the IMU clock; "auto": estimated when the log states none
    baro=True,               # use the log's barometric height (offset to GNSS at the start) as height
    baro_std=1.0,            # its sigma [m]
    baro_rate=5.0,           # at most this many baro heights per second
    gnss_down_std_with_baro=20.0,  # GNSS vertical sigma [m] when the baro gives the height
    operating_noise=False,   # floor the preset's ARW / VRW at the log's own (fusion.operating_noise)
)

log_ = logging.getLogger("fusion")
_VEC3 = ("init_pos", "init_vel", "init_att", "init_pos_std", "init_vel_std", "init_att_std", "init_gyro_bias",
         "init_accel_bias", "init_gyro_scale", "init_accel_scale", "init_gyro_bias_std", "init_accel_bias_std",
         "init_gyro_scale_std", "init_accel_scale_std", "antlever")
_NOISE_FIELDS = ("arw", "vrw", "gb_std", "ab_std", "gs_std", "as_std", "corr_time")
#: KF-GINS key -> (fusion name, scale to SI; None: latitude / longitude in degrees)
KFGINS_NAMES = dict(
    starttime=("start_time", 1.0), endtime=("end_time", 1.0), initpos=("init_pos", None),
    initvel=("init_vel", 1.0), initatt=("init_att", DEG), initposstd=("init_pos_std", 1.0),
    initvelstd=("init_vel_std", 1.0), initattstd=("init_att_std", DEG), antlever=("antlever", 1.0),
    isuseoutage=("use_outage", 1.0), outagetime=("outage_time", 1.0), outagelen=("outage_len", 1.0),
    outageperiod=("outage_period", 1.0), gravity=("gravity_model", 1.0), earth_model=("earth_model", 1.0),
    **{k: (f, s) for k, (f, s, _) in _INIT_ERR.items()},
    **{k: (f, s) for k, (f, s, _, _) in _INIT_ERR_STD.items()},
    **{f"imunoise.{k}": (f"noise.{f}", s) for k, (f, s, _) in _NOISE.items()},
    **{"imunoise.corrtime": ("noise.corr_time", HOUR)},
)
FUSION_NAMES = (("start_time", "end_time", "use_outage", "outage_time", "outage_len", "outage_period",
                 "gravity_model", "earth_model") + _VEC3 + tuple(f"noise.{f}" for f in _NOISE_FIELDS))


#: ``--set`` keys of the odometer / NHC blocks -> (OdometerOptions field, scale to SI; None: a switch)
ODOMETER_KEYS = {"odometer.isuseodo": ("use_odometer", None), "odometer.std": ("std", 1.0),
                 "odometer.srw": ("scale_std", 1e-6), "odometer.lever": ("lever", 1.0),
                 "odometer.bodyangle": ("bodyangle", DEG), "odometer.dt": ("dt", 1.0),
                 "odometer.calibrate": ("calibrate", None),
                 "nhc.enable": ("nhc", None), "nhc.std": ("nhc_std", 1.0)}


def override_names(log: bool = True) -> list:
    """Every ``--set`` key (without the ``ekf.`` / ``graph.`` options)."""
    return sorted(set(FUSION_NAMES) | set(KFGINS_NAMES) | set(ODOMETER_KEYS)
                  | (set(SETUP_DEFAULTS) if log else set()))


def apply_odometer(cfg: Config, items: dict) -> None:
    """``cfg.odometer`` with the ``odometer.*`` / ``nhc.*`` overrides ``items`` applied
    (:data:`ODOMETER_KEYS`; a key of a block switches it on unless its switch is false);
    bad values are an :class:`~fusion.errors.OptionError` naming the key."""
    import dataclasses
    if not items:
        return
    o = cfg.odometer if cfg.odometer is not None else OdometerOptions(use_odometer=False, nhc=False)
    kw = {}
    for block, switch in (("odometer.", "use_odometer"), ("nhc.", "nhc")):
        if any(k.startswith(block) for k in items):
            kw[switch] = True
    for key, v in items.items():
        field, scale = ODOMETER_KEYS[key]
        if scale is None:
            if not (isinstance(v, bool) or v in (0, 1)):
                raise OptionError(key, f"must be true or false, got {v!r}")
            kw[field] = bool(v)
        elif field in ("lever", "bodyangle"):
            kw[field] = _finite(key, v, 3) * scale
        elif field == "nhc_std":
            x = _finite(key, v, 2, scalar_ok=True)
            kw[field] = (float(x[0]), float(x[1]))
        else:
            kw[field] = _finite(key, v) * scale
    try:
        cfg.odometer = dataclasses.replace(o, **kw)
    except OptionError as e:
        key = {"odometer.std": "odometer.std", "nhc.std": "nhc.std", "odometer.scale_std": "odometer.srw"}.get(
            e.key, e.key)
        raise OptionError(key, e.problem) from None
    if not cfg.odometer.active:
        cfg.odometer = None


def _unknown(key: str, log: bool):
    if key == "earth_rotation":
        return OptionError(key, "earth_rotation is a graph option: use graph.earth_rotation "
                                "(in a config: 'graph:' then 'earth_rotation: false' under it)")
    names = override_names(log) + (sorted(SETUP_ALIASES) if log else []) + ["ekf.<option>", "graph.<option>"]
    hint = suggest(key, names, SETUP_ALIASES if log else None)
    if not log and SETUP_ALIASES.get(key, key) in SETUP_STANDSTILL:
        name = SETUP_ALIASES.get(key, key)
        return OptionError(key, f"a log set-up knob: on a config the detectors are set by ekf.{name} "
                                f"(the EKF) and graph.{name} (the graph)")
    if not hint and not log and key in SETUP_DEFAULTS:
        return OptionError(key, "a log set-up knob: it has no meaning for a config")
    return OptionError(key, f"unknown key{hint or ' (see fusion.pipeline.override_names())'}")


def _finite(key, v, n=None, nonneg=False, scalar_ok=False):
    """``v`` as floats: a number, or ``n`` numbers (a number for all axes with ``scalar_ok``)."""
    def bad(what):
        return OptionError(key, f"{what}, got {v!r}")
    try:
        if isinstance(v, bool) or v is None or isinstance(v, dict):
            raise TypeError
        x = np.asarray([float(a) for a in v] if isinstance(v, (list, tuple)) else float(v), float)
    except (TypeError, ValueError):
        raise bad("needs a number" if n is None else f"needs {n} numbers") from None
    if n is None and x.ndim:
        raise bad("needs one number")
    if n is not None:
        if x.ndim == 0 and scalar_ok:
            x = np.full(n, float(x))
        elif x.shape != (n,):
            raise bad(f"needs {n} numbers" + (" (or one for all axes)" if scalar_ok else ""))
    if not np.all(np.isfinite(x)):
        raise bad("needs finite numbers")
    if nonneg and np.any(x < 0):
        raise bad("must not be negative")
    return x if n is not None else float(x)


def _set_value(cfg: Config, name: str, v, key: str, scale):
    """Set fusion field ``name`` of ``cfg`` from the override ``key=v`` (``scale`` to SI)."""
    nonneg = name.endswith("_std") or name.startswith("noise.")
    if name == "use_outage":
        if not (isinstance(v, bool) or v in (0, 1)):
            raise OptionError(key, f"must be true or false, got {v!r}")
        cfg.use_outage = bool(v)
    elif name in ("gravity_model", "earth_model"):
        allowed = GRAVITY_MODELS if name == "gravity_model" else EARTH_MODELS
        if v not in allowed:
            raise OptionError(key, f"must be one of {', '.join(allowed)}, got {v!r}")
        setattr(cfg, name, v)
    elif name.startswith("noise."):
        f = name.split(".", 1)[1]
        if f == "corr_time":
            x = _finite(key, v) * scale
            if x <= 0:
                raise OptionError(key, f"must be positive, got {v!r}")
        else:
            x = _finite(key, v, 3, nonneg=True, scalar_ok=True) * scale
        setattr(cfg.noise, f, x)
    elif name in _VEC3:
        x = _finite(key, v, 3, nonneg=nonneg, scalar_ok=name.endswith("_std"))
        if scale is None:                                   # KF-GINS initpos: deg, deg, m
            if abs(x[0]) > 90:
                raise OptionError(key, f"latitude must be within [-90, 90] deg, got {x[0]:g}")
            x = x * np.array([DEG, DEG, 1.0])
        else:
            x = x * scale
            if name == "init_pos" and abs(x[0]) > np.pi / 2:
                raise OptionError(key, f"latitude must be within [-pi/2, pi/2] rad, got {x[0]:g}")
        setattr(cfg, name, x)
    else:                                                   # times and outage numbers [s]
        x = _finite(key, v) * scale
        if name == "end_time" and x < 0:
            x = np.inf
        elif name.startswith("outage") and x < 0:
            raise OptionError(key, f"must not be negative [s], got {v!r}")
        setattr(cfg, name, x)


def split_overrides(overrides: dict | None, log: bool):
    """``(fields, sections, knobs)``: ``{fusion name: (key, value, scale)}``, ``{"ekf": {},
    "graph": {}}`` option mappings and the log set-up knobs, every key checked
    (:class:`~fusion.errors.OptionError` with the nearest names for an unknown one)."""
    fields, sections, knobs = {}, {"ekf": {}, "graph": {}}, {}
    written = {}                                      # knob -> its old name as given (messages)
    for key, v in (overrides or {}).items():
        key = str(key).strip()
        if key in ("ekf", "graph"):
            if not isinstance(v, dict):
                raise OptionError(key, f"needs a mapping of options, got {v!r}")
            sections[key].update(v)
        elif key.startswith(("ekf.", "graph.")):
            sec, name = key.split(".", 1)
            sections[sec][name] = v
        elif key in KFGINS_NAMES:
            name, scale = KFGINS_NAMES[key]
            fields[name] = (key, v, scale)
        elif key in FUSION_NAMES:
            fields[key] = (key, v, 1.0)
        elif key in ODOMETER_KEYS:
            fields.setdefault("odometer", {})[key] = v
        elif log and key in SETUP_ALIASES:
            new = SETUP_ALIASES[key]
            log_.warning("%s is deprecated: use %s (same meaning)", key, new)
            if new in knobs and knobs[new] != v:
                raise OptionError(new, f"given twice, as {new} and as {key} ({knobs[new]!r} and {v!r}): keep one")
            knobs[new] = v
            written[new] = key
        elif log and key in SETUP_DEFAULTS:
            if key in knobs and key in SETUP_STANDSTILL and knobs[key] != v:
                old = next(a for a, b in SETUP_ALIASES.items() if b == key)
                raise OptionError(key, f"given twice, as {old} and as {key} ({knobs[key]!r} and {v!r}): keep one")
            knobs[key] = v
        else:
            raise _unknown(key, log)
    for k, v in knobs.items():
        if k == "gnss_latency" and v == "auto":
            continue
        if k in ("baro", "operating_noise"):
            if not (isinstance(v, bool) or v in (0, 1)):
                raise OptionError(k, f"must be true or false, got {v!r}")
            continue
        x = _finite(written.get(k, k), v, nonneg=k != "gnss_latency")
        if k in ("static_min", "level_window", "move_hold", "heading_window", "heading_dt", "baro_rate") and x <= 0:
            raise OptionError(k, f"must be positive, got {v!r}")
        knobs[k] = x
    return fields, sections, knobs


def apply_overrides(cfg: Config, fields: dict) -> None:
    """Set the checked override ``fields`` (:func:`split_overrides`) on ``cfg`` (in place)."""
    for name, item in fields.items():
        if name == "odometer":
            apply_odometer(cfg, item)
            continue
        key, v, scale = item
        _set_value(cfg, name, v, key, scale)
    if cfg.use_outage and not cfg.outage_period > 0:
        raise OptionError("outageperiod", f"must be positive with outages on, got {cfg.outage_period:g}")
    if not cfg.end_time > cfg.start_time:
        raise OptionError("endtime", f"{cfg.end_time:g} is not after starttime {cfg.start_time:g}")
