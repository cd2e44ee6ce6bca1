"""KF-GINS YAML configuration <-> :class:`fusion.config.Config` (SI units).

The file's units are KF-GINS's: degrees for latitude, longitude and attitude, deg/h
for gyro biases, mGal for accelerometer biases, ppm for scale factors, deg/sqrt(h) and
m/s/sqrt(h) for the random walks and hours for ``corrtime``. They are converted once,
here. Relative paths (``imupath``, ``gnsspath``, ``outputpath``) resolve against the
folder of the config file (KF-GINS resolves them against its working directory).

Beyond the KF-GINS keys, the OB_GINS outage keys (``isuseoutage``, ``outagetime``,
``outagelen``, ``outageperiod`` [s]) and fusion's own ``gravity`` (a name of
:data:`fusion.earth.GRAVITY_MODELS`) and ``earth_model`` (rotating | spherical | flat)
are read. Unknown keys are warned about with their line and collected in
``Config.extra["unknown_keys"]``. Bad values raise :class:`~fusion.errors.InputError`
with the line of the offending key.
"""
from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import numpy as np
import yaml

from fusion.config import Config, ImuNoise
from fusion.earth import GRAVITY_MODELS
from fusion.errors import InputError, OptionError
from fusion.io.textparse import atomic_write
from fusion.odometer import OdometerOptions

DEG = np.pi / 180.0              #: deg -> rad
DEG_PER_H = DEG / 3600.0         #: deg/h -> rad/s
DEG_PER_SQRT_H = DEG / 60.0      #: deg/sqrt(h) -> rad/sqrt(s)
M_S_PER_SQRT_H = 1.0 / 60.0      #: m/s/sqrt(h) -> m/s/sqrt(s)
MGAL = 1e-5                      #: mGal -> m/s^2
PPM = 1e-6                       #: ppm -> 1
HOUR = 3600.0                    #: h -> s
EARTH_MODELS = ("rotating", "spherical", "flat")

# imunoise entries: yaml key -> (ImuNoise field, unit scale, unit text)
_NOISE = {
    "arw": ("arw", DEG_PER_SQRT_H, "deg/sqrt(h)"),
    "vrw": ("vrw", M_S_PER_SQRT_H, "m/s/sqrt(h)"),
    "gbstd": ("gb_std", DEG_PER_H, "deg/h"),
    "abstd": ("ab_std", MGAL, "mGal"),
    "gsstd": ("gs_std", PPM, "ppm"),
    "asstd": ("as_std", PPM, "ppm"),
}
# initial sensor errors: yaml key -> (Config field, unit scale, unit text)
_INIT_ERR = {
    "initgyrbias": ("init_gyro_bias", DEG_PER_H, "deg/h"),
    "initaccbias": ("init_accel_bias", MGAL, "mGal"),
    "initgyrscale": ("init_gyro_scale", PPM, "ppm"),
    "initaccscale": ("init_accel_scale", PPM, "ppm"),
}
# their uncertainties: yaml key -> (Config field, unit scale, unit text, imunoise default)
_INIT_ERR_STD = {
    "initbgstd": ("init_gyro_bias_std", DEG_PER_H, "deg/h", "gb_std"),
    "initbastd": ("init_accel_bias_std", MGAL, "mGal", "ab_std"),
    "initsgstd": ("init_gyro_scale_std", PPM, "ppm", "gs_std"),
    "initsastd": ("init_accel_scale_std", PPM, "ppm", "as_std"),
}


