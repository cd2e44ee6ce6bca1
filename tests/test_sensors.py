"""IMU error models of memo appendix B: units, presets, and each term's statistics."""
import numpy as np
import pytest
from scipy.linalg import expm

from fusion import sensors as S
from fusion.config import ImuNoise

D2R = np.pi / 180


def test_datasheet_units_convert_once():
    m = S.ImuErrorModel.from_datasheet(arw=0.15, gyro_bias=1.0, gyro_bias_instability=2.0, gyro_corr_time=600,
                                       gyro_scale=100, gyro_misalignment=50, gyro_rrw=3.0, gyro_quantization=0.5,
                                       vrw=0.1, accel_bias=1.0, accel_bias_instability=0.025, accel_scale=300,
                                       accel_misalignment=20, accel_rrw=0.1, accel_gm2=(0.5, 2.0, 0.3))
    g, a = m.gyro, m.accel
    assert np.allclose(g.noise, 0.15 * D2R / 60)                # deg/sqrt(h) -> rad/sqrt(s)
    assert np.allclose(g.bias, D2R / 3600)                      # 1 deg/h = 4.848e-6 rad/s
    assert np.allclose(g.bias, 4.8481368e-6)
    assert np.allclose(g.bias_instability, 2 * D2R / 3600) and np.allclose(g.corr_time, 600)
    assert np.allclose(g.scale, 1e-4) and np.allclose(g.misalignment, 50e-6) and g.misalignment.shape == (6,)
    assert np.allclose(g.rate_random_walk, 3 * D2R / 3600 / 60)  # deg/h/sqrt(h)
    assert np.allclose(g.quantization, 0.5e-6)
    assert np.allclose(a.noise, 0.1 / 60)                       # m/s/sqrt(h) -> m/s/sqrt(s)
    assert np.allclose(a.bias, 9.80665e-3)                      # 1 mg
    assert np.allclose(a.bias_instability, 25 * 9.80665e-6)     # 25 ug
    assert np.allclose(a.scale, 3e-4) and np.allclose(a.misalignment, 20e-6)
    assert np.allclose(a.rate_random_walk, 0.1 * 9.80665e-3 / 60)
    assert np.allclose(a.gm2_sigma, 0.5e-3 * 9.80665) and np.allclose(a.gm2_freq, 2.0)


def test_presets_are_ordered_and_documented_figures():
    assert set(S.GRADES) == {"navigation", "tactical", "industrial", "consumer", "perfect"}
    order = ["navigation", "tactical", "industrial", "consumer"]
    for attr in ("noise", "bias", "bias_instability", "scale", "misalignment"):
        for tri in ("gyro", "accel"):
            vals = [getattr(getattr(S.GRADES[k], tri), attr)[0] for k in order]
            assert np.all(np.diff(vals) > 0), (tri, attr, vals)
    ind = S.preset("industrial")                                # ADIS16465 class
    assert np.isclose(ind.arw[0] * 60 / D2R, 0.15) and np.isclose(ind.vrw[0] * 60, 0.1)
    assert np.isclose(ind.gyro.scale[0], 1e-3) and np.isclose(ind.accel.bias[0] / 9.80665e-3, 1.0)
    nav = S.preset("navigation")
    assert np.isclose(nav.arw[0] * 60 / D2R, 0.002) and np.isclose(nav.gyro.bias[0] * 3600 / D2R, 0.01)
    assert np.isclose(nav.accel.bias[0] / 9.80665e-6, 25.0)
    perfect = S.preset("perfect")
    for tri in (perfect.gyro, perfect.accel):
        for attr in ("noise", "bias", "bias_instability", "scale", "misalignment", "quantization", "flicker"):
            assert not np.any(getattr(tri, attr))
    # a private copy, and data-sheet overrides
    p = S.preset("tactical")
    p.gyro.noise[:] = 1.0
    assert S.GRADES["tactical"].gyro.noise[0] < 1e-3
    assert np.isclose(S.preset("tactical", arw=0.1).arw[0], 0.1 * D2R / 60)
    with pytest.raises(ValueError, match="unknown IMU grade"):
        S.preset("military")


def test_to_noise_and_init_std_match_the_generator():
    m = S.preset("tactical")
    n = m.to_noise()
    assert isinstance(n, ImuNoise)
    assert np.allclose(n.arw, 0.07 * D2R / 60) and np.allclose(n.vrw, 0.05 / 60)
    assert np.allclose(n.gb_std, 0.3 * D2R / 3600) and np.allclose(n.ab_std, 0.05 * 9.80665e-3)
    assert np.allclose(n.gs_std, 150e-6) and np.allclose(n.as_std, 300e-6) and n.corr_time == 3600.0
    ini = m.init_std()
    assert np.allclose(ini["gyro_bias"], np.hypot(1.0, 0.3) * D2R / 3600)
    assert np.allclose(ini["accel_bias"], np.hypot(0.3, 0.05) * 9.80665e-3)


