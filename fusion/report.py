"""``fusion report RESULT.nav [RESULT2.nav ...] --reference REF --out DIR``: figures and a
summary table of navigation results against a reference.

Inputs
------
* results: ``.nav`` trajectories (or :class:`~fusion.types.Trajectory` objects). Beside a
  ``.nav`` the companion files are read when present: the reference filter's
  ``OUT_std.txt`` (:func:`fusion.io.navfile.std_path`: t, pos/vel/att std, sensor errors and
  their std), or KF-GINS's ``*_STD.txt`` (22 columns) and ``*_IMU_ERR.txt`` (13 columns)
  next to ``*_Navresult.nav``.
* reference: a ``.nav`` (the truth of a synthetic drive; also a folder holding
  ``truth.nav``), or any log :func:`fusion.io.detect.read_log` reads, whose onboard
  estimate is the reference. Position / velocity / attitude the log does not carry are
  NaN: those statistics and panels are left out and the summary says so.
* sensor-error truth (``truth_errors``, default: looked for beside the reference):
  ``imu_error_truth.txt`` (seconds, gyro bias xyz [deg/h], accel bias xyz [mGal]; our
  simulator also puts ``gyro_scale_ppm`` / ``accel_scale_ppm`` in its header) and
  ``imu_scale_truth.txt`` (``gyro_scale_ppm a b c`` / ``accel_scale_ppm a b c``).
* ``gnss``: an i2Nav GNSS file drawn on the map and the height plot (default: the log's
  own fixes when the reference is a log).
* ``outages``: ``(t0, L, P)`` in the OB_GINS convention (GNSS epochs t0 + kP ... t0 + kP
  + L - 1 removed, :func:`fusion.metrics.outage_windows`), a dict with those keys, or a
  list of explicit (start, end) windows.

Outputs (in ``out_dir``)
------------------------
``track.png``, ``height.png``, ``pos_err.png``, ``vel_err.png``, ``att_err.png`` and, when
some result estimates them, ``bias.png`` and ``scale.png``; ``summary.md`` and
``summary.json`` (RMS and max per axis after ``skip`` seconds, attitude in degrees;
outage statistics), one row per result.
"""
from __future__ import annotations

import json
import re
import time
import warnings
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from fusion import metrics, plots
from fusion.earth import geodetic_to_ecef, rot_ne
from fusion.errors import InputError
from fusion.io.detect import read_log
from fusion.io.i2nav import read_gnss, read_nav
from fusion.io.kfgins_yaml import load_config
from fusion.io.navfile import _numeric_table as _table
from fusion.io.navfile import read_companion  # noqa: F401 (re-exported; its home is the .nav format's module)
from fusion.io.textparse import atomic_write_text
from fusion.types import GnssData, Trajectory

R2D = 180.0 / np.pi
DEGH = np.pi / 180.0 / 3600.0          # deg/h -> rad/s
MGAL = 1e-5                             # mGal -> m/s^2
PPM = 1e-6
FAR_REFERENCE_M = 100e3   #: horizontal RMS [m] beyond which the reference is questioned (warning)
AXES = ("north", "east", "down", "horizontal", "vn", "ve", "vd", "roll", "pitch", "yaw")
UNITS = dict(north="m", east="m", down="m", horizontal="m", vn="m/s", ve="m/s", vd="m/s",
             roll="deg", pitch="deg", yaw="deg")
TRUTH_FILES = ("imu_error_truth.txt", "imu_scale_truth.txt")


# --- inputs ----------------------------------------------------------------------------------
def load_reference(reference, meta: dict | None = None):
    """The reference trajectory, the log's GNSS fixes (or None), a description and its folder.

    ``meta`` (a dict) receives ``onboard`` (True for a log's own estimate) and the log's
    antenna lever arm ``antlever``."""
    meta = {} if meta is None else meta
    meta.setdefault("onboard", False)
    if isinstance(reference, Trajectory):
        return reference, None, "trajectory", None
    p = Path(reference)
    if p.is_dir() and (p / "truth.nav").is_file():
        p = p / "truth.nav"
    if p.suffix.lower() == ".nav":
        return read_nav(p), None, ".nav trajectory", p.parent
    flight = read_log(p)
    if flight.truth is None or len(flight.truth.t) < 2:
        raise InputError("this log carries no reference trajectory to compare against", p)
    kind = f"onboard estimate of the {flight.meta.get('format', 'log')} log, not truth"
    meta.update(onboard=True, antlever=np.asarray(flight.meta.get("antlever", np.zeros(3)), float))
    g = flight.gnss
    delay = float((flight.meta.get("timing") or {}).get("pos_delay_ms", 0.0) or 0.0) / 1000.0
    if g is not None and delay:
        import dataclasses as dc
        g = dc.replace(g, t=np.asarray(g.t, float) - delay)
        meta["gnss_delay"] = delay
    return flight.truth, g, kind, (p if p.is_dir() else p.parent)


# --- residuals against the GNSS fixes ---------------------------------------------------------
#: time shifts [s] searched for the lag of a trajectory behind the fixes (every 0.05 s, then
#: to 0.01 s around the best)
LAG_GRID = np.arange(-1.0, 1.0001, 0.01)


