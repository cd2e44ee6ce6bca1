"""Standstills between stages as intervals: ``Flight.still`` (IMU-only) drives a config's EKF.

The sample flight (``fusion simulate --profile flight --grade tactical --seed 1``) is at rest
for its first 60 s (``data/sample_flight/zupt.txt``), then flies.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusion import pipeline
from fusion.ekf.filter import run_ekf
from fusion.ekf.run import ekf_measurements, estimate
from fusion.io.i2nav import read_nav
from fusion.metrics import nav_errors
from fusion.standstill import flags_from_intervals, runs_to_intervals

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample_flight" / "config.yaml"


def test_flags_from_intervals_overlaps_and_ends_included():
    rng = np.random.default_rng(5)
    t = np.cumsum(rng.uniform(0.004, 0.006, 3000))
    a = rng.uniform(t[0] - 1, t[-1], 60)
    iv = np.column_stack([a, a + rng.uniform(0, 1.5, 60)])          # overlapping, some outside t
    iv = np.vstack([iv, [[t[100], t[100]], [t[200], t[300]]]])      # ends exactly on samples
    brute = np.zeros(len(t), bool)
    for s, e in iv:
        brute |= (t >= s) & (t <= e)
    assert np.array_equal(flags_from_intervals(t, iv), brute)
    assert not flags_from_intervals(t, None).any() and not flags_from_intervals(t, np.zeros((0, 2))).any()


def test_config_ekf_from_flight_still_equals_its_own_detector():
    """The pipeline's IMU-only intervals over the EKF's window, turned back into flags,
    are the flags the EKF's detector finds itself (same thresholds, same window): the
    outputs are identical to the bit."""
    flight, init, cfg = pipeline.load(SAMPLE)
    assert flight.still is not None and len(flight.still)
    via_flight = estimate(flight, init, cfg)
    own = run_ekf(flight.imu, init, cfg.noise, ekf_measurements(flight, cfg), lever=cfg.antlever,
                  options=cfg.ekf, t_end=cfg.end_time)                  # static=None: detects itself
    assert via_flight.accepted == own.accepted and via_flight.accepted["zupt"] > 500
    for name in ("p_e", "v_e", "q_eb", "cov_std"):
        assert np.array_equal(getattr(via_flight, name), getattr(own, name)), name


def test_standstill_inside_a_gnss_outage_drives_the_zupt():
    """GNSS withheld over the whole 60 s rest: the GNSS-confirmed ``Flight.zupt`` cannot see
    it (no fix near it), the IMU-only ``Flight.still`` covers it, and the EKF's
    zero-velocity updates every ``zupt_dt`` = 0.1 s after the first 1 s detector window
    (~590) hold the velocity error within 3 x ``zupt_std`` (0.06 m/s). Without them the
    tactical IMU drifts free-inertially (0.27 m/s, 7.5 m when this test was written)."""
    ov = {"isuseoutage": True, "outagetime": 300000, "outagelen": 62, "outageperiod": 1000}
    flight, init, cfg = pipeline.load(SAMPLE, overrides=ov)
    assert flight.gnss.t[0] > 300061 and len(flight.zupt) == 0
    rest = flags_from_intervals(flight.imu.t, [[300001.0, 300060.0]])
    covered = flags_from_intervals(flight.imu.t, flight.still)
    assert np.mean(covered[rest]) > 0.99
    res = estimate(flight, init, cfg)
    assert res.accepted["zupt"] == pytest.approx(590, abs=10)
    err = nav_errors(res.trajectory(with_std=False), read_nav(SAMPLE.parent / "truth.nav"))
    k = (err["t"] > 300002) & (err["t"] < 300060)
    assert np.max(np.abs(err["vel"][k])) < 3 * cfg.ekf.zupt_std


def test_intervals_of_flags_keep_the_standstill_runs():
    flight, _, _ = pipeline.load(SAMPLE)
    t = np.asarray(flight.imu.t, float)
    flags = flags_from_intervals(t, flight.still)
    assert np.array_equal(runs_to_intervals(flags, t), flight.still)
