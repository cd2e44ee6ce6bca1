"""Bad options and keys, through the CLI as a user runs it (issue 11 items 4, 5, 13-16 and
the weak cases: unknown keys, ``keyframe_dt: -1``, ``noise.arw=-1``, GNSS outside the IMU
window, SIGINT). Every case asserts the exit code, that the message names the key / file /
line, that no traceback is printed, and the state of ``--out`` afterwards.

The CLI runs as a subprocess (``python -m fusion.cli``) on a 10 s cut of the bundled
``data/sample_flight`` (the error cases stop before any estimator runs).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "data" / "sample_flight"
PX4 = ROOT / "data" / "px4_fixedwing" / "InputFilesPX4_flow.zip"
T0 = 300000.0            # the sample flight's IMU data start (first interval's start) [s]
T1 = 300120.0            # ... and end


def fusion(*argv, timeout=300):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "fusion.cli", *map(str, argv)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def config(tmp_path, edit=None, extra="", name="c.yaml", end=300010):
    """The sample flight's config over its first 10 s (absolute data paths), edited."""
    text = (SAMPLE / "config.yaml").read_text().replace('"./', f'"{SAMPLE}/')
    text = text.replace("endtime: 300120", f"endtime: {end}")
    for old, new in (edit or {}).items():
        assert old in text
        text = text.replace(old, new)
    p = tmp_path / name
    p.write_text(text + extra)
    return p


def line_of(path, needle):
    return next(i for i, ln in enumerate(Path(path).read_text().splitlines(), 1) if needle in ln)


def failed(r, *words):
    """Exit 2, one ``fusion: error:`` line naming every word, no traceback."""
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout
    err = [ln for ln in r.stderr.splitlines() if ln.startswith("fusion: error:") or "error:" in ln]
    assert err, r.stderr
    for w in words:
        assert w in r.stderr, (w, r.stderr)
    return r.stderr


def nothing_written(out):
    out = Path(out)
    assert not out.exists() and not out.with_name(out.stem + "_std.txt").exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")], list(out.parent.iterdir())


@pytest.mark.parametrize("pair, words", [
    ("foo=1", ["foo"]),                                              # unknown key
    ("imunoise.arww=0.3", ["imunoise.arww", "imunoise.arw"]),         # typo: the nearest known name
    ("noise.arw=abc", ["noise.arw", "number"]),
    ("antlever=[1,2]", ["antlever", "3 numbers"]),
    ("noise.arw=-1", ["noise.arw", "negative"]),
    ("graph.keyframe_dt=-1", ["graph.keyframe_dt", "positive"]),
    ("graph.keyfram_dt=1", ["graph.keyfram_dt", "keyframe_dt"]),
    ("earth_rotation=false", ["earth_rotation", "graph.earth_rotation"]),
    ("initpos=[95,0,0]", ["initpos", "latitude"]),
    ("odometer.std=-1", ["odometer.std", "positive"]),                # odometer / NHC (fusion.odometer)
    ("nhc.std=abc", ["nhc.std", "numbers"]),
    # the standstill vocabulary (fusion.standstill): old names are known, checked as the new
    ("ekf.zupt_windw=1", ["ekf.zupt_windw", "zupt_window (now standstill_window)"]),
    ("ekf.zupt_window=-1", ["ekf.zupt_window", "positive"]),
    ("ekf.standstill_acc_std=-1", ["ekf.standstill_acc_std", "negative"]),
    ("static_acc_std=0.2", ["static_acc_std", "ekf.standstill_acc_std", "graph.standstill_acc_std"]),
])
def test_bad_set_on_a_config(tmp_path, pair, words):
    out = tmp_path / "o.nav"
    failed(fusion("navigate", config(tmp_path), "--set", pair, "--out", out), *words)
    nothing_written(out)