# --- reading --------------------------------------------------------------------------
class _Section:
    """One YAML mapping with the line of every key; hands out values, checked."""

    def __init__(self, path, node, prefix="", line=None):
        self.path, self.prefix = path, prefix
        self.line = line if line is not None else node.start_mark.line + 1
        self.entries = {}
        self.used = set()
        for knode, vnode in node.value:
            key = str(knode.value) if isinstance(knode, yaml.ScalarNode) else str(knode)
            line = knode.start_mark.line + 1
            if key in self.entries:
                raise InputError(f"duplicate key '{prefix}{key}' (first on line {self.entries[key][1]})",
                                 path, line)
            self.entries[key] = (vnode, line)

    def has(self, key):
        return key in self.entries and not _is_null(self.entries[key][0])

    def node(self, key, required=True):
        """(value node, line), or (None, section line) when absent and not required."""
        if key not in self.entries:
            if required:
                raise InputError(f"missing required key '{self.prefix}{key}'", self.path,
                                 self.line if self.prefix else None)
            return None, self.line
        self.used.add(key)
        return self.entries[key]

    def value(self, key, required=True):
        node, line = self.node(key, required)
        return (None if node is None else _construct(node, self.path)), line

    def error(self, key, problem, line):
        return InputError(f"{self.prefix}{key}: {problem}", self.path, line)

    def number(self, key, required=True, default=None):
        v, line = self.value(key, required)
        if v is None:
            if required:
                raise self.error(key, "needs a number", line)
            return default, line
        return _as_float(v, lambda p: self.error(key, p, line)), line

    def vector(self, key, scale=1.0, required=True, default=None, scalar_ok=False, nonneg=False):
        """A 3-vector in file units times ``scale``; a scalar applies to all axes if allowed."""
        v, line = self.value(key, required)
        err = lambda p: self.error(key, p, line)  # noqa: E731
        if v is None:
            if required:
                raise err("needs 3 numbers, got none")
            return default
        if isinstance(v, (list, tuple)):
            if len(v) != 3:
                raise err(f"needs 3 numbers, got {len(v)}")
            x = np.array([_as_float(a, err) for a in v])
        elif scalar_ok and not isinstance(v, dict):
            x = np.full(3, _as_float(v, err))
        else:
            raise err(f"needs 3 numbers{' (or one for all axes)' if scalar_ok else ''}, got {v!r}")
        if nonneg and np.any(x < 0):
            raise err(f"must not be negative, got {_fmt_list(x)}")
        return x * scale

    def unknown(self):
        return [(self.prefix + k, line) for k, (_, line) in self.entries.items() if k not in self.used]


def _is_null(node):
    return isinstance(node, yaml.ScalarNode) and node.tag == "tag:yaml.org,2002:null"


def _construct(node, path):
    loader = yaml.SafeLoader("")
    try:
        return loader.construct_document(node)
    except yaml.MarkedYAMLError as e:
        raise InputError(f"YAML error: {e.problem}", path, _mark_line(e)) from None
    finally:
        loader.dispose()


def _mark_line(e):
    mark = e.problem_mark or e.context_mark
    return None if mark is None else mark.line + 1


def _as_float(v, err):
    """A finite float from a YAML number or a numeric string (YAML 1.1 reads ``1e-5`` as text)."""
    if isinstance(v, bool):
        raise err(f"must be a number, got {v!r}")
    if isinstance(v, (int, float)):
        x = float(v)
    elif isinstance(v, str):
        try:
            x = float(v)
        except ValueError:
            raise err(f"must be a number, got {v!r}") from None
    else:
        raise err(f"must be a number, got {v!r}")
    if not np.isfinite(x):
        raise err(f"must be a finite number, got {v!r}")
    return x


def _fmt_list(x):
    return "[" + ", ".join(f"{a:g}" for a in x) + "]"


def _compose(path):
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError("config file not found", path) from None
    except IsADirectoryError:
        raise InputError("config path is a folder, not a file", path) from None
    except UnicodeDecodeError as e:
        raise InputError(f"not a UTF-8 text file ({e.reason})", path) from None
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as e:
        where = ""
        if e.context and e.context_mark is not None and e.problem_mark is not None \
                and e.context_mark.line != e.problem_mark.line:
            where = f" ({e.context} started on line {e.context_mark.line + 1})"
        raise InputError(f"YAML syntax error: {e.problem}{where}", path, _mark_line(e)) from None
    except yaml.YAMLError as e:
        raise InputError(f"YAML error: {e}", path) from None
    if root is None:
        raise InputError("empty config file", path)
    if not isinstance(root, yaml.MappingNode):
        raise InputError("a config must be a mapping of keys to values", path, root.start_mark.line + 1)
    return root


