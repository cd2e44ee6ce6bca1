"""Scale-factor states of the factor graph (fusion.graph, ``GraphOptions.scale_states``).

* The linear factors that tie the effective bias ``E = b + D s`` of the IMU factors to the
  bias proper and the scales are exact: their error equals the direct formula at any
  values, and so does their linearization at any point.
* On a simulated car drive with large gyro / accelerometer scale errors (turn-on draws of
  a 3000 / 1000 ppm sigma) the causal fixed-lag smoother estimates the observable scales
  (gyro z from the turns, accelerometer x from the speed changes) to within 300 ppm (a
  tenth of the prior sigma) before a GNSS outage, and the 60 s outage with turns ends
  with less than half the horizontal error of the graph without scale states; iSAM2's
  final scales are within 3 sigma (its marginals) of the truth on every axis.
* The full-rate output compensates each sample with the scales: it lands on the next
  keyframe (median 0.1 mm; 2.7 mm with the scales left out).
* ``scale_states=None`` picks on for the online estimators with scale sigmas, off for the
  batch; ``D`` is the segments' dt-weighted mean measured rates.
"""
import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, S

from fusion import earth, sensors
from fusion.graph import factors as F
from fusion.graph.smoother import GraphOptions, GraphProblem, solve_graph
from fusion.simulate import simulate
from fusion.simulate.dataset import flight_config

OUTAGE = (200.0, 260.0)     # [s from the start]: a 90 deg turn, a speed change, a U-turn


def _values(rng, scale=1e-3):
    x = [rng.normal(size=6) * scale for _ in range(4)]
    v = gtsam.Values()
    v.insert(B(0), gtsam.imuBias.ConstantBias(x[0][:3], x[0][3:]))
    v.insert(B(1), gtsam.imuBias.ConstantBias(x[1][:3], x[1][3:]))
    v.insert(S(0), x[2])
    v.insert(S(1), x[3])
    return x, v


def test_effective_bias_between_is_the_bias_random_walk():
    rng = np.random.default_rng(7)
    Di, Dj = np.r_[0.3, -0.2, -9.8, 0.1, -0.05, 0.4], np.r_[1.1, 0.4, -9.7, -0.2, 0.02, 0.3]
    sig = np.r_[np.full(3, 2e-5), np.full(3, 1e-8)]            # mixed, tiny sigmas
    f = F.effective_bias_between(B(0), B(1), S(0), S(1), Di, Dj, sig)
    assert list(f.keys()) == [B(0), B(1), S(0), S(1)]
    for _ in range(5):
        x, v = _values(rng)
        r = ((x[1] - Dj * x[3]) - (x[0] - Di * x[2])) / sig
        assert np.isclose(f.error(v), 0.5 * r @ r, rtol=1e-9)
        # linearized at v, evaluated at v + delta: the error at the moved values
        lin = f.linearize(v)
        d = [rng.normal(size=6) * 1e-4 for _ in range(4)]
        dv = gtsam.VectorValues()
        for key, di in zip((B(0), B(1), S(0), S(1)), d):
            dv.insert(key, di)
        y = [xi + di for xi, di in zip(x, d)]
        r2 = ((y[1] - Dj * y[3]) - (y[0] - Di * y[2])) / sig
        assert np.isclose(lin.error(dv), 0.5 * r2 @ r2, rtol=1e-9)


def test_effective_bias_prior_and_scale_factors():
    rng = np.random.default_rng(8)
    D0 = np.r_[0.1, 0.2, -9.8, 0.01, 0.02, -0.3]
    b0, std = rng.normal(size=6) * 1e-3, np.r_[np.full(3, 1e-3), np.full(3, 1e-6)]
    f = F.effective_bias_prior(B(0), S(0), D0, b0, std)
    x, v = _values(rng)
    r = (x[0] - D0 * x[2] - b0) / std
    assert np.isclose(f.error(v), 0.5 * r @ r, rtol=1e-9)
    # tiny sigmas stay a diagonal model (no silent Constrained model)
    sp = F.scale_between(S(0), S(1), np.full(6, 1e-12))
    assert np.isclose(sp.error(v), 0.5 * np.sum(((x[3] - x[2]) / 1e-12) ** 2), rtol=1e-9)
    assert chr(gtsam.Symbol(F.weak_prior(S(1), v).keys()[0]).chr()) == "s"


@pytest.fixture(scope="module")
def scale_car():
    model = sensors.ImuErrorModel.from_datasheet(
        name="scale-heavy", arw=0.07, gyro_bias=1.0, gyro_bias_instability=0.3, gyro_scale=3000.0,
        vrw=0.05, accel_bias=0.3, accel_bias_instability=0.05, accel_scale=1000.0)
    f = simulate("car", error_model=model, duration=300, seed=5, outages=(OUTAGE,))
    return f, flight_config(f)


