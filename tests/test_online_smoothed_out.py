"""``fusion online --lag S --smoothed-out FILE``: the fixed lag's second output, each state as
it leaves the window. It has seen ``lag`` seconds of later measurements, so on the simulated
sample flight with GNSS outages it is closer to the truth than the causal output."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from fusion.io.navfile import read_nav
from fusion.metrics import nav_errors

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "sample_flight"
OUTAGES = ["--set", "use_outage=true", "--set", "outage_time=300030", "--set", "outage_len=20",
           "--set", "outage_period=50"]


def _fusion(*args):
    return subprocess.run([sys.executable, "-m", "fusion.cli", *map(str, args)], cwd=ROOT, capture_output=True,
                          text=True)


def test_smoothed_output_is_written_and_beats_the_causal_one(tmp_path):
    causal, smoothed = tmp_path / "c.nav", tmp_path / "s.nav"
    r = _fusion("online", SAMPLE / "config.yaml", "--out", causal, "--lag", "10", "--smoothed-out", smoothed,
                *OUTAGES)
    assert r.returncode == 0, r.stderr
    truth = read_nav(SAMPLE / "truth.nav")
    err = {}
    for name, p in (("causal", causal), ("smoothed", smoothed)):
        tr = read_nav(p)
        assert len(tr.t) == len(read_nav(causal).t)
        e = nav_errors(tr, truth)
        err[name] = float(np.sqrt(np.mean(np.sum(e["pos"][:, :2] ** 2, 1))))
    assert err["smoothed"] < 0.8 * err["causal"], err


def test_smoothed_output_needs_the_fixed_lag(tmp_path):
    r = _fusion("online", SAMPLE / "config.yaml", "--out", tmp_path / "c.nav", "--smoothed-out", tmp_path / "s.nav")
    assert r.returncode == 2 and "--smoothed-out needs --lag" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "c.nav").exists()