def _path(sec, key, folder, required, must_exist):
    v, line = sec.value(key, required)
    if v is None or v == "":
        if required:
            raise sec.error(key, "needs a file name", line)
        return None
    if not isinstance(v, str):
        raise sec.error(key, f"must be a file name, got {v!r}", line)
    p = Path(os.path.expanduser(v))
    p = Path(os.path.normpath(p if p.is_absolute() else folder / p))
    if must_exist and not p.is_file():
        raise sec.error(key, f"no such file: {p}" if not p.exists() else f"not a file: {p}", line)
    return p


#: the top-level keys :func:`load_config` reads (KF-GINS, OB_GINS, fusion's own)
KNOWN_KEYS = ("imupath", "gnsspath", "outputpath", "imudatalen", "imudatarate", "starttime", "endtime", "initpos",
              "initvel", "initatt", "initposstd", "initvelstd", "initattstd", "imunoise", *_INIT_ERR, *_INIT_ERR_STD,
              "antlever", "isuseoutage", "outagetime", "outagelen", "outageperiod", "gravity", "earth_model",
              "ekf", "graph", "odometer", "nhc", "odolever", "bodyangle")
#: keys that belong to a section, not to the top level: the section they belong to
_MISPLACED = {"earth_rotation": "graph", "keyframe_dt": "graph", "robust": "graph", "lag": "graph",
              "zupt": "ekf", "cov_dt": "ekf", "estimate_lever": "ekf", "zupt_window": "ekf",
              "zupt_acc_std": "ekf", "zupt_gyro_std": "ekf", "zupt_factor": "ekf", "zupt_std": "ekf",
              "standstill_window": "ekf|graph", "standstill_acc_std": "ekf|graph",
              "standstill_gyro_std": "ekf|graph", "standstill_factor": "ekf|graph"}


def _unknown_message(name: str, known) -> str:
    import difflib
    base = name.rsplit(".", 1)[-1]
    if name in _MISPLACED:
        sec = _MISPLACED[name]
        if "|" in sec:                      # a standstill detector setting: each estimator has its own
            a, b = sec.split("|")
            return (f"'{name}' is an {a} and a {b} option (each estimator's standstill detector): put it "
                    f"under '{a}:' and / or '{b}:' ('  {name}: ...' below it)")
        return f"'{name}' is a {sec} option: put it under '{sec}:' ({sec}: then '  {name}: ...' below it)"
    close = difflib.get_close_matches(base, sorted(known), n=3, cutoff=0.6)
    return f"unknown key '{name}'" + (f"; did you mean {', '.join(close)}?" if close else "")


# --- the odometer: / nhc: sections (KF-GINS and OB_GINS configs) ---------------------------
def _bool(sec, key, default):
    v, line = sec.value(key, required=False)
    if v is None:
        return default, line
    if not isinstance(v, bool) and v not in (0, 1):
        raise sec.error(key, f"must be true or false, got {v!r}", line)
    return bool(v), line


