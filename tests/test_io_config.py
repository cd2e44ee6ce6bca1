"""KF-GINS YAML config: units, defaults, unknown keys, errors with lines, round trip."""
from __future__ import annotations

import dataclasses
import os
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from fusion.config import Config
from fusion.errors import InputError
from fusion.io import textparse as tp
from fusion.io.kfgins_yaml import load_config, write_config

DATA = Path(__file__).parent / "data" / "io"

# KF-GINS's own dataset/kf-gins.yaml
KFGINS = (DATA / "kf-gins.yaml").read_text()


@pytest.fixture
def folder(tmp_path):
    (tmp_path / "dataset").mkdir()
    shutil.copy(DATA / "Leador-A15_head.txt", tmp_path / "dataset" / "Leador-A15.txt")
    shutil.copy(DATA / "GNSS-RTK_head.txt", tmp_path / "dataset" / "GNSS-RTK.txt")
    return tmp_path


def config_file(folder, text=KFGINS, name="kf-gins.yaml"):
    path = folder / name
    path.write_text(text)
    return path


def edit(old, new, text=KFGINS):
    assert old in text
    return text.replace(old, new)


def line_of(text, key):
    return next(i for i, s in enumerate(text.splitlines(), 1) if s.lstrip().startswith(key + ":"))


def assert_same_config(a: Config, b: Config):
    for f in dataclasses.fields(Config):
        if f.name in ("source", "extra"):
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "noise":
            for g in dataclasses.fields(x):
                np.testing.assert_allclose(getattr(x, g.name), getattr(y, g.name), rtol=1e-13, err_msg=g.name)
        elif isinstance(x, np.ndarray) or isinstance(x, float):
            np.testing.assert_allclose(x, y, rtol=1e-13, atol=0, err_msg=f.name)
        else:
            assert x == y, f.name


# --- the KF-GINS example ------------------------------------------------------------------
def test_kfgins_example_units_and_paths(folder):
    cfg = load_config(config_file(folder))
    assert cfg.imu_path == folder / "dataset" / "Leador-A15.txt"      # relative to the config's folder
    assert cfg.gnss_path == folder / "dataset" / "GNSS-RTK.txt"
    assert cfg.output_path == folder / "dataset"
    assert cfg.imu_columns == 7 and cfg.imu_rate == 200.0
    assert cfg.start_time == 456300.0 and cfg.end_time == np.inf
    np.testing.assert_allclose(cfg.init_pos, [np.radians(30.4447873701), np.radians(114.4718632047), 20.899])
    np.testing.assert_allclose(np.degrees(cfg.init_att), [0.85421502, -2.03480295, 185.70235133])
    np.testing.assert_allclose(cfg.init_att_std, np.radians([0.003, 0.003, 0.023]))
    n = cfg.noise
    np.testing.assert_allclose(n.arw, 8.7266463e-7, rtol=1e-7)          # 0.003 deg/sqrt(h)
    np.testing.assert_allclose(n.vrw, 5e-4)                             # 0.03 m/s/sqrt(h)
    np.testing.assert_allclose(n.gb_std, 1.3089969e-7, rtol=1e-7)       # 0.027 deg/h
    np.testing.assert_allclose(n.ab_std, 1.5e-4)                        # 15 mGal
    np.testing.assert_allclose(n.gs_std, 3e-4)                          # 300 ppm
    assert n.corr_time == 14400.0                                       # 4 h
    np.testing.assert_allclose(cfg.antlever, [0.136, -0.301, -0.184])
    # the commented-out initial sensor-error std default to the imunoise values
    np.testing.assert_array_equal(cfg.init_gyro_bias_std, n.gb_std)
    np.testing.assert_array_equal(cfg.init_accel_bias_std, n.ab_std)
    np.testing.assert_array_equal(cfg.init_gyro_scale_std, n.gs_std)
    np.testing.assert_array_equal(cfg.init_accel_scale_std, n.as_std)
    assert not cfg.use_outage and cfg.gravity_model == "wgs84" and cfg.earth_model == "rotating"
    assert cfg.extra == {} and cfg.source == folder / "kf-gins.yaml"


