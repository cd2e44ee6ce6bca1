"""``fusion report ... --html``: one self-contained, interactive HTML page.

The page opens without a network: plotly.js (the ``plotly`` package's offline bundle) is
inlined once, and each figure's data are embedded. It holds

* the map: the tracks in a local east/north frame [m] about the first reference epoch
  (equal axis scales; no tiles, which would need the network), the reference and the GNSS
  fixes, zoom and pan with the mouse;
* per result, the horizontal distance to the GNSS fixes (the independent measurement), the
  horizontal and vertical position differences to the reference, the
  velocity and the attitude (roll, pitch, yaw) differences against time, zoomable and
  linked in time; with ``OUT_std.txt`` companions the EKF's +-3 sigma band of the horizontal;
* the summary table of :func:`fusion.report.report` (``summary.json`` of the same run).

Each series is thinned to at most :data:`MAX_POINTS` points (every k-th epoch) to keep the
page light. The reference is what ``fusion report`` calls it: for a log, the onboard
estimate (another estimator), with the GNSS residuals beside it.
"""
from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np
from fusion.errors import InputError
from fusion.io._logutil import ned_offset
from fusion.io.i2nav import read_gnss, read_nav
from fusion.io.textparse import atomic_write
from fusion.metrics import nav_errors
from fusion.report import load_reference

MAX_POINTS = 4000
R2D = 180.0 / np.pi


def _thin(n: int) -> slice:
    return slice(None, None, max(1, int(np.ceil(n / MAX_POINTS))))


def _en(lat0, lon0, h0, lat, lon, h):
    d = ned_offset(lat0, lon0, h0, np.asarray(lat), np.asarray(lon), np.asarray(h))
    return d[:, 1], d[:, 0]


def _figures(results, labels, ref, gnss, ref_kind):
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots
    lat0, lon0, h0 = float(ref.lat[0]), float(ref.lon[0]), float(ref.h[0])
    if not np.isfinite(lat0):                              # attitude-only reference: centre on a result
        lat0, lon0, h0 = float(results[0].lat[0]), float(results[0].lon[0]), float(results[0].h[0])
    track = go.Figure()
    ok = np.isfinite(ref.lat)
    if ok.any():
        s = _thin(int(ok.sum()))
        e, n = _en(lat0, lon0, h0, ref.lat[ok][s], ref.lon[ok][s], ref.h[ok][s])
        track.add_scatter(x=e, y=n, mode="lines", name=f"reference ({ref_kind})", line=dict(color="black", width=1))
    if gnss is not None and len(gnss):
        s = _thin(len(gnss))
        e, n = _en(lat0, lon0, h0, gnss.lat[s], gnss.lon[s], gnss.h[s])
        track.add_scatter(x=e, y=n, mode="markers", name="GNSS fixes", marker=dict(size=3, color="grey"))
    for tr, lab in zip(results, labels):
        s = _thin(len(tr.t))
        e, n = _en(lat0, lon0, h0, tr.lat[s], tr.lon[s], tr.h[s])
        track.add_scatter(x=e, y=n, mode="lines", name=lab, line=dict(width=1.5),
                          hovertemplate="t %{text:.2f} s<br>E %{x:.1f} m<br>N %{y:.1f} m", text=tr.t[s])
    track.update_layout(title="track (east / north about the first reference epoch) [m]", height=600,
                        xaxis_title="east [m]", yaxis_title="north [m]", legend=dict(orientation="h"))
    track.update_yaxes(scaleanchor="x", scaleratio=1)

    err = make_subplots(rows=5, cols=1, shared_xaxes=True, vertical_spacing=0.035,
                        subplot_titles=("horizontal distance to the GNSS fixes [m] (the independent measurement)",
                                        "horizontal position difference to the reference [m]",
                                        "down position difference [m]", "velocity difference |dv| [m/s]",
                                        "yaw difference [deg]"))
    t0 = float(ref.t[0])
    for k, (tr, lab) in enumerate(zip(results, labels)):
        try:
            d = nav_errors(tr, ref)
        except ValueError:
            continue
        s = _thin(len(d["t"]))
        t = d["t"][s] - t0
        color = f"hsl({(k * 67) % 360}, 70%, 45%)"
        kw = dict(mode="lines", line=dict(width=1, color=color), legendgroup=lab)
        if gnss is not None and len(gnss):
            k = (gnss.t >= tr.t[0]) & (gnss.t <= tr.t[-1])
            if k.any():
                r = ned_offset(gnss.lat[k], gnss.lon[k], gnss.h[k], np.interp(gnss.t[k], tr.t, tr.lat),
                               np.interp(gnss.t[k], tr.t, np.unwrap(tr.lon)), np.interp(gnss.t[k], tr.t, tr.h))
                err.add_scatter(x=gnss.t[k] - t0, y=np.hypot(r[:, 0], r[:, 1]), name=lab, showlegend=False,
                                row=1, col=1, mode="markers", marker=dict(size=3, color=color), legendgroup=lab)
        err.add_scatter(x=t, y=d["horizontal"][s], name=lab, row=2, col=1, **kw)
        err.add_scatter(x=t, y=d["pos"][s, 2], name=lab, showlegend=False, row=3, col=1, **kw)
        err.add_scatter(x=t, y=np.linalg.norm(d["vel"][s], axis=1), name=lab, showlegend=False, row=4, col=1, **kw)
        err.add_scatter(x=t, y=d["att"][s, 2] * R2D, name=lab, showlegend=False, row=5, col=1, **kw)
        if tr.pos_std is not None:
            sd = 3 * np.hypot(tr.pos_std[:, 0], tr.pos_std[:, 1])
            i = np.searchsorted(tr.t, d["t"][s]).clip(0, len(tr.t) - 1)
            err.add_scatter(x=t, y=sd[i], name=f"{lab} 3 sigma", row=2, col=1, mode="lines", legendgroup=lab,
                            line=dict(width=1, dash="dot", color=color))
    err.update_xaxes(title_text="time from the reference start [s]", row=5, col=1)
    err.update_layout(height=1150, title=f"differences to the reference ({ref_kind})", hovermode="x unified")
    return [track, err]