def gnss_residuals(traj: Trajectory, gnss: GnssData, lever=None) -> Optional[dict]:
    """Horizontal residuals of ``traj`` against the GNSS fixes (the independent measurement).

    The estimate is moved to the antenna (``lever``, body [m]) and compared with each fix
    inside its span (:func:`fusion.metrics.antenna_distance`), at the fixes' time tags and
    with the fixes moved by the shift in :data:`LAG_GRID` that fits best (``lag`` > 0: the
    trajectory lags the fixes, it is where the fixes were ``lag`` seconds earlier).

    Returns None when no fix lies inside the trajectory, else a dict ``n``, ``rms``,
    ``max``, ``median`` [m] at the tags, ``lag`` [s] and ``rms_at_lag`` [m], and ``t``,
    ``d`` (the residuals at the tags, for the figure).
    """
    lever = np.zeros(3) if lever is None else np.asarray(lever, float)
    ok, d = metrics.antenna_distance(traj, gnss, lever)
    if ok.sum() < 2:
        return None
    d = d[ok]
    t = np.asarray(gnss.t, float)[ok]
    import dataclasses as dc

    def rms_at(s):
        k, ds = metrics.antenna_distance(traj, dc.replace(gnss, t=np.asarray(gnss.t, float) + s), lever)
        return float(np.sqrt(np.mean(ds[k] ** 2))) if k.sum() >= 0.9 * ok.sum() else np.inf
    coarse = LAG_GRID[::5]                                # 0.05 s, then 0.01 s around the best
    lag = float(coarse[int(np.argmin([rms_at(x) for x in coarse]))])
    fine = lag + np.arange(-0.05, 0.0501, 0.01)
    r = [rms_at(x) for x in fine]
    lag, best = float(fine[int(np.argmin(r))]), float(np.min(r))
    return dict(n=int(ok.sum()), rms=float(np.sqrt(np.mean(d ** 2))), max=float(d.max()),
                median=float(np.median(d)), lag=lag, rms_at_lag=best, t=t, d=d)