def test_explicit_initial_sensor_error_std_and_biases(folder):
    text = edit("#initbgstd: [ 1, 1, 1 ]", "initbgstd: [ 1, 2, 3 ]")
    text = edit("#initbastd: [ 50, 50, 50 ]", "initbastd: 50", text)
    text = edit("initaccbias: [ 0, 0, 0 ]", "initaccbias: [ 100, 0, -200 ]", text)
    text = edit("initgyrscale: [ 0, 0, 0 ]", "initgyrscale: [ 1000, 0, 0 ]", text)
    cfg = load_config(config_file(folder, text))
    np.testing.assert_allclose(cfg.init_gyro_bias_std, np.radians([1, 2, 3]) / 3600)
    np.testing.assert_allclose(cfg.init_accel_bias_std, 5e-4)
    np.testing.assert_allclose(cfg.init_accel_bias, [1e-3, 0, -2e-3])
    np.testing.assert_allclose(cfg.init_gyro_scale, [1e-3, 0, 0])
    np.testing.assert_allclose(cfg.init_gyro_scale_std, 3e-4)          # still the imunoise default


def test_scalar_noise_and_exponent_numbers(folder):
    text = edit("arw: [0.003, 0.003, 0.003]", "arw: 0.003")
    text = edit("abstd: [15.0, 15.0, 15.0]", "abstd: [1.5e1, 15, 15]", text)
    text = edit("vrw: [0.03, 0.03, 0.03]", "vrw: 3e-2", text)       # YAML 1.1 reads 3e-2 as a string
    cfg = load_config(config_file(folder, text))
    np.testing.assert_allclose(cfg.noise.arw, [8.7266463e-7] * 3, rtol=1e-7)
    np.testing.assert_allclose(cfg.noise.ab_std, 1.5e-4)
    np.testing.assert_allclose(cfg.noise.vrw, 5e-4)


def test_optional_keys_absent_for_free_navigation(folder):
    text = "\n".join(s for s in KFGINS.splitlines()
                     if not s.startswith(("gnsspath", "outputpath", "initgyr", "initacc", "antlever")))
    cfg = load_config(config_file(folder, text))
    assert cfg.gnss_path is None and cfg.output_path is None
    np.testing.assert_array_equal(cfg.antlever, 0.0)
    np.testing.assert_array_equal(cfg.init_gyro_bias, 0.0)


def test_outage_and_fusion_keys(folder):
    text = edit("endtime: -1", "endtime: 457000") + ("isuseoutage: true\noutagetime: 456400\noutagelen: 60\n"
                                                     "outageperiod: 150\ngravity: grs80\nearth_model: flat\n")
    cfg = load_config(config_file(folder, text))
    assert cfg.use_outage and (cfg.outage_time, cfg.outage_len, cfg.outage_period) == (456400, 60, 150)
    assert cfg.gravity_model == "grs80" and cfg.earth_model == "flat" and cfg.end_time == 457000


def test_unknown_keys_warned_with_line(folder):
    text = KFGINS + "windows: 20\n"
    text = edit("  corrtime: 4.0", "  corrtime: 4.0\n  bogus: 1", text)
    path = config_file(folder, text)
    with pytest.warns(UserWarning) as rec:
        cfg = load_config(path)
    msgs = sorted(str(w.message) for w in rec)
    assert msgs == sorted([f"{path}:{line_of(text, 'windows')}: unknown key 'windows' ignored",
                           f"{path}:{line_of(text, 'bogus')}: unknown key 'imunoise.bogus' ignored"])
    assert sorted(cfg.extra["unknown_keys"]) == ["imunoise.bogus", "windows"]


# --- errors -------------------------------------------------------------------------------
def expect(folder, text, line, *words):
    path = config_file(folder, text)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(InputError) as e:
            load_config(path)
    msg = str(e.value)
    assert msg.startswith(f"{path}:{line}: " if line else f"{path}: "), msg
    for w in words:
        assert w in msg, msg


