"""The live fixed lag's second output (issue 13): each keyframe's smoothed estimate streamed
as it leaves the window (NDJSON records and a full-rate ``.nav`` written part by part), on
the sample flight fed record by record with a 20 s GNSS gap.

Checked: the file grows while the stream runs, ``lag`` seconds behind the newest keyframe;
at the end it is byte for byte the whole smoothed output (what ``fusion online FILE --lag
--smoothed-out`` writes from the same estimates); the smoothed estimate, which has seen up
to ``lag`` seconds of later fixes, is closer to the fixes withheld in the gap than the
causal one.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "data" / "sample_flight" / "config.yaml"
LEVER = np.array([1.2, 0.1, -0.9])
GAP = (300092.0, 300112.0)
LAG = 10.0


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("smoothed")
    from fusion import pipeline
    from fusion.live import LiveEstimator
    from fusion.live_sources import flight_records
    fl = pipeline.load(CONFIG)[0]
    g = fl.gnss
    fl.gnss = g.select((g.t < GAP[0]) | (g.t >= GAP[1]))
    nav = Path(tmp) / "smoothed.nav"
    causal, smoothed, grow, at_emit = [], [], [], []

    def emit(rec):          # the state of the step when its line goes out
        at_emit.append((rec["k"], live.online._unsettled, len(smoothed)))
        causal.append(rec)
    live = LiveEstimator("sample", grade="tactical", overrides={"antlever": LEVER.tolist()}, lag=LAG,
                         emit=emit, emit_smoothed=smoothed.append, smoothed_nav=nav)
    for n, rec in enumerate(flight_records(fl)):
        live.feed([rec])
        if n % 1000 == 0 and nav.is_file() and causal:
            rows = nav.read_bytes().splitlines()
            grow.append((causal[-1]["t"], float(rows[-1].split()[1]) if rows else np.nan))
    traj = live.close()
    live.at_emit = at_emit
    return live, traj, causal, smoothed, grow, nav, g.select((g.t >= GAP[0]) & (g.t < GAP[1]))


def test_smoothed_nav_is_streamed_and_equals_the_whole(run):
    from fusion.io.navfile import nav_text
    live, traj, causal, smoothed, grow, nav, _ = run
    # written while the stream ran: its last row is the end of the segment of the last
    # keyframe that left, i.e. the next keyframe, a lag minus one spacing (1 s) behind the
    # newest keyframe
    assert len(grow) > 5
    behind = np.array([t - last for t, last in grow])
    assert np.all(np.abs(behind - (LAG - 1.0)) < 1e-6)
    # at the end: the whole smoothed output of the final estimates, byte for byte
    pr = live.problem
    whole = pr.trajectory(live.online.est)
    whole.week = traj.week
    assert nav.read_bytes() == nav_text(whole)
    assert len(whole.t) == len(traj.t)
    # one smoothed record per keyframe, in order, each the estimate it left with
    assert [r["k"] for r in smoothed] == list(range(pr.K))
    assert all(r["smoothed"] and r["lag"] == LAG for r in smoothed)
    assert [r["t"] for r in smoothed] == [r["t"] for r in causal]


def test_smoothed_beats_causal_in_a_gnss_gap(run):
    """In a 20 s gap the causal estimate drifts with the IMU alone; the smoothed one of the
    keyframes within ``lag`` of the gap's end has seen the returning fixes, so its largest
    error at the withheld fixes is smaller (and no larger anywhere)."""
    from fusion.io.navfile import read_nav
    from fusion.validate import antenna_distance
    live, traj, _, _, _, nav, held = run
    assert len(held) == 20
    _, d_c = antenna_distance(traj, held, LEVER)
    _, d_s = antenna_distance(read_nav(nav), held, LEVER)
    late = held.t >= GAP[1] - LAG
    assert d_s[late].max() < 0.5 * d_c[late].max()
    assert d_s.max() <= d_c.max() + 0.02


def test_online_file_causal_setup_is_the_live_run(tmp_path, capsys):
    """``fusion online LOG --setup causal`` is the live estimator on the log's records
    (``--source LOG``): the same .nav and streamed smoothed .nav, byte for byte; a config
    (nothing set up from it) is refused with a clear error, exit 2."""
    from fusion.cli import main
    log = ROOT / "data" / "px4_ulog_small" / "sample_log_small.ulg"
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["online", str(log), "--setup", "causal", "--lag", "10", "--out", str(a / "c.nav"),
                 "--smoothed-out", str(a / "s.nav"), "--quiet"]) == 0
    assert main(["online", "--source", str(log), "--lag", "10", "--out", str(b / "c.nav"),
                 "--smoothed-out", str(b / "s.nav"), "--quiet"]) == 0
    for name in ("c.nav", "c_std.txt", "s.nav"):
        assert (a / name).read_bytes() == (b / name).read_bytes() and len((a / name).read_bytes()) > 1000
    capsys.readouterr()
    assert main(["online", str(CONFIG), "--setup", "causal", "--out", str(a / "x.nav")]) == 2
    assert "--setup causal is for a recorded log" in capsys.readouterr().err
    assert not (a / "x.nav").exists()


def test_line_goes_out_before_the_rest_of_the_step(run):
    """Each keyframe's causal line is emitted as soon as its estimate is solved: the rest of
    the step (the hold test, the read-back of the keyframes leaving the window) and the
    smoothed output of the keyframes that left at its update come after it, before the
    next packet."""
    live, traj, causal, smoothed, *_ = run
    at = live.at_emit
    kf_t = live.problem.kf_t
    assert len(at) == live.problem.K and [a[0] for a in at] == list(range(live.problem.K))
    # at every line the step is still unsettled: its rest runs after the line
    assert all(unsettled == k for k, unsettled, _ in at)
    # the smoothed records that went out between line k and line k+1 are the keyframes
    # that left the window at k's update: LAG seconds (less one keyframe) behind it; at a
    # re-anchoring the whole window, with the smoother it leaves (this run has one)
    resets = live.online.monitor.resets
    n_before = [n for *_, n in at] + [len(smoothed)]
    n_checked = n_window = 0
    for k in range(1, len(at) - 1):             # after the last line: the finish's flush
        for rec in smoothed[n_before[k]:n_before[k + 1]]:
            upper = kf_t[k] if kf_t[k] in resets else kf_t[k] - LAG + 1e-6
            assert kf_t[k - 1] - LAG + 1e-6 < rec["t"] <= upper
            n_checked += 1
            n_window += bool(rec["t"] > kf_t[k] - LAG + 1e-6)
    assert len(resets) == 1 and 0 < n_window <= LAG
    # every keyframe that left before the last step: all but the last ~LAG s of keyframes
    assert n_checked == n_before[len(at) - 1] > 0.8 * len(smoothed)
    # the last events, in order: each line, then its step's rest, then its smoothed output
    ev = list(live.events)
    lines = [i for i, e in enumerate(ev) if e[0] == "line"]
    for i in lines:
        if i + 1 < len(ev):
            assert ev[i + 1] == ("settle", ev[i][1])