def _scale_line(text, key):
    for line in text.splitlines():
        if key in line:
            nums = re.findall(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?", line.split(key, 1)[1])
            if len(nums) >= 3:
                return np.array([float(x) for x in nums[:3]]) * PPM
    return None


def read_sensor_truth(where) -> Optional[dict]:
    """True IMU errors of a synthetic drive: ``t``, ``gyro_bias`` [rad/s], ``accel_bias``
    [m/s^2] (N, 3), ``gyro_scale``, ``accel_scale`` (3,) [-] (None when unknown), ``files``.

    ``where`` is ``imu_error_truth.txt`` itself or the folder holding it (and, optionally,
    ``imu_scale_truth.txt``); None when neither file is found.
    """
    p = Path(where)
    folder = p if p.is_dir() else p.parent
    err = p if p.is_file() and p.name != TRUTH_FILES[1] else folder / TRUTH_FILES[0]
    scl = folder / TRUTH_FILES[1]
    out = dict(t=None, gyro_bias=None, accel_bias=None, gyro_scale=None, accel_scale=None, files=[])
    if err.is_file():
        v = _table(err, (7,))
        out.update(t=v[:, 0], gyro_bias=v[:, 1:4] * DEGH, accel_bias=v[:, 4:7] * MGAL)
        out["files"].append(str(err))
        with open(err, errors="replace") as fh:
            head = "".join(line for _, line in zip(range(50), fh) if line.lstrip().startswith(("#", "%")))
        out["gyro_scale"] = _scale_line(head, "gyro_scale_ppm")
        out["accel_scale"] = _scale_line(head, "accel_scale_ppm")
    if scl.is_file():
        text = scl.read_text(errors="replace")
        g, a = _scale_line(text, "gyro_scale_ppm"), _scale_line(text, "accel_scale_ppm")
        if g is None and a is None:
            raise InputError("expected lines 'gyro_scale_ppm x y z' and 'accel_scale_ppm x y z'", scl)
        out["gyro_scale"] = g if g is not None else out["gyro_scale"]
        out["accel_scale"] = a if a is not None else out["accel_scale"]
        out["files"].append(str(scl))
    return out if out["files"] else None


def _truth_from_trajectory(ref: Trajectory):
    if ref.gyro_bias is None and ref.accel_bias is None and ref.gyro_scale is None and ref.accel_scale is None:
        return None

    def tab(a):
        if a is None:
            return None
        a = np.asarray(a, float)
        return a if a.ndim == 2 else np.broadcast_to(a, (len(ref.t), 3))
    return dict(t=np.asarray(ref.t, float), gyro_bias=tab(ref.gyro_bias), accel_bias=tab(ref.accel_bias),
                gyro_scale=tab(ref.gyro_scale), accel_scale=tab(ref.accel_scale), files=[])


def _parse_outages(outages, t_end, interval):
    """(windows, description dict) from the accepted ``outages`` forms."""
    if outages is None:
        return [], None
    if isinstance(outages, dict):
        t0 = outages.get("t0", outages.get("outagetime"))
        L = outages.get("L", outages.get("length", outages.get("outagelen")))
        P = outages.get("P", outages.get("period", outages.get("outageperiod")))
        outages = (t0, L, P)
    arr = np.asarray(outages, float)
    if arr.ndim == 1 and arr.shape == (3,):
        t0, L, P = (float(x) for x in arr)
        if not (L > 0 and P > 0):
            raise ValueError(f"outage length and period must be positive, got L={L}, P={P}")
        w = metrics.outage_windows(t0, L, P, t_end, interval=interval)
        return w, dict(t0=t0, length=L, period=P)
    if arr.ndim == 2 and arr.shape[1] == 2:
        return [(float(s), float(e)) for s, e in arr], dict(windows="explicit")
    raise ValueError("outages must be (t0, L, P), a dict with t0/L/P, or a list of (start, end) windows")


def _labels(results, labels):
    if labels is not None:
        labels = [str(x) for x in labels]
        if len(labels) != len(results):
            raise ValueError(f"{len(labels)} labels for {len(results)} results")
        return labels
    names = []
    for i, r in enumerate(results):
        names.append(Path(r).stem if not isinstance(r, Trajectory) else r.meta.get("label", f"result {i + 1}"))
    for i, r in enumerate(results):               # disambiguate equal stems by their folder
        if names.count(names[i]) > 1 and not isinstance(r, Trajectory):
            names[i] = f"{Path(r).parent.name}/{Path(r).stem}"
    return names


# --- statistics ------------------------------------------------------------------------------
def _columns(err):
    c = np.concatenate([err["pos"], err["horizontal"][:, None], err["vel"], err["att"] * R2D], 1)
    return dict(zip(AXES, c.T))


def error_stats(err: dict, skip: float = 0.0) -> dict:
    """RMS and max |error| per axis after ``skip`` seconds, NaN epochs left out (attitude
    in degrees); an axis with no finite value is None. Also ``n`` and ``span``."""
    t = np.asarray(err["t"], float)
    sel = t >= t[0] + skip
    if not sel.any():
        raise ValueError(f"nothing left after skipping {skip} s of a {t[-1] - t[0]:.1f} s record")
    rms, mx, cnt = {}, {}, {}
    for k, v in _columns(err).items():
        v = v[sel]
        v = v[np.isfinite(v)]
        cnt[k] = int(len(v))
        rms[k] = float(np.sqrt(np.mean(v ** 2))) if len(v) else None
        mx[k] = float(np.max(np.abs(v))) if len(v) else None
    return dict(rms=rms, max=mx, n=int(sel.sum()), n_finite=cnt, span=[float(t[sel][0]), float(t[sel][-1])])


def _outage_stats(err, windows):
    if not len(windows):
        return None
    o = metrics.outage_errors(err, windows)
    conv = dict(final_horizontal=1.0, max_horizontal=1.0, max_down=1.0, max_yaw=R2D)
    clean = lambda x: None if x is None or not np.isfinite(x) else float(x)  # noqa: E731
    return dict(n=int(len(o["windows"])),
                mean={k: clean(o["mean"][k] * f) for k, f in conv.items()},
                max={k: clean(o["max"][k] * f) for k, f in conv.items()},
                per_window=[dict(start=float(w[0]), end=float(w[1]),
                                 **{k: clean(o[k][i] * f) for k, f in conv.items()})
                            for i, w in enumerate(o["windows"])])


def _sensor_stats(est, truth, skip_from):
    """RMS of the sensor-error estimate minus truth after the skip (deg/h, mGal, ppm)."""
    if est is None or truth is None or "sens_t" not in est:
        return None
    t = est["sens_t"]
    sel = t >= skip_from
    out = {}
    for key, f in (("gyro_bias", 1 / DEGH), ("accel_bias", 1 / MGAL), ("gyro_scale", 1 / PPM),
                   ("accel_scale", 1 / PPM)):
        tv = truth.get(key)
        if tv is None or est.get(key) is None or not sel.any():
            continue
        tv = np.asarray(tv, float)
        if tv.ndim == 1:
            ref = np.broadcast_to(tv, (int(sel.sum()), 3))
        else:
            ref = np.column_stack([np.interp(t[sel], truth["t"], tv[:, j], left=np.nan, right=np.nan)
                                   for j in range(3)])
        d = (est[key][sel] - ref) * f
        ok = np.isfinite(d).all(1)
        if ok.any():
            out[key] = [float(x) for x in np.sqrt(np.mean(d[ok] ** 2, 0))]
    return out or None


# --- output ----------------------------------------------------------------------------------
def _errors(est: Trajectory, ref: Trajectory) -> dict:
    """:func:`fusion.metrics.nav_errors`, NaN where the reference lacks the quantity.

    A reference with horizontal position but no height (some logs) borrows the
    estimate's height so north / east stay defined; down is then NaN there.
    """
    import dataclasses
    h_ok = np.isfinite(ref.h)
    hz_ok = np.isfinite(ref.lat) & np.isfinite(ref.lon)
    borrow = (hz_ok & ~h_ok).any()
    if borrow:
        h_est = np.interp(ref.t, est.t, est.h)
        ref = dataclasses.replace(ref, h=np.where(h_ok, ref.h, h_est))
    with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        err = metrics.nav_errors(est, ref)
    if borrow:
        bad = np.interp(err["t"], ref.t, (~h_ok).astype(float)) > 0
        err["pos"][bad, 2] = np.nan
    return err


def _fmt(x, nd=4):
    if x is None or not np.isfinite(x):
        return "n/a"
    if x == 0:
        return "0"
    return f"{x:.{nd}g}" if abs(x) < 1e5 else f"{x:.0f}"


def _markdown(s: dict) -> str:
    L = ["# Navigation report", ""]
    onboard = s.get("reference_is_onboard")
    rg = s.get("reference_gnss")
    L.append(f"Reference: `{s['reference']}` ({s['reference_kind']}).  ")
    if onboard:
        lag = f" By its own fixes it lags them by {rg['lag']:.2f} s." if rg else ""
        L.append("The reference is the autopilot's onboard estimate: another estimator's output, with its own lag and "
                 f"errors, not truth.{lag} Differences from it are not errors of the results; the residuals against "
                 "the GNSS fixes (the independent measurement) come first.")
    L.append(f"Statistics over each result's epochs inside the reference, after skipping the first "
             f"{s['skip']:g} s; attitude errors are roll/pitch/yaw differences.")
    L.append("")
    rows = s["results"]
    if any(r.get("gnss") for r in rows) or rg:
        L.extend(["## Against the GNSS fixes (independent measurement) [m]", "",
                  "Horizontal distance between each trajectory (moved to the antenna) and the fixes inside it, at the "
                  "fixes' times (their time of validity when the log states the receiver delay); lag: the time shift of the fixes that fits the trajectory best (> 0: the "
                  "trajectory lags the fixes), and the RMS there.", "",
                  "| trajectory | fixes | RMS | median | max | lag [s] | RMS at that lag |", "|---|---|---|---|---|---|---|"])
        gl = [(r["label"], r.get("gnss")) for r in rows]
        if rg:
            gl.append(("onboard estimate (not truth)" if onboard else "reference", rg))
        for lab, g in gl:
            if g is None:
                L.append(f"| {lab} | 0 | n/a | n/a | n/a | n/a | n/a |")
                continue
            L.append(f"| {lab} | {g['n']} | {_fmt(g['rms'])} | {_fmt(g['median'])} | {_fmt(g['max'])} | "
                     f"{g['lag']:+.2f} | {_fmt(g['rms_at_lag'])} |")
        L.append("")
    if onboard:
        L.extend(["## Differences from the onboard estimate (not truth)", ""])

    def table(title, keys, heads, unit):
        L.extend([f"## {title} [{unit}]", "",
                  "| result | " + " | ".join(f"RMS {h}" for h in heads) + " | "
                  + " | ".join(f"max {h}" for h in heads) + " |", "|---" * (1 + 2 * len(keys)) + "|"])
        for r in rows:
            L.append(f"| {r['label']} | " + " | ".join(_fmt(r["rms"][k]) for k in keys) + " | "
                     + " | ".join(_fmt(r["max"][k]) for k in keys) + " |")
        L.append("")

    table("Position error", ("north", "east", "down", "horizontal"), ("N", "E", "D", "horiz"), "m")
    table("Velocity error", ("vn", "ve", "vd"), ("N", "E", "D"), "m/s")
    table("Attitude error", ("roll", "pitch", "yaw"), ("roll", "pitch", "yaw"), "deg")
    o = s.get("outages")
    if o is not None:
        desc = (f"{o['length']:g} s every {o['period']:g} s from t = {o['t0']:g} s"
                if "t0" in o else "explicit windows")
        L.extend([f"## GNSS outages ({len(o['windows'])} windows: {desc})", "",
                  "Per outage: the horizontal error at the last epoch before GNSS returns (end), the largest "
                  "horizontal error inside it, and the largest |down| and |yaw| errors inside; mean / max over "
                  "the outages.", "",
                  "| result | outages | end horiz mean / max [m] | in-outage horiz mean / max [m] "
                  "| max abs down [m] | max abs yaw [deg] |", "|---|---|---|---|---|---|"])
        for r in rows:
            q = r.get("outage")
            if q is None or q["n"] == 0:
                L.append(f"| {r['label']} | 0 | n/a | n/a | n/a | n/a |")
                continue
            L.append(f"| {r['label']} | {q['n']} | {_fmt(q['mean']['final_horizontal'])} / "
                     f"{_fmt(q['max']['final_horizontal'])} | {_fmt(q['mean']['max_horizontal'])} / "
                     f"{_fmt(q['max']['max_horizontal'])} | {_fmt(q['max']['max_down'])} | "
                     f"{_fmt(q['max']['max_yaw'])} |")
        L.append("")
    sens = [(r["label"], r["sensor_rms"]) for r in rows if r.get("sensor_rms")]
    if sens:
        L.extend(["## Sensor-error estimates minus truth, RMS x / y / z", "",
                  "| result | gyro bias [deg/h] | accel bias [mGal] | gyro scale [ppm] | accel scale [ppm] |",
                  "|---|---|---|---|---|"])
        for lab, d in sens:
            cell = lambda k: " / ".join(_fmt(x, 3) for x in d[k]) if k in d else "n/a"  # noqa: E731
            L.append(f"| {lab} | {cell('gyro_bias')} | {cell('accel_bias')} | {cell('gyro_scale')} | "
                     f"{cell('accel_scale')} |")
        L.append("")
    L.extend(["## Results", "", "| result | file | epochs used | span [s] | companion files |",
              "|---|---|---|---|---|"])
    for r in rows:
        comp = ", ".join(f"`{Path(f).name}`" for f in r.get("companion", [])) or "none"
        L.append(f"| {r['label']} | `{r['path']}` | {r['n']} | {r['span'][0]:.3f} - {r['span'][1]:.3f} | {comp} |")
    L.append("")
    if s["notes"]:
        L.extend(["## Notes", ""] + [f"- {n}" for n in s["notes"]] + [""])
    if s["figures"]:
        L.extend(["## Figures", ""])
        for name, path in s["figures"].items():
            L.extend([f"![{name}]({Path(path).name})", ""])
    return "\n".join(L)


#: summaries and JSON files are written atomically
write_text = atomic_write_text


def jsonable(x):
    """``x`` with numpy scalars and arrays as plain Python numbers and lists (non-finite
    floats as None), for :func:`json.dumps`."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


# --- the report ------------------------------------------------------------------------------
def _local_en(lat, lon, h, lat0, lon0, h0):
    """East / north [m] of geodetic points in the tangent plane at (lat0, lon0, h0)."""
    d = geodetic_to_ecef(lat, lon, h) - geodetic_to_ecef(lat0, lon0, h0)
    ned = d @ rot_ne(lat0, lon0).T
    return ned[:, 1], ned[:, 0]


def report(results: Sequence, reference, out_dir, labels=None, skip: float = 0.0, outages=None,
           truth_errors=None, gnss=None, quiet: bool = False, max_points: int = 20000,
           figures: bool = True) -> dict:
    """Figures and summary tables of ``results`` against ``reference`` (module docstring).

    Parameters
    ----------
    results : ``.nav`` paths (or Trajectory objects), one row / line each.
    reference : ``.nav`` path, folder with ``truth.nav``, any log :func:`read_log` reads,
        or a Trajectory.
    out_dir : output folder (created).
    labels : names of the results (default: file stems).
    skip : seconds at the start of each result left out of the statistics (shaded grey).
    outages : ``(t0, L, P)``, a dict ``t0``/``L``/``P``, or (start, end) windows.
    truth_errors : ``imu_error_truth.txt`` or its folder (default: beside the reference).
    gnss : i2Nav GNSS file (or GnssData) to draw.
    quiet : print nothing (no progress bar).
    max_points : points per plotted line (decimation).
    figures : False writes the summary only.

    Returns
    -------
    The summary dict also written to ``summary.json``: ``reference``, ``skip``,
    ``outages``, ``units``, ``notes``, ``figures`` (name -> path), ``summary_md``,
    ``summary_json`` and ``results`` (per result ``label``, ``path``, ``n``, ``span``,
    ``rms``, ``max``, ``outage``, ``sensor_rms``, ``companion``).
    """

    t_wall = time.perf_counter()
    if not len(results):
        raise ValueError("no results to report")
    out_dir = Path(out_dir)
    ref_meta: dict = {}
    ref, log_gnss, ref_kind, ref_folder = load_reference(reference, ref_meta)
    onboard = ref_meta["onboard"]
    ref_name = "trajectory" if isinstance(reference, Trajectory) else str(reference)
    notes = []
    if gnss is not None:
        gnss = gnss if isinstance(gnss, GnssData) else read_gnss(gnss)
    elif log_gnss is not None:
        gnss = log_gnss
    # sensor-error truth
    sens_truth = None
    if truth_errors is not None:
        sens_truth = read_sensor_truth(truth_errors)
        if sens_truth is None:
            raise InputError(f"no {' or '.join(TRUTH_FILES)} found", truth_errors)
    elif isinstance(reference, Trajectory):
        sens_truth = _truth_from_trajectory(reference)
    elif ref_folder is not None and ref_kind == ".nav trajectory":
        sens_truth = read_sensor_truth(ref_folder)
    names = _labels(results, labels)
    colors = plots.result_colors(len(results))

    # results, errors, statistics
    rows, series = [], []
    for i, (res, label) in enumerate(zip(results, names)):
        if isinstance(res, Trajectory):
            traj, comp, path = res, None, res.meta.get("source", label)
        else:
            path = str(res)
            traj = read_nav(res)
            comp, cnotes = read_companion(res)
            notes += [f"{label}: {n}" for n in cnotes]
        if comp is None and isinstance(res, Trajectory):
            comp = _companion_from_trajectory(traj)
        try:
            err = _errors(traj, ref)
        except ValueError as e:
            raise InputError(f"{e} (result {traj.t[0]:.3f} - {traj.t[-1]:.3f} s, reference "
                             f"{ref.t[0]:.3f} - {ref.t[-1]:.3f} s)", path) from None
        st = error_stats(err, skip)
        rows.append(dict(label=label, path=path, **st, companion=[] if comp is None else comp.get("files", [])))
        series.append(dict(label=label, color=colors[i], traj=traj, err=err, comp=comp))

    # residuals against the GNSS fixes: the independent measurement, beside every comparison
    lever = ref_meta.get("antlever")
    gres = []
    if gnss is not None and len(gnss.t) > 1:
        with np.errstate(invalid="ignore"):
            for r, sr in zip(rows, series):
                g = gnss_residuals(sr["traj"], gnss, lever)
                r["gnss"] = None if g is None else {k: v for k, v in g.items() if k not in ("t", "d")}
                if g is not None:
                    gres.append(dict(label=sr["label"], color=sr["color"], t=g["t"], d=g["d"]))
            ref_ok = np.isfinite(ref.lat) & np.isfinite(ref.lon) & np.isfinite(ref.h)
            gref = None
            if ref_ok.sum() > 1:
                import dataclasses as dc
                rsel = lambda a: None if a is None else np.asarray(a)[ref_ok]  # noqa: E731
                rt = dc.replace(ref, t=ref.t[ref_ok], lat=ref.lat[ref_ok], lon=ref.lon[ref_ok], h=ref.h[ref_ok],
                                vel_n=rsel(ref.vel_n), euler=np.nan_to_num(rsel(ref.euler)))
                gref = gnss_residuals(rt, gnss, lever)
            ref_gnss = None if gref is None else {k: v for k, v in gref.items() if k not in ("t", "d")}
            if gref is not None:
                gres.append(dict(label="onboard estimate (not truth)" if onboard else "reference", color="black",
                                 t=gref["t"], d=gref["d"]))
        if ref_meta.get("gnss_delay"):
            notes.append(f"GNSS fixes moved to their time of validity by the receiver delay the log states "
                         f"({ref_meta['gnss_delay']:.3f} s)")
    else:
        ref_gnss = None
        if onboard:
            notes.append("the log has no GNSS fixes: no independent measurement to show beside the onboard estimate")

    # what the reference lacks
    ref_pos_ok = np.isfinite(ref.lat) & np.isfinite(ref.lon) & np.isfinite(ref.h)
    ref_hz_ok = np.isfinite(ref.lat) & np.isfinite(ref.lon)
    ref_h_ok = np.isfinite(ref.h)
    ref_vel_ok = np.isfinite(np.asarray(ref.vel_n)).all(1)
    ref_att_ok = np.isfinite(np.asarray(ref.euler)).all(1)
    lacks = dict(horizontal_position=(ref_hz_ok, "north / east / horizontal statistics are n/a and the track "
                                                 "shows the results only"),
                 height=(ref_h_ok, "down statistics are n/a"),
                 velocity=(ref_vel_ok, "velocity statistics are n/a and vel_err.png is left out"),
                 attitude=(ref_att_ok, "attitude statistics are n/a and att_err.png is left out"))
    for what, (ok, consequence) in lacks.items():
        what = what.replace("_", " ")
        if not ok.any():
            notes.append(f"the reference has no {what}: {consequence}")
        elif not ok.all():
            notes.append(f"the reference has {what} at {100 * ok.mean():.1f} % of its epochs: statistics use "
                         "those epochs only")
    if not ref_hz_ok.any() and not ref_h_ok.any():
        notes.append("pos_err.png is left out: the reference has no position")
    t_hi = max(float(s["traj"].t[-1]) for s in series)
    t_lo = min(float(s["traj"].t[0]) for s in series)
    interval = float(np.median(np.diff(gnss.t))) if gnss is not None and len(gnss.t) > 1 else 1.0
    windows, odesc = _parse_outages(outages, min(t_hi, float(ref.t[-1])), interval)
    if odesc is not None:
        odesc["windows"] = [list(w) for w in windows]
        for r, s in zip(rows, series):
            r["outage"] = _outage_stats(s["err"], windows)
    for r, s in zip(rows, series):
        st0 = float(s["err"]["t"][0]) + skip
        r["sensor_rms"] = _sensor_stats(s["comp"], sens_truth, st0)
    for r in rows:      # a reference this far away is the wrong reference, not an estimate's error
        hz = r.get("rms", {}).get("horizontal")
        if hz is not None and np.isfinite(hz) and hz > FAR_REFERENCE_M:
            msg = (f"{r['label']}: horizontal RMS {hz / 1e3:.0f} km against the reference: is it the reference "
                   "of this run (same place, same log)?")
            notes.append(msg)
            if not quiet:
                warnings.warn(msg, UserWarning, stacklevel=2)

    # plotting data
    t0 = float(np.floor(t_lo))
    span_ref = (ref.t >= t_lo - 1.0) & (ref.t <= t_hi + 1.0)
    origin = None
    if ref_pos_ok[span_ref].any():
        k = np.flatnonzero(ref_pos_ok & span_ref)[0]
        origin = (ref.lat[k], ref.lon[k], ref.h[k])
    else:
        tr = series[0]["traj"]
        origin = (tr.lat[0], tr.lon[0], tr.h[0])
    with np.errstate(invalid="ignore"):
        ref_track = None
        if ref_hz_ok[span_ref].any():
            rr = np.flatnonzero(span_ref)
            h = np.where(np.isfinite(ref.h[rr]), ref.h[rr], origin[2])
            e, n = _local_en(ref.lat[rr], ref.lon[rr], h, *origin)
            ref_track = dict(t=ref.t[rr], east=e, north=n, h=ref.h[rr], label="reference")
        res_tracks = []
        for s in series:
            tr = s["traj"]
            e, n = _local_en(tr.lat, tr.lon, tr.h, *origin)
            res_tracks.append(dict(t=np.asarray(tr.t, float), east=e, north=n, h=np.asarray(tr.h, float),
                                   label=s["label"], color=s["color"]))
        gnss_d = None
        if gnss is not None and len(gnss.t):
            g = (gnss.t >= t_lo - 1.0) & (gnss.t <= t_hi + 1.0)
            e, n = _local_en(gnss.lat[g], gnss.lon[g], gnss.h[g], *origin)
            gnss_d = dict(t=gnss.t[g], east=e, north=n, h=gnss.h[g])

    skip_until = skip if skip > 0 else 0.0
    skip_until = (t_lo + skip_until - t0) if skip_until else 0.0

    def err_series(kind):
        out = []
        key = dict(pos="pos_std", vel="vel_std", att="att_std")[kind]
        for s in series:
            c = s["comp"]
            sig = None if c is None or c.get(key) is None else c[key]
            out.append(dict(label=s["label"], color=s["color"], t=s["err"]["t"], err=s["err"][kind],
                            sig_t=None if sig is None else c["std_t"], sig=sig))
        return out

    jobs = []
    track_note = "" if ref_track is not None else "reference has no horizontal position: results only"
    jobs.append(("track", lambda: plots.track_figure(ref_track, res_tracks, gnss_d, windows,
                                                     title="Track (east / north from the start)",
                                                     note=track_note, max_points=max_points)))
    h_ref = ref_track if (ref_track is not None and np.isfinite(ref_track["h"]).any()) else None
    if h_ref is None and ref_h_ok[span_ref].any():
        h_ref = dict(t=ref.t[span_ref], h=ref.h[span_ref], label="reference")
    jobs.append(("height", lambda: plots.height_figure(h_ref, res_tracks, gnss_d, windows, t0, skip_until,
                                                       note="" if h_ref is not None else "reference has no height",
                                                       max_points=max_points)))
    if ref_hz_ok.any() or ref_h_ok.any():
        jobs.append(("pos_err", lambda: plots.error_figure("pos", err_series("pos"), windows, t0, skip_until,
                                                           max_points=max_points)))
    if ref_vel_ok.any():
        jobs.append(("vel_err", lambda: plots.error_figure("vel", err_series("vel"), windows, t0, skip_until,
                                                           max_points=max_points)))
    if ref_att_ok.any():
        jobs.append(("att_err", lambda: plots.error_figure("att", err_series("att"), windows, t0, skip_until,
                                                           max_points=max_points)))
    if gres:
        jobs.append(("gnss_residuals", lambda: plots.gnss_residual_figure(gres, windows, t0, max_points=max_points)))
    for kind, gk, ak in (("bias", "gyro_bias", "accel_bias"), ("scale", "gyro_scale", "accel_scale")):
        sers = [dict(label=s["label"], color=s["color"], t=s["comp"]["sens_t"], gyro=s["comp"][gk],
                     accel=s["comp"][ak], gyro_std=s["comp"].get(gk + "_std"),
                     accel_std=s["comp"].get(ak + "_std"))
                for s in series if s["comp"] is not None and s["comp"].get(gk) is not None
                and (np.isfinite(s["comp"][gk]).any() or np.isfinite(s["comp"][ak]).any())]
        if not sers:        # no result estimated these (e.g. a graph run without scale states)
            continue
        truth = None
        if sens_truth is not None and (sens_truth.get(gk) is not None or sens_truth.get(ak) is not None):
            tt = sens_truth["t"] if sens_truth["t"] is not None else np.array([t_lo, t_hi])
            sel = (tt >= t_lo - 1.0) & (tt <= t_hi + 1.0)
            if sel.sum() < 2:
                sel = np.ones(len(tt), bool)

            def pick(a, sel=sel, n=len(tt)):
                if a is None:
                    return None
                a = np.asarray(a, float)
                return a[sel] if a.ndim == 2 else np.broadcast_to(a, (int(sel.sum()), 3))
            truth = dict(t=tt[sel], gyro=pick(sens_truth.get(gk)), accel=pick(sens_truth.get(ak)))
        jobs.append((kind, lambda sers=sers, truth=truth, kind=kind: plots.sensor_figure(
            kind, sers, truth, windows, t0, skip_until, max_points=max_points)))
    out_dir.mkdir(parents=True, exist_ok=True)
    it = jobs if figures else []
    if it and not quiet:
        try:
            from tqdm import tqdm
            it = tqdm(jobs, desc="figures", unit="fig", leave=False, disable=None)   # off when not a terminal
        except ImportError:                          # pragma: no cover - tqdm is a dependency
            pass
    made = {}
    for name, make in it:
        fig = make()
        path = out_dir / f"{name}.png"
        plots.save(fig, path)
        made[name] = str(path)
    figures = made

    summary = dict(reference=ref_name, reference_kind=ref_kind, reference_is_onboard=onboard,
                   reference_gnss=ref_gnss, skip=float(skip), outages=odesc, units=UNITS,
                   sensor_units=dict(gyro_bias="deg/h", accel_bias="mGal", gyro_scale="ppm", accel_scale="ppm"),
                   sensor_truth=None if sens_truth is None else sens_truth["files"],
                   gnss=None if gnss is None else int(len(gnss.t)), notes=notes, figures=figures, results=rows)
    md_path, js_path = out_dir / "summary.md", out_dir / "summary.json"
    summary["summary_md"], summary["summary_json"] = str(md_path), str(js_path)
    summary = jsonable(summary)
    write_text(md_path, _markdown(summary))
    write_text(js_path, json.dumps(summary, indent=2) + "\n")
    if not quiet:
        wall = time.perf_counter() - t_wall
        print(f"report: {len(rows)} result(s) against {ref_name} in {wall:.1f} s")
        what = "the onboard estimate (not truth)" if onboard else "the reference"
        if onboard and ref_gnss is not None:
            print(f"  onboard estimate against the {ref_gnss['n']} GNSS fixes: horizontal RMS {_fmt(ref_gnss['rms'])} m; "
                  f"it lags them by {ref_gnss['lag']:.2f} s (RMS {_fmt(ref_gnss['rms_at_lag'])} m at that lag)")
        for r in rows:
            g = r.get("gnss")
            vs_g = (f"against the {g['n']} GNSS fixes: horizontal RMS {_fmt(g['rms'])} m (max {_fmt(g['max'])}); "
                    if g else "")
            print(f"  {r['label']}: {vs_g}against {what}: horizontal RMS {_fmt(r['rms']['horizontal'])} m, "
                  f"yaw RMS {_fmt(r['rms']['yaw'])} deg")
        for n in notes:
            print(f"  note: {n}")
        print(f"  figures -> {out_dir}/ ({', '.join(f'{k}.png' for k in figures)})")
        print(f"  summary -> {md_path}, {js_path}")
    return summary


def _companion_from_trajectory(tr: Trajectory) -> Optional[dict]:
    """The std / sensor members of an in-memory Trajectory in :func:`read_companion`'s layout."""
    out = {"files": []}
    t = np.asarray(tr.t, float)
    if tr.pos_std is not None or tr.vel_std is not None or tr.att_std is not None:
        out.update(std_t=t, pos_std=tr.pos_std, vel_std=tr.vel_std, att_std=tr.att_std)
    if tr.gyro_bias is not None or tr.accel_bias is not None:
        n = len(t)

        def tab(a):
            return None if a is None else np.broadcast_to(np.asarray(a, float), (n, 3))
        out.update(sens_t=t, gyro_bias=tab(tr.gyro_bias), accel_bias=tab(tr.accel_bias),
                   gyro_scale=tab(tr.gyro_scale), accel_scale=tab(tr.accel_scale))
    return out if len(out) > 1 else None


# --- command line ----------------------------------------------------------------------------
def add_arguments(p) -> None:
    """The ``fusion report`` options on an argparse (sub)parser; run with :func:`run_from_args`."""
    p.add_argument("results", nargs="+", help="result .nav files (companion *_std.txt read when present)")
    p.add_argument("--reference", required=True,
                   help="truth .nav (or a folder holding truth.nav), or a log whose onboard estimate is "
                        "the reference")
    p.add_argument("--out", required=True, help="output folder for the PNG figures, summary.md and summary.json")
    p.add_argument("--labels", nargs="+", default=None, help="names of the results (default: file stems)")
    p.add_argument("--skip", type=float, default=0.0, help="seconds at the start left out of the statistics")
    p.add_argument("--outage", nargs=3, type=float, metavar=("T0", "L", "P"), default=None,
                   help="GNSS outages, OB_GINS convention: epochs T0+kP ... T0+kP+L-1 removed")
    p.add_argument("--config", default=None,
                   help="KF-GINS config: its outage keys (isuseoutage, outagetime/len/period) and GNSS file")
    p.add_argument("--gnss", default=None, help="i2Nav GNSS file to draw on the map")
    p.add_argument("--truth-errors", default=None,
                   help="imu_error_truth.txt (or its folder); default: beside the reference")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")


def _nav_span(path):
    """(first, last) time [s] of a ``.nav`` file from its first and last data lines, or None."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096).splitlines()
            fh.seek(0, 2)
            fh.seek(max(0, fh.tell() - 4096))
            tail = fh.read().splitlines()
    except OSError:
        return None
    rows = [[float(x) for x in ln.split()] for ln in head[:-1] + tail[1:]
            if ln.strip() and ln.lstrip()[:1] not in (b"#", b"%") and len(ln.split()) == 11
            and all(_isnum(x) for x in ln.split())]
    if not rows:
        return None
    first, last = rows[0], rows[-1]
    return first[1], last[1] + (last[0] - first[0]) * 604800.0


def _isnum(x) -> bool:
    try:
        float(x)
    except ValueError:
        return False
    return True


def check_args(args) -> None:
    """InputError for report options that cannot work (before any file is read in full):
    ``--labels`` not one per result, ``--skip`` negative, non-finite or not shorter than a
    result, ``--outage`` with a non-positive length or period."""
    if args.labels is not None and len(args.labels) != len(args.results):
        raise InputError(f"--labels: {len(args.labels)} label(s) for {len(args.results)} result(s); "
                         "give one per result")
    if not (np.isfinite(args.skip) and args.skip >= 0):
        raise InputError(f"--skip must be a non-negative number of seconds, got {args.skip:g}")
    if args.outage is not None and not (args.outage[1] > 0 and args.outage[2] > args.outage[1]):
        raise InputError(f"--outage T0 L P needs 0 < L < P, got L = {args.outage[1]:g}, P = {args.outage[2]:g}")
    for r in args.results:
        span = _nav_span(r)
        if span is not None and args.skip >= span[1] - span[0]:
            raise InputError(f"--skip {args.skip:g} s leaves nothing: the result spans {span[1] - span[0]:.3f} s", r)


def run_from_args(args) -> dict:
    """:func:`report` from the options of :func:`add_arguments` (checked by :func:`check_args`)."""
    check_args(args)
    outages, gnss = args.outage, args.gnss
    if args.config is not None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cfg = load_config(args.config)
        if outages is None and cfg.use_outage:
            outages = (cfg.outage_time, cfg.outage_len, cfg.outage_period)
        if gnss is None and cfg.gnss_path is not None:
            gnss = cfg.gnss_path
    return report(args.results, args.reference, args.out, labels=args.labels, skip=args.skip, outages=outages,
                  truth_errors=args.truth_errors, gnss=gnss, quiet=args.quiet)
