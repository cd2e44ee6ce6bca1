"""The causal set-up's GNSS pieces with numbers: the latency regression and its sigma
(:func:`fusion.gnssprep.latency_regression`), the live estimator's latency fit on a simulated
stream with a known latency (:func:`fusion.live.latency_fit`), and the velocity-noise floor in
motion (:func:`fusion.gnssprep.velocity_noise` with ``min_speed``)."""
from __future__ import annotations

import dataclasses
import sys
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from fusion import gnssprep
from fusion.types import GnssData

sys.path.insert(0, str(Path(__file__).parent))
from sim_drive import moving_profile  # noqa: E402

DEG = np.pi / 180


def _weaving(t):
    """A car at 15 m/s weaving +-0.5 rad with an 8 s period: velocity and acceleration."""
    w = 2 * np.pi / 8.0
    psi = 0.5 * np.sin(w * t)
    dpsi = 0.5 * w * np.cos(w * t)
    v = np.column_stack([15 * np.cos(psi), 15 * np.sin(psi), np.zeros_like(t)])
    a = np.column_stack([-15 * np.sin(psi) * dpsi, 15 * np.cos(psi) * dpsi, np.zeros_like(t)])
    return v, a


def _fixes(T, tau, sigma, rng, rate=5.0):
    tk = np.arange(1.0, T, 1.0 / rate)
    v = _weaving(tk - tau)[0] + sigma * rng.standard_normal((len(tk), 3))
    z = np.zeros(len(tk))
    return GnssData(tk, z, z, z, np.ones((len(tk), 3)), v, np.full((len(tk), 3), sigma)), tk


def test_latency_regression_sigma_is_the_velocity_noise_over_the_acceleration_changes():
    # v_gnss(t_k) = v(t_k - tau) + e, e white (sigma 0.1 m/s, 5 Hz, corr_time = the epoch
    # interval): least squares gives tau with sigma = sigma_v / sqrt(sum |a~|^2) (a~ the
    # acceleration about its mean); over 50 runs the errors have that spread (RMS of
    # error / sigma within 1 +- 0.25: its own sampling spread is 0.1) and no bias
    ref_t = np.arange(0.0, 62.0, 0.02)
    ref = SimpleNamespace(t=ref_t, vel_n=_weaving(ref_t)[0])
    tau, sig_v = 0.2, 0.1
    z, s = [], []
    for seed in range(50):
        g, tk = _fixes(60.0, tau, sig_v, np.random.default_rng(seed))
        fit = gnssprep.latency_regression(g, ref, corr_time=0.2)
        a = _weaving(tk[(tk > 2) & (tk < 60)] - tau)[1]
        pred = sig_v / np.sqrt(np.sum((a - a.mean(0)) ** 2))
        assert fit.std == pytest.approx(pred, rel=0.12), (fit.std, pred)
        z.append((fit.latency - tau) / fit.std)
        s.append(fit.std)
    z = np.array(z)
    assert 0.75 < np.sqrt(np.mean(z ** 2)) < 1.25, np.sqrt(np.mean(z ** 2))
    assert abs(np.mean(z)) < 3 / np.sqrt(len(z))
    # detrending over 5-s windows (the live fit's, against a slowly erring reference) costs
    # information but stays honest
    zw = []
    for seed in range(25):
        g, _ = _fixes(60.0, tau, sig_v, np.random.default_rng(1000 + seed))
        fit = gnssprep.latency_regression(g, ref, corr_time=0.2, window=5.0, degree=1)
        zw.append((fit.latency - tau) / fit.std)
    assert 0.7 < np.sqrt(np.mean(np.square(zw))) < 1.3, np.sqrt(np.mean(np.square(zw)))


def test_latency_sigma_shrinks_as_the_data_arrive_and_needs_acceleration_changes():
    # the information grows with the epochs: 60 s of weaving give half the sigma of 15 s;
    # a straight road at a constant acceleration shows no latency (the offset it causes is a
    # constant velocity error): None, or a sigma far beyond any latency
    ref_t = np.arange(0.0, 62.0, 0.01)
    ref = SimpleNamespace(t=ref_t, vel_n=_weaving(ref_t)[0])
    rng = np.random.default_rng(7)
    s15 = gnssprep.latency_regression(_fixes(17.0, 0.2, 0.1, rng)[0], ref, corr_time=0.2).std
    s60 = gnssprep.latency_regression(_fixes(62.0, 0.2, 0.1, rng)[0], ref, corr_time=0.2).std
    assert s60 == pytest.approx(s15 / 2, rel=0.2), (s15, s60)
    v_ref = np.column_stack([10 + 1.0 * ref_t, np.zeros_like(ref_t), np.zeros_like(ref_t)])
    tk = np.arange(1.0, 60.0, 0.2)
    vg = np.column_stack([10 + 1.0 * (tk - 0.2), np.zeros_like(tk), np.zeros_like(tk)])
    vg = vg + 0.1 * rng.standard_normal(vg.shape)
    z = np.zeros(len(tk))
    g = GnssData(tk, z, z, z, np.ones((len(tk), 3)), vg, np.full((len(tk), 3), 0.1))
    fit = gnssprep.latency_regression(g, SimpleNamespace(t=ref_t, vel_n=v_ref), corr_time=0.2)
    assert fit is None or fit.std > 1.0


