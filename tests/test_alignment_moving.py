"""Alignment of a start in motion by GNSS velocity-increment matching
(:func:`fusion.alignment.velocity_matching_attitude`) on the comma2k19 highway segment,
against the segment's post-processed pose (another estimate, but INS/GNSS/vision
post-processed: good to a fraction of a degree)."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from datapaths import missing, shared_dir
from fusion.alignment import coarse_level, mean_rates, velocity_matching_attitude

#: the shared logs (tests/datapaths.py: beside the project or its parent, $FUSION_SHARED)
SHARED = shared_dir("data")
SEG = SHARED / "comma2k19_example1" / "segment"
DEG = np.pi / 180.0
#: the consumer preset's accelerometer turn-on bias (0.196 m/s^2, 1 sigma) tilts a leveling
#: by b / g = 1.15 deg: two sigma
TILT_BOUND = 2 * 0.196 / 9.81


def _truth_euler(truth, t):
    return np.array([np.interp(t, truth.t, np.unwrap(truth.euler[:, i])) for i in range(3)])


@pytest.fixture(scope="module")
def comma():
    if not SEG.exists():
        missing("comma2k19 segment")
    from fusion.io.detect import read_log
    return read_log(SEG)


def test_tilt_of_a_moving_start_from_three_seconds(comma):
    # leveling a car that accelerates takes the acceleration for a tilt (pitch error
    # a_x / g); matching GNSS velocity increments to the rotated specific force does not
    f = comma
    t0 = float(max(f.imu.t0, f.gnss.t[0]))
    ref = _truth_euler(f.truth, t0)
    r, p, y, exc = velocity_matching_attitude(f.imu, f.gnss, t0, t0 + 3.0)
    lv = np.array(coarse_level(mean_rates(f.imu, t0, t0 + 1.0)[0]))
    assert np.abs(lv - ref[:2]).max() > 5 * DEG                    # the leveling is off by degrees
    assert abs(r - ref[0]) < TILT_BOUND and abs(p - ref[1]) < TILT_BOUND, np.degrees([r, p] - ref[:2])
    assert exc > 0


def test_ekf_attitude_three_seconds_after_a_moving_start(comma):
    # the log set-up's attitude from velocity matching (the yaw over the shortest window that
    # makes it observable, 15 s here): the EKF forward is within 3 deg of the post-processed
    # attitude 3 s after the start
    from fusion.logsetup import run_ekf_on_log, setup_from_log
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        flight, cfg = setup_from_log(SEG, "consumer", quiet=True)
        _, traj = run_ekf_on_log(flight, cfg)
    t = cfg.start_time + 3.0
    est = np.array([np.interp(t, traj.t, np.unwrap(traj.euler[:, i])) for i in range(3)])
    err = (est - _truth_euler(flight.truth, t) + np.pi) % (2 * np.pi) - np.pi
    assert flight.meta["setup"]["tilt"]["method"] == "GNSS velocity-increment matching"
    assert np.abs(err).max() < 3 * DEG, np.degrees(err)
