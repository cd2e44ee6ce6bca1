"""Allan deviation (IEEE Std 952 / 1293) and noise identification on simulated IMU streams."""
import numpy as np
import pytest

from fusion import allan as A
from fusion import sensors as S

D2R = np.pi / 180
SEED = 20240601


def test_linear_rate_ramp_is_exact():
    """A rate ramp y = R t has sigma(T) = R T / sqrt(2) exactly, for rate and increment input."""
    dt, n, R = 0.01, 20_000, 3e-4
    t = np.arange(n) * dt
    taus, ad = A.allan_deviation(R * t + 0.7, dt)
    assert np.allclose(ad, R * taus / np.sqrt(2), rtol=1e-7)
    taus2, ad2 = A.allan_deviation((R * t + 0.7) * dt, dt, kind="increment")
    assert np.array_equal(taus, taus2) and np.allclose(ad2, ad, rtol=1e-9)
    # cluster times: log-spaced multiples of dt, from dt to half the record
    assert taus[0] == dt and taus[-1] <= n * dt / 2 and np.all(np.diff(taus) > 0)
    tt, _ = A.allan_deviation(R * t, dt, taus=[0.013, 1.0, 1e9])
    assert np.allclose(tt, [0.01, 1.0, n // 2 * dt])
    with pytest.raises(ValueError, match="kind"):
        A.allan_deviation(t, dt, kind="speed")


def test_closed_forms():
    """GM1 peak at T = 1.893 tau with 0.6174 sigma; limits sigma sqrt(2T/3tau), sigma sqrt(2tau/T);
    the flicker sum of Gauss-Markov processes has the flat floor 0.664 B."""
    tau = 7.0
    T = np.logspace(-4, 4, 2001) * tau
    g = A.allan_gm1(T, 1.0, tau)
    k = np.argmax(g)
    assert abs(T[k] / tau - 1.8926) < 0.01 and abs(g[k] - 0.61736) < 1e-4
    assert np.isclose(A.allan_gm1(1e-3 * tau, 1.0, tau), np.sqrt(2e-3 / 3), rtol=1e-3)
    assert np.isclose(A.allan_gm1(1e4 * tau, 1.0, tau), np.sqrt(2e-4), rtol=1e-3)
    # continuity across the series branch
    assert np.isclose(A.allan_gm1(0.0099999 * tau, 1, tau), A.allan_gm1(0.0100001 * tau, 1, tau), rtol=1e-5)
    B, band = 3.0, (1.0, 1e5)
    taus_j, w2 = S.flicker_components(band)
    Tf = np.logspace(np.log10(50 * band[0]), np.log10(band[1] / 50), 30)
    floor = np.sqrt(sum(A.allan_gm1(Tf, np.sqrt(w2) * B, tj) ** 2 for tj in taus_j))
    assert np.allclose(floor, 0.6643 * B, rtol=0.01)
    assert np.isclose(A.fit_bias_instability(Tf, floor), B, rtol=0.01)
    assert np.isclose(A.FLICKER_FLOOR, 0.664, atol=5e-4)


def _pooled(ad):
    """Pooled Allan deviation of three independent, identically modelled axes."""
    return np.sqrt(np.mean(ad ** 2, axis=1))


def test_gyro_and_accel_noise_recovered_from_corrupt_output():
    """The issue's check: corrupt() on a zero input (ARW/VRW + first-order Gauss-Markov bias)
    and the Allan deviation give back the white noise and the bias instability within 10 %.

    The simulated increments carry the exact integral of the Gauss-Markov bias, so the
    estimator must match the closed form sqrt(N^2/T + sigma_GM^2(T)) at every T; then
    N, sigma and tau_c are recovered by fitting that closed form.
    """
    dt, n, tau_c = 0.1, 500_000, 10.0
    m = S.ImuErrorModel.from_datasheet(arw=0.15, gyro_bias_instability=5.0, gyro_corr_time=tau_c,
                                       vrw=0.1, accel_bias_instability=0.1, accel_corr_time=tau_c)
    z = np.zeros((n, 3))
    g, a, _ = S.corrupt(z, z, dt, m, rng=SEED)
    L = n * dt
    for y, tri in ((g, m.gyro), (a, m.accel)):
        N, sig = tri.noise[0], tri.bias_instability[0]
        taus, ad = A.allan_deviation(y, dt, kind="increment", points_per_decade=6)
        # estimator against the closed form, within 4 sigma of its own scatter (+0.5 %)
        model = np.sqrt(N ** 2 / taus + A.allan_gm1(taus, sig, tau_c) ** 2)
        use = taus <= L / 20
        dev = np.abs(_pooled(ad)[use] / model[use] - 1)
        assert np.all(dev < 4 * A.allan_error(taus[use], 3 * L) + 0.005), dev.max()
        for ax in range(3):
            assert abs(A.fit_arw(taus, ad[:, ax]) / N - 1) < 0.10
            f = A.fit_gauss_markov(taus, ad[:, ax], duration=L)
            assert abs(f["sigma"] / sig - 1) < 0.10, f
            assert abs(f["white"] / N - 1) < 0.10, f
        f = A.fit_gauss_markov(taus, _pooled(ad), duration=3 * L)
        assert abs(f["tau_c"] / tau_c - 1) < 0.10, f
        assert abs(f["sigma"] / sig - 1) < 0.05 and abs(A.fit_arw(taus, _pooled(ad)) / N - 1) < 0.02, f


def test_flicker_bias_instability_floor():
    """IEEE bias instability B (flat floor 0.664 B) of a flicker bias made of Gauss-Markov
    processes spread over decades, read as min sigma / 0.664 on the flat part."""
    dt, n, B = 0.1, 500_000, 5.0
    m = S.ImuErrorModel.from_datasheet(arw=0.15, gyro_flicker=B, flicker_band=(0.1, 1e4))
    z = np.zeros((n, 3))
    g, _, _ = S.corrupt(z, z, dt, m, rng=SEED)
    taus, ad = A.allan_deviation(g, dt, kind="increment", points_per_decade=6)
    Bhat = A.fit_bias_instability(taus, _pooled(ad), tau_range=(30, 300))
    assert abs(Bhat / m.gyro.flicker[0] - 1) < 0.10, Bhat / m.gyro.flicker[0]
    assert abs(A.fit_arw(taus, _pooled(ad)) / m.gyro.noise[0] - 1) < 0.05


def test_rate_random_walk_and_least_squares_terms():
    """White noise plus rate random walk: the +1/2 line read at T = 3 s gives K, and the
    IEEE 952 annex C least-squares fit gives N and K."""
    dt, n = 0.1, 300_000
    N = 0.15 * D2R / 60
    K = np.sqrt(3) * N                                     # white / RRW crossover at T = 1 s
    rng = np.random.default_rng(SEED)
    y = N * rng.standard_normal((n, 3)) / np.sqrt(dt) + S.random_walk(n, dt, np.full(3, K), rng)
    taus, ad = A.allan_deviation(y, dt, points_per_decade=6)
    for ax in range(3):
        assert abs(A.fit_rrw(taus, ad[:, ax]) / K - 1) < 0.10
    f = A.fit_noise_terms(taus, _pooled(ad), duration=3 * n * dt)
    assert abs(f["white"] / N - 1) < 0.05 and abs(f["rrw"] / K - 1) < 0.10, f


def test_quantization_noise_signature():
    """Increment quantization of LSB q: sigma(T) = sqrt(3) Q / T with Q = q / sqrt(12)."""
    q, dt, n = 1e-5, 0.01, 200_000
    rng = np.random.default_rng(SEED)
    ideal = 1e-3 + 3 * q * rng.standard_normal((n, 3))
    _, err = S.quantize_increments(ideal, q, rng)
    taus, ad = A.allan_deviation(err, dt, kind="increment", points_per_decade=6)
    use = taus <= 1.0
    assert np.allclose(_pooled(ad)[use], q / (2 * taus[use]), rtol=0.05)
    f = A.fit_noise_terms(taus[use], _pooled(ad)[use])
    assert abs(f["quantization"] / (q / np.sqrt(12)) - 1) < 0.05, f
