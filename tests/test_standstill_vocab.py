"""One standstill vocabulary (issue 10 item 3): the detector settings are ``standstill_*``
wherever a detector is configured (the ``ekf:`` section, the ``graph:`` section, a log's
set-up knobs); the old ``zupt_window`` / ``zupt_acc_std`` / ``zupt_gyro_std`` /
``zupt_factor`` (EKF) and ``static_acc_std`` / ``static_gyro_std`` / ``static_vmax`` (log)
are aliases: same option, same result (byte-identical outputs), a deprecation note in the
log, and they count as known names in the "did you mean" of an unknown key.

Outputs are compared old name against new name at a value that changes the result from the
default (so the comparison cannot pass with an alias that is silently ignored).
"""
from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fusion.ekf.filter import EkfOptions
from fusion.errors import OptionError
from fusion.overrides import SETUP_DEFAULTS, split_overrides
from fusion.pipeline import load
from fusion.standstill import EKF_ALIASES, SETUP_ALIASES, StandstillOptions, imu_gnss_intervals, setup_options

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "sample_flight"
PX4 = ROOT / "data" / "px4_fixedwing" / "InputFilesPX4_flow.zip"

#: a value of each detector option that differs from its default
VALUES = {"standstill_window": 0.5, "standstill_acc_std": 0.05, "standstill_gyro_std": 0.003,
          "standstill_factor": 5.0, "standstill_vmax": 0.8}


def config(tmp_path, extra="", name="c.yaml", end=300030):
    """The sample flight's config over its first 30 s (absolute paths), ``extra`` appended."""
    text = (SAMPLE / "config.yaml").read_text().replace('"./', f'"{SAMPLE}/')
    text = text.replace("endtime: 300120", f"endtime: {end}")
    p = tmp_path / name
    p.write_text(text + extra)
    return p


def fusion(*argv):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "fusion.cli", *map(str, argv)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)


def test_the_tables_name_detector_fields():
    # every new name is a StandstillOptions field (one options type) and one of the
    # EKF's fields; no old name is still a field
    ss = StandstillOptions.names()
    ekf = {f for f in EkfOptions.__dataclass_fields__}
    assert set(EKF_ALIASES.values()) <= ss & ekf and not set(EKF_ALIASES) & ekf
    assert set(SETUP_ALIASES.values()) <= ss & set(SETUP_DEFAULTS) and not set(SETUP_ALIASES) & set(SETUP_DEFAULTS)


@pytest.mark.parametrize("old, new", sorted(EKF_ALIASES.items()))
def test_ekf_alias_maps_to_its_name(old, new, caplog):
    with caplog.at_level(logging.WARNING, logger="fusion"):
        o = EkfOptions.from_dict({old: VALUES[new]})
    assert getattr(o, new) == VALUES[new] and o == EkfOptions.from_dict({new: VALUES[new]})
    assert o != EkfOptions()
    notes = [r.getMessage() for r in caplog.records if "deprecated" in r.getMessage()]
    assert notes == [f"ekf.{old} is deprecated: use ekf.{new} (same meaning)"]


@pytest.mark.parametrize("old, new", sorted(SETUP_ALIASES.items()))
def test_log_knob_alias_maps_to_its_name(old, new, caplog):
    with caplog.at_level(logging.WARNING, logger="fusion"):
        _, _, knobs = split_overrides({old: VALUES[new]}, log=True)
    assert knobs == {new: VALUES[new]}
    assert getattr(setup_options({**SETUP_DEFAULTS, **knobs}), new) == VALUES[new]
    assert any(f"{old} is deprecated: use {new}" in r.getMessage() for r in caplog.records)


def test_both_names_with_different_values_is_an_error():
    with pytest.raises(OptionError, match="given twice"):
        EkfOptions.from_dict({"zupt_window": 0.5, "standstill_window": 2.0})
    with pytest.raises(OptionError, match="given twice"):
        split_overrides({"static_vmax": 0.8, "standstill_vmax": 0.3}, log=True)
    assert EkfOptions.from_dict({"zupt_window": 0.5, "standstill_window": 0.5}).standstill_window == 0.5