@pytest.fixture(scope="module")
def sim_car():
    from fusion.simulate import simulate
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return simulate(moving_profile(), grade="consumer", seed=2, imu_rate=50.0, gnss_rate=5.0, antlever=(0, 0, 0),
                        gnss_vel_std=(0.1, 0.1, 0.1), gnss_pos_std=(0.5, 0.5, 1.0), nodes=3, duration=57.0)


def _stream(fl, latency, T):
    """The records a stream would have delivered by ``T`` s after the first fix, the fixes
    stamped ``latency`` s late."""
    g = dataclasses.replace(fl.gnss, t=fl.gnss.t + latency)
    t_end = float(fl.gnss.t[0]) + T
    out = dataclasses.replace(fl, imu=fl.imu.slice(-np.inf, t_end), gnss=g.select(g.t <= t_end), truth=None)
    out.meta = {"antlever": np.zeros(3)}
    return out


def test_live_latency_fit_converges_to_a_known_latency(sim_car):
    # the simulated car (still 10 s, then accelerating and turning), consumer IMU, 5 Hz fixes
    # stamped 0.2 s late: the live fit on the records received so far (the log set-up on them,
    # an EKF + RTS on the positions, the regression) is within 3 sigma of 0.2 s after 35 s of
    # motion, and its sigma below the live estimator's application threshold (the fit over the
    # whole run, without the 5-s detrending, finds 0.12 s: the reference errs in the turns)
    from fusion.live import LATENCY_MAX_STD, latency_fit
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit_p, fit, _ = latency_fit(_stream(sim_car, 0.2, 45.0), "sim", "consumer", None)
    assert abs(fit.latency - 0.2) < 3 * fit.std, (fit.latency, fit.std)
    assert fit.std < LATENCY_MAX_STD
    assert abs(fit_p.latency - 0.2) < 3 * fit_p.std, (fit_p.latency, fit_p.std)


def test_velocity_noise_floor_in_motion():
    # exact positions, velocities with white noise: 0.05 m/s at rest (40 s), 0.3 m/s while
    # moving (20 s at 10 m/s); the floor compares the mean of the 5 velocities of a 1-s window
    # with the position difference over it, so its spread is sigma / sqrt(5). Over all fixes the
    # rest dominates (the set-up window's optimism); over the fixes in motion it is the flight's
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 60.0, 0.2)
    speed = np.where(t < 40.0, 0.0, 10.0)
    north = np.cumsum(np.r_[0.0, 0.5 * (speed[1:] + speed[:-1]) * 0.2])
    sig = np.where(t < 40.0, 0.05, 0.3)[:, None]
    vel = np.column_stack([speed, np.zeros_like(t), np.zeros_like(t)]) + sig * rng.standard_normal((len(t), 3))
    lat0 = 45 * DEG
    from fusion import earth
    Rm, _ = earth.radii(lat0)
    g = GnssData(t, lat0 + north / (Rm + 100.0), np.full(len(t), 0.1), np.full(len(t), 100.0), np.ones((len(t), 3)),
                 vel, np.full((len(t), 3), 0.01))
    meta = {"gnss_std_source": "default", "gnss_rate_median": 5.0}
    all_ = gnssprep.velocity_noise(g, meta)[1]
    moving = gnssprep.velocity_noise(g, meta, min_speed=3.0)[1]
    assert np.all(all_ < 0.1)
    assert moving == pytest.approx(np.full(3, 0.3 / np.sqrt(5)), rel=0.3), moving
    assert gnssprep.velocity_noise(g.select(t < 40.0), meta, min_speed=3.0)[1] is None


def test_velocity_moved_to_its_fix_time_causally():
    # a velocity 50 ms later than its fix's position (TestLog2: 0.246 against 0.198 s): moved to
    # the fix time with the previous fix's, exact for a constant acceleration (5 m/s^2 east,
    # 5 Hz), the same fed fix by fix as in one batch (a stream and its .tlog agree), and left
    # alone across a gap (> 1 s) in the fixes
    from fusion.live import LiveEstimator
    t = np.r_[np.arange(0.0, 2.0, 0.2), np.arange(3.6, 4.5, 0.2)]
    d = 0.05

    def vel(tt):
        return np.column_stack([np.full(len(tt), 10.0), 5.0 * tt, np.zeros(len(tt))])

    measured = vel(t - d)
    one = LiveEstimator()
    one.latency, one.vel_latency = 0.2, 0.2 + d
    batch = one._retime_velocity(t, measured)
    two = LiveEstimator()
    two.latency, two.vel_latency = 0.2, 0.2 + d
    single = np.vstack([two._retime_velocity(t[i:i + 1], measured[i:i + 1]) for i in range(len(t))])
    assert np.array_equal(batch, single)
    first_after_gap = int(np.searchsorted(t, 3.6))
    moved = np.ones(len(t), bool)
    moved[[0, first_after_gap]] = False
    assert np.allclose(batch[moved], vel(t[moved]), atol=1e-9)
    assert np.array_equal(batch[~moved], measured[~moved])
