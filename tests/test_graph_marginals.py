"""Keyframe standard deviations of the batch smoother (``graph: marginals: true``).

GTSAM eliminates lazily: on the PX4 log the Cholesky ``Marginals`` is built but its first
``marginalCovariance`` throws IndeterminantLinearSystem (a weakly observed direction), and the
QR fallback (a one-shot iSAM2) must take over. Where both factorizations work they must give
the same covariance: the same linear system, eliminated two ways."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from fusion.graph import smoother as S
from fusion.pipeline import estimate, load

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
PX4 = ROOT / "data" / "px4_fixedwing" / "InputFilesPX4_flow.zip"
SAMPLE = ROOT / "data" / "sample_flight" / "config.yaml"


def test_qr_and_cholesky_marginals_agree():
    flight, init, cfg = load(SAMPLE)
    problem = S.GraphProblem(flight, cfg, cfg.graph or S.GraphOptions(), estimator="batch", init=init)
    est = S.solve_batch(problem, {})
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for k in range(problem.K):
        fs, extra = problem.factors_at(k, est.R_eb[k], est.bias[max(k - 1, 0)])
        for f in fs:
            graph.add(f)
        problem.values_at(k, est, extra, into=values)
    chol = S.KeyframeStates.empty(problem.kf_t)
    qr = S.KeyframeStates.empty(problem.kf_t)
    for e in (chol, qr):
        e.R_eb[:], e.p_e[:] = est.R_eb, est.p_e
    S._std_from_marginals(problem, chol, gtsam.Marginals(graph, values).marginalCovariance)
    isam = gtsam.ISAM2(S._isam2_params(problem.options, threshold=problem.relinearize_threshold()))
    isam.update(graph, values)
    S._std_from_marginals(problem, qr, isam.marginalCovariance)
    for a, b in ((chol.pos_std, qr.pos_std), (chol.vel_std, qr.vel_std), (chol.att_std, qr.att_std)):
        assert np.all(np.isfinite(a)) and np.all(a > 0)
        np.testing.assert_allclose(a, b, rtol=1e-5)


def test_marginals_on_a_real_log():
    flight, init, cfg = load(PX4)
    import dataclasses
    go = dataclasses.replace(cfg.graph, marginals=True)
    traj = estimate("smooth", flight, init, cfg, graph_options=go)
    assert traj.meta["stats"].get("marginals_qr") is True      # Cholesky failed on this log
    ps = traj.pos_std
    assert ps is not None and np.all(np.isfinite(ps)) and np.all(ps > 0)
    # smoothed between 5 Hz fixes of 2.5 m stated sigma, plus the IMU: below one fix's sigma
    assert np.all(ps[:, :2] < 2.5)