def drop(key, text=KFGINS):
    return "\n".join(s for s in text.splitlines() if not s.lstrip().startswith(key + ":"))


@pytest.mark.parametrize("key", ["imupath", "imudatalen", "imudatarate", "starttime", "endtime", "initpos",
                                 "initvel", "initatt", "initposstd", "initvelstd", "initattstd"])
def test_missing_required_key(folder, key):
    expect(folder, drop(key), None, f"missing required key '{key}'")


def test_missing_noise_entry_names_section_line(folder):
    expect(folder, drop("gbstd"), line_of(KFGINS, "imunoise"), "missing required key 'imunoise.gbstd'")
    text = "\n".join(s for s in KFGINS.splitlines() if not s.startswith(("imunoise", "  ")))
    expect(folder, text, None, "missing required key 'imunoise'")


@pytest.mark.parametrize("old, new, key, words", [
    ("initpos: [ 30.4447873701, 114.4718632047, 20.899 ]", "initpos: [ 30.44, 114.47 ]", "initpos",
     ["initpos: needs 3 numbers, got 2"]),
    ("initvel: [ 0.0, 0.0, 0.0 ]", "initvel: 0.0", "initvel", ["initvel: needs 3 numbers, got 0.0"]),
    ("initatt: [ 0.85421502, -2.03480295, 185.70235133 ]", "initatt: [ 0.8, abc, 185 ]", "initatt",
     ["initatt: must be a number, got 'abc'"]),
    ("initposstd: [ 0.005, 0.004, 0.008 ]", "initposstd: [ 0.005, -0.004, 0.008 ]", "initposstd",
     ["initposstd: must not be negative", "-0.004"]),
    ("  abstd: [15.0, 15.0, 15.0]", "  abstd: [15.0, -1, 15.0]", "abstd", ["imunoise.abstd: must not be negative"]),
    ("  corrtime: 4.0", "  corrtime: 0", "corrtime", ["imunoise.corrtime: must be positive"]),
    ("  arw: [0.003, 0.003, 0.003]", "  arw: [.nan, 0.003, 0.003]", "arw", ["imunoise.arw: must be a finite"]),
    ("imudatalen: 7", "imudatalen: 9", "imudatalen", ["imudatalen: must be 7 or 8", "got 9"]),
    ("imudatarate: 200", "imudatarate: -200", "imudatarate", ["imudatarate: must be positive"]),
    ("imudatarate: 200", "imudatarate: true", "imudatarate", ["imudatarate: must be a number, got True"]),
    ("endtime: -1", "endtime: 456000", "endtime", ["endtime: 456000 is not after starttime 456300"]),
    ("initpos: [ 30.4447873701,", "initpos: [ 130.4447873701,", "initpos", ["latitude must be within"]),
    ("imupath: \"./dataset/Leador-A15.txt\"", "imupath: \"./dataset/nothere.txt\"", "imupath",
     ["imupath: no such file", "nothere.txt"]),
    ("gnsspath: \"./dataset/GNSS-RTK.txt\"", "gnsspath: \"GNSS.txt\"", "gnsspath", ["gnsspath: no such file"]),
    ("imupath: \"./dataset/Leador-A15.txt\"", "imupath: [1, 2]", "imupath", ["imupath: must be a file name"]),
    ("antlever:  [ 0.136, -0.301, -0.184 ]", "antlever: {x: 1}", "antlever", ["antlever: needs 3 numbers"]),
    ("imunoise:", "imunoise: 3\nnothing:", "imunoise", ["imunoise: must be a mapping"]),
])
def test_bad_values_name_their_line(folder, old, new, key, words):
    text = edit(old, new)
    expect(folder, text, line_of(text, key), *words)


