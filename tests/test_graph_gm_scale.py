"""Gauss-Markov scale-factor states of the factor graph (``GraphOptions.scale_model``).

* :func:`fusion.graph.factors.gauss_markov_step` is the exact discrete step of the
  first-order Gauss-Markov process (memo appendix B): ``phi = exp(-dt / tau)``,
  ``var(w) = sigma^2 (1 - exp(-2 dt / tau))``; a random constant for ``tau`` infinite.
* A chain of scale variables tied by :func:`~fusion.graph.factors.scale_gauss_markov`
  with the prior at the stationary sigma has the marginal variance ``sigma^2`` at every node
  (GTSAM's marginals against the closed form), however uneven the steps; from another
  prior sigma ``s0`` node ``n`` has ``phi_n^2 s0^2 + sigma^2 (1 - phi_n^2)`` (``phi_n`` the
  product of the steps' decays), where a random walk of density ``2 sigma^2 / tau`` grows
  without bound.
* On a short simulated car drive with large injected gyro / accelerometer scale errors,
  iSAM2 with the Gauss-Markov scale states recovers the observable scales (gyro z from the
  turns, accelerometer x from the speed changes) within 3 of their predicted sigmas, and
  those sigmas shrank well below the prior's.
"""
import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import S

from fusion import sensors
from fusion.graph import factors as F
from fusion.graph.smoother import GraphOptions, GraphProblem, solve_graph
from fusion.simulate import simulate
from fusion.simulate.dataset import flight_config


def test_gauss_markov_step_closed_form():
    sig = np.r_[np.full(3, 1e-2), np.full(3, 3e-3)]
    phi, std = F.gauss_markov_step(sig, 600.0, 60.0)
    assert np.allclose(phi, np.exp(-0.1), rtol=1e-15)
    assert np.allclose(std ** 2, sig ** 2 * (1.0 - np.exp(-0.2)), rtol=1e-12)
    # short steps: the random walk's 2 sigma^2 dt / tau to first order
    phi, std = F.gauss_markov_step(sig, 600.0, 1e-3)
    assert np.allclose(std ** 2, 2 * sig ** 2 * 1e-3 / 600.0, rtol=1e-5)
    # random constant: no decay, only the floor's variance
    phi, std = F.gauss_markov_step(sig, np.inf, 10.0, floor_psd=1e-18)
    assert np.all(phi == 1.0) and np.allclose(std, np.sqrt(1e-17))


def test_scale_gauss_markov_factor_error():
    rng = np.random.default_rng(3)
    phi, std = np.linspace(0.8, 0.99, 6), np.linspace(1e-4, 2e-3, 6)
    f = F.scale_gauss_markov(S(0), S(1), phi, std)
    for _ in range(3):
        a, b = rng.normal(size=6) * 1e-2, rng.normal(size=6) * 1e-2
        v = gtsam.Values()
        v.insert(S(0), a)
        v.insert(S(1), b)
        r = (b - phi * a) / std
        assert np.isclose(f.error(v), 0.5 * r @ r, rtol=1e-12)


def _chain_marginals(sig, tau, dts, s0, model):
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    g.add(F.scale_prior(S(0), np.zeros(6), s0))
    v.insert(S(0), np.zeros(6))
    for n, dt in enumerate(dts):
        if model == "gm":
            phi, std = F.gauss_markov_step(sig, tau, dt)
            g.add(F.scale_gauss_markov(S(n), S(n + 1), phi, std))
        else:
            g.add(F.scale_between(S(n), S(n + 1), np.sqrt(2 * sig ** 2 / tau * dt)))
        v.insert(S(n + 1), np.zeros(6))
    m = gtsam.Marginals(g, v)
    return np.array([np.diag(m.marginalCovariance(S(n))) for n in range(len(dts) + 1)])


def test_gauss_markov_chain_stationary_variance():
    sig = np.r_[np.full(3, 1e-2), np.full(3, 5e-3)]       # the consumer preset's 1 %, and 0.5 %
    tau = 600.0
    dts = np.r_[np.full(10, 60.0), 1.0, 0.2, 300.0, np.full(20, 1.0), 3000.0]
    var = _chain_marginals(sig, tau, dts, sig, "gm")
    assert np.allclose(var, sig ** 2, rtol=1e-9), np.sqrt(var / sig ** 2)
    # from a tight prior the variance relaxes to sigma^2 with the decay of the process
    s0 = 0.1 * sig
    var = _chain_marginals(sig, tau, dts, s0, "gm")
    tt = np.r_[0.0, np.cumsum(dts)]
    phi2 = np.exp(-2 * tt / tau)[:, None]
    assert np.allclose(var, phi2 * s0 ** 2 + sig ** 2 * (1 - phi2), rtol=1e-9)
    # the random walk of the same density leaves the sigma: 10 min of it doubles the variance
    rw = _chain_marginals(sig, tau, np.full(10, 60.0), sig, "rw")
    assert np.allclose(rw[-1], 3.0 * sig ** 2, rtol=1e-9)


@pytest.fixture(scope="module")
def scale_drive():
    model = sensors.ImuErrorModel.from_datasheet(
        name="scale-heavy", arw=0.07, gyro_bias=1.0, gyro_bias_instability=0.3, gyro_scale=3000.0,
        vrw=0.05, accel_bias=0.3, accel_bias_instability=0.05, accel_scale=1000.0)
    f = simulate("car", error_model=model, duration=200, seed=5)
    return f, flight_config(f)


def test_gm_scale_states_recover_injected_scales(scale_drive):
    f, c = scale_drive
    truth = np.r_[f.meta["imu_errors"]["accel_scale"], f.meta["imu_errors"]["gyro_scale"]]
    assert abs(truth[5]) > 5e-3 and abs(truth[0]) > 1.5e-3        # the draw: gyro z 6254, accel x -1901 ppm
    opts = GraphOptions(scale_states=True, scale_model="gauss_markov", marginals=True)
    p = GraphProblem(f, c, opts, "isam2")
    assert np.allclose(p.scale_sigma, np.r_[c.noise.as_std, c.noise.gs_std])
    traj = solve_graph(f, c, opts, "isam2", problem=p)
    kf = traj.meta["keyframes"]
    s, sd = kf.scale[-1], kf.scale_std[-1]
    z = (s - truth) / sd
    assert np.all(np.abs(z) < 3.0), (z, s * 1e6, truth * 1e6, sd * 1e6)
    # observable axes: the predicted sigma shrank well below the prior's
    assert sd[5] < 0.3 * p.scale_std0[5] and sd[0] < 0.5 * p.scale_std0[0], (sd * 1e6, p.scale_std0 * 1e6)
    assert abs(s[5] - truth[5]) < 600e-6, (s * 1e6, truth * 1e6)


def test_unknown_scale_model_is_an_option_error(scale_drive):
    from fusion.errors import OptionError
    f, c = scale_drive
    with pytest.raises(OptionError, match="graph.scale_model"):
        GraphProblem(f, c, GraphOptions(scale_states=True, scale_model="gauss"), "batch")