@pytest.mark.parametrize("pair, words", [
    ("foo=1", ["foo"]),
    ("noise.arw=abc", ["noise.arw", "number"]),
    ("antlever=[1,2]", ["antlever", "3 numbers"]),
    ("noise.arw=-1", ["noise.arw", "negative"]),
    ("static_mni=2", ["static_mni", "static_min"]),
    ("static_vmx=1", ["static_vmx", "static_vmax (now standstill_vmax)"]),
    ("static_vmax=-1", ["static_vmax", "negative"]),
    ("standstill_acc_std=abc", ["standstill_acc_std", "number"]),
])
def test_bad_set_on_a_log(tmp_path, pair, words):
    # the same vocabulary and the same errors for a log (checked before the log is read)
    out = tmp_path / "o.nav"
    failed(fusion("filter", PX4, "--set", pair, "--out", out), *words)
    nothing_written(out)


@pytest.mark.parametrize("extra, key, words", [
    ("graph:\n  keyframe_dt: -1\n", "keyframe_dt", ["graph.keyframe_dt", "positive"]),
    ("graph:\n  keyfram_dt: 1\n", "keyfram_dt", ["graph.keyfram_dt", "keyframe_dt"]),
    ("ekf:\n  zupt_vmax: fast\n", "zupt_vmax", ["ekf.zupt_vmax", "float"]),
    ("ekf:\n  zupt_window: -1\n", "zupt_window", ["ekf.zupt_window", "positive"]),
    ("ekf:\n  zupt_acc_std: loud\n", "zupt_acc_std", ["ekf.zupt_acc_std", "float"]),
    ("ekf:\n  standstill_windw: 1\n", "standstill_windw", ["ekf.standstill_windw", "standstill_window"]),
    ("ekf:\n  zupt_window: 0.5\n  standstill_window: 1\n", "standstill_window", ["given twice", "zupt_window"]),
    ("standstill_window: 0.5\n", "standstill_window", ["'standstill_window' is an ekf and a graph option"]),
    ("zupt_acc_std: 0.5\n", "zupt_acc_std", ["'zupt_acc_std' is a ekf option", "ekf:"]),
    ("earth_rotation: false\n", "earth_rotation", ["earth_rotation", "graph:"]),
    ("windows: 20\n", "windows", ["unknown key 'windows'"]),
    ("gravty: wgs84\n", "gravty", ["gravty", "gravity"]),
    ("odometer:\n  std: -0.1\n", "  std: -0.1", ["odometer.std", "positive"]),
    ("nhc:\n  sdt: 0.1\n", "sdt", ["nhc.sdt", "std"]),
    ("odometer:\n  lever: [1, 2]\n", "lever: [1, 2]", ["odometer.lever", "3 numbers"]),
])
def test_bad_config_keys_name_file_and_line(tmp_path, extra, key, words):
    cfg = config(tmp_path, extra=extra)
    out = tmp_path / "o.nav"
    err = failed(fusion("smooth", cfg, "--out", out), *words)
    assert f"{cfg}:{line_of(cfg, key)}:" in err
    nothing_written(out)


def test_allow_unknown_keys_warns_and_runs(tmp_path):
    cfg = config(tmp_path, extra="windows: 20\n")
    out = tmp_path / "o.nav"
    r = fusion("navigate", cfg, "--allow-unknown-keys", "--out", out)
    assert r.returncode == 0, r.stderr
    assert f"{line_of(cfg, 'windows')}: unknown key 'windows' ignored" in r.stderr
    assert out.is_file() and out.with_name("o_std.txt").is_file()


@pytest.mark.parametrize("start, where", [(T0 - 100.0, "before"), (T1 + 10.0, "after")])
def test_starttime_outside_the_data(tmp_path, start, where):
    # before: used to run with a height of -5,370,726 m; after: a ValueError traceback
    cfg = config(tmp_path, {"starttime: 300000.005": f"starttime: {start}"}, end=-1)
    out = tmp_path / "o.nav"
    err = failed(fusion("navigate", cfg, "--out", out), "starttime", f"{T0:.3f}", f"{T1:.3f}")
    assert str(cfg) in err
    nothing_written(out)
    # the same through --set (KF-GINS name), which is applied to a config
    err = failed(fusion("navigate", config(tmp_path, name="d.yaml"), "--set", f"starttime={start}",
                        "--set", "endtime=-1", "--out", out), "starttime", f"{T1:.3f}")
    nothing_written(out)