def _odometer(sec, odo_node, odo_line, nhc_node, nhc_line, lever, bodyangle, path, obgins: bool, top_lines=None):
    """The :class:`fusion.odometer.OdometerOptions` of the ``odometer:`` (and ``nhc:``)
    sections, or None when neither asks for aiding."""
    kw, use_odo, use_nhc = {}, False, False
    line_of = dict(top_lines or {})
    if odo_node is not None:
        if not isinstance(odo_node, yaml.MappingNode):
            raise InputError("odometer: must be a mapping (isuseodo, std, srw, lever, bodyangle)", path, odo_line)
        o = _Section(path, odo_node, "odometer.", odo_line)
        use_odo, line_of["use_odometer"] = _bool(o, "isuseodo", True)
        v, line = o.value("std", required=False)
        line_of["std"] = line_of["nhc_std"] = line
        if v is not None and obgins:         # OB_GINS: the vehicle-velocity sigma per axis
            std = o.vector("std", scalar_ok=True, nonneg=True)
            kw["std"], kw["nhc_std"] = float(std[0]), (float(std[1]), float(std[2]))
        elif v is not None:                  # fusion: the forward one (nhc: has its own)
            kw["std"] = float(o.number("std")[0])
        srw, line_of["scale_std"] = o.number("srw", required=False, default=None)
        if srw is not None:
            kw["scale_std"] = srw * PPM
        if o.has("lever"):
            lever, line_of["lever"] = o.vector("lever"), o.node("lever")[1]
        if o.has("bodyangle"):
            bodyangle, line_of["bodyangle"] = o.vector("bodyangle", DEG), o.node("bodyangle")[1]
        dt, line_of["dt"] = o.number("dt", required=False, default=None)
        if dt is not None:
            kw["dt"] = dt
        kw["calibrate"], line_of["calibrate"] = _bool(o, "calibrate", False)
        if o.unknown():
            name, line = o.unknown()[0]
            known = ("isuseodo", "std", "srw", "lever", "bodyangle", "dt", "calibrate")
            raise InputError(_unknown_message(name, known), path,
                             line)
        use_nhc = use_odo and obgins          # OB_GINS's 3-D vehicle velocity: odometer + NHC
    if nhc_node is not None:
        if not isinstance(nhc_node, yaml.MappingNode):
            raise InputError("nhc: must be a mapping (std)", path, nhc_line)
        n = _Section(path, nhc_node, "nhc.", nhc_line)
        use_nhc, line_of["nhc"] = _bool(n, "enable", True)
        v, line = n.value("std", required=False)
        if v is not None:
            s = np.atleast_1d(np.asarray(v if isinstance(v, list) else [v], dtype=object))
            try:
                s = np.array([float(x) for x in s])
            except (TypeError, ValueError):
                raise InputError(f"nhc.std: needs one or two numbers [m/s], got {v!r}", path, line) from None
            kw["nhc_std"] = tuple(s) if len(s) == 2 else (s[0], s[0]) if len(s) == 1 else s
            line_of["nhc_std"] = line
        if n.unknown():
            name, line = n.unknown()[0]
            raise InputError(_unknown_message(name, ("enable", "std")), path, line)
    if not (use_odo or use_nhc):
        return None
    try:
        return OdometerOptions(use_odometer=use_odo, nhc=use_nhc, lever=lever, bodyangle=bodyangle, **kw)
    except OptionError as e:
        field = {"odometer.std": "std", "nhc.std": "nhc_std", "odometer.lever": "lever",
                 "odometer.bodyangle": "bodyangle", "odometer.scale_std": "scale_std", "odometer.dt": "dt"}.get(e.key)
        raise InputError(f"{e.key}: {e.problem}", path, line_of.get(field, odo_line)) from None


def read_odometer_sections(top: _Section, path, obgins: bool = False):
    """``odometer:`` / ``nhc:`` of a config's top level (``odolever`` / ``bodyangle`` at the
    top level as OB_GINS has them, or inside ``odometer:``) -> OdometerOptions or None."""
    lever = top.vector("odolever", required=False, default=np.zeros(3))
    bodyangle = top.vector("bodyangle", DEG, required=False, default=np.zeros(3))
    lines = {f: top.entries[k][1] for f, k in (("lever", "odolever"), ("bodyangle", "bodyangle")) if k in top.entries}
    odo_node, odo_line = top.node("odometer", required=False)
    nhc_node, nhc_line = top.node("nhc", required=False)
    return _odometer(top, odo_node, odo_line, nhc_node, nhc_line, lever, bodyangle, path, obgins, lines)


