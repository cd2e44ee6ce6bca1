"""GraphProblem.extend and the stepping estimator: a problem grown piece by piece is the
problem of the whole window (same keyframes, stream pieces, GNSS table, merged steps), and
the online estimates stepped as it grows equal those of the whole-window run exactly.
Also the live estimator on i2Nav text lines (the ``-`` / ``tcp://`` source)."""
from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "data" / "sample_flight" / "config.yaml"


@pytest.fixture(scope="module")
def sample():
    from fusion import pipeline
    flight, init, cfg = pipeline.load(CONFIG)
    flight.zupt = None          # standstill intervals are the set-up's (whole-window) input
    cfg = copy.copy(cfg)
    cfg.end_time = 300070.0
    return flight, init, cfg


def _grown(flight, init, cfg, estimator, k_cut=25, step=6):
    """The problem up to keyframe ``k_cut`` of the whole one, then extended ``step``
    keyframes at a time, the estimator stepped after each extension."""
    from fusion.graph.online import OnlineEstimator
    from fusion.graph.smoother import GraphOptions, GraphProblem
    go = copy.copy(cfg.graph or GraphOptions())
    whole = GraphProblem(flight, cfg, go, estimator, init)
    whole.zupt_candidate[:] = False
    c2 = copy.copy(cfg)
    c2.end_time = float(whole.kf_t[k_cut])
    pr = GraphProblem(flight, c2, go, estimator, init)
    pr.zupt_candidate[:] = False
    on = OnlineEstimator(pr, estimator == "fixed_lag")
    imu = flight.imu
    while pr.K < whole.K:
        t_last, t_end = pr.kf_t[-1], whole.kf_t[min(pr.K + step - 1, whole.K - 1)]
        i0 = max(int(np.searchsorted(imu.t, t_last)) - 2, 0)
        i1 = int(np.searchsorted(imu.t, t_end)) + 1
        sub = type(imu)(imu.t[i0:i1], imu.dtheta[i0:i1], imu.dvel[i0:i1], None,
                        float(imu.t[i0 - 1]) if i0 else imu.t0)
        g = flight.gnss.select((flight.gnss.t > t_last) & (flight.gnss.t <= t_end))
        assert pr.extend(sub, t_end, g, i0) > 0
        on.grow()
        # with scale states a keyframe waits for its successor (its segment's mean rates)
        while on.k < pr.K - (1 if pr.scale_states else 0):
            on.step()
    while not on.done:
        on.step()
    on.finish()
    return whole, pr, on


def test_step_rest_after_the_estimate_changes_nothing(sample):
    """The fixed lag's step split in two (``solve``: the estimate; ``settle``: the hold test
    and the read-back of the keyframes the next update marginalizes, done after the live
    line is out): a marginal asked between the two (the live record's sigmas), the
    read-back ahead, the same estimates bit for bit as the keyframes read when they leave."""
    from fusion.graph.online import OnlineEstimator
    from fusion.graph.smoother import GraphOptions, GraphProblem
    flight, init, cfg = sample
    go = copy.copy(cfg.graph or GraphOptions())
    pr = GraphProblem(flight, cfg, go, "fixed_lag", init)
    pr.zupt_candidate[:] = False
    split = OnlineEstimator(pr, True)
    while not split.done:
        k = split.solve()
        assert split._unsettled == k
        split.covariance(k)                  # the record's sigmas, before the rest of the step
        split.settle()
    split.finish()

    class NoReadAhead(OnlineEstimator):
        def _preread(self, k):
            pass
    ref = NoReadAhead(pr, True)
    ref.run()
    assert ref.n_preread == 0
    # every keyframe that left the window at a step was read ahead (61 of 71 here; the
    # finish reads the rest, some of them read ahead too)
    n_left = int(np.sum(pr.kf_t <= pr.kf_t[-1] - go.lag + 1e-6))
    assert n_left > 20 and split.n_preread >= n_left
    for name in ("p_e", "v_e", "R_eb", "bias", "scale"):
        assert np.array_equal(getattr(ref.causal, name), getattr(split.causal, name)), name
        assert np.array_equal(getattr(ref.est, name), getattr(split.est, name)), name


@pytest.mark.parametrize("estimator", ["fixed_lag", "isam2"])
def test_grown_problem_is_the_whole_problem(sample, estimator):
    from fusion.graph.online import OnlineEstimator
    whole, pr, on = _grown(*sample, estimator)
    assert pr.scale_states          # the sample config has scale sigmas: the D rows are tested too
    for name in ("kf_t", "kf_index", "gnss_at", "static", "seg_static", "D", "scale_of"):
        assert np.array_equal(getattr(whole, name), getattr(pr, name)), name
    for name in ("t", "dt", "acc", "gyr", "src", "is_end"):
        assert np.array_equal(getattr(whole.stream, name), getattr(pr.stream, name)), name
    for a, b in zip(whole.pre._steps, pr.pre._steps):
        assert np.array_equal(a, b)
    assert np.array_equal(whole.pre.T, pr.pre.T)
    ref = OnlineEstimator(whole, estimator == "fixed_lag")
    ref.run()
    for name in ("p_e", "v_e", "R_eb", "bias", "scale"):
        assert np.array_equal(getattr(ref.causal, name), getattr(on.causal, name)), name
        assert np.array_equal(getattr(ref.est, name), getattr(on.est, name)), name


