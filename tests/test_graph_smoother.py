"""The three graph estimators on short simulated drives (fusion.simulate): with perfect
sensors the batch solution is the truth to the micrometre; with tactical-grade IMU and
noisy GNSS every estimator's position error is below the GNSS noise. Plus the recovery
from indeterminant linear systems."""
import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import V, X

from fusion import earth
from fusion.graph import smoother as S
from fusion.graph.online import update_isam2
from fusion.graph.smoother import GraphOptions, GraphProblem, solve_graph
from fusion.simulate import simulate
from fusion.simulate.dataset import flight_config


def _errors(traj, flight):
    tt = flight.truth
    idx = np.searchsorted(tt.t, traj.t)
    assert np.all(np.abs(tt.t[idx] - traj.t) < 1e-9)
    p_t = earth.geodetic_to_ecef(tt.lat[idx], tt.lon[idx], tt.h[idx])
    p_e = earth.geodetic_to_ecef(traj.lat, traj.lon, traj.h)
    d_ned = np.einsum("nij,nj->ni", earth.rot_ne(tt.lat[idx], tt.lon[idx]), p_e - p_t)
    dv = traj.vel_n - tt.vel_n[idx]
    da = (traj.euler - tt.euler[idx] + np.pi) % (2 * np.pi) - np.pi
    return d_ned, dv, da


@pytest.fixture(scope="module")
def perfect_car():
    f = simulate("car", grade="perfect", duration=60)
    return f, flight_config(f)


@pytest.fixture(scope="module")
def tactical_car():
    f = simulate("car", grade="tactical", duration=120, seed=3)
    return f, flight_config(f)


def test_batch_with_perfect_sensors_is_the_truth(perfect_car):
    f, c = perfect_car
    traj = solve_graph(f, c, GraphOptions(), "batch")
    assert len(traj) == len(f.imu) - 1            # every IMU epoch after the start
    d_ned, dv, da = _errors(traj, f)
    assert np.abs(d_ned).max() < 1e-3, np.abs(d_ned).max(0)       # mm level (measured ~2e-5 m)
    assert np.abs(dv).max() < 1e-4, np.abs(dv).max(0)
    assert np.abs(da).max() < 1e-6, np.abs(da).max(0)
    st = traj.meta["stats"]
    assert st["keyframes"] == 61 and st["iterations"] < 40


@pytest.mark.parametrize("estimator", ["batch", "isam2", "fixed_lag"])
def test_position_error_below_gnss_noise(tactical_car, estimator):
    f, c = tactical_car
    traj = solve_graph(f, c, GraphOptions(lag=5.0), estimator)
    d_ned, dv, da = _errors(traj, f)
    rms = np.sqrt((d_ned ** 2).mean(0))
    gnss_std = np.asarray(f.gnss.pos_std[0])
    assert np.all(rms < 0.6 * gnss_std), (rms, gnss_std)
    assert np.sqrt((dv ** 2).mean()) < 0.01
    if estimator != "batch":
        causal = traj.meta["causal"]
        assert causal.p_e.shape == (traj.meta["stats"]["keyframes"], 3)


def test_full_rate_output_is_continuous_at_keyframes(tactical_car):
    f, c = tactical_car
    traj = solve_graph(f, c, GraphOptions(), "batch")
    kf = traj.meta["keyframes"]
    k = np.searchsorted(traj.t, kf.t[1:-1])          # epochs at interior keyframes
    p_out = earth.geodetic_to_ecef(traj.lat[k], traj.lon[k], traj.h[k])
    # the prediction from keyframe k-1 reaches keyframe k up to the factor residual
    assert np.abs(p_out - kf.p_e[1:-1]).max() < 0.01


def test_rough_model_is_worse_than_rotating(perfect_car):
    f, c = perfect_car
    errs = {}
    for rot in (True, False):
        traj = solve_graph(f, c, GraphOptions(earth_rotation=rot), "batch")
        errs[rot] = np.abs(_errors(traj, f)[0]).max()
    assert errs[False] > 10 * errs[True], errs


def test_problem_keyframes_and_standstill(perfect_car):
    f, c = perfect_car
    pr = GraphProblem(f, c, GraphOptions())
    assert np.all(np.diff(pr.kf_t) > 0)
    assert np.all(pr.gnss_at[1:] >= 0)               # 1 Hz GNSS on the 1 s grid
    z0, z1 = f.zupt[0]
    assert pr.static[np.searchsorted(pr.kf_t, z0 + 1.0)] and not pr.static[-1]