def load_config(path, unknown: str = "warn") -> Config:
    """Read a KF-GINS YAML config (plus the OB_GINS outage keys and fusion's own keys).

    Parameters
    ----------
    path : the YAML file. Relative data paths resolve against its folder.
    unknown : ``"warn"`` (a warning per unknown key, with its line) or ``"error"`` (an
        :class:`~fusion.errors.InputError` at the first one, with the nearest known names;
        ``fusion`` does this unless ``--allow-unknown-keys``). A section key at the top
        level (``earth_rotation``: it belongs under ``graph:``) is always an error.

    Returns
    -------
    Config in SI units. ``end_time`` is ``inf`` for a negative ``endtime`` (KF-GINS
    ``-1``). ``initbgstd``, ``initbastd``, ``initsgstd``, ``initsastd`` default to the
    ``imunoise`` values ``gbstd``, ``abstd``, ``gsstd``, ``asstd``; the initial sensor
    errors and ``antlever`` default to zero.

    Raises
    ------
    InputError
        naming the file and the line of the offending key.
    """
    unknown_mode = unknown
    if unknown_mode not in ("warn", "error"):
        raise ValueError(f"unknown must be 'warn' or 'error', got {unknown!r}")
    root = _compose(path)
    folder = Path(os.path.abspath(path)).parent
    top = _Section(path, root)

    imu_path = _path(top, "imupath", folder, True, True)
    gnss_path = _path(top, "gnsspath", folder, False, True)
    output_path = _path(top, "outputpath", folder, False, False)

    cols, line = top.number("imudatalen")
    if cols not in (7, 8):
        raise top.error("imudatalen", f"must be 7 or 8 (columns of the IMU file), got {cols:g}", line)
    rate, line = top.number("imudatarate")
    if rate <= 0:
        raise top.error("imudatarate", f"must be positive [Hz], got {rate:g}", line)
    start, _ = top.number("starttime")
    end, line = top.number("endtime")
    if end < 0:
        end = np.inf
    elif end <= start:
        raise top.error("endtime", f"{end:g} is not after starttime {start:g} (use -1 for the end of the data)",
                        line)

    pos = top.vector("initpos")
    if abs(pos[0]) > 90:
        raise top.error("initpos", f"latitude must be within [-90, 90] deg, got {pos[0]:g}", top.node("initpos")[1])
    pos[:2] *= DEG
    vel = top.vector("initvel")
    att = top.vector("initatt", DEG)
    std = dict(scalar_ok=True, nonneg=True)
    pos_std = top.vector("initposstd", **std)
    vel_std = top.vector("initvelstd", **std)
    att_std = top.vector("initattstd", DEG, **std)

    nnode, nline = top.node("imunoise")
    if not isinstance(nnode, yaml.MappingNode):
        raise top.error("imunoise", f"must be a mapping of {', '.join(list(_NOISE) + ['corrtime'])}", nline)
    nsec = _Section(path, nnode, "imunoise.", nline)
    noise_kw = {field: nsec.vector(key, scale, **std) for key, (field, scale, _) in _NOISE.items()}
    corr, line = nsec.number("corrtime")
    if corr <= 0:
        raise nsec.error("corrtime", f"must be positive [h], got {corr:g}", line)
    noise = ImuNoise(corr_time=corr * HOUR, **noise_kw)

    init = {field: top.vector(key, scale, required=False, default=np.zeros(3), scalar_ok=True)
            for key, (field, scale, _) in _INIT_ERR.items()}
    init.update({field: top.vector(key, scale, required=False, default=getattr(noise, dflt).copy(), **std)
                 for key, (field, scale, _, dflt) in _INIT_ERR_STD.items()})
    antlever = top.vector("antlever", required=False, default=np.zeros(3))

    use_outage, line = top.value("isuseoutage", required=False)
    if use_outage is None:
        use_outage = False
    elif not isinstance(use_outage, bool) and use_outage not in (0, 1):
        raise top.error("isuseoutage", f"must be true or false, got {use_outage!r}", line)
    outage = {}
    for key in ("outagetime", "outagelen", "outageperiod"):
        x, line = top.number(key, required=bool(use_outage), default=0.0)
        if x < 0 or (key == "outageperiod" and use_outage and x <= 0):
            raise top.error(key, f"must be {'positive' if key == 'outageperiod' else 'non-negative'} [s], "
                                 f"got {x:g}", line)
        outage[key] = x

    gravity, line = top.value("gravity", required=False)
    gravity = "wgs84" if gravity is None else gravity
    if gravity not in GRAVITY_MODELS:
        raise top.error("gravity", f"must be one of {', '.join(GRAVITY_MODELS)}, got {gravity!r}", line)
    earth, line = top.value("earth_model", required=False)
    earth = "rotating" if earth is None else earth
    if earth not in EARTH_MODELS:
        raise top.error("earth_model", f"must be one of {', '.join(EARTH_MODELS)}, got {earth!r}", line)

    # fusion's estimator sections (options of fusion.ekf / fusion.graph), passed through raw
    sections, section_lines = {}, {}
    for sec in ESTIMATOR_SECTIONS:
        v, line = top.value(sec, required=False)
        if v is not None:
            if not isinstance(v, dict):
                raise top.error(sec, f"must be a mapping of options, got {v!r}", line)
            sections[sec] = v
            node = top.entries[sec][0]
            section_lines[sec] = {str(k.value): k.start_mark.line + 1 for k, _ in node.value
                                  if isinstance(k, yaml.ScalarNode)}

    # odometer / NHC aiding (fusion.odometer; the OB_GINS-style sections, fusion.io.obgins_yaml)
    odometer = read_odometer_sections(top, path)

    # --- eco: IMU in rates (fusion.io.csv_imu; fusion extensions, ignored by KF-GINS) ---
    imu_format, fmt_line = {}, None
    for key, name in (("imuformat", "format"), ("imuunits", "units"), ("imucolumns", "columns"),
                      ("imusamples", "samples")):
        v, line = top.value(key, required=False)
        if v is not None:
            imu_format[name] = v
            fmt_line = line if name == "format" else fmt_line
    if imu_format.get("format", "i2nav") not in ("i2nav", "rates"):
        raise top.error("imuformat", f"must be i2nav or rates, got {imu_format['format']!r}", fmt_line)
    # --- end eco ---
    unknown = top.unknown() + nsec.unknown()
    extra = {"sections": sections, "section_lines": section_lines} if sections else {}
    if imu_format:
        extra["imu_format"] = imu_format                                                  # eco
    if unknown:
        extra["unknown_keys"] = [name for name, _ in unknown]
    for name, line in sorted(unknown, key=lambda u: u[1]):
        known = KNOWN_KEYS if "." not in name else (*_NOISE, "corrtime")
        if unknown_mode == "error" or name in _MISPLACED:
            raise InputError(_unknown_message(name, known), path, line)
        warnings.warn(f"{path}:{line}: unknown key '{name}' ignored", stacklevel=2)

    return Config(
        imu_path=imu_path, gnss_path=gnss_path, output_path=output_path,
        imu_columns=int(cols), imu_rate=rate, start_time=start, end_time=end,
        init_pos=pos, init_vel=vel, init_att=att,
        init_pos_std=pos_std, init_vel_std=vel_std, init_att_std=att_std,
        noise=noise, antlever=antlever,
        use_outage=bool(use_outage), outage_time=outage["outagetime"], outage_len=outage["outagelen"],
        outage_period=outage["outageperiod"],
        gravity_model=gravity, earth_model=earth, source=Path(os.path.abspath(path)),
        extra=extra, odometer=odometer, **init)


