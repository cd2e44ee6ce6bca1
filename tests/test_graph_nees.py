"""Consistency of the fixed-lag smoother's causal output: NEES of position, velocity and
attitude over seeded simulated car drives, as tests/test_ekf_nees.py does for the EKF
(scripts/mc_nees.py has the setup, the full study and the figures, docs/benchmarks.md).

The causal estimate of keyframe ``k`` (its estimate right after its own update, what
``fusion online`` writes) is scored against the marginal covariance the smoother had then
(:class:`fusion.graph.online.OnlineEstimator` with ``record_covariance``), in GTSAM's
tangent coordinates (``Pose3``: rotation, then position in body axes; ECEF velocity).
The IMU carries only errors the graph models, the initial error is drawn from its prior,
GNSS noise is what the fixes report, there are outages, no standstill factors.

Fast: on two short drives the fixed lag's NEES equals the EKF's epoch by epoch (the same
posterior); a covariance in the wrong frame or tangent order (rotation and translation
blocks swapped: metres against milliradians) would be orders of magnitude off. Slow: the
20-drive requirement, the chi-square band of :func:`fusion.metrics.nees_band` applied to
epochs 30 s apart (the errors are correlated over ~10 s to ~35 s).
"""
from __future__ import annotations

import numpy as np
import pytest
from mc_study import load_mc_nees


@pytest.fixture(scope="module")
def mc():
    return load_mc_nees()


def _inside(s):
    lo, hi = s["decor"]["band"]
    for b, name in enumerate(("position", "velocity", "attitude")):
        m = s["decor"]["mean"][b]
        assert lo <= m <= hi, f"{name}: NEES {m:.3f} at {s['decor_s']:g} s epochs outside [{lo:.3f}, {hi:.3f}]"


@pytest.mark.parametrize("seed", [1, 2])
def test_fixed_lag_nees_equals_ekf(mc, seed):
    """With Gaussian GNSS factors (``robust=None``, the filter's update) the fixed lag's causal
    estimate and covariance are the filter's: both are the posterior of the same
    linear-Gaussian model up to linearization, so the NEES of every block, at every 1 Hz
    epoch, is the EKF's -- whose consistency tests/test_ekf_nees.py establishes. 150 s drive,
    one 30 s outage (measured: time averages within 0.9 %, 90 % of the epochs within 4 %)."""
    kw = dict(duration=150.0, outages=((90.0, 120.0),))
    f = mc.run_fixed_lag_one(seed, robust=None, **kw)
    e = mc.run_one(seed, options=mc.no_zupt(), **kw)
    np.testing.assert_allclose(f["t"], e["t"])
    assert f["resets"] == []
    np.testing.assert_allclose(f["nees"].mean(1), e["nees"].mean(1), rtol=0.03)
    ratio = f["nees"] / e["nees"]
    assert np.all(np.percentile(np.abs(np.log(ratio)), 90, axis=1) < 0.06), np.percentile(ratio, [5, 95], axis=1)


@pytest.mark.slow
def test_fixed_lag_nees_twenty_drives(mc):
    """The requirement for the fixed lag: 20 drives of 600 s with outages of 60 s and 30 s,
    the GNSS factors Gaussian like the filter's update (docs/benchmarks.md: with the
    default Huber loss the position NEES is below the band, conservative)."""
    s = mc.study(20, seed0=1, duration=600.0, decor=30.0, runner=mc.run_fixed_lag_one, robust=None)
    assert s["decor"]["n_epochs"] == 20 and s["all"]["n_epochs"] == 600
    _inside(s)