def test_scale_states_default(scale_car):
    f, c = scale_car
    assert not GraphProblem(f, c, GraphOptions(), "batch").scale_states
    assert GraphProblem(f, c, GraphOptions(), "fixed_lag").scale_states
    p = GraphProblem(f, c, GraphOptions(scale_states=True), "batch")
    assert p.scale_states
    # D: dt-weighted mean measured specific force and angular rate of each segment
    st = p.stream
    for k in (0, p.K // 2, p.K - 2):
        i0, i1 = p.kf_index[k], p.kf_index[k + 1]
        d = np.r_[np.average(st.acc[i0:i1], axis=0, weights=st.dt[i0:i1]),
                  np.average(st.gyr[i0:i1], axis=0, weights=st.dt[i0:i1])]
        assert np.allclose(p.D[k], d, rtol=1e-12, atol=1e-15)
    assert np.array_equal(p.D[-1], p.D[-2])
    # no scale sigmas: no scale states for the online estimators either
    import dataclasses
    c0 = dataclasses.replace(c, noise=dataclasses.replace(c.noise, gs_std=np.zeros(3), as_std=np.zeros(3)),
                             init_gyro_scale_std=np.zeros(3), init_accel_scale_std=np.zeros(3))
    assert not GraphProblem(f, c0, GraphOptions(), "isam2").scale_states


def _outage_end_error(traj, f):
    tt = f.truth
    idx = np.searchsorted(tt.t, traj.t)
    p_t = earth.geodetic_to_ecef(tt.lat[idx], tt.lon[idx], tt.h[idx])
    p_e = earth.geodetic_to_ecef(traj.lat, traj.lon, traj.h)
    d = np.einsum("nij,nj->ni", earth.rot_ne(tt.lat[idx], tt.lon[idx]), p_e - p_t)
    sel = (traj.t >= tt.t[0] + OUTAGE[0]) & (traj.t < tt.t[0] + OUTAGE[1])
    return float(np.hypot(*d[sel][-1, :2]))


def test_online_scale_estimates_and_outage(scale_car):
    f, c = scale_car
    truth = np.r_[f.meta["imu_errors"]["accel_scale"], f.meta["imu_errors"]["gyro_scale"]]
    # the draw: accel (-1901, -1133, -1073) ppm, gyro (9218, 5287, 6254) ppm
    assert abs(truth[5]) > 5e-3 and abs(truth[0]) > 1.5e-3
    err = {}
    for sc in (True, False):
        traj = solve_graph(f, c, GraphOptions(lag=10.0, scale_states=sc, output="causal"), "fixed_lag")
        err[sc] = _outage_end_error(traj, f)
        if sc:
            kf = traj.meta["keyframes"]
            assert traj.gyro_scale.shape == (len(traj), 3)
            # causal estimate before the outage (after two 90 deg turns, a U-turn, an S-turn)
            k = np.searchsorted(kf.t - kf.t[0], OUTAGE[0] - 1.0)
            s = kf.scale[k]
            assert abs(s[5] - truth[5]) < 300e-6, (s * 1e6, truth * 1e6)     # gyro z: measured 127 ppm off
            assert abs(s[0] - truth[0]) < 300e-6, (s * 1e6, truth * 1e6)     # accel x: measured 28 ppm off
            # the prior sigma (3000 ppm) shrank: the estimate moved from 0 most of the way
            assert abs(s[5]) > 0.9 * abs(truth[5])
    # measured 0.245 m with (60 s scale blocks; 0.28 with one per keyframe), 0.85 m without
    assert err[True] < 0.5 * err[False], err
    assert err[True] < 0.5, err


def test_isam2_scale_states_and_continuity(scale_car):
    """iSAM2 estimates the gyro z scale as well, and the full-rate output (each sample
    compensated with the bias proper and its own rate times the scale) lands on the next
    keyframe's estimate: the causal prediction over a segment is the IMU factor's."""
    f, c = scale_car
    truth = np.r_[f.meta["imu_errors"]["accel_scale"], f.meta["imu_errors"]["gyro_scale"]]
    traj = solve_graph(f, c, GraphOptions(scale_states=True, marginals=True), "isam2")
    kf = traj.meta["keyframes"]                          # final (smoothed) estimates
    assert abs(kf.scale[-1, 5] - truth[5]) < 300e-6, (kf.scale[-1] * 1e6, truth * 1e6)
    # every axis within 3 sigma of the truth (measured |z| <= 1.7: accel z, which the
    # z bias hides); the gyro z sigma shrank from the 3000 ppm prior (measured 553 ppm: the
    # config's Gauss-Markov random walk alone spreads 1200 ppm over the 300 s)
    z = (kf.scale[-1] - truth) / kf.scale_std[-1]
    assert np.all(np.abs(z) < 3.0), (z, kf.scale_std[-1] * 1e6)
    assert kf.scale_std[-1, 5] < 1000e-6
    # the output epoch at each keyframe time is predicted from the previous keyframe
    p = earth.geodetic_to_ecef(traj.lat, traj.lon, traj.h)
    i = np.searchsorted(traj.t, kf.t[1:-1])
    ok = np.abs(traj.t[i] - kf.t[1:-1]) < 1e-9
    gap = np.linalg.norm(p[i[ok]] - kf.p_e[1:-1][ok], axis=1)
    # measured median 0.13 mm, p99 3.2 mm (1.5 mm with a scale variable per keyframe; the
    # worst keyframes sit next to the 60 s scale-block boundaries); with the scales left out
    # of the output the median is 2.7 mm
    assert np.median(gap) < 5e-4 and np.percentile(gap, 99) < 5e-3, np.percentile(gap, [50, 99, 100])