#: optional per-estimator option sections (fusion extensions, not KF-GINS keys)
ESTIMATOR_SECTIONS = ("ekf", "graph")


# --- writing --------------------------------------------------------------------------
def _num(x) -> str:
    """A YAML 1.1 float (or int) literal, 15 significant digits."""
    x = float(x)
    if not np.isfinite(x):
        raise ValueError(f"cannot write {x} in a config")
    if x == int(x) and abs(x) < 1e15:
        return str(int(x)) if x != 0 or not np.signbit(x) else "0"
    r = repr(float(f"{x:.15g}"))
    mant, _, exp = r.partition("e")
    if exp and "." not in mant:
        r = f"{mant}.0e{exp}"
    return r


def _vec(x, scale=1.0) -> str:
    return "[" + ", ".join(_num(a / scale) for a in np.broadcast_to(np.asarray(x, float), (3,))) + "]"


def _rel(p, folder):
    if p is None:
        return None
    p = Path(os.path.abspath(p))
    try:
        return "./" + p.relative_to(folder).as_posix()
    except ValueError:
        return str(p)


def write_config(path, cfg: Config) -> None:
    """Write ``cfg`` as a KF-GINS YAML file (units as comments) that :func:`load_config`
    reads back to the same values; data paths inside the config's folder are written
    relative to it. The write is atomic."""
    folder = Path(os.path.abspath(path)).parent
    n = cfg.noise
    lines = ["# KF-GINS configuration written by fusion; units in the comments.",
             "# Relative paths are relative to this file's folder.", ""]
    for key, p in (("imupath", cfg.imu_path), ("gnsspath", cfg.gnss_path), ("outputpath", cfg.output_path)):
        if p is not None:
            lines.append(f"{key}: {json.dumps(_rel(p, folder))}")
    lines += [
        f"imudatalen: {int(cfg.imu_columns)}             # 7, or 8 with odometer speed",
        f"imudatarate: {_num(cfg.imu_rate)}           # [Hz]",
        f"starttime: {_num(cfg.start_time)}          # [s of GPS week]",
        f"endtime: {-1 if np.isinf(cfg.end_time) else _num(cfg.end_time)}            # [s], -1 = to the end",
        "",
        f"initpos: [{_num(cfg.init_pos[0] / DEG)}, {_num(cfg.init_pos[1] / DEG)}, {_num(cfg.init_pos[2])}]"
        "    # lat [deg], lon [deg], ellipsoidal h [m]",
        f"initvel: {_vec(cfg.init_vel)}    # NED [m/s]",
        f"initatt: {_vec(cfg.init_att, DEG)}    # roll, pitch, yaw [deg]",
        f"initposstd: {_vec(cfg.init_pos_std)}    # NED [m]",
        f"initvelstd: {_vec(cfg.init_vel_std)}    # NED [m/s]",
        f"initattstd: {_vec(cfg.init_att_std, DEG)}    # [deg]",
        "",
    ]
    for key, (field, scale, unit) in _INIT_ERR.items():
        lines.append(f"{key}: {_vec(getattr(cfg, field), scale)}    # [{unit}]")
    for key, (field, scale, unit, _) in _INIT_ERR_STD.items():
        lines.append(f"{key}: {_vec(getattr(cfg, field), scale)}    # [{unit}]")
    lines += ["", "imunoise:"]
    for key, (field, scale, unit) in _NOISE.items():
        lines.append(f"  {key}: {_vec(getattr(n, field), scale)}    # [{unit}]")
    lines += [
        f"  corrtime: {_num(n.corr_time / HOUR)}    # [h]",
        "",
        f"antlever: {_vec(cfg.antlever)}    # GNSS antenna in the body frame, forward-right-down [m]",
        "",
        "# GNSS outages (OB_GINS keys): from outagetime, every outageperiod, drop outagelen [s]",
        f"isuseoutage: {'true' if cfg.use_outage else 'false'}",
        f"outagetime: {_num(cfg.outage_time)}",
        f"outagelen: {_num(cfg.outage_len)}",
        f"outageperiod: {_num(cfg.outage_period)}",
        "",
        "# fusion extensions (ignored by KF-GINS)",
        f"gravity: {cfg.gravity_model}    # {' | '.join(GRAVITY_MODELS)}",
        f"earth_model: {cfg.earth_model}    # {' | '.join(EARTH_MODELS)}",
        "",
    ]
    o = getattr(cfg, "odometer", None)
    if o is not None:                       # fusion.odometer / fusion.io.obgins_yaml
        lines += ["# odometer (8th IMU column) and non-holonomic constraints (fusion extensions)",
                  "odometer:",
                  f"  isuseodo: {'true' if o.use_odometer else 'false'}",
                  f"  std: {_num(o.std)}    # forward speed noise [m/s]",
                  f"  srw: {_num(o.scale_std / PPM)}    # scale-factor uncertainty [ppm]",
                  f"  lever: {_vec(o.lever)}    # odometer point from the IMU, body frame [m]",
                  f"  bodyangle: {_vec(o.bodyangle, DEG)}    # IMU in the vehicle frame, roll pitch yaw [deg]",
                  f"  dt: {_num(o.dt)}    # EKF update interval [s]",
                  f"  calibrate: {'true' if o.calibrate else 'false'}    # mounting pitch / yaw and scale from the data"]
        if o.nhc:
            lines += ["nhc:", f"  std: [{_num(o.nhc_std[0])}, {_num(o.nhc_std[1])}]    # lateral, vertical [m/s]"]
        lines.append("")
    with atomic_write(path) as f:
        f.write("\n".join(lines).encode())