def _lines():
    """The sample flight's IMU and GNSS files as one time-ordered text stream (GNSS tagged)."""
    imu = (ROOT / "data" / "sample_flight" / "imu.txt").read_text().splitlines()
    gnss = (ROOT / "data" / "sample_flight" / "gnss.txt").read_text().splitlines()
    rows = [(float(x.split()[0]), 0, x) for x in imu] + [(float(x.split()[0]), 1, "GNSS " + x) for x in gnss]
    return "\n".join(r[2] for r in sorted(rows)) + "\n"


def test_i2nav_lines_on_stdin(tmp_path):
    """``fusion online --source -``: the i2Nav lines as they come; the causal estimate meets the
    simulation's truth at the keyframes after the 60 s at rest to within a few 5 cm fix
    sigmas (the antenna 1.5 m from the IMU, so the attitude matters)."""
    r = subprocess.run([sys.executable, "-m", "fusion.cli", "online", "--source", "-", "--lag", "10", "--grade",
                        "tactical", "--set", "antlever=[1.2,0.1,-0.9]", "--out", str(tmp_path / "lines.nav")],
                       input=_lines(), cwd=ROOT, capture_output=True, text=True, timeout=120,
                       env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr
    recs = [json.loads(x) for x in r.stdout.splitlines()]
    assert len(recs) > 100
    from fusion import earth
    from fusion.io.navfile import read_nav
    from fusion.metrics import interpolate_trajectory
    truth = read_nav(ROOT / "data" / "sample_flight" / "truth.nav")
    t = np.array([x["t"] for x in recs])
    k = t > 300062.0
    s = interpolate_trajectory(truth, t[k])
    p = earth.geodetic_to_ecef(np.radians([x["lat"] for x in recs]), np.radians([x["lon"] for x in recs]),
                               np.array([x["h"] for x in recs]))[k]
    d = np.linalg.norm(p - earth.geodetic_to_ecef(s["lat"], s["lon"], s["h"]), axis=1)
    assert np.max(d) < 0.3, np.max(d)
    sig = np.array([x["pos_std_ned"] for x in recs])[k]
    assert np.all(sig > 0.005) and np.all(sig < 0.3)


def test_growth_with_barometric_heights(sample):
    """A problem with baro heights (height factors per keyframe) grows and steps: the grown
    keyframes carry no height (the live sources have none), the first ones keep theirs."""
    import dataclasses
    flight, init, cfg = sample
    g = flight.gnss
    fl = dataclasses.replace(flight, heights=(np.asarray(g.t, float), np.asarray(g.h, float),
                                              np.full(len(g.t), 1.0)))
    whole, pr, on = _grown(fl, init, cfg, "isam2")
    assert pr.K == whole.K and pr.h_at.shape == (pr.K,) and pr.h_std.shape == (pr.K,)
    assert np.isfinite(pr.h_at[1:20]).all() and np.isnan(pr.h_at[26:]).all()
    assert np.isfinite(whole.h_at[26:]).any()


def test_rot_ne_of_one_point_is_the_stacked_one():
    """``earth.rot_ne`` of a scalar latitude / longitude (the live record, the GNSS
    velocity factor; no ``np.stack``) gives the array path's matrices bit for bit (signed
    zeros included), and is a rotation (R R' = I to 1e-15)."""
    from fusion import earth
    rng = np.random.default_rng(3)
    lat = np.r_[0.0, 0.0, np.pi / 2, rng.uniform(-np.pi / 2, np.pi / 2, 200)]
    lon = np.r_[0.0, -0.0, np.pi, rng.uniform(-np.pi, np.pi, 200)]
    stacked = earth.rot_ne(lat, lon)
    one = np.array([earth.rot_ne(a, b) for a, b in zip(lat, lon)])
    assert np.array_equal(stacked.view(np.uint64), one.view(np.uint64))
    ones = np.array([earth.rot_ne(lat[i:i + 1], lon[i:i + 1]) for i in range(len(lat))])     # (1,) arrays
    assert ones.shape == (len(lat), 1, 3, 3)
    assert np.array_equal(stacked.view(np.uint64), ones[:, 0].view(np.uint64))
    assert np.abs(one @ one.transpose(0, 2, 1) - np.eye(3)).max() < 1e-15
