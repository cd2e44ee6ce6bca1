"""The pipeline's graph standstills on a config are computed when first read (issue 10):
a run of the EKF alone never computes them (it uses ``Flight.still``), and what a graph
estimator reads is the value the eager stage gave, to the bit.

The sample flight (``data/sample_flight``) is at rest from 300000 to 300060 s
(``zupt.txt``), then flies.
"""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np

from fusion import pipeline, standstill
from fusion.types import Deferred, Flight

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample_flight" / "config.yaml"


def test_deferred_field_computed_once_and_shared_by_copies():
    calls = []

    def find():
        calls.append(1)
        return np.array([[1.0, 2.0]])
    fl = Flight(None, zupt=Deferred(find))
    twin = copy.copy(fl)                                   # the graph branch's shallow copy
    assert fl.pending() and twin.pending() and not calls
    assert np.array_equal(twin.zupt, [[1.0, 2.0]]) and fl.zupt is twin.zupt and len(calls) == 1
    assert not fl.pending() and Flight(None).zupt is None and not Flight(None).pending()
    fl.zupt = np.zeros((0, 2))                             # a stage may still set it outright
    assert fl.zupt.shape == (0, 2)


def test_config_ekf_leaves_graph_standstills_uncomputed_and_they_equal_the_eager_stage():
    flight, init, cfg = pipeline.load(SAMPLE)
    assert flight.pending("zupt")
    pipeline.estimate("filter", flight, init, cfg)
    assert flight.pending("zupt")                          # the EKF read Flight.still only
    t1 = cfg.end_time if np.isfinite(cfg.end_time) and cfg.end_time > 0 else np.inf
    eager = standstill.standstill_intervals(
        flight.imu, cfg.noise, flight.gnss, cfg.standstill, t_start=cfg.start_time, t_end=t1,
        lat=float(np.asarray(cfg.init_pos, float)[0]),
        gyro_bias_std=np.maximum(np.max(cfg.noise.gb_std), np.max(cfg.init_gyro_bias_std)))
    assert np.array_equal(flight.zupt, eager)
    # and it is the true rest: one interval inside 300000-300060 s, trimmed by at most one
    # detector window (1 s) at either end
    (s, e), = flight.zupt
    assert 300000.0 <= s < 300001.0 and 300059.0 < e <= 300060.0
