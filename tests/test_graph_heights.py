"""Barometric heights in the factor graph (the EKF's height measurement): one height
factor per keyframe, and the GNSS vertical sigma widened to the set-up's
``gnss_down_std_with_heights`` -- consumer receivers' heights wander by tens of metres."""
from __future__ import annotations

import copy
import dataclasses
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from fusion.graph.smoother import GraphOptions, solve_graph
from fusion.simulate import simulate
from fusion.simulate.dataset import flight_config

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_graph_smoother import _errors  # noqa: E402

OFFSET = 15.0        # GNSS height wander [m]
DOWN_STD = 20.0      # GNSS vertical sigma with a baro [m]
BARO_STD = 1.0


@pytest.fixture(scope="module")
def car_with_baro():
    f = simulate("car", grade="tactical", duration=60, seed=4)
    g = copy.copy(f.gnss)
    g.h = np.asarray(g.h, float) + OFFSET          # the receiver's height is 15 m off
    f.gnss = g
    tt = f.truth
    tb = np.arange(tt.t[0], tt.t[-1], 0.2)         # a 5 Hz baro at the true height
    f.heights = (tb, np.interp(tb, tt.t, tt.h), np.full(len(tb), BARO_STD))
    f.meta["gnss_down_std_with_heights"] = DOWN_STD
    cfg = flight_config(f)
    # the initial height no better known than the receiver's (a prior of 100 m)
    return f, dataclasses.replace(cfg, init_pos_std=np.array([10.0, 10.0, 100.0]))


def test_height_follows_baro_not_wandering_gnss(car_with_baro):
    # Every keyframe carries a GNSS fix (sigma_v = 20 m, 15 m high) and one baro height
    # (1 m, true); a common height offset is their information-weighted mean:
    # 15 m x (1/20^2) / (1/20^2 + n_baro / 1^2), n_baro baro heights per GNSS fix. Without
    # the heights the graph follows the receiver: ~15 m high.
    f, cfg = car_with_baro
    n_fix = len(f.gnss.t)
    res = {}
    for on in (True, False):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            tr = solve_graph(f, cfg, GraphOptions(use_heights=on), "batch")
        d, _, _ = _errors(tr, f)
        res[on] = float(np.mean(-d[:, 2]))          # height error, up positive
    kf_t = tr.meta["keyframes"].t
    n_baro = len(kf_t) / n_fix                      # keyframes (one height each) per fix
    w = (1 / DOWN_STD ** 2) / (1 / DOWN_STD ** 2 + n_baro / BARO_STD ** 2)
    assert abs(res[True] - OFFSET * w) < 0.01, (res[True], OFFSET * w)
    assert abs(res[False] - OFFSET) < 1.0, res[False]


def test_baro_burst_is_bounded_by_the_robust_loss(car_with_baro):
    # 5 s of baro heights 50 m high (a pressure transient). The simulated car stands still
    # (the profiles' first minute), so the standstill factors make the height one common
    # offset d of all keyframes. Gaussian factors: d is the information-weighted mean,
    # (n_b 50 + N_g 15 / 20^2) / (N + N_g / 20^2) with n_b burst keyframes of N, N_g fixes.
    # Huber (k = 1.345): each outlier's pull is capped at k / sigma, so
    # m d / sigma^2 = n_b k / sigma + N_g 15 / 20^2 with the m = N - n_b inliers.
    f, cfg = car_with_baro
    tb, hb, sb = f.heights
    g = copy.copy(f)
    burst = (tb > tb[0] + 30.0) & (tb < tb[0] + 35.0)
    g.heights = (tb, hb + 50.0 * burst, sb)
    res = {}
    for rob in ("huber", None):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            tr = solve_graph(g, cfg, GraphOptions(robust=rob), "batch")
        d, _, _ = _errors(tr, f)
        res[rob] = float(np.mean(-d[:, 2]))
    kt = tr.meta["keyframes"].t
    n_b = int(np.sum((np.interp(kt, tb, burst.astype(float)) > 0.5)))
    N, N_g, k = len(kt), len(f.gnss.t), 1.345
    wg = 1 / DOWN_STD ** 2
    gauss = (n_b * 50.0 + N_g * OFFSET * wg) / (N + N_g * wg)
    huber = (n_b * k * BARO_STD + N_g * OFFSET * wg) / (N - n_b + N_g * wg)
    assert abs(res[None] - gauss) < 0.1 * gauss, (res, gauss)
    assert abs(res["huber"] - huber) < 0.2 * huber, (res, huber)
