"""Consistency of the reference EKF: NEES of position, velocity and attitude over seeded
simulated car drives (scripts/mc_nees.py has the setup and the full study).

Requirement: over 20 seeded simulated drives the time-averaged NEES of position, velocity
and attitude lies inside the 95 % chi-square band. The simulated IMU carries only errors
the filter models (white noise, turn-on biases and scale factors as random constants; the
filter with ``corr_time = inf``), the initial error is drawn from the filter's own P0,
GNSS noise is what the fixes report, there are GNSS outages, and no ZUPT / ZARU (the
simulated standstills are exact: a 0.02 m/s zero-velocity pseudo-measurement is pessimistic
against them). See the script's docstring for the figures.

The chi-square band of :func:`fusion.metrics.nees_band` assumes independent epochs; the
navigation errors are correlated over ~10 s (position, velocity) and ~35 s (attitude), so
the band is applied to epochs 30 s apart. The 1 Hz average is checked against the spread
of the independent runs (a t interval) instead.
"""
from __future__ import annotations

import numpy as np
import pytest
from mc_study import load_mc_nees
from scipy import stats


@pytest.fixture(scope="module")
def mc():
    return load_mc_nees()


def _check(s, confidence=0.95):
    """Decorrelated epochs inside their chi-square band; the 1 Hz grand mean inside the t
    interval of the runs' spread around 3."""
    lo, hi = s["decor"]["band"]
    for b, name in enumerate(("position", "velocity", "attitude")):
        m = s["decor"]["mean"][b]
        assert lo <= m <= hi, f"{name}: NEES {m:.3f} at {s['decor_s']:g} s epochs outside [{lo:.3f}, {hi:.3f}]"
        m1, se = s["all"]["mean"][b], s["all"]["sem"][b]
        k = stats.t.ppf(0.5 + confidence / 2, s["n_runs"] - 1)
        assert abs(m1 - 3.0) <= k * se, f"{name}: 1 Hz NEES {m1:.3f} +- {se:.3f} (s.e.) not consistent with 3"


def test_nees_five_short_drives(mc):
    """5 drives of 300 s (one 60 s outage): the band for 3 x 10 x 5 dof."""
    s = mc.study(5, seed0=1, duration=300.0, outages=((200.0, 260.0),), decor=30.0)
    assert s["decor"]["n_epochs"] == 10 and s["all"]["n_epochs"] == 300
    _check(s)
    r = s["runs"][0]
    assert r["counts"][0]["gnss_pos"] == 240 and r["counts"][0]["zupt"] == 0 and sum(r["counts"][1].values()) == 0


def test_nees_frames_agree(mc):
    """The ECEF NEES equals the NED one from fusion.metrics.nav_errors (pos, vel, rot_n)."""
    r = mc.run_one(3, duration=120.0, outages=((60.0, 90.0),), check_ned=True)
    np.testing.assert_allclose(r["nees_ned"], r["nees"], rtol=2e-3, atol=1e-6)


@pytest.mark.slow
def test_nees_twenty_drives(mc):
    """The requirement: 20 drives of 600 s with outages of 60 s and 30 s."""
    s = mc.study(20, seed0=1, duration=600.0, decor=30.0)
    assert s["decor"]["n_epochs"] == 20 and s["all"]["n_epochs"] == 600
    _check(s)
