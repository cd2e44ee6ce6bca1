"""Run configuration in SI units: the KF-GINS YAML keys, converted once at the edge.

:func:`fusion.io.kfgins_yaml.load_config` reads a KF-GINS-style YAML file into a
:class:`Config`; estimators only ever see SI values (rad, m, s, rad/s, m/s^2).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from fusion.errors import InputError, OptionError


@dataclass
class ImuNoise:
    """IMU stochastic model (memo appendix B), per axis, SI units.

    arw [rad/sqrt(s)], vrw [m/s/sqrt(s)]: white-noise densities of gyro and accelerometer;
    gb_std [rad/s], ab_std [m/s^2]: bias instability as first-order Gauss-Markov sigma;
    gs_std, as_std [-]: scale-factor Gauss-Markov sigma; corr_time [s]: correlation time.
    """
    arw: np.ndarray
    vrw: np.ndarray
    gb_std: np.ndarray
    ab_std: np.ndarray
    gs_std: np.ndarray
    as_std: np.ndarray
    corr_time: float


@dataclass
class Config:
    """One run: files, processing window, initial state and its uncertainty, IMU noise.

    Angles are radians, positions geodetic (lat, lon [rad], h [m]); ``init_*_std`` are
    standard deviations (position NED [m], velocity NED [m/s], attitude roll/pitch/yaw
    [rad], gyro bias [rad/s], accel bias [m/s^2], scales [-]). ``end_time`` is ``inf`` for
    "to the end of the IMU file" (KF-GINS ``endtime: -1``).
    """
    imu_path: Path
    gnss_path: Optional[Path]
    output_path: Optional[Path]
    imu_columns: int
    imu_rate: float
    start_time: float
    end_time: float
    init_pos: np.ndarray
    init_vel: np.ndarray
    init_att: np.ndarray
    init_pos_std: np.ndarray
    init_vel_std: np.ndarray
    init_att_std: np.ndarray
    init_gyro_bias: np.ndarray
    init_accel_bias: np.ndarray
    init_gyro_scale: np.ndarray
    init_accel_scale: np.ndarray
    init_gyro_bias_std: np.ndarray
    init_accel_bias_std: np.ndarray
    init_gyro_scale_std: np.ndarray
    init_accel_scale_std: np.ndarray
    noise: ImuNoise
    antlever: np.ndarray
    # OB_GINS-style GNSS outages: drop epochs T0 + kP ... T0 + kP + L - 1
    use_outage: bool = False
    outage_time: float = 0.0
    outage_len: float = 0.0
    outage_period: float = 0.0
    # fusion's own extensions (not KF-GINS keys)
    gravity_model: str = "wgs84"
    earth_model: str = "rotating"          # rotating | spherical | flat (memo figs 9, 7, 5)
    source: Optional[Path] = None          # the YAML file this came from
    extra: dict = field(default_factory=dict)
    #: typed estimator options, built once from the ``ekf:`` / ``graph:`` sections (and
    #: ``--set``) by :func:`build_options` in :func:`fusion.pipeline.load`: an
    #: :class:`~fusion.ekf.filter.EkfOptions`, a :class:`~fusion.graph.GraphOptions` and the
    #: :class:`~fusion.standstill.StandstillOptions` of the graph's detector (None until then)
    ekf: Optional[object] = None
    graph: Optional[object] = None
    standstill: Optional[object] = None
    #: odometer / non-holonomic aiding (:class:`fusion.odometer.OdometerOptions`; None: off),
    #: from the config's ``odometer:`` / ``nhc:`` sections
    odometer: Optional[object] = None


# --- typed option sections: one generic loader ------------------------------------------
#: option names whose value must be positive / non-negative (by name, for every section)
_POSITIVE = ("keyframe_dt", "lag", "cov_dt", "node_dt", "zupt_dt", "standstill_window",
             "robust_k", "preint_step", "lm_max_iterations", "cov_every", "relinearize_skip")
_NONNEG_SUFFIX = ("_std", "_sigma", "_sigmas", "_min", "_tol", "_rw", "_vmax", "_dvmax", "_factor", "_slack")


def suggest(name: str, known, aliases: dict | None = None) -> str:
    """``"; did you mean a, b?"`` with the nearest of ``known`` (:func:`difflib.get_close_matches`),
    or ``""``; an old name of ``aliases`` is shown with its new one (``zupt_window (now
    standstill_window)``)."""
    import difflib
    close = difflib.get_close_matches(str(name), sorted(known), n=3, cutoff=0.6)
    close = [f"{c} (now {aliases[c]})" if aliases and c in aliases else c for c in close]
    return f"; did you mean {', '.join(close)}?" if close else ""


def _kinds(annotation) -> list:
    """The value kinds an annotation string allows, in order ('None', 'bool', 'int', 'float',
    'str', 'dict', 'tuple', 'seq')."""
    a = str(annotation).replace("typing.", "").replace("Optional[", "None | ").replace("Union[", "").replace("]", "").replace(",", " |")
    out = []
    for part in (p.strip() for p in a.split("|")):
        kind = {"None": "None", "bool": "bool", "int": "int", "float": "float", "str": "str", "dict": "dict",
                "tuple": "tuple", "Sequence[float": "seq", "Sequence[float]": "seq"}.get(part)
        if kind is None and part.startswith("Sequence"):
            kind = "seq"
        if kind and kind not in out:
            out.append(kind)
    return out


def _number(v):
    if isinstance(v, bool):
        raise ValueError
    if isinstance(v, str):
        v = float(v)                      # YAML 1.1 reads 1e-5 as text
    if not isinstance(v, (int, float)):
        raise ValueError
    if not np.isfinite(float(v)):
        raise ValueError
    return v


def _coerce(kinds, default, v):
    """``v`` as the first allowed kind it fits (ValueError when none)."""
    if v is None:
        if "None" in kinds or default is None or isinstance(default, tuple):
            return None
        raise ValueError
    if isinstance(v, dict):
        if "dict" in kinds:
            return v
        raise ValueError
    if isinstance(v, bool) or (isinstance(v, int) and v in (0, 1) and kinds[:1] == ["bool"]):
        if "bool" in kinds:
            return bool(v)
        raise ValueError
    if isinstance(v, (list, tuple)):
        if "tuple" in kinds or "seq" in kinds:
            return tuple(float(_number(x)) for x in v)
        raise ValueError
    if isinstance(v, str) and "str" in kinds:
        return v
    for k in kinds:
        if k == "int":
            x = _number(v)
            if float(x) != int(float(x)):
                raise ValueError
            return int(float(x))
        if k in ("float", "seq"):
            return float(_number(v))
    raise ValueError


def _check_range(name: str, v):
    if isinstance(v, bool) or v is None:
        return
    vals = v if isinstance(v, tuple) else (v,)
    if not all(isinstance(x, (int, float)) for x in vals):
        return
    if name in _POSITIVE and any(x <= 0 for x in vals):
        raise OptionError(name, f"must be positive, got {v!r}")
    if name.endswith(_NONNEG_SUFFIX) and any(x < 0 for x in vals):
        raise OptionError(name, f"must not be negative, got {v!r}")


def option_names(*classes) -> set:
    """The field names of option dataclasses."""
    import dataclasses
    return {f.name for c in classes for f in dataclasses.fields(c)}


def option_aliases(*classes) -> dict:
    """Old name -> field name of option dataclasses (their ``ALIASES`` class attribute, e.g.
    :data:`fusion.standstill.EKF_ALIASES` on :class:`~fusion.ekf.filter.EkfOptions`)."""
    return {k: v for c in classes for k, v in getattr(c, "ALIASES", {}).items()}


def canonical_keys(mapping: dict | None, aliases: dict, section: str = "", source=None,
                   lines: dict | None = None):
    """``(mapping, lines)`` with the old names of ``aliases`` replaced by their new ones (one
    deprecation note per old name in the ``fusion`` log; ``lines`` follow their keys). Both
    names of one option with different values is an error (file:line with ``source``)."""
    import logging
    if not mapping or not any(str(k) in aliases for k in mapping):
        return dict(mapping or {}), dict(lines or {})
    out, ln, given = {}, dict(lines or {}), {}          # given: new name -> the name first written
    for key, v in mapping.items():
        key = str(key)
        new = aliases.get(key, key)
        if new != key:
            logging.getLogger("fusion").warning("%s%s is deprecated: use %s%s (same meaning)",
                                                f"{section}." if section else "", key,
                                                f"{section}." if section else "", new)
        if new in out and out[new] != v:
            where = f"{section}.{new}" if section else new
            problem = f"given twice, as {given[new]} and as {key} ({out[new]!r} and {v!r}): keep one"
            if source is not None:
                raise InputError(f"{where}: {problem}", source, ln.get(key))
            raise OptionError(where, problem)
        out[new] = v
        given.setdefault(new, key)
        if key in ln:
            ln.setdefault(new, ln[key])
    return out, ln


def build_options(classes, mapping: dict | None, section: str, source=None, lines: dict | None = None,
                  **over):
    """The option objects of one section (``ekf:``, ``graph:``) from its mapping: every key
    goes to the first of ``classes`` (dataclasses) that has a field of that name, coerced to
    the field's annotated type (a numeric string is a number, a list a tuple of floats, an
    integer 0/1 a bool where a bool is wanted) and range-checked by name (``*_dt``,
    windows, ``lag``: positive; ``*_std``, ``*_sigma``, tolerances: non-negative).

    ``over`` are defaults passed to the first class's constructor. Returns a tuple of
    instances, one per class. Raises :class:`~fusion.errors.InputError` at
    ``source:line`` (``lines``: key -> line) for an unknown key (with the nearest known
    names) or a bad value; without ``source`` an :class:`~fusion.errors.OptionError`
    naming ``section.key``.
    """
    import dataclasses
    objs = [c(**over) if i == 0 else c() for i, c in enumerate(classes)]
    # the annotations as written (the option modules use postponed annotations: strings)
    hints = [{f.name: f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
              for f in dataclasses.fields(c)} for c in classes]
    aliases = option_aliases(*classes)
    known = option_names(*classes) | set(aliases)
    written = {aliases.get(str(k), str(k)): str(k) for k in (mapping or {})}   # new name -> as written
    mapping, lines = canonical_keys(mapping, aliases, section, source, lines)

    def fail(key, problem):
        key = written.get(key, key)
        line = (lines or {}).get(key)
        if source is not None:
            return InputError(f"{section}.{key}: {problem}", source, line)
        return OptionError(f"{section}.{key}", problem)

    for key, v in mapping.items():
        key = str(key)
        j = next((i for i, c in enumerate(classes) if key in {f.name for f in dataclasses.fields(c)}), None)
        if j is None:
            raise fail(key, f"unknown {section} option{suggest(key, known, aliases)}")
        o = objs[j]
        cur = getattr(o, key)
        kinds = _kinds(hints[j].get(key, type(cur).__name__))
        if not kinds:
            kinds = [type(cur).__name__]
        try:
            val = _coerce(kinds, cur, v)
        except (TypeError, ValueError):
            want = " or ".join(k for k in kinds if k != "None") or type(cur).__name__
            raise fail(key, f"expected {want} like {cur!r}, got {v!r}") from None
        try:
            _check_range(key, val)
        except OptionError as e:
            raise fail(key, e.problem) from None
        setattr(o, key, val)
    return tuple(objs)