def test_bad_gravity_outage_and_duplicates(folder):
    text = KFGINS + "gravity: egm2008\n"
    expect(folder, text, line_of(text, "gravity"), "gravity: must be one of wgs84, grs80, zonal")
    text = KFGINS + "earth_model: round\n"
    expect(folder, text, line_of(text, "earth_model"), "earth_model: must be one of rotating")
    text = KFGINS + "isuseoutage: true\noutagetime: 100\noutagelen: 60\n"
    expect(folder, text, None, "missing required key 'outageperiod'")
    text = KFGINS + "isuseoutage: maybe\n"
    expect(folder, text, line_of(text, "isuseoutage"), "must be true or false")
    text = KFGINS + "imudatarate: 100\n"
    expect(folder, text, len(text.splitlines()), "duplicate key 'imudatarate' (first on line 5)")


def test_yaml_syntax_error_line(folder):
    text = edit("initvel: [ 0.0, 0.0, 0.0 ]", "initvel: [ 0.0, 0.0, 0.0")
    path = config_file(folder, text)
    with pytest.raises(InputError, match="YAML syntax error") as e:
        load_config(path)
    assert e.value.line == line_of(text, "initvel") + 1
    assert f"while parsing a flow sequence started on line {line_of(text, 'initvel')}" in str(e.value)
    expect(folder, "imupath: [a\n", 2, "YAML syntax error", "<stream end>")
    expect(folder, "", None, "empty config file")
    expect(folder, "- a\n- b\n", 1, "must be a mapping")


def test_yaml_syntax_error_reports_line_of_bad_indent(folder):
    text = edit("  vrw: [0.03, 0.03, 0.03]", " vrw: [0.03, 0.03, 0.03]")
    path = config_file(folder, text)
    with pytest.raises(InputError) as e:
        load_config(path)
    assert str(e.value).startswith(f"{path}:{line_of(text, 'vrw')}: YAML syntax error")


def test_config_file_not_found(tmp_path):
    with pytest.raises(InputError, match="config file not found") as e:
        load_config(tmp_path / "none.yaml")
    assert str(tmp_path / "none.yaml") in str(e.value)


# --- writing ------------------------------------------------------------------------------
def test_write_config_round_trip(folder):
    text = edit("#initbgstd: [ 1, 1, 1 ]", "initbgstd: [ 1, 2.5, 3 ]")
    text = edit("endtime: -1", "endtime: 459000.25", text)
    text += "isuseoutage: true\noutagetime: 456400\noutagelen: 60\noutageperiod: 150\ngravity: zonal\n"
    cfg = load_config(config_file(folder, text))
    out = folder / "written.yaml"
    write_config(out, cfg)
    written = out.read_text()
    assert 'imupath: "./dataset/Leador-A15.txt"' in written and "# [mGal]" in written
    with warnings.catch_warnings():
        warnings.simplefilter("error")                     # nothing unknown in what we write
        back = load_config(out)
    assert_same_config(back, cfg)
    cfg.end_time = np.inf
    write_config(out, cfg)
    assert "endtime: -1" in out.read_text() and load_config(out).end_time == np.inf


def test_write_config_paths_outside_folder_are_absolute(folder, tmp_path_factory):
    cfg = load_config(config_file(folder))
    elsewhere = tmp_path_factory.mktemp("elsewhere")
    out = elsewhere / "cfg.yaml"
    write_config(out, cfg)
    assert f'imupath: "{cfg.imu_path}"' in out.read_text()
    assert_same_config(load_config(out), cfg)
    sub = folder / "runs" / "a"
    sub.mkdir(parents=True)
    write_config(sub / "cfg.yaml", cfg)                  # the data are in a parent folder: absolute
    assert load_config(sub / "cfg.yaml").imu_path == cfg.imu_path


def test_write_config_is_atomic(folder, monkeypatch):
    cfg = load_config(config_file(folder))
    out = folder / "out.yaml"
    write_config(out, cfg)
    before = out.read_bytes()
    cfg.imu_rate = 400.0

    def broken_replace(a, b):
        raise OSError("no space left")
    monkeypatch.setattr(tp.os, "replace", broken_replace)
    with pytest.raises(OSError):
        write_config(out, cfg)
    assert out.read_bytes() == before
    assert not [f for f in os.listdir(folder) if f.endswith(".tmp")]
