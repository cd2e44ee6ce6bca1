"""Online estimators (iSAM2, fixed lag) that stay consistent: the chi-square divergence
test and its re-anchoring on a simulated drive with an injected fault, no false alarm on a
sound run; on the F450 log the fixed lag's marginalization hold and its smoothed output."""
from __future__ import annotations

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


@pytest.fixture(scope="module")
def car():
    f = simulate("car", grade="tactical", duration=120, seed=3)
    return f, flight_config(f)


def _horizontal(tr, f):
    d, _, _ = _errors(tr, f)
    return tr.t - tr.t[0], np.hypot(d[:, 0], d[:, 1])


@pytest.mark.parametrize("estimator", ["isam2", "fixed_lag"])
def test_wrong_heading_with_confident_prior_is_reanchored(car, estimator):
    # injected fault: the initial heading 120 deg off, claimed to 0.5 deg. The prior then
    # outweighs the fixes (the Huber loss down-weights them): the estimate departs by tens of
    # metres. The chi-square test sees 5 returning fixes in a row far outside their predicted
    # spread and restarts from the fix: the early error is a quarter or less, and at the end
    # the causal error is at the GNSS noise.
    f, cfg = car
    bad = dataclasses.replace(cfg, init_att=cfg.init_att + np.radians([0.0, 0.0, 120.0]))
    sig = float(np.max(f.gnss.pos_std[:, :2]))
    runs = {}
    for rp in (None, 1e-4):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            tr = solve_graph(f, bad, GraphOptions(lag=5.0, reset_prob=rp, output="causal"), estimator)
        runs[rp] = (tr.meta["stats"]["resets"], *_horizontal(tr, f))
    resets, t, h = runs[1e-4]
    _, t0, h0 = runs[None]
    early = (t > 5.0) & (t < 60.0)
    assert h0[early].max() > 1000 * sig, h0[early].max()          # the fault is real: tens of metres
    assert runs[None][0] == [] and len(resets) >= 1
    assert resets[0] - f.imu.t0 <= 10.0                          # found within seconds (1 Hz fixes)
    assert h[early].max() < h0[early].max() / 4
    late = t > t[-1] - 30.0
    assert h[late].max() < 3 * sig, h[late].max()                # back to the GNSS noise


def test_sound_run_has_no_false_alarm(car):
    # consistent estimator, honest initial state: 120 fixes at P(NIS > gate) = 1e-4 each
    # (5 in a row needed) -- no reset
    f, cfg = car
    tr = solve_graph(f, cfg, GraphOptions(lag=5.0), "fixed_lag")
    assert tr.meta["stats"]["resets"] == []


from datapaths import missing  # noqa: E402
from test_alignment_moving import SHARED  # noqa: E402

DATA = SHARED / "inertialnav"


@pytest.mark.slow
def test_f450_fixed_lag_within_ekf_and_smoothed_halves_it():
    # F450 before its GPS glitch, fixes withheld 15 s every 35 s from 30 s: the fixed lag's
    # causal output was 77 / 163 m (mean / max of the largest in-outage error) against the
    # EKF's 22 / 27 m, its accelerometer bias frozen at a 0.9 m/s^2 marginalized at the
    # unconverged start heading; with the marginalization hold it is iSAM2's 12.8 / 17.6 m,
    # and the smoothed output (10 s late) 2.9 / 4.1 m
    p = DATA / "f450_glitch_log.zip"
    if not p.exists():
        missing("real log f450_glitch_log.zip")
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import online_real as O
    from fusion.logsetup import run_ekf_on_log, setup_from_log
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        flight, cfg = setup_from_log(p, "consumer", {"end_time": 117.0}, quiet=True)
        fl, out, _, k = O.withhold(flight, cfg, (float(flight.imu.t0) + 30.0, 15.0, 35.0))
        seen = fl.gnss.select((fl.gnss.t > cfg.start_time) & (fl.gnss.t <= cfg.end_time))
        lag = O.run_graph(fl, cfg, "fixed_lag", 10.0, {})
        _, ekf = run_ekf_on_log(fl, cfg)
    lever = np.asarray(cfg.antlever, float)
    s_lag, s_ekf = O.score(lag, lever, seen, out, k), O.score(ekf, lever, seen, out, k)
    s_sm = O.score(lag.meta["smoothed"], lever, seen, out, k)
    assert s_lag["mean"] <= s_ekf["mean"] and s_lag["max"] <= s_ekf["max"], (s_lag, s_ekf)
    assert s_sm["mean"] <= 0.5 * s_lag["mean"] and s_sm["max"] <= 0.5 * s_lag["max"], (s_sm, s_lag)
    assert lag.meta["stats"]["resets"] == []


def test_fixed_lag_window_leaves_smoothed_at_a_reanchoring(car):
    # at a re-anchoring the fixed lag's window leaves with the old smoother, which has taken
    # in the returning fixes (down-weighted by the Huber loss) that triggered it: the smoothed
    # output of those keyframes is that smoother's estimate, closer to the truth than their
    # causal one (they used to keep the causal estimate: quad106's three outages that end in a
    # re-anchoring then had smoothed = causal, 101 m; now 29 m, docs/live.md)
    f, cfg = car
    bad = dataclasses.replace(cfg, init_att=cfg.init_att + np.radians([0.0, 0.0, 120.0]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tr = solve_graph(f, bad, GraphOptions(lag=5.0, reset_prob=1e-4, output="causal"), "fixed_lag")
    resets = tr.meta["stats"]["resets"]
    assert len(resets) == 2
    t, h = _horizontal(tr, f)
    _, hs = _horizontal(tr.meta["smoothed"], f)
    w = (tr.t > resets[-1] - 5.0) & (tr.t < resets[-1])        # the window the reset let go
    assert h[w].mean() > 1.0                                     # the causal estimate there is off
    assert np.abs(hs[w] - h[w]).max() > 0.1                      # not the causal estimate ...
    assert hs[w].mean() < 0.8 * h[w].mean()                      # ... but a smoothed one (3.1 vs 4.6 m)