def test_lm_recovers_from_an_indeterminant_system():
    class P:
        options = GraphOptions()
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1)))
    g.add(gtsam.BetweenFactorPose3(X(0), X(1), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1)))
    g.add(gtsam.PriorFactorVector(V(3), np.zeros(3), gtsam.noiseModel.Diagonal.Precisions(np.zeros(3))))
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose3())
    v.insert(X(1), gtsam.Pose3(gtsam.Rot3(), np.array([1.0, 0.0, 0.0])))
    v.insert(V(3), np.ones(3))
    # LM's damping hides this one; Gauss-Newton meets it
    with pytest.raises(RuntimeError, match="Indetermina"):
        gtsam.GaussNewtonOptimizer(g, v).optimize()
    stats = {}
    res = S._lm(g, v, P, stats, method="gn")
    assert stats["recoveries"] == ["v3"]
    np.testing.assert_allclose(res.atVector(V(3)), [1.0, 1.0, 1.0], atol=1e-9)   # held by the weak prior


def test_isam2_recovers_from_an_indeterminant_system():
    class P:
        options = GraphOptions()
    params = gtsam.ISAM2Params()
    params.setFactorization("CHOLESKY")                # QR would not throw here
    isam = gtsam.ISAM2(params)
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1)))
    g.add(gtsam.PriorFactorVector(V(3), np.zeros(3), gtsam.noiseModel.Diagonal.Precisions(np.array([1.0, 0.0, 1.0]))))
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose3())
    v.insert(V(3), np.ones(3))
    stats = {}
    update_isam2(isam, g, v, P, stats)
    assert stats["recoveries"] == ["v3"]
    np.testing.assert_allclose(isam.calculateEstimate().atVector(V(3)), [0.0, 1.0, 0.0], atol=1e-5)
    # and the smoother goes on
    g2 = gtsam.NonlinearFactorGraph()
    g2.add(gtsam.BetweenFactorPose3(X(0), X(1), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1)))
    v2 = gtsam.Values()
    v2.insert(X(1), gtsam.Pose3())
    update_isam2(isam, g2, v2, P, stats)
    assert isam.calculateEstimate().size() == 3


def test_extra_factors_and_no_gnss(perfect_car):
    # pure inertial over 60 s from the true start, plus a height factor at the last keyframe
    f, c = perfect_car
    from fusion.graph import factors as F
    from fusion.types import Flight
    fl = Flight(f.imu, None, f.truth, f.zupt, dict(f.meta))
    pr = GraphProblem(fl, c, GraphOptions())
    assert np.all(pr.gnss_at < 0)
    k = pr.K - 1
    j = np.searchsorted(f.truth.t, pr.kf_t[k])
    pr.extra_factors[k] = [F.height_factor(X(k), f.truth.lat[j], f.truth.lon[j], f.truth.h[j], 0.01)]
    traj = solve_graph(fl, c, estimator="batch", problem=pr)
    d_ned, dv, _ = _errors(traj, f)
    assert np.abs(d_ned).max() < 1e-3, np.abs(d_ned).max(0)       # perfect IMU, exact start


@pytest.fixture(scope="module")
def short_outage_flight():
    return simulate("flight", grade="tactical", seed=2, duration=240, outages=[(150, 210)])


@pytest.mark.parametrize("estimator", ["batch", "fixed_lag"])
def test_short_flight_through_a_60s_outage(short_outage_flight, estimator):
    """The default-set version of the 15 min check below: 240 s of flight, one 60 s GNSS
    outage; the same limits (batch at GNSS level, fixed lag < 1 m: no smoothing across the
    outage)."""
    f = short_outage_flight
    traj = solve_graph(f, flight_config(f), GraphOptions(), estimator)
    d_ned, dv, da = _errors(traj, f)
    rms = np.sqrt((d_ned ** 2).mean(0))
    limit = 1.0 if estimator == "fixed_lag" else 0.05
    assert np.all(rms < limit), rms


