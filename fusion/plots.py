"""Matplotlib figures of navigation results: track map, height, error histories with
+-3 sigma bounds, sensor-error estimates against truth.

Every function takes plain arrays (SI units, radians; converted here for display) and
returns a :class:`matplotlib.figure.Figure` built without ``pyplot``, so nothing depends
on a display or on the global backend (the Agg canvas renders the PNG). Long series are
thinned by :func:`decimate_index` (bucket minima and maxima, so peaks survive) before
they are drawn.

A *series* below is a dict with ``label``, ``color`` and the data of one result.
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Patch
from matplotlib.lines import Line2D
from fusion.io.textparse import atomic_write

MAX_POINTS = 20000                      #: default upper bound of the points drawn per line
DPI = 150
REF_COLOR = "black"
GNSS_COLOR = "0.45"
OUTAGE_COLOR = "tab:orange"
SKIP_COLOR = "0.85"
_PALETTE = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:olive",
            "tab:cyan", "tab:gray")
R2D = 180.0 / np.pi


def result_colors(n: int) -> list:
    """``n`` distinct line colours (the reference is black, outages orange)."""
    if n <= len(_PALETTE):
        return list(_PALETTE[:n])
    from matplotlib import colormaps
    cmap = colormaps["turbo"]
    return [cmap(x) for x in np.linspace(0.05, 0.95, n)]


# --- decimation ------------------------------------------------------------------------------
def decimate_index(cols: Sequence, max_points: int = MAX_POINTS) -> np.ndarray:
    """Indices that keep at most ``max_points`` samples of equally long series.

    The samples are cut into buckets; each bucket keeps the index of the minimum and of
    the maximum of every column in ``cols`` (NaN ignored), plus the first and last
    sample overall, so a line drawn through the kept samples has the same envelope as
    the full line.
    """
    cols = [np.asarray(c, float) for c in cols]
    n = len(cols[0]) if cols else 0
    if n <= max_points:
        return np.arange(n)
    per = 2 * len(cols)
    nb = max(1, (max_points - 2) // per)
    size = -(-n // nb)
    nb = -(-n // size)
    pad = nb * size - n
    base = np.arange(nb) * size
    keep = [np.array([0, n - 1])]
    for c in cols:
        cp = np.concatenate([c, np.full(pad, np.nan)]).reshape(nb, size)
        nan = np.isnan(cp)
        keep.append(base + np.where(nan, np.inf, cp).argmin(1))
        keep.append(base + np.where(nan, -np.inf, cp).argmax(1))
    idx = np.unique(np.concatenate(keep))
    return idx[idx < n]


def _thin(t, y, max_points):
    k = decimate_index([y], max_points)
    return np.asarray(t)[k], np.asarray(y)[k]


# --- decoration ------------------------------------------------------------------------------
def _shade(ax, windows, t0, skip_until=None):
    """Outage windows (orange) and the skipped start (grey) on a time axis."""
    if skip_until is not None and skip_until > 0:
        ax.axvspan(0.0, skip_until, color=SKIP_COLOR, alpha=0.5, lw=0, zorder=0)
    for s, e in windows:
        ax.axvspan(s - t0, e - t0, color=OUTAGE_COLOR, alpha=0.15, lw=0, zorder=0)


def _extra_handles(windows, skip_until):
    h = []
    if len(windows):
        h.append(Patch(color=OUTAGE_COLOR, alpha=0.3, label="GNSS outage"))
    if skip_until:
        h.append(Patch(color=SKIP_COLOR, alpha=0.8, label="skipped in statistics"))
    return h


def _handles(ax, extra=(), sigma=False):
    handles, labels = ax.get_legend_handles_labels()
    if sigma:
        handles.append(Line2D([], [], color="0.3", ls="--", lw=0.9))
        labels.append("±3σ (dashed, same colour)")
    for p in extra:
        handles.append(p)
        labels.append(p.get_label())
    return handles, labels


def _legend(ax, extra=(), sigma=False, ncol=None):
    handles, labels = _handles(ax, extra, sigma)
    if handles:
        ax.legend(handles, labels, loc="best", fontsize=8, framealpha=0.85,
                  ncol=ncol or min(4, len(handles)))


def _time_label(t0):
    return f"time [s] since t0 = {t0:.1f} s" + (" (seconds of week)" if t0 > 86400 else "")


def _limits(values, bounds, skip_mask_fn):
    """A symmetric y range covering the errors (after the skip) and the typical 3 sigma."""
    m = 0.0
    for t, y in values:
        sel = skip_mask_fn(t)
        v = np.abs(y[sel]) if sel.any() else np.abs(y)
        v = v[np.isfinite(v)]
        if len(v):
            m = max(m, float(v.max()))
    for t, b in bounds:
        sel = skip_mask_fn(t)
        v = b[sel] if sel.any() else b
        v = v[np.isfinite(v)]
        if len(v):
            m = max(m, float(np.percentile(v, 90)))
    return 1.15 * m if m > 0 else None


def _p90(t, v, sel_fn):
    """90th percentile of the finite ``v`` after the skip (all of it if the skip leaves none)."""
    sel = sel_fn(t)
    v = v[sel] if sel.any() else v
    v = v[np.isfinite(v)]
    return float(np.percentile(v, 90)) if len(v) else np.inf


def _margins(fig, left=0.9, right=0.2, top=0.45, bottom=0.6) -> None:
    """Fixed margins [in] of a one-panel figure: the room ``tight_layout`` found for the
    tick and axis labels and the title, without its extra pass over the tick labels (a
    log axis' minor ticks made it ~0.3 s per figure)."""
    w, h = fig.get_figwidth(), fig.get_figheight()
    fig.subplots_adjust(left=left / w, right=1.0 - right / w, top=1.0 - top / h, bottom=bottom / h)


def _new_figure(w, h, layout=None):
    return Figure(figsize=(w, h), dpi=DPI, layout=layout)


# --- figures ---------------------------------------------------------------------------------
def track_figure(reference: Optional[dict], results: list, gnss: Optional[dict] = None, windows=(),
                 title: str = "Track", note: str = "", max_points: int = MAX_POINTS) -> Figure:
    """Plan view: east / north [m] from a common origin, equal aspect.

    ``reference`` / each result: dict ``t``, ``east``, ``north`` (and ``label``, ``color``
    for results); ``gnss``: dict ``t``, ``east``, ``north``; ``windows``: outage (start,
    end) pairs, whose part of the reference track (else the first result's) is drawn
    thick in orange; the fixes inside them are left out.
    """
    fig = _new_figure(8.5, 8.0)
    ax = fig.add_subplot(1, 1, 1)
    base = reference if reference is not None else (results[0] if results else None)
    if base is not None and len(windows):
        t = np.asarray(base["t"])
        first = True
        for s, e in windows:
            k = np.flatnonzero((t > s) & (t < e))
            if len(k) < 2:
                continue
            kk = k[decimate_index([base["east"][k], base["north"][k]], max_points // 10)]
            ax.plot(base["east"][kk], base["north"][kk], color=OUTAGE_COLOR, lw=7, alpha=0.45,
                    solid_capstyle="round", zorder=1, label="GNSS outage" if first else None)
            first = False
    if gnss is not None and len(gnss["t"]):
        keep = np.ones(len(gnss["t"]), bool)
        for s, e in windows:
            keep &= ~((gnss["t"] > s) & (gnss["t"] < e))
        ax.plot(gnss["east"][keep], gnss["north"][keep], ".", color=GNSS_COLOR, ms=2.5, zorder=2,
                label=f"GNSS fixes ({int(keep.sum())})")
    if reference is not None:
        k = decimate_index([reference["east"], reference["north"]], max_points)
        ax.plot(reference["east"][k], reference["north"][k], color=REF_COLOR, lw=1.6, zorder=3,
                label=reference.get("label", "reference"))
    for r in results:
        k = decimate_index([r["east"], r["north"]], max_points)
        ax.plot(r["east"][k], r["north"][k], color=r["color"], lw=1.0, zorder=4, label=r["label"])
    if base is not None:
        i0 = np.flatnonzero(np.isfinite(base["east"]) & np.isfinite(base["north"]))
        if len(i0):
            ax.plot(base["east"][i0[0]], base["north"][i0[0]], "^", color="tab:green", ms=9, mec="k", zorder=5,
                    label="start")
            ax.plot(base["east"][i0[-1]], base["north"][i0[-1]], "s", color="tab:red", ms=8, mec="k", zorder=5,
                    label="end")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_title(title + (f"\n{note}" if note else ""), fontsize=11)
    ax.grid(True, alpha=0.35)
    ax.legend(loc="best", fontsize=8, framealpha=0.85)
    _margins(fig, top=0.25 + 0.2 * (2 if note else 1))
    return fig


def height_figure(reference: Optional[dict], results: list, gnss: Optional[dict], windows, t0: float,
                  skip_until: float = 0.0, note: str = "", max_points: int = MAX_POINTS) -> Figure:
    """Ellipsoidal height [m] against time; dicts with ``t``, ``h`` (results: ``label``, ``color``)."""
    fig = _new_figure(11, 4.8)
    ax = fig.add_subplot(1, 1, 1)
    _shade(ax, windows, t0, skip_until)
    if gnss is not None and len(gnss["t"]):
        ax.plot(gnss["t"] - t0, gnss["h"], ".", color=GNSS_COLOR, ms=2.5, label="GNSS fixes")
    if reference is not None:
        tt, hh = _thin(reference["t"] - t0, reference["h"], max_points)
        ax.plot(tt, hh, color=REF_COLOR, lw=1.6, label=reference.get("label", "reference"))
    for r in results:
        tt, hh = _thin(r["t"] - t0, r["h"], max_points)
        ax.plot(tt, hh, color=r["color"], lw=1.0, label=r["label"])
    ax.set_xlabel(_time_label(t0))
    ax.set_ylabel("height [m] (ellipsoidal)")
    ax.set_title("Height" + (f"\n{note}" if note else ""), fontsize=11)
    ax.grid(True, alpha=0.35)
    _legend(ax, _extra_handles(windows, skip_until))
    if results:
        ax.set_xlim(min(r["t"][0] for r in results) - t0, max(r["t"][-1] for r in results) - t0)
    _margins(fig, top=0.25 + 0.2 * (2 if note else 1))
    return fig


def time_panels(title: str, panels: Sequence[str], unit: str, series: list, windows, t0: float,
                skip_until: float = 0.0, truth: Optional[dict] = None, layout=None, symmetric: bool = True,
                note: str = "", max_points: int = MAX_POINTS) -> Figure:
    """One panel per component against time, all series overlaid.

    Parameters
    ----------
    panels : the panel names (y labels get ``[unit]``).
    series : dicts ``label``, ``color``, ``t`` (M,), ``y`` (M, P) in display units, and
        optionally ``sig_t`` (K,), ``sig`` (K, P) one-sigma values, drawn as dashed
        +-3 sigma bounds around zero (``symmetric``) or around the line (sensor errors).
    truth : optional dict ``t``, ``y`` (M, P) drawn in black (``label`` "truth").
    layout : (rows, cols); default one column.
    """
    P = len(panels)
    rows, cols = layout or (P, 1)
    fig = _new_figure(11 if cols == 1 else 5.0 * cols, 2.3 * rows + 1.4 if cols == 1 else 3.2 * rows + 1.3)
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False).ravel()
    t_lo = min((s["t"][0] for s in series), default=0.0)
    t_hi = max((s["t"][-1] for s in series), default=1.0)
    stat_from = t_lo + skip_until

    def after_skip(t):
        return np.asarray(t) >= stat_from

    any_sigma = False
    for j in range(P):
        ax = axes[j]
        _shade(ax, windows, t0, skip_until if skip_until else None)
        vals, bnds = [], []
        if truth is not None:
            tt, yy = _thin(truth["t"] - t0, truth["y"][:, j], max_points)
            ax.plot(tt, yy, color=REF_COLOR, lw=1.6, label=truth.get("label", "truth") if j == 0 else None)
            vals.append((truth["t"], truth["y"][:, j]))
        for s in series:
            y = s["y"][:, j]
            if not np.isfinite(y).any():
                continue
            tt, yy = _thin(s["t"] - t0, y, max_points)
            ax.plot(tt, yy, color=s["color"], lw=0.9, label=s["label"] if j == 0 else None)
            vals.append((s["t"], y))
            sig = s.get("sig")
            if sig is not None and np.isfinite(sig[:, j]).any():
                any_sigma = True
                st = np.asarray(s["sig_t"])
                center = 0.0 if symmetric else np.interp(st, s["t"], y)
                k = decimate_index([sig[:, j]], max_points)
                for sgn in (1, -1):
                    ax.plot(st[k] - t0, (center if np.isscalar(center) else center[k]) + sgn * 3 * sig[k, j],
                            color=s["color"], ls="--", lw=0.8, alpha=0.75)
                bnds.append((st, 3 * sig[:, j]))
                if not symmetric:
                    c = center if not np.isscalar(center) else np.zeros(len(st))
                    vals.append((st, c + 3 * np.minimum(sig[:, j], _p90(st, sig[:, j], after_skip))))
                    vals.append((st, c - 3 * np.minimum(sig[:, j], _p90(st, sig[:, j], after_skip))))
        if symmetric:
            lim = _limits(vals, bnds, after_skip)
            if lim:
                ax.set_ylim(-lim, lim)
        else:
            lo, hi = np.inf, -np.inf
            for t, y in vals:
                sel = after_skip(t)
                v = y[sel] if sel.any() else y
                v = v[np.isfinite(v)]
                if len(v):
                    lo, hi = min(lo, v.min()), max(hi, v.max())
            if np.isfinite(lo):
                size = max(abs(lo), abs(hi))
                if hi - lo < 1e-6 * max(size, 1.0):        # a flat line: a readable range around it
                    pad = max(0.05 * size, 1.0)
                else:
                    pad = 0.1 * (hi - lo)
                ax.set_ylim(lo - pad, hi + pad)
        ax.set_ylabel(f"{panels[j]} [{unit}]")
        ax.grid(True, alpha=0.35)
        ax.set_xlim(t_lo - t0, t_hi - t0)
    for ax in axes[P:]:
        ax.set_visible(False)
    for ax in axes[max(0, P - cols):P]:
        ax.set_xlabel(_time_label(t0))
    handles, labels = _handles(axes[0], _extra_handles(windows, skip_until), sigma=any_sigma)
    heading = title + (f"\n{note}" if note else "")
    ncol = min(6, len(handles)) if handles else 1
    _fixed_layout(fig, heading.count("\n") + 1, -(-len(handles) // ncol) if handles else 0, cols)
    fig.suptitle(heading, fontsize=12, y=1.0 - 0.08 / fig.get_figheight(), va="top")
    if handles:
        fig.legend(handles, labels, loc="lower center", bbox_to_anchor=(0.5, 0.02 / fig.get_figheight()),
                   fontsize=9, frameon=False, ncol=ncol)
    return fig


def _fixed_layout(fig, title_lines: int, legend_rows: int, cols: int) -> None:
    """Fixed margins in inches for :func:`time_panels` (title lines on top, the x label and
    the legend rows below, tick and axis labels left): what the constrained layout found,
    without its extra passes over every tick label (~40 % of the drawing time)."""
    w, h = fig.get_figwidth(), fig.get_figheight()
    left, right = 0.95, 0.2
    top = 0.2 + 0.24 * title_lines
    bottom = 0.62 + 0.24 * legend_rows
    ax_w = (w - left - right - (cols - 1) * left) / cols
    fig.subplots_adjust(left=left / w, right=1.0 - right / w, top=1.0 - top / h, bottom=bottom / h,
                        hspace=0.12, wspace=left / max(ax_w, 0.1))


def error_figure(kind: str, series: list, windows, t0: float, skip_until: float = 0.0,
                 note: str = "", max_points: int = MAX_POINTS) -> Figure:
    """Position (``pos``: N, E, D, horizontal [m]), velocity (``vel`` [m/s]) or attitude
    (``att``: roll, pitch, yaw [deg]) errors, estimate minus reference.

    ``series`` dicts carry ``t``, ``err`` (M, 3) in SI / radians and optionally ``sig_t``,
    ``sig`` (K, 3) one-sigma in the same units.
    """
    if kind == "pos":
        panels, unit, f, title = ["north", "east", "down", "horizontal"], "m", 1.0, "Position error"
    elif kind == "vel":
        panels, unit, f, title = ["north", "east", "down"], "m/s", 1.0, "Velocity error"
    elif kind == "att":
        panels, unit, f, title = ["roll", "pitch", "yaw"], "deg", R2D, "Attitude error"
    else:
        raise ValueError(f"unknown error kind {kind!r}")
    out = []
    for s in series:
        y = np.asarray(s["err"], float) * f
        sig = None if s.get("sig") is None else np.asarray(s["sig"], float) * f
        if kind == "pos":
            y = np.column_stack([y, np.hypot(y[:, 0], y[:, 1])])
            if sig is not None:
                sig = np.column_stack([sig, np.full(len(sig), np.nan)])
        out.append(dict(label=s["label"], color=s["color"], t=np.asarray(s["t"], float), y=y,
                        sig_t=s.get("sig_t"), sig=sig))
    fig = time_panels(title + " (estimate − reference)", panels, unit, out, windows, t0, skip_until,
                      note=note, max_points=max_points)
    if kind == "pos":                              # horizontal error is >= 0
        ax = fig.axes[3]
        lo, hi = ax.get_ylim()
        ax.set_ylim(0, hi)
    return fig


def sensor_figure(kind: str, series: list, truth: Optional[dict], windows, t0: float, skip_until: float = 0.0,
                  max_points: int = MAX_POINTS) -> Figure:
    """Sensor-error estimates against truth, gyro row and accelerometer row.

    ``kind`` ``bias`` (gyro [deg/h], accel [mGal]) or ``scale`` (both [ppm]); the series
    carry ``t``, ``gyro``, ``accel`` (M, 3) in SI (rad/s, m/s^2, -) and optionally
    ``gyro_std``, ``accel_std``; ``truth`` has ``t`` and ``gyro`` / ``accel`` (either may
    be None).
    """
    if kind == "bias":
        fg, fa, ug, ua, title = R2D * 3600.0, 1e5, "deg/h", "mGal", "IMU bias estimates"
    elif kind == "scale":
        fg, fa, ug, ua, title = 1e6, 1e6, "ppm", "ppm", "IMU scale-factor estimates"
    else:
        raise ValueError(f"unknown sensor kind {kind!r}")
    out = []
    for s in series:
        n = len(s["t"])

        def cat(a, b, n=n):
            a = np.full((n, 3), np.nan) if a is None else np.asarray(a, float) * fg
            b = np.full((n, 3), np.nan) if b is None else np.asarray(b, float) * fa
            return np.column_stack([a, b])
        sig = None
        if s.get("gyro_std") is not None or s.get("accel_std") is not None:
            sig = cat(s["gyro_std"], s["accel_std"])
        out.append(dict(label=s["label"], color=s["color"], t=np.asarray(s["t"], float),
                        y=cat(s["gyro"], s["accel"]), sig_t=s["t"], sig=sig))
    tr = None
    if truth is not None:
        n = len(truth["t"])
        g = truth.get("gyro")
        a = truth.get("accel")
        g = np.full((n, 3), np.nan) if g is None else np.broadcast_to(np.asarray(g, float) * fg, (n, 3))
        a = np.full((n, 3), np.nan) if a is None else np.broadcast_to(np.asarray(a, float) * fa, (n, 3))
        tr = dict(t=np.asarray(truth["t"], float), y=np.column_stack([g, a]), label="truth")
    panels = [f"gyro {c}" for c in "xyz"] + [f"accel {c}" for c in "xyz"]
    fig = time_panels(title + (" (black: truth)" if tr is not None else ""), panels, "", out, windows, t0,
                      skip_until, truth=tr, layout=(2, 3), symmetric=False, max_points=max_points)
    for j, ax in enumerate(fig.axes[:6]):
        ax.set_ylabel(f"{panels[j]} [{ug if j < 3 else ua}]")
    return fig


def png_bytes(rgba, dpi: float = DPI) -> bytes:
    """A PNG file (PNG 1.2: IHDR, pHYs, tEXt, one IDAT, IEND) of an (H, W, 4) uint8 RGBA image.

    Rows are stored unfiltered (filter type 0) and deflated at zlib level 1: the decoded
    pixels are exactly ``rgba``; Pillow's encoder (what ``savefig`` uses) tries every row
    filter and took ~2.4x longer for a file ~5 % larger on these line plots."""
    import struct
    import zlib

    import matplotlib
    a = np.ascontiguousarray(rgba, dtype=np.uint8)
    h, w, _ = a.shape
    raw = np.empty((h, 4 * w + 1), np.uint8)
    raw[:, 0] = 0
    raw[:, 1:] = a.reshape(h, 4 * w)

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)
    ppm = int(round(dpi / 0.0254))
    return b"".join([b"\x89PNG\r\n\x1a\n",
                     chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0)),
                     chunk(b"pHYs", struct.pack(">IIB", ppm, ppm, 1)),
                     chunk(b"tEXt", f"Software\0Matplotlib version{matplotlib.__version__}, "
                                    "https://matplotlib.org/".encode("latin-1")),
                     chunk(b"IDAT", zlib.compress(raw.tobytes(), 1)),
                     chunk(b"IEND", b"")])


def save(fig: Figure, path) -> None:
    """Write ``fig`` as a PNG at :data:`DPI` (the Agg canvas, :func:`png_bytes`), atomically
    (:func:`fusion.io.textparse.atomic_write`: an existing figure is never left
    half-written)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig.set_dpi(DPI)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    data = png_bytes(np.asarray(canvas.buffer_rgba()), DPI)
    with atomic_write(path) as f:
        f.write(data)


def gnss_residual_figure(series: list, windows=(), t0: float = 0.0, max_points: int = MAX_POINTS) -> Figure:
    """Horizontal distance of each trajectory from the GNSS fixes against time.

    ``series``: dicts with ``label``, ``color``, ``t`` (fix times [s]) and ``d`` [m]; the
    onboard estimate of a log is drawn like any other line (it is not truth). Outage
    windows shaded.
    """
    fig = _new_figure(9.0, 4.5)
    ax = fig.add_subplot(1, 1, 1)
    _shade(ax, windows, t0)
    for s in series:
        t = np.asarray(s["t"], float) - t0
        d = np.asarray(s["d"], float)
        k = decimate_index([d], max_points)
        ax.plot(t[k], d[k], color=s["color"], lw=0.9,
                label=f"{s['label']} (RMS {np.sqrt(np.mean(d ** 2)):.2f} m)")
    ax.set_xlabel(_time_label(t0))
    ax.set_ylabel("horizontal distance to the GNSS fixes [m]")
    ax.set_title("Against the GNSS fixes (the independent measurement)")
    ax.grid(True, alpha=0.3)
    ax.set_ylim(bottom=0.0)
    _legend(ax, _extra_handles(windows, None))
    return fig


def outage_growth_figure(rows: list, title: str = "horizontal error inside the GNSS outages") -> Figure:
    """Horizontal error against the time since each outage started, one colour per estimator.

    ``rows``: dicts with ``label`` and ``per_outage`` (each with ``t`` [s since the outage
    start] and ``d`` [m] at the withheld fixes), as :func:`fusion.validate.score` gives. Each
    outage is a thin line; the bold line is the mean over the outages on a common time grid
    (the fixes' median interval), where at least half the outages have a fix.
    """
    fig = Figure(figsize=(8.0, 5.0))
    ax = fig.add_subplot(1, 1, 1)
    colors = result_colors(len(rows))
    for r, c in zip(rows, colors):
        outs = [o for o in r.get("per_outage", []) if len(o["t"])]
        for o in outs:
            ax.plot(o["t"], np.maximum(o["d"], 1e-3), color=c, lw=0.6, alpha=0.35)
        if not outs:
            continue
        dts = [np.median(np.diff(o["t"])) for o in outs if len(o["t"]) > 1]
        step = float(np.median(dts)) if dts else 1.0
        t_max = max(o["t"][-1] for o in outs)
        grid = np.arange(0.0, t_max + 0.5 * step, step)
        vals = np.full((len(outs), len(grid)), np.nan)
        for i, o in enumerate(outs):
            ot = np.asarray(o["t"], float)
            ok = (grid >= ot[0]) & (grid <= ot[-1])
            vals[i, ok] = np.interp(grid[ok], ot, o["d"])
        enough = np.sum(np.isfinite(vals), 0) >= max(1, len(outs) / 2)
        if enough.any():
            mean = np.nanmean(vals[:, enough], 0)
            ax.plot(grid[enough], np.maximum(mean, 1e-3), color=c, lw=2.0,
                    label=f"{r['label']} (mean of {len(outs)})")
    ax.set_yscale("log")
    ax.set_xlabel("time since the outage started [s]")
    ax.set_ylabel("horizontal distance to the withheld fixes [m]")
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    if rows:
        ax.legend(fontsize=8, loc="upper left")
    _margins(fig, top=0.35)
    return fig
