"""The fleet summary: ``fleet.md``, ``fleet.json``, ``fleet.csv`` (one row per flight) and
``fleet.png`` (runtime per flight; with ``validate``, the withheld-GNSS error per flight).

Columns: flight, status (``ok``; ``error`` bad input; ``failed`` crash or lost worker),
ran (run now, or up to date from an earlier run), estimator, grade, duration [s] and
distance [m] of the estimate, GNSS epochs used / rejected (the EKF's position updates;
``validate``: fixes seen, and withheld), withheld-GNSS scores per estimator of
``validate`` (mean over the outages of the largest horizontal distance to a withheld fix,
of the distance at the outage's last fix, RMS residual on the seen fixes [m]), runtime
[s] in the worker, the report's summary (``--report``), and the error (file, line, message).
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import math
from collections import Counter
from pathlib import Path

from fusion.io.textparse import atomic_write, atomic_write_text

COLUMNS = ("flight", "status", "ran", "estimator", "grade", "duration_s", "distance_m", "gnss_used",
           "gnss_rejected", "gnss_withheld", "report", "runtime_s", "cpu_s", "error_file", "error_line", "error",
           "path")
SCORES = (("max_horizontal", "withheld_max_m"), ("final_horizontal", "withheld_end_m"), ("seen_rms", "seen_rms_m"))


def _num(x, nd):
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else round(float(x), nd)


def table_rows(results: list[dict]) -> tuple[list[dict], list[str]]:
    """Flat rows (and their column names) of the per-flight result dicts of :func:`fusion.fleet.run_flight`."""
    est_names = []
    for r in results:
        for n in (r.get("scores") or {}):
            if n not in est_names:
                est_names.append(n)
    cols = list(COLUMNS[:-6]) + [f"{c}[{n}]" for n in est_names for _, c in SCORES] + list(COLUMNS[-6:])
    rows = []
    for r in results:
        e = r.get("error") or {}
        row = dict(flight=r["name"], status=r["status"], ran=bool(r.get("ran")), estimator=r.get("estimator"),
                   grade=r.get("grade") or "", duration_s=_num(r.get("duration"), 2),
                   distance_m=_num(r.get("distance"), 1), gnss_used=r.get("gnss_used"),
                   gnss_rejected=r.get("gnss_rejected"), gnss_withheld=r.get("gnss_withheld"),
                   report=r.get("report"), runtime_s=_num(r.get("runtime"), 2),
                   cpu_s=_num(r.get("cpu"), 2), error_file=e.get("file"),
                   error_line=e.get("line"),
                   error=e.get("message"), path=r.get("path"))
        for n in est_names:
            sc = (r.get("scores") or {}).get(n) or {}
            for k, c in SCORES:
                row[f"{c}[{n}]"] = _num(sc.get(k), 3)
        rows.append(row)
    return rows, cols


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    return str(v).replace("|", "\\|").replace("\n", " ")


def markdown(rows, cols, info, counts) -> str:
    """``fleet.md``: what ran, the per-flight table, then the errors in full."""
    out = [f"# Fleet: {info.get('estimator')} on {len(rows)} flights", "",
           f"source `{info.get('source')}`; {counts}; "
           f"{info.get('workers') or 'no'} workers this run"
           + (f" on {info['scheduler']}" if info.get("scheduler") else "")
           + f"; wall time {info.get('wall', float('nan')):.1f} s", ""]
    shown = [c for c in cols if c not in ("error_file", "error_line", "error", "path")]
    out += ["| " + " | ".join(shown) + " |", "|" + "---|" * len(shown)]
    out += ["| " + " | ".join(_cell(r[c]) for c in shown) + " |" for r in rows]
    bad = [r for r in rows if r["status"] != "ok"]
    if bad:
        out += ["", "## Errors", ""]
        for r in bad:
            where = r["error_file"] or r["path"]
            where += f":{r['error_line']}" if r["error_line"] else ""
            out.append(f"- **{r['flight']}** ({r['status']}): `{where}`: {r['error']}")
    out += ["", "![runtime and errors per flight](fleet.png)", ""]
    return "\n".join(out)


def figure(rows, cols, path) -> None:
    """Runtime per flight (colour: status); with withheld-GNSS scores, a second panel."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    score_cols = [c for c in cols if c.startswith("withheld_max_m[")]
    n = len(rows)
    fig, axes = plt.subplots(1 + bool(score_cols), 1, figsize=(max(6.0, 0.45 * n + 2), 4.2 + 3 * bool(score_cols)),
                             squeeze=False)
    colour = {"ok": "tab:blue", "error": "tab:red", "failed": "tab:gray"}
    x = range(n)
    ax = axes[0, 0]
    ax.bar(x, [r["runtime_s"] or 0.0 for r in rows], color=[colour.get(r["status"], "k") for r in rows])
    ax.set_ylabel("runtime in the worker [s]")
    ax.set_title("runtime per flight (blue ok, red input error, grey failed)")
    if score_cols:
        ax2 = axes[1, 0]
        w = 0.8 / len(score_cols)
        for j, c in enumerate(score_cols):
            ax2.bar([i + (j - (len(score_cols) - 1) / 2) * w for i in x], [r[c] or 0.0 for r in rows], width=w,
                    label=c[len("withheld_max_m["):-1])
        ax2.set_ylabel("largest horizontal error\nin the outages, mean [m]")
        ax2.legend(fontsize=8)
    for a in axes[:, 0]:
        a.set_xticks(list(x))
        a.set_xticklabels([r["flight"] for r in rows], rotation=60, ha="right", fontsize=8)
        a.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    with atomic_write(path) as fh:
        fh.write(buf.getvalue())


def write_summary(results: list[dict], out, info: dict) -> dict:
    """Write ``fleet.md``, ``fleet.json``, ``fleet.csv``, ``fleet.png`` into ``out``; return the summary."""
    out = Path(out)
    rows, cols = table_rows(results)
    st = Counter(r["status"] for r in rows)
    ran = sum(r["ran"] for r in rows)
    counts = ", ".join(f"{st[k]} {k}" for k in ("ok", "error", "failed") if st[k]) + \
        f" ({ran} run now, {len(rows) - ran} up to date)"
    fig_key = _figure_key(rows, cols)
    summary = dict(info=info, counts=counts, figure_key=fig_key, n_flights=len(rows), n_ok=st["ok"],
                   n_error=st["error"], n_failed=st["failed"], n_ran=ran, columns=cols, rows=rows)
    redraw = bool(rows) and (fig_key != _previous_figure_key(out) or not (out / "fleet.png").exists())
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    w.writerows([{c: ("" if r[c] is None else r[c]) for c in cols} for r in rows])
    atomic_write_text(out / "fleet.csv", buf.getvalue())
    atomic_write_text(out / "fleet.md", markdown(rows, cols, info, counts))
    if redraw:
        figure(rows, cols, out / "fleet.png")
    atomic_write_text(out / "fleet.json", json.dumps(summary, indent=1, default=str) + "\n")
    return summary


def _figure_key(rows, cols) -> str:
    """A hash of what the figure shows (a run that changed none of it keeps the figure)."""
    shown = [c for c in cols if c in ("flight", "status", "runtime_s") or c.startswith("withheld_max_m[")]
    return hashlib.sha256(json.dumps([[r[c] for c in shown] for r in rows], default=str).encode()).hexdigest()


def _previous_figure_key(out: Path):
    try:
        return json.loads((out / "fleet.json").read_text()).get("figure_key")
    except (FileNotFoundError, json.JSONDecodeError, AttributeError):
        return None