def test_set_acts_on_a_config(tmp_path):
    # --set starttime moves the start; the outage keys drop GNSS epochs (used to be ignored)
    out = tmp_path / "o.nav"
    r = fusion("navigate", config(tmp_path), "--set", "starttime=300005", "--out", out)
    assert r.returncode == 0, r.stderr
    first = float(out.read_text().split()[1])
    assert 300005.0 < first <= 300005.0 + 0.0051                  # the first 200 Hz sample after it
    r = fusion("filter", config(tmp_path), "--set", "isuseoutage=true", "--set", "outagetime=300002",
               "--set", "outagelen=5", "--set", "outageperiod=1000", "--out", out)
    assert r.returncode == 0, r.stderr
    assert "5 GNSS epochs dropped (outages)" in r.stdout          # 1 Hz fixes at 300002 ... 300006


def test_lag_validated(tmp_path):
    out = tmp_path / "o.nav"
    r = fusion("online", config(tmp_path), "--lag", "-5", "--out", out)
    assert r.returncode == 2 and "--lag" in r.stderr and "positive" in r.stderr and "Traceback" not in r.stderr
    nothing_written(out)


def test_nav_and_std_are_one_result(tmp_path):
    # a stale _std.txt (e.g. from an earlier filter run) never stays beside a new .nav
    out = tmp_path / "o.nav"
    std = tmp_path / "o_std.txt"
    std.write_text("# stale companion of an older run\n1 2 3\n")
    out.write_text("old nav\n")
    r = fusion("navigate", config(tmp_path), "--out", out)
    assert r.returncode == 0, r.stderr
    assert "stale" not in std.read_text() and std.read_text().startswith("t[s] pos_std_N")
    assert out.read_text() != "old nav\n" and len(out.read_text().splitlines()) == 1999     # (300000.005, 300010] at 200 Hz
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    # a failing run keeps the old pair untouched
    before = (out.read_bytes(), std.read_bytes())
    failed(fusion("navigate", config(tmp_path), "--set", "noise.arw=-1", "--out", out), "noise.arw")
    assert (out.read_bytes(), std.read_bytes()) == before


def test_gnss_outside_the_imu_window_warns(tmp_path):
    shifted = tmp_path / "gnss.txt"
    rows = []
    for ln in (SAMPLE / "gnss.txt").read_text().splitlines():
        f = ln.split()
        f[0] = f"{float(f[0]) + 86400.0:.6f}"                       # a day later: no overlap
        rows.append(" ".join(f))
    shifted.write_text("\n".join(rows) + "\n")
    cfg = config(tmp_path, {f'"{SAMPLE}/gnss.txt"': f'"{shifted}"'})
    out = tmp_path / "o.nav"
    r = fusion("navigate", cfg, "--out", out)
    assert r.returncode == 0 and "outside the IMU window" in r.stderr and "Traceback" not in r.stderr
    assert out.is_file()


def test_version_and_quiet(tmp_path):
    r = fusion("--version")
    assert r.returncode == 0 and r.stdout.startswith("fusion ")
    out = tmp_path / "o.nav"
    r = fusion("navigate", config(tmp_path), "--quiet", "--out", out)
    assert r.returncode == 0 and r.stdout == "" and r.stderr == ""


def test_sigint_one_line_exit_130_outputs_complete_or_absent(tmp_path):
    out = tmp_path / "o.nav"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen([sys.executable, "-m", "fusion.cli", "filter", str(config(tmp_path, end=-1)), "--smooth",
                          "-v", "--out", str(out)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    # wait until the command is running (its first info line), then interrupt it
    line = p.stderr.readline()
    assert "fusion: INFO:" in line, line
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=300)
    if p.returncode == 0:                         # finished before the signal: a complete pair
        assert out.is_file() and out.with_name("o_std.txt").is_file()
        return
    assert p.returncode == 130, (p.returncode, stderr)
    assert "Traceback" not in stderr
    assert [ln for ln in stderr.splitlines() if "interrupted" in ln] == ["fusion: interrupted; no result written "
                                                                         "for this run"]
    nothing_written(out)