def test_config_file_and_set_accept_old_and_new_ekf_names(tmp_path):
    a = load(config(tmp_path, "ekf:\n  zupt_window: 0.5\n  zupt_acc_std: 0.05\n", "a.yaml"))[2].ekf
    b = load(config(tmp_path, "ekf:\n  standstill_window: 0.5\n  standstill_acc_std: 0.05\n", "b.yaml"))[2].ekf
    c = load(config(tmp_path, name="c.yaml"), overrides={"ekf.zupt_window": 0.5, "ekf.zupt_acc_std": 0.05})[2].ekf
    d = load(config(tmp_path, name="d.yaml"), overrides={"ekf.standstill_window": 0.5,
                                                         "ekf.standstill_acc_std": 0.05})[2].ekf
    assert a == b == c == d
    assert (a.standstill_window, a.standstill_acc_std) == (0.5, 0.05)
    # --set with an old name on top of a file with the new one: --set wins, as for any key
    e = load(config(tmp_path, "ekf:\n  standstill_window: 2.0\n", "e.yaml"), overrides={"ekf.zupt_window": 0.5})
    assert e[2].ekf.standstill_window == 0.5


def test_log_set_accepts_old_and_new_knob_names():
    old = load(PX4, overrides={"static_acc_std": 0.3, "static_vmax": 0.8})
    new = load(PX4, overrides={"standstill_acc_std": 0.3, "standstill_vmax": 0.8})
    base = load(PX4)
    assert np.array_equal(old[0].zupt, new[0].zupt)
    assert not np.array_equal(old[0].zupt, base[0].zupt)       # the knobs act
    # the log's detector is imu_gnss_intervals on the set-up's StandstillOptions
    o = setup_options({**SETUP_DEFAULTS, "standstill_acc_std": 0.3, "standstill_vmax": 0.8})
    assert np.array_equal(imu_gnss_intervals(base[0].imu, base[0].gnss, o), new[0].zupt)
    # the EKF on a log keeps the set-up's default thresholds (as before the rename)
    assert (base[2].ekf.standstill_acc_std, base[2].ekf.standstill_gyro_std) == (0.15, 0.01)


def _outputs(out):
    return out.read_bytes(), out.with_name(out.stem + "_std.txt").read_bytes()


def test_filter_outputs_byte_identical_old_and_new_names(tmp_path):
    # a config: file section and --set, old and new names; the RTS pass on
    runs = {"file_old": (config(tmp_path, "ekf:\n  zupt_window: 0.5\n  zupt_acc_std: 0.05\n", "fo.yaml"), []),
            "file_new": (config(tmp_path, "ekf:\n  standstill_window: 0.5\n  standstill_acc_std: 0.05\n",
                                "fn.yaml"), []),
            "set_old": (config(tmp_path, name="so.yaml"), ["--set", "ekf.zupt_window=0.5",
                                                           "--set", "ekf.zupt_acc_std=0.05"]),
            "set_new": (config(tmp_path, name="sn.yaml"), ["--set", "ekf.standstill_window=0.5",
                                                           "--set", "ekf.standstill_acc_std=0.05"]),
            "default": (config(tmp_path, name="df.yaml"), [])}
    got = {}
    for name, (cfg, extra) in runs.items():
        out = tmp_path / f"{name}.nav"
        r = fusion("filter", cfg, "--smooth", *extra, "--out", out)
        assert r.returncode == 0, r.stderr
        assert ("deprecated" in r.stderr) == name.endswith("_old"), r.stderr
        got[name] = _outputs(out)
    assert got["file_old"] == got["file_new"] == got["set_old"] == got["set_new"]
    assert got["file_new"][0] != got["default"][0]


def test_log_outputs_byte_identical_old_and_new_knob_names(tmp_path):
    got = []
    for pairs in (["static_acc_std=0.3", "static_vmax=0.8"], ["standstill_acc_std=0.3", "standstill_vmax=0.8"]):
        out = tmp_path / f"{pairs[0].split('=')[0]}.nav"
        r = fusion("filter", PX4, "--quiet", *[a for p in pairs for a in ("--set", p)], "--out", out)
        assert r.returncode == 0, r.stderr
        got.append(_outputs(out))
    assert got[0] == got[1]
