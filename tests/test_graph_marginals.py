"""Keyframe standard deviations of the batch smoother (on by default, ``graph: marginals``).

:mod:`fusion.graph.marginals` eliminates the keyframe chain by QR in time order and recovers
each keyframe's covariance by the backward recursion ``Sigma_k = R_k^-1 R_k^-T + G_k
Sigma_k+1 G_k^T``: the same linear system as :class:`gtsam.Marginals`, eliminated in another
order, so the marginals must agree to rounding (1e-8 relative here; measured 1e-11 on the
PX4 log, scripts/bench_marginals.py). GTSAM eliminates lazily: on the PX4 log the Cholesky
``Marginals`` is built but its first ``marginalCovariance`` throws IndeterminantLinearSystem
(a weakly observed direction), where QR (a one-shot iSAM2, the fallback) and the chain work;
where both GTSAM factorizations work they agree too."""
from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, V, X

from fusion.graph import marginals as M
from fusion.graph import smoother as S
from fusion.graph.isam import isam2_params, std_from_marginals
from fusion.pipeline import estimate, load

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
PX4 = ROOT / "data" / "px4_fixedwing" / "InputFilesPX4_flow.zip"
SAMPLE = ROOT / "data" / "sample_flight" / "config.yaml"


def _solved_graph(path):
    """The batch problem, its solution, and the graph linearizable at it (the factors rebuilt
    at the solution, as solve_batch builds them)."""
    flight, init, cfg = load(path)
    go = dataclasses.replace(cfg.graph or S.GraphOptions(), marginals=False)
    problem = S.GraphProblem(flight, cfg, go, estimator="batch", init=init)
    est = S.solve_batch(problem, {})
    from fusion.graph.marginals import graph_at_solution
    graph, values = graph_at_solution(problem, est)
    return problem, est, graph, values


def _fresh(problem, est):
    e = S.KeyframeStates.empty(problem.kf_t)
    e.R_eb[:], e.p_e[:] = est.R_eb, est.p_e
    return e


def _assert_same(a, b, rtol):
    for x, y in ((a.pos_std, b.pos_std), (a.vel_std, b.vel_std), (a.att_std, b.att_std)):
        assert np.all(np.isfinite(x)) and np.all(x > 0)
        np.testing.assert_allclose(x, y, rtol=rtol)


def test_chain_qr_and_cholesky_marginals_agree():
    problem, est, graph, values = _solved_graph(SAMPLE)
    chol, qr, chain = (_fresh(problem, est) for _ in range(3))
    std_from_marginals(problem, chol, gtsam.Marginals(graph, values).marginalCovariance)
    isam = gtsam.ISAM2(isam2_params(problem.options, threshold=problem.relinearize_threshold()))
    isam.update(graph, values)
    std_from_marginals(problem, qr, isam.marginalCovariance)
    M.chain_std(problem, graph, values, chain)
    _assert_same(chol, qr, 1e-5)
    _assert_same(chain, qr, 1e-8)


def test_chain_marginals_on_a_real_log_where_cholesky_fails():
    problem, est, graph, values = _solved_graph(PX4)
    with pytest.raises(RuntimeError, match="ndetermina"):
        m = gtsam.Marginals(graph, values)
        m.marginalCovariance(V(0))
    qr, chain = _fresh(problem, est), _fresh(problem, est)
    M.gtsam_std(problem, graph, values, qr, {"linear_solver": "MULTIFRONTAL_QR"})
    M.chain_std(problem, graph, values, chain)
    _assert_same(chain, qr, 1e-8)


def test_default_smooth_has_sigmas_on_a_real_log():
    flight, init, cfg = load(PX4)
    traj = estimate("smooth", flight, init, cfg)        # graph.marginals left at its default
    st = traj.meta["stats"]
    assert st["marginals_method"] == "chain" and "marginals_failed" not in st
    ps = traj.pos_std
    assert ps is not None and np.all(np.isfinite(ps)) and np.all(ps > 0)
    # smoothed between 5 Hz fixes of 2.5 m stated sigma, plus the IMU: below one fix's sigma
    assert np.all(ps[:, :2] < 2.5)
    off = estimate("smooth", flight, init, cfg, graph_options=dataclasses.replace(cfg.graph, marginals=False))
    assert off.pos_std is None or not np.any(np.isfinite(off.pos_std))


def _tiny_chain(span: int = 1):
    """Three keyframes: priors on keyframe 0, random walks between neighbours, one position
    fix per keyframe; ``span`` 2 adds a factor from keyframe 0 to 2 (not a chain)."""
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    rng = np.random.default_rng(3)
    g.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 0.1)))
    g.add(gtsam.PriorFactorVector(V(0), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 0.2)))
    g.add(gtsam.PriorFactorConstantBias(B(0), gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Isotropic.Sigma(6, 0.3)))
    for k in range(3):
        pose = gtsam.Pose3(gtsam.Rot3.Rodrigues(*(0.1 * rng.standard_normal(3))), rng.standard_normal(3))
        v.insert(X(k), pose)
        v.insert(V(k), rng.standard_normal(3))
        v.insert(B(k), gtsam.imuBias.ConstantBias())
        g.add(gtsam.GPSFactor(X(k), rng.standard_normal(3), gtsam.noiseModel.Isotropic.Sigma(3, 0.5)))
        if k:
            g.add(gtsam.BetweenFactorPose3(X(k - 1), X(k), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 0.4)))
            g.add(gtsam.BetweenFactorVector(V(k - 1), V(k), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 0.3)))
            g.add(gtsam.BetweenFactorConstantBias(B(k - 1), B(k), gtsam.imuBias.ConstantBias(),
                                                  gtsam.noiseModel.Isotropic.Sigma(6, 0.01)))
    if span == 2:
        g.add(gtsam.BetweenFactorPose3(X(0), X(2), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1.0)))
    return g, v


def test_chain_covariances_equal_gtsam_on_a_small_graph():
    g, v = _tiny_chain()
    covs, where = M.chain_covariances(g, v, 3)
    m = gtsam.Marginals(g, v)
    for k in range(3):
        for key in (X(k), V(k), B(k)):
            kk, o, d = where[key]
            assert kk == k
            np.testing.assert_allclose(covs[k][o:o + d, o:o + d], m.marginalCovariance(key), rtol=1e-10, atol=1e-14)
    with pytest.raises(M.NotAChain, match="more than two"):
        M.chain_covariances(*_tiny_chain(span=2), 3)
