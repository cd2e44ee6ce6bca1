"""The warm-run shortcuts give the same numbers as the long way round."""
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

from fusion.gnss_screen import chi2_quantile
from fusion.pipeline import load
from fusion.validate import _setup

PX4 = Path(__file__).resolve().parents[1] / "data" / "px4_fixedwing" / "InputFilesPX4_flow.zip"


@pytest.mark.parametrize("dof", [1, 2, 3, 6, 11])
def test_chi2_quantile_is_scipy_stats_value_to_the_bit(dof):
    for p in (0.5, 0.9, 0.95, 0.99, 0.999, 1 - 1e-6, 1 - 1e-9):
        assert chi2_quantile(p, dof) == float(chi2.ppf(p, dof))


def test_chi2_quantile_two_dof_closed_form():
    # chi-square of 2 dof is exponential with mean 2: F^-1(p) = -2 ln(1 - p)
    for p in (0.5, 0.99, 1 - 1e-6):
        assert chi2_quantile(p, 2) == pytest.approx(-2.0 * np.log1p(-p), rel=1e-12)


def test_second_setup_from_the_kept_log_equals_a_fresh_load():
    """validate's second set-up (another heading window) on the log read once equals
    pipeline.load reading the file again: same fixes, same initial state, same window."""
    raw = {}
    ov = dict(gnss_latency=0.0)
    f0, _, _ = _setup(PX4, "consumer", ov, True, raw)
    ov2 = dict(ov, heading_window=12.0)
    f1, i1, c1 = _setup(PX4, "consumer", ov2, True, raw)
    f2, i2, c2 = load(PX4, "consumer", ov2)
    np.testing.assert_array_equal(f1.gnss.t, f2.gnss.t)
    np.testing.assert_array_equal(f1.gnss.lat, f2.gnss.lat)
    np.testing.assert_array_equal(f1.imu.dvel, f2.imu.dvel)
    np.testing.assert_array_equal(np.asarray(f1.zupt), np.asarray(f2.zupt))
    for k in ("t", "lat", "lon", "h", "v_n", "euler", "att_std"):
        np.testing.assert_array_equal(np.asarray(getattr(i1, k)), np.asarray(getattr(i2, k)))
    assert (c1.start_time, c1.end_time) == (c2.start_time, c2.end_time)
    assert f1.meta["setup"]["heading_fit"]["window"] == f2.meta["setup"]["heading_fit"]["window"]
    # the kept log was not altered by the first set-up: the second one really refitted
    assert f1.meta["setup"]["heading_fit"]["window"] != f0.meta["setup"]["heading_fit"]["window"]
