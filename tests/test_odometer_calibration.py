"""Odometer calibration from the data (fusion.odometer.calibrate through
fusion.pipeline.calibrate_odometer) and the ``--set odometer.* / nhc.*`` overrides."""
import numpy as np
import pytest

from fusion.errors import OptionError
from fusion.pipeline import calibrate_odometer
from fusion.simulate import flight_config, simulate
from fusion.types import InitialState


def test_calibration_recovers_scale_and_mounting():
    """The simulated car's wheel (0.1 % scale error, IMU aligned with the vehicle): after a
    GNSS-aided EKF pass the straight-driving samples give the scale error to the velocity
    noise over the speed (2 cm/s / 15 m/s = 1.3e-3 a sample, ~10 independent stretches in
    100 s: ~4e-4) and the mounting pitch / yaw to the aided attitude error (< 0.1 deg)."""
    f = simulate("car", grade="industrial", seed=1, duration=115.0, odometer=True)
    f.meta["input"] = "config"
    cfg = flight_config(f)
    cfg.odometer.calibrate = True
    new, info = calibrate_odometer(f, InitialState.from_config(cfg), cfg)
    assert info["samples"] > 5000
    assert info["scale"] == pytest.approx(1e-3, abs=5e-4)
    assert abs(info["pitch_deg"]) < 0.15 and abs(info["yaw_deg"]) < 0.15
    assert new.odometer.scale == info["scale"] and not new.odometer.calibrate
    assert cfg.odometer.scale == 0.0                     # the input config is left as it was


def test_set_odometer_overrides(tmp_path):
    from fusion.cli import main
    from fusion.simulate import write_dataset
    from fusion.pipeline import load
    write_dataset(tmp_path, profile="car", grade="tactical", seed=2, duration=40.0, quiet=True)
    cfg = tmp_path / "config.yaml"                       # no odometer column, no odometer section
    _, _, c = load(cfg)
    assert c.odometer is None
    _, _, c = load(cfg, overrides={"nhc.std": 0.2})
    assert c.odometer.nhc and not c.odometer.use_odometer and c.odometer.nhc_std == (0.2, 0.2)
    _, _, c = load(cfg, overrides={"odometer.std": 0.1, "odometer.bodyangle": [0, 1, 2], "odometer.srw": 500})
    assert c.odometer.use_odometer and not c.odometer.nhc
    np.testing.assert_allclose(c.odometer.bodyangle, np.radians([0, 1, 2]))
    assert c.odometer.scale_std == pytest.approx(5e-4)
    with pytest.raises(OptionError) as e:
        load(cfg, overrides={"nhc.std": -1})
    assert e.value.key == "nhc.std"
    with pytest.raises(OptionError) as e:
        load(cfg, overrides={"odometer.lever": [1, 2]})
    assert e.value.key == "odometer.lever"
    assert main(["filter", str(cfg), "--out", str(tmp_path / "x.nav"), "--set", "odometer.std=0", "--quiet"]) == 2
    # NHC alone on a car without a wheel: runs, counts its updates
    assert main(["filter", str(cfg), "--out", str(tmp_path / "n.nav"), "--set", "nhc.std=0.1", "--quiet"]) == 0
    assert "odometer=" in (tmp_path / "n_std.txt").read_text()
