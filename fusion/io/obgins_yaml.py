"""OB_GINS YAML configuration -> :class:`fusion.config.Config` (SI units), and the
``odometer:`` / ``nhc:`` sections fusion reads in KF-GINS configs too.

OB_GINS's keys (its ``config/ob_gins.yaml``): ``imufile``, ``gnssfile``, ``outputpath`` (a
folder), ``starttime``, ``endtime``, ``initvel`` [m/s NED], ``initatt`` [deg], ``initgb``
[deg/h], ``initab`` [mGal], ``imudatalen``, ``imudatarate``, ``antlever``, ``odolever`` [m,
IMU forward-right-down], ``bodyangle`` [deg, the IMU in the vehicle frame: ``C_b^v``],
``odometer: {isuseodo, std: [3] m/s, srw [ppm]}``, ``imumodel: {arw [deg/sqrt(h)], vrw
[m/s/sqrt(h)], gbstd [deg/h], abstd [mGal], corrtime [h]}``, the outage keys and the
solver's own (``windows``, ``num_iterations``, ``is_outlier_culling``, ``isearth``,
``gnssthreshold``: read, checked, not used except ``isearth: false`` -> the graph without
Earth rotation). OB_GINS's ``odometer.std`` is the vehicle-velocity sigma per axis: the
first is the odometer's, the other two the NHC's (OB_GINS always uses both).

OB_GINS has no ``initpos``: it starts at the first GNSS fix at or after ``starttime``, the
IMU at the antenna minus the lever arm. fusion does the same when ``initpos`` is missing
(an optional key here), and when ``initatt`` is missing too it aligns from the data
(:func:`fusion.alignment.align_log`): :func:`fusion.pipeline.complete_initial_state`.

A file is an OB_GINS config when its top level has ``imufile`` (KF-GINS says
``imupath``): :func:`looks_like_obgins`. Bad values raise
:class:`~fusion.errors.InputError` naming the file and the key's line.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import yaml

from fusion.config import Config, ImuNoise
from fusion.errors import InputError
from fusion.earth import GRAVITY_MODELS
from fusion.io.kfgins_yaml import (DEG, DEG_PER_H, DEG_PER_SQRT_H, HOUR, M_S_PER_SQRT_H, MGAL, _bool, _compose,
                                   _path, _Section, _unknown_message, read_odometer_sections)

KNOWN_KEYS = ("imufile", "gnssfile", "outputpath", "windows", "starttime", "endtime", "num_iterations",
              "is_outlier_culling", "initpos", "initvel", "initatt", "initgb", "initab", "imudatalen", "imudatarate",
              "isearth", "antlever", "odolever", "bodyangle", "odometer", "imumodel", "isuseoutage", "outagetime",
              "outagelen", "outageperiod", "gnssthreshold", "nhc", "gravity", "ekf", "graph")
_IMUMODEL = {"arw": ("arw", DEG_PER_SQRT_H), "vrw": ("vrw", M_S_PER_SQRT_H), "gbstd": ("gb_std", DEG_PER_H),
             "abstd": ("ab_std", MGAL)}
#: OB_GINS has no scale-factor states: fusion keeps its own, held near zero by a 1 ppm initial
#: sigma (an exact zero makes the RTS smoother's P- singular)
SCALE_STD = 1e-6
#: initial sigmas OB_GINS does not have (fusion's defaults for a config without them)
DEFAULT_STD = dict(pos=np.array([0.1, 0.1, 0.2]), vel=np.full(3, 0.1), att=np.radians([0.5, 0.5, 2.0]))


def looks_like_obgins(path) -> bool:
    """A YAML mapping with a top-level ``imufile`` key (OB_GINS), not ``imupath`` (KF-GINS)."""
    try:
        root = yaml.compose(Path(path).read_text(encoding="utf-8"), Loader=yaml.SafeLoader)
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return False
    if not isinstance(root, yaml.MappingNode):
        return False
    keys = {str(k.value) for k, _ in root.value if isinstance(k, yaml.ScalarNode)}
    return "imufile" in keys and "imupath" not in keys


def load_config(path, unknown: str = "warn") -> Config:
    """Read an OB_GINS YAML config (see the module docstring).

    Returns a :class:`~fusion.config.Config` in SI units with ``odometer`` set from the
    ``odometer:`` block; ``extra["init_from_data"]`` is ``"gnss"`` without ``initpos``
    and ``"align"`` without ``initatt`` (:func:`fusion.pipeline.complete_initial_state`
    finishes it).
    """
    import warnings
    root = _compose(path)
    folder = Path(os.path.abspath(path)).parent
    top = _Section(path, root)
    imu_path = _path(top, "imufile", folder, True, True)
    gnss_path = _path(top, "gnssfile", folder, False, True)
    output_path = _path(top, "outputpath", folder, False, False)
    cols, line = top.number("imudatalen")
    if cols not in (7, 8):
        raise top.error("imudatalen", f"fusion reads 7 or 8 columns (8: the odometer speed), got {cols:g}", line)
    rate, line = top.number("imudatarate")
    if rate <= 0:
        raise top.error("imudatarate", f"must be positive [Hz], got {rate:g}", line)
    start, _ = top.number("starttime")
    end, line = top.number("endtime", required=False, default=-1.0)
    if end <= 0:
        end = np.inf                              # OB_GINS's template has 0: to the end of the data
    elif end <= start:
        raise top.error("endtime", f"{end:g} is not after starttime {start:g} (0 or -1: the end of the data)", line)
    for key in ("windows", "num_iterations", "gnssthreshold"):
        x, line = top.number(key, required=False, default=None)
        if x is not None and x <= 0:
            raise top.error(key, f"must be positive, got {x:g}", line)
    _bool(top, "is_outlier_culling", False)
    isearth, _ = _bool(top, "isearth", True)

    init_from = None
    if top.has("initpos"):
        pos = top.vector("initpos")
        if abs(pos[0]) > 90:
            raise top.error("initpos", f"latitude must be within [-90, 90] deg, got {pos[0]:g}",
                            top.node("initpos")[1])
        pos[:2] *= DEG
    else:
        pos, init_from = np.zeros(3), "gnss"
    vel = top.vector("initvel", required=False, default=np.zeros(3))
    if top.has("initatt"):
        att = top.vector("initatt", DEG)
    else:
        att, init_from = np.zeros(3), "align"
    if init_from is not None and gnss_path is None:
        raise InputError("without initpos / initatt the initial state comes from the GNSS: gnssfile is needed",
                         path, top.line)

    nnode, nline = top.node("imumodel")
    if not isinstance(nnode, yaml.MappingNode):
        raise top.error("imumodel", f"must be a mapping of {', '.join(list(_IMUMODEL) + ['corrtime'])}", nline)
    nsec = _Section(path, nnode, "imumodel.", nline)
    std = dict(scalar_ok=True, nonneg=True)
    noise_kw = {field: nsec.vector(key, scale, **std) for key, (field, scale) in _IMUMODEL.items()}
    corr, line = nsec.number("corrtime")
    if corr <= 0:
        raise nsec.error("corrtime", f"must be positive [h], got {corr:g}", line)
    noise = ImuNoise(corr_time=corr * HOUR, gs_std=np.zeros(3), as_std=np.zeros(3), **noise_kw)

    antlever = top.vector("antlever", required=False, default=np.zeros(3))
    odometer = read_odometer_sections(top, path, obgins=True)
    use_outage, line = _bool(top, "isuseoutage", False)
    outage = {}
    for key in ("outagetime", "outagelen", "outageperiod"):
        x, line = top.number(key, required=use_outage, default=0.0)
        if x < 0 or (key == "outageperiod" and use_outage and x <= 0):
            raise top.error(key, f"must be {'positive' if key == 'outageperiod' else 'non-negative'} [s], "
                                 f"got {x:g}", line)
        outage[key] = x
    gravity, line = top.value("gravity", required=False)
    gravity = "grs80" if gravity is None else gravity     # OB_GINS's normal gravity series
    if gravity not in GRAVITY_MODELS:
        raise top.error("gravity", f"must be one of {', '.join(GRAVITY_MODELS)}, got {gravity!r}", line)
    sections, section_lines = {}, {}
    for sec in ("ekf", "graph"):
        v, line = top.value(sec, required=False)
        if v is not None:
            if not isinstance(v, dict):
                raise top.error(sec, f"must be a mapping of options, got {v!r}", line)
            sections[sec] = v
            section_lines[sec] = {str(k.value): k.start_mark.line + 1 for k, _ in top.entries[sec][0].value
                                  if isinstance(k, yaml.ScalarNode)}
    if not isearth:
        sections.setdefault("graph", {}).setdefault("earth_rotation", False)
    ig = top.vector("initgb", DEG_PER_H, required=False, default=np.zeros(3), scalar_ok=True)
    ia = top.vector("initab", MGAL, required=False, default=np.zeros(3), scalar_ok=True)
    for name, line in top.unknown() + nsec.unknown():
        known = KNOWN_KEYS if "." not in name else (*_IMUMODEL, "corrtime")
        if unknown == "error":
            raise InputError(_unknown_message(name, known), path, line)
        warnings.warn(f"{path}:{line}: unknown key '{name}' ignored", stacklevel=2)
    extra = {"sections": sections, "section_lines": section_lines, "format": "obgins"}
    if init_from:
        extra["init_from_data"] = init_from
    z3 = np.zeros(3)
    return Config(imu_path=imu_path, gnss_path=gnss_path, output_path=output_path, imu_columns=int(cols),
                  imu_rate=rate, start_time=start, end_time=end, init_pos=pos, init_vel=vel, init_att=att,
                  init_pos_std=DEFAULT_STD["pos"].copy(), init_vel_std=DEFAULT_STD["vel"].copy(),
                  init_att_std=DEFAULT_STD["att"].copy(), init_gyro_bias=ig, init_accel_bias=ia,
                  init_gyro_scale=z3.copy(), init_accel_scale=z3.copy(), init_gyro_bias_std=noise.gb_std.copy(),
                  init_accel_bias_std=noise.ab_std.copy(), init_gyro_scale_std=np.full(3, SCALE_STD),
                  init_accel_scale_std=np.full(3, SCALE_STD), noise=noise, antlever=antlever, use_outage=use_outage,
                  outage_time=outage["outagetime"], outage_len=outage["outagelen"],
                  outage_period=outage["outageperiod"], gravity_model=gravity, source=Path(os.path.abspath(path)),
                  extra=extra, odometer=odometer)