@pytest.mark.slow
@pytest.mark.parametrize("estimator", ["batch", "isam2", "fixed_lag"])
def test_flight_profile_with_outages(estimator):
    # 15 min flight, tactical IMU, two GNSS outages: smoothed errors stay at GNSS level
    f = simulate("flight", grade="tactical", seed=2, outages=[(300, 360), (600, 630)])
    traj = solve_graph(f, flight_config(f), GraphOptions(), estimator)
    d_ned, dv, da = _errors(traj, f)
    rms = np.sqrt((d_ned ** 2).mean(0))
    limit = 1.0 if estimator == "fixed_lag" else 0.05       # fixed lag: no smoothing across a 60 s outage
    assert np.all(rms < limit), rms


def test_causal_zupt_in_outages_only_at_rest():
    # GNSS outages at rest (10-25 s) and cruising (60-90 s), no confirmed standstills: the
    # online estimators put zero-velocity factors only where the vehicle really stands
    f = simulate("car", grade="tactical", duration=120, seed=3, outages=[(10, 25), (60, 90)])
    f.zupt = np.zeros((0, 2))
    cfg = flight_config(f)
    t0 = f.imu.t0
    rest = f.truth.t[np.linalg.norm(f.truth.vel_n, axis=1) < 1e-3]
    res = {}
    for on in (False, True):
        p = GraphProblem(f, cfg, GraphOptions(causal_zupt=on))
        tr = solve_graph(f, cfg, p.options, "fixed_lag", problem=p)
        _, dv, _ = _errors(tr, f)
        i = np.searchsorted(tr.t, t0 + 25.0) - 1
        res[on] = (tr.meta["stats"]["causal_zupts"], float(np.linalg.norm(dv[i])))
        if on:
            cand = p.kf_t[p.zupt_candidate]
            at_rest = (cand > t0 + 10.0) & (cand < t0 + 26.0)
            cruising = (cand > t0 + 60.0) & (cand < t0 + 91.0)
            assert np.all(at_rest | cruising)
            n_rest = int(at_rest.sum())
    n_on, dv_on = res[True]
    assert rest.max() > t0 + 25.0             # the vehicle is at rest through the first outage
    assert res[False][0] == 0 and 10 <= n_on <= n_rest, (res, n_rest)   # none while cruising
    assert dv_on <= res[False][1], res


def test_relinearize_threshold_per_quantity(perfect_car):
    # a per-quantity threshold becomes GTSAM's per-symbol map and the online run is the
    # same as with the equal single number; unknown quantities are refused
    from fusion.graph.isam import relinearize_thresholds
    assert relinearize_thresholds(0.02) == 0.02
    assert relinearize_thresholds({"rotation": 1e-3}).size() == 5        # x, v, b, s, c
    with pytest.raises(ValueError, match="unknown relinearize_threshold keys"):
        relinearize_thresholds({"heading": 1.0})
    flight, cfg = perfect_car
    a = solve_graph(flight, cfg, GraphOptions(relinearize_threshold=0.01), "isam2")
    b = solve_graph(flight, cfg, GraphOptions(relinearize_threshold={k: 0.01 for k in
                                                                ("rotation", "position", "velocity")}), "isam2")
    assert np.max(np.abs(a.lat - b.lat)) * 6.4e6 < 1e-6
    # with scale states the map covers their symbol too (GTSAM refuses a map missing one)
    c = solve_graph(flight, cfg, GraphOptions(scale_states=True, relinearize_threshold={"scale": 1e-4}), "isam2")
    assert np.max(np.abs(c.lat - a.lat)) * 6.4e6 < 1e-2


def test_auto_relinearize_threshold_follows_the_gnss_noise(tactical_car):
    # "auto": positions relinearize from a tenth of the fixes' sigma (a linearization point
    # within a fraction of the measurement noise), everything else from 0.01
    f, cfg = tactical_car
    p = GraphProblem(f, cfg, GraphOptions(), "fixed_lag")
    sig = float(np.median(np.min(np.asarray(f.gnss.pos_std, float), axis=1)))
    assert p.relinearize_threshold() == {"position": pytest.approx(0.1 * sig)}
    assert GraphProblem(f, cfg, GraphOptions(relinearize_threshold=0.02), "batch").relinearize_threshold() == 0.02
    with pytest.raises(ValueError, match="'auto'"):
        GraphProblem(f, cfg, GraphOptions(relinearize_threshold="fast"), "batch").relinearize_threshold()