def test_deterministic_terms_give_the_exact_measurement():
    """y = (I + S)(I + M) x + b dt, each misalignment angle in its documented slot."""
    m = S.ImuErrorModel.from_datasheet(gyro_bias=1.0, accel_bias=1.0, gyro_scale=1, accel_scale=1,
                                       gyro_misalignment=1, accel_misalignment=1)
    mis = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]) * 1e-3      # xy xz yx yz zx zy
    const = dict(gyro_bias_const=np.array([1e-4, -2e-4, 3e-4]), gyro_scale=np.array([1e-3, -2e-3, 5e-4]),
                 gyro_misalignment=mis, accel_misalignment=np.zeros((3, 3)))
    dt = 0.01
    x = np.zeros((4, 3))
    x[0, 0] = 0.01                                               # rotation about platform x only
    x[1, 1] = 0.02
    x[2] = [0.003, -0.004, 0.005]
    y, ya, e = S.corrupt(x, x * 10, dt, m, rng=3, constants=const)
    M = e["gyro_misalignment"]
    assert np.allclose(np.diag(M), 0)
    assert np.allclose(M, [[0, 1e-3, 2e-3], [3e-3, 0, 4e-3], [5e-3, 6e-3, 0]])
    s, b = const["gyro_scale"], const["gyro_bias_const"]
    # the y sensor sees a rotation about x through its 3e-3 tilt toward x, scaled by 1 + s_y
    assert np.isclose(y[0, 1], (1 + s[1]) * 3e-3 * 0.01 + b[1] * dt, rtol=0, atol=1e-16)
    assert np.isclose(y[0, 0], (1 + s[0]) * 0.01 + b[0] * dt, rtol=0, atol=1e-16)
    T = (np.eye(3) + np.diag(s)) @ (np.eye(3) + M)
    assert np.allclose(e["gyro_matrix"], T)
    assert np.allclose(y, x @ T.T + b * dt, rtol=0, atol=1e-17)
    assert np.allclose(e["gyro_bias"], b) and np.allclose(e["gyro_scale"], s)
    # accel: drawn scale (1 ppm class) and bias, no misalignment by request
    Ta = np.eye(3) + np.diag(e["accel_scale"])
    assert np.allclose(ya, (x * 10) @ Ta.T + e["accel_bias_const"] * dt, rtol=0, atol=1e-16)


def test_white_noise_is_n_sqrt_dt_per_increment_for_any_step():
    m = S.ImuErrorModel.from_datasheet(arw=0.1, vrw=0.05)
    n = 200_000
    dt = np.where(np.arange(n) % 2 == 0, 0.005, 0.02)           # uneven steps
    z = np.zeros((n, 3))
    g, a, e = S.corrupt(z, z, dt, m, rng=11)
    for y, N in ((g, 0.1 * D2R / 60), (a, 0.05 / 60)):
        for sel, h in ((dt == 0.005, 0.005), (dt == 0.02, 0.02)):
            std = y[sel].std(0)
            assert np.allclose(std, N * np.sqrt(h), rtol=0.015), (std, N * np.sqrt(h))
    assert np.allclose(g, e["gyro_white"])


def test_gauss_markov1_exact_discretization_statistics():
    """x_k = e^{-dt/tau} x_{k-1} + w_k: stationary sigma, autocorrelation e^{-k dt/tau};
    the interval integral J has var 2 s^2 tau^2 (h/tau - 1 + e^{-h/tau}) and
    cov(J, x_end) = s^2 tau (1 - e^{-h/tau})."""
    rng = np.random.default_rng(5)
    sigma, tau, dt, n = 2.0, 3.0, 0.5, 400_000
    x, J = S.gauss_markov1(n, dt, [sigma], [tau], rng, integrated=True)
    x, J = x[:, 0], J[:, 0]
    assert abs(x.std() / sigma - 1) < 0.01
    for k in (1, 4, 10):
        rho = np.mean(x[k:] * x[:-k]) / x.var()
        assert abs(rho - np.exp(-k * dt / tau)) < 0.01
    r = dt / tau
    assert abs(J.var() / (2 * sigma ** 2 * tau ** 2 * (r - 1 + np.exp(-r))) - 1) < 0.02
    assert abs(np.mean(J * x) / (sigma ** 2 * tau * (1 - np.exp(-r))) - 1) < 0.02
    # the point samples are the same realization with or without the integral
    x2 = S.gauss_markov1(n, dt, [sigma], [tau], np.random.default_rng(5))[:, 0]
    assert np.array_equal(x, x2)
    # infinite correlation time: a random constant held over the record
    c = S.gauss_markov1(100, dt, [1.0], [np.inf], np.random.default_rng(1))
    assert np.allclose(c, c[0])


