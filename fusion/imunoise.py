"""``fusion allan STATIC_LOG --out DIR``: IMU noise terms from a record at rest, as a
KF-GINS ``imunoise:`` block.

The overlapping Allan deviation (:func:`fusion.allan.allan_deviation`, IEEE Std 952
annex C) of each gyro and accelerometer axis is fitted with white noise plus a
first-order Gauss-Markov bias (:func:`fusion.allan.fit_gauss_markov`, the exact closed
form ``sigma^2(T) = N^2 / T + sigma_GM^2(T)``), the model of KF-GINS's ``imunoise``:

=========  ==========================================  =============
key        term                                        unit
=========  ==========================================  =============
arw        gyro white noise N (the -1/2 slope at 1 s)  deg/sqrt(h)
vrw        accelerometer white noise N                 m/s/sqrt(h)
gbstd      gyro Gauss-Markov bias sigma                deg/h
abstd      accelerometer Gauss-Markov bias sigma       mGal
gsstd      gyro scale-factor sigma                     ppm
asstd      accelerometer scale-factor sigma            ppm
corrtime   Gauss-Markov correlation time               h
=========  ==========================================  =============

A Gauss-Markov bias is identified only when its Allan hump lies well inside the record
(correlation time below a tenth of the record length, so that the hump at 1.89 tau has
at least ~5 clusters): otherwise the bias sigma is the IEEE bias instability of the
curve's floor (``min sigma / 0.664``, an estimate of the drift seen over the record) and
the correlation time is left at the grade preset's, which the block says. Scale factors
are not observable at rest: the block carries the chosen grade preset's values, marked.

Outputs in DIR: ``allan.png`` (log-log curves per axis, fitted terms drawn as slopes),
``imunoise.yaml`` (the block, ready to paste), ``allan.txt`` (the curves, named columns)
and ``allan.json`` (every fitted figure, SI and KF-GINS units).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fusion import allan as A
from fusion.errors import InputError
from fusion.io.detect import read_log
from fusion.io.i2nav import read_imu
from fusion.io.kfgins_yaml import load_config
from fusion.io.textparse import atomic_write, write_columns
from fusion.sensors import preset

DEG = np.pi / 180.0
#: KF-GINS unit of each quantity, as SI per unit
UNITS = {"arw": DEG / 60.0, "vrw": 1.0 / 60.0, "gbstd": DEG / 3600.0, "abstd": 1e-5, "gsstd": 1e-6,
         "asstd": 1e-6, "corrtime": 3600.0}
UNIT_TEXT = {"arw": "deg/sqrt(h)", "vrw": "m/s/sqrt(h)", "gbstd": "deg/h", "abstd": "mGal", "gsstd": "ppm",
             "asstd": "ppm", "corrtime": "h"}
#: a Gauss-Markov fit is kept when tau_c < GM_MAX_FRACTION * record length
GM_MAX_FRACTION = 0.1
#: the fits use cluster times from this many sample intervals on (anti-aliasing filters
#: correlate neighbouring samples: the PX4 ULog sample's curve is flat below ~0.03 s)
FILTER_SAMPLES = 20


def rates_of(imu):
    """(N, 3) angular rates [rad/s] and specific forces [m/s^2] of the increments, and the
    nominal interval [s] (the median)."""
    dt = imu.dt
    return imu.dtheta / dt[:, None], imu.dvel / dt[:, None], float(np.median(dt))


def fit_axis(taus, adev, duration, t_min):
    """Noise terms of one axis from the cluster times ``>= t_min`` [s] (above the sensor's
    anti-aliasing filter, whose correlation flattens the shortest-T end of the curve):
    ``white`` N, ``bias_sigma``, ``corr_time`` [s] (None if not identified),
    ``bias_instability`` B (floor / 0.664), ``gm_identified``."""
    use = taus >= t_min
    taus, adev = taus[use], adev[use]
    B = A.fit_bias_instability(taus, adev)
    try:
        gm = A.fit_gauss_markov(taus, adev, duration=duration)
    except (ValueError, FloatingPointError):
        gm = None
    ok = (gm is not None and np.isfinite(gm["tau_c"]) and t_min < gm["tau_c"] < GM_MAX_FRACTION * duration)
    white = gm["white"] if ok else A.fit_arw(taus, adev)
    return dict(white=float(white), bias_sigma=float(gm["sigma"] if ok else B), corr_time=gm["tau_c"] if ok else None,
                bias_instability=float(B), tau_min=float(taus[int(np.argmin(adev))]), gm_identified=bool(ok))


def still_interval(imu, window: float = 1.0, factor: float = 5.0):
    """(t_start, t_end) of the longest run of ``window``-s blocks at rest: blocks whose gyro
    and accelerometer standard deviations (norm over the axes) stay below ``factor`` times
    their median over the record (handling before and after a static test moves the
    sensor by orders of magnitude more than its noise)."""
    w, f, dt = rates_of(imu)
    m = max(int(round(window / dt)), 2)
    nb = len(w) // m
    if nb < 3:
        return float(imu.t0), float(imu.t[-1])
    sw = np.linalg.norm(w[:nb * m].reshape(nb, m, 3).std(1), axis=1)
    sf = np.linalg.norm(f[:nb * m].reshape(nb, m, 3).std(1), axis=1)
    ok = (sw < factor * np.median(sw)) & (sf < factor * np.median(sf))
    edges = np.flatnonzero(np.diff(np.r_[0, ok.astype(int), 0]))
    s, e = max(zip(edges[::2], edges[1::2]), key=lambda r: r[1] - r[0])
    t_blk_start = np.r_[imu.t0, imu.t[:-1]][::m]
    return float(t_blk_start[s]), float(imu.t[min(e * m, len(imu)) - 1])


def identify(imu, grade: str = "consumer", t_start=None, t_end=None) -> dict:
    """Allan curves and noise terms of a static IMU record (:class:`~fusion.types.ImuData`).

    Returns a dict: ``taus`` (M,), ``gyro_adev`` and ``accel_adev`` (M, 3) [rad/s, m/s^2],
    ``gyro`` and ``accel`` (lists of :func:`fit_axis` per axis), ``imunoise`` (KF-GINS
    units: per-axis lists and ``corrtime``), ``notes``, ``duration``, ``rate``.
    """
    notes = []
    if t_start is None and t_end is None:
        t_start, t_end = still_interval(imu)
        if t_start > imu.t0 + 1.0 or t_end < imu.t[-1] - 1.0:
            notes.append(f"longest interval at rest: {t_start:.3f} .. {t_end:.3f} s of {imu.t0:.3f} .. "
                         f"{imu.t[-1]:.3f} s (set --start/--end to choose)")
    imu = imu.slice(-np.inf if t_start is None else t_start, np.inf if t_end is None else t_end)
    gaps = int(np.count_nonzero(imu.dt > 1.5 * np.median(imu.dt)))
    if gaps:
        notes.append(f"{gaps} IMU intervals longer than 1.5 x nominal (dropouts): the curves treat samples "
                     "as evenly spaced")
    if len(imu) < 100:
        raise InputError(f"only {len(imu)} IMU samples: the Allan deviation needs a longer record at rest")
    w, f, dt = rates_of(imu)
    duration = float(imu.t[-1] - imu.t0)
    taus, gad = A.allan_deviation(w, dt, points_per_decade=8)
    _, aad = A.allan_deviation(f, dt, taus=taus)
    t_min = FILTER_SAMPLES * dt
    gyro = [fit_axis(taus, gad[:, k], duration, t_min) for k in range(3)]
    accel = [fit_axis(taus, aad[:, k], duration, t_min) for k in range(3)]
    model = preset(grade)
    corr = [a["corr_time"] for a in gyro + accel if a["corr_time"] is not None]
    if corr:
        corrtime = float(np.exp(np.mean(np.log(corr))))
        if len(corr) < 6:
            notes.append(f"Gauss-Markov correlation time identified on {len(corr)} of 6 axes; corrtime is their "
                         "geometric mean")
    else:
        corrtime = float(model.gyro.corr_time[0])
        notes.append(f"no Gauss-Markov bias identifiable in a {duration:.0f} s record (its Allan hump must lie "
                     f"below {GM_MAX_FRACTION * duration:.0f} s): gbstd/abstd are the bias instability of the "
                     f"floor (min sigma / 0.664), corrtime is the {grade} preset's")
    notes.append(f"gsstd/asstd: scale factors are not observable at rest; the {grade} preset's values")
    imunoise = {"arw": [a["white"] / UNITS["arw"] for a in gyro], "vrw": [a["white"] / UNITS["vrw"] for a in accel],
                "gbstd": [a["bias_sigma"] / UNITS["gbstd"] for a in gyro],
                "abstd": [a["bias_sigma"] / UNITS["abstd"] for a in accel],
                "gsstd": list(model.gyro.scale / UNITS["gsstd"]), "asstd": list(model.accel.scale / UNITS["asstd"]),
                "corrtime": corrtime / UNITS["corrtime"]}
    return dict(taus=taus, gyro_adev=gad, accel_adev=aad, gyro=gyro, accel=accel, imunoise=imunoise, notes=notes,
                duration=duration, rate=1.0 / dt, grade=grade, t_start=float(imu.t0), t_end=float(imu.t[-1]))


def imunoise_block(res) -> str:
    """The KF-GINS ``imunoise:`` YAML block of :func:`identify`'s result, units as comments."""
    n = res["imunoise"]
    v = lambda a: "[" + ", ".join(f"{x:.6g}" for x in a) + "]"  # noqa: E731
    lines = [f"# IMU noise from the Allan deviation of a {res['duration']:.1f} s static record "
             f"({res['rate']:.0f} Hz), fusion allan"] + [f"# note: {t}" for t in res["notes"]] + ["imunoise:"]
    for k in ("arw", "vrw", "gbstd", "abstd", "gsstd", "asstd"):
        lines.append(f"  {k}: {v(n[k])}    # [{UNIT_TEXT[k]}]")
    lines.append(f"  corrtime: {n['corrtime']:.6g}    # [{UNIT_TEXT['corrtime']}]")
    return "\n".join(lines) + "\n"