def _table(summary: dict) -> str:
    rows = []
    for r in summary.get("results", []):
        cells = [html.escape(str(r.get("label", "")))]
        for key in ("horizontal", "down", "yaw"):
            rms, mx = r.get("rms", {}).get(key), r.get("max", {}).get(key)
            cells.append("" if rms is None else f"{rms:.3f} / {mx:.3f}")
        rows.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    if not rows:
        return ""
    return ("<table id='summary'><tr><th>result</th><th colspan=3>difference to the reference "
            f"({html.escape(str(summary.get('reference_kind', '')))}), RMS / max</th></tr>"
            "<tr><th></th><th>horizontal [m]</th><th>down [m]</th><th>yaw [deg]</th></tr>" + "".join(rows) + "</table>")


def write_html(results, reference, out_path, labels=None, summary=None, gnss=None) -> Path:
    """Write the page (module docstring) for ``results`` (``.nav`` paths or Trajectories)
    against ``reference`` (anything :func:`fusion.report.load_reference` takes)."""
    try:
        import plotly.io as pio
        import plotly.offline
    except ImportError:
        raise InputError("fusion report --html needs plotly: pip install plotly (or pip install 'fusion[html]')") \
            from None
    trs = [read_nav(r) if isinstance(r, (str, Path)) else r for r in results]
    labels = list(labels) if labels else [Path(r).stem if isinstance(r, (str, Path)) else f"result {i + 1}"
                                          for i, r in enumerate(results)]
    ref, log_gnss, kind, _ = load_reference(reference)
    if gnss is not None and not hasattr(gnss, "lat"):
        gnss = read_gnss(gnss)
    gnss = gnss if gnss is not None else log_gnss
    figs = _figures(trs, labels, ref, gnss, kind)
    divs = [pio.to_html(f, full_html=False, include_plotlyjs=False, div_id=f"fig{i}",
                        config={"scrollZoom": True, "displaylogo": False}) for i, f in enumerate(figs)]
    js = plotly.offline.get_plotlyjs()
    title = "fusion report: " + ", ".join(labels)
    page = (f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            "<style>body{font-family:sans-serif;margin:1em 2em}table{border-collapse:collapse}"
            "td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}</style>"
            f"<script type='text/javascript'>{js}</script></head><body>"
            f"<h1>{html.escape(title)}</h1><p>reference: {html.escape(kind)}. Drag to zoom, double-click to "
            "reset, scroll to zoom the map. Opens without a network (plotly.js inlined).</p>"
            + _table(summary or {}) + "".join(divs)
            + f"<script>window.FUSION_REPORT = {json.dumps({'labels': labels, 'figures': len(figs)})};</script>"
            "</body></html>\n")
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(out) as fh:
        fh.write(page.encode("utf-8"))
    return out