@pytest.mark.parametrize("damping", [0.2, 1.0, 2.5])
def test_gauss_markov2_transition_and_stationary_statistics(damping):
    """x'' + 2 a b x' + b^2 x = eta (memo appendix B): closed-form exp(F dt) equals expm,
    and the samples have the stationary sigma and the continuous autocorrelation."""
    b, dt = 1.5, 0.05
    F = np.array([[0, 1], [-b * b, -2 * damping * b]])
    assert np.allclose(S.gm2_transition(dt, b, damping), expm(F * dt), rtol=1e-12, atol=1e-14)
    assert np.allclose(S.gm2_transition(7.3, b, damping), expm(F * 7.3), rtol=1e-10, atol=1e-14)
    x = S.gauss_markov2(400_000, dt, [0.7], [b], [damping], np.random.default_rng(2))[:, 0]
    assert abs(x.std() / 0.7 - 1) < 0.03
    # autocorrelation = first row of expm(F tau) applied to the stationary covariance
    P = np.diag([1.0, b * b])
    for lag in (4, 20):
        rho_true = (expm(F * lag * dt) @ P)[0, 0]
        rho = np.mean(x[lag:] * x[:-lag]) / x.var()
        assert abs(rho - rho_true) < 0.03, (lag, rho, rho_true)


def test_random_walk_variance_grows_as_k2_t():
    K, dt, n = 0.3, 0.1, 200
    x = S.random_walk(n, dt, np.full(10000, K), np.random.default_rng(4))
    assert abs(x[-1].var() / (K ** 2 * n * dt) - 1) < 0.06


def test_quantization_of_the_running_sum_does_not_accumulate():
    q = 1e-4
    rng = np.random.default_rng(9)
    n = 100_000
    ideal = 3e-3 + 5 * q * rng.standard_normal((n, 3))             # dithered input
    y, err = S.quantize_increments(ideal, q, np.random.default_rng(1))
    assert np.allclose(y / q, np.round(y / q), atol=1e-6)          # every output is whole LSBs
    drift = np.cumsum(y - ideal, axis=0)
    assert np.abs(drift).max() <= q * (1 + 1e-6)                   # bounded by one LSB, forever
    assert np.abs(drift).max() > 0.4 * q                           # ... and really quantized
    # error = difference of two uniform residuals: variance q^2 / 6 per increment
    assert abs(err.var() / (q * q / 6) - 1) < 0.02
    # through corrupt: the measured stream obeys the same bound
    m = S.ImuErrorModel.from_datasheet(arw=0.5, gyro_quantization=1.0, accel_quantization=1e-3)
    g, a, e = S.corrupt(ideal, ideal, 0.01, m, rng=2)
    assert np.abs(np.cumsum(e["gyro_quantization"], 0)).max() <= 1e-6 * (1 + 1e-6)
    assert np.allclose(a / 1e-3, np.round(a / 1e-3), atol=1e-6)


def test_corrupt_truth_bookkeeping_and_reproducibility():
    m = S.preset("industrial", gyro_rrw=1.0, gyro_gm2=(3.0, 0.5, 0.7), gyro_flicker=2.0,
                 gyro_quantization=0.2, accel_quantization=1e-5)
    n, dt = 5000, 0.005
    rng = np.random.default_rng(0)
    x = 0.01 * rng.standard_normal((n, 3))
    v = 0.05 * rng.standard_normal((n, 3))
    g1, a1, e1 = S.corrupt(x, v, dt, m, rng=42)
    g2, a2, e2 = S.corrupt(x, v, dt, m, rng=42)
    assert np.array_equal(g1, g2) and np.array_equal(a1, a2)
    for name, inp, y in (("gyro", x, g1), ("accel", v, a1)):
        T = e1[f"{name}_matrix"]
        recon = inp @ T.T + e1[f"{name}_bias_increment"] + e1[f"{name}_white"] + e1[f"{name}_quantization"]
        assert np.allclose(y, recon, rtol=0, atol=1e-15)
        # the interval-average bias is the end-point bias to within its drift over dt
        assert np.allclose(e1[f"{name}_bias_increment"] / dt, e1[f"{name}_bias"], rtol=0.0,
                           atol=0.02 * np.abs(e1[f"{name}_bias"]).max())
        assert e1[f"{name}_bias"].shape == (n, 3) and e1[f"{name}_misalignment"].shape == (3, 3)
    # each term draws from its own stream: switching quantization off keeps the noise
    m.gyro.quantization[:] = 0
    g3, _, e3 = S.corrupt(x, v, dt, m, rng=42)
    assert np.array_equal(e3["gyro_white"], e1["gyro_white"]) and np.array_equal(e3["gyro_bias"], e1["gyro_bias"])
    assert not np.array_equal(g3, g1)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        S.corrupt(x[:, :2], v[:, :2], dt, m)


def test_turn_on_draws_have_the_model_sigmas():
    m = S.preset("tactical")
    draws = [S.draw_constants(m, k) for k in range(3000)]
    b = np.array([d["gyro_bias_const"] for d in draws])
    s = np.array([d["accel_scale"] for d in draws])
    M = np.array([d["gyro_misalignment"] for d in draws])
    assert np.allclose(b.std(0) / m.gyro.bias, 1, atol=0.05)
    assert np.allclose(s.std(0) / m.accel.scale, 1, atol=0.05)
    assert np.allclose(M[:, 0, 1].std() / 100e-6, 1, atol=0.05) and np.all(M[:, 1, 1] == 0)