def plot(res, path):
    """Log-log Allan deviation of each axis, with the fitted white-noise (-1/2) slope and
    the Gauss-Markov curve (or the bias-instability floor) drawn over it."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t = res["taus"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5), constrained_layout=True)
    for ax, key, scale, unit in ((axes[0], "gyro", 3600 / DEG, "deg/h"), (axes[1], "accel", 1e5, "mGal")):
        ad = res[key + "_adev"]
        for k, (c, name) in enumerate(zip("rgb", "xyz")):
            fit = res[key][k]
            ax.loglog(t, ad[:, k] * scale, c + "-", lw=1.5, label=f"{name}")
            ax.loglog(t, fit["white"] / np.sqrt(t) * scale, c + "--", lw=0.8,
                      label=f"{name} white N (slope -1/2)")
            if fit["gm_identified"]:
                ax.loglog(t, A.allan_gm1(t, fit["bias_sigma"], fit["corr_time"]) * scale, c + ":", lw=1.2,
                          label=f"{name} Gauss-Markov (tau {fit['corr_time']:.3g} s)")
            else:
                ax.loglog(t, np.full_like(t, A.FLICKER_FLOOR * fit["bias_instability"]) * scale, c + ":", lw=1.2,
                          label=f"{name} floor 0.664 B (slope 0)")
        ax.set_xlabel("cluster time T [s]")
        ax.set_ylabel(f"Allan deviation [{unit}]")
        ax.set_title(f"{'gyroscopes' if key == 'gyro' else 'accelerometers'}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, ncol=1)
    fig.suptitle(f"overlapping Allan deviation, {res['duration']:.1f} s at rest, {res['rate']:.0f} Hz")
    with atomic_write(path) as fh:
        fig.savefig(fh, format="png", dpi=110)
    plt.close(fig)


def _read_static(path):
    p = Path(path)
    if p.suffix.lower() in (".yaml", ".yml"):
        cfg = load_config(p)
        return read_imu(cfg.imu_path, columns=cfg.imu_columns, rate=cfg.imu_rate)
    return read_log(p).imu


def run_allan(path, out_dir, grade: str = "consumer", t_start=None, t_end=None, quiet: bool = False) -> dict:
    """``fusion allan``: read the static record (a log, an i2Nav IMU file, or a config's IMU
    file), identify the noise terms (:func:`identify`) and write DIR's four files."""
    res = identify(_read_static(path), grade, t_start, t_end)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plot(res, out / "allan.png")
    block = imunoise_block(res)
    with atomic_write(out / "imunoise.yaml") as fh:
        fh.write(block.encode())
    cols = [res["taus"], *(res["gyro_adev"] * 3600 / DEG).T, *(res["accel_adev"] * 1e5).T]
    write_columns(out / "allan.txt", cols, "%.6f" + " %.6e" * 6,
                  header="T[s] gyro_x[deg/h] gyro_y[deg/h] gyro_z[deg/h] accel_x[mGal] accel_y[mGal] accel_z[mGal]")
    js = {k: res[k] for k in ("imunoise", "notes", "duration", "rate", "grade", "gyro", "accel")}
    js["source"] = str(path)
    with atomic_write(out / "allan.json") as fh:
        fh.write(json.dumps(js, indent=1).encode())
    if not quiet:
        print(block + f"-> {out / 'allan.png'}, {out / 'imunoise.yaml'}, {out / 'allan.txt'}, {out / 'allan.json'}")
    return res
