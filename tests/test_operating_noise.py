"""The IMU's white noise in operation from its own samples (fusion.operating_noise)."""
from __future__ import annotations

import numpy as np

from fusion.config import ImuNoise
from fusion.operating_noise import floored, operating_noise, successive_difference_density
from fusion.sensors import DEG_PER_SQRT_H, MPS_PER_SQRT_H
from fusion.simulate import simulate


def test_density_of_white_noise_on_a_manoeuvre():
    # mean-rate samples of white noise N (variance N^2 / dt each) on a 0.5 rad/s, 0.2 Hz
    # sinusoid: the signal moves 0.5 * 2 pi 0.2 * dt = 6e-3 rad/s between samples at
    # 100 Hz, against a noise difference sigma of N sqrt(2 / dt) = 2e-2 rad/s; the MAD of
    # 60,000 differences has a relative sigma of ~0.5 %
    rng = np.random.default_rng(1)
    dt, n = 0.01, 60000
    N = 5.0 * DEG_PER_SQRT_H
    t = np.arange(n) * dt
    w = 0.5 * np.sin(2 * np.pi * 0.2 * t)[:, None] * np.ones(3) + rng.normal(0, N / np.sqrt(dt), (n, 3))
    est = successive_difference_density(w, dt)
    # the sinusoid's difference (std 4.2e-3 rad/s) adds in quadrature to the noise's 2.06e-2
    expected = N * np.sqrt(1 + (0.5 * 2 * np.pi * 0.2 * dt / np.sqrt(2)) ** 2 / (2 * N ** 2 / dt))
    np.testing.assert_allclose(est, expected, rtol=0.03)


def test_simulated_consumer_drive_gives_its_own_datasheet_noise():
    # the simulator's consumer IMU has the preset's ARW 0.5 deg/sqrt(h) and VRW
    # 0.15 m/s/sqrt(h): the estimate finds them (to the MAD's few-percent spread), so the
    # floor leaves a bench-quiet IMU at its data sheet
    f = simulate("car", grade="consumer", duration=120, seed=2)
    op = operating_noise(f.imu)
    np.testing.assert_allclose(op["arw"], 0.5 * DEG_PER_SQRT_H, rtol=0.05)
    np.testing.assert_allclose(op["vrw"], 0.15 * MPS_PER_SQRT_H, rtol=0.05)


def test_floor_raises_only_the_quieter_axes():
    n = ImuNoise(arw=np.full(3, 1e-4), vrw=np.full(3, 1e-3), gb_std=np.full(3, 1e-5), ab_std=np.full(3, 1e-3),
                 gs_std=np.full(3, 1e-3), as_std=np.full(3, 1e-3), corr_time=600.0)
    out = floored(n, dict(arw=np.array([5e-5, 2e-4, 3e-3]), vrw=np.array([2e-3, 5e-4, 1e-3])))
    np.testing.assert_array_equal(out.arw, [1e-4, 2e-4, 3e-3])
    np.testing.assert_array_equal(out.vrw, [2e-3, 1e-3, 1e-3])
    np.testing.assert_array_equal(out.gb_std, n.gb_std)


def test_log_setup_knob_floors_the_preset():
    # the bundled PX4 log: measured densities recorded by the set-up; with the knob they
    # floor the consumer preset's ARW / VRW axis by axis, without it the preset stays
    import warnings
    from pathlib import Path

    from fusion.pipeline import load
    from fusion.sensors import preset
    p = Path(__file__).resolve().parents[1] / "data/px4_fixedwing/InputFilesPX4_flow.zip"
    bench = preset("consumer").to_noise()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fl0, _, c0 = load(p, "consumer", {})
        fl1, _, c1 = load(p, "consumer", {"operating_noise": True})
    op = fl1.meta["setup"]["operating_noise"]
    np.testing.assert_array_equal(c0.noise.arw, bench.arw)
    np.testing.assert_allclose(c1.noise.arw, np.maximum(bench.arw, op["arw"]))
    np.testing.assert_allclose(c1.noise.vrw, np.maximum(bench.vrw, op["vrw"]))
    assert op["applied"] and not fl0.meta["setup"]["operating_noise"]["applied"]
