"""`fusion validate`: withheld-GNSS scores against exact truth, the latency calibration,
and the command on the bundled PX4 flight."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fusion.io.i2nav import read_gnss, write_gnss
from fusion.metrics import nav_errors
from fusion.simulate import write_dataset
from fusion.validate import antenna_distance, validate

ROOT = Path(__file__).resolve().parents[1]
PX4 = ROOT / "data" / "px4_fixedwing" / "InputFilesPX4_flow.zip"
OUTAGE = (40.0, 20.0, 60.0)          # from 40 s after the start: 20 s every 60 s


@pytest.fixture(scope="module")
def car(tmp_path_factory):
    """A 300 s simulated car drive (consumer IMU, 2 Hz GNSS with 2 cm noise, exact truth)."""
    out = tmp_path_factory.mktemp("car")
    paths = write_dataset(out, profile="car", grade="consumer", seed=3, duration=300.0, quiet=True,
                          imu_rate=100.0, gnss_rate=2.0)
    return paths


def test_withheld_score_equals_truth_error_within_gnss_noise(car, tmp_path):
    s = validate(car["config"], tmp_path, outage=OUTAGE, estimators=["rts", "ekf"], quiet=True, figure=False,
                 keep_estimates=True)
    truth = car["flight"].truth
    held = s["withheld"]
    sig_h = float(np.hypot(*held.pos_std[0, :2]))          # 2 cm per axis -> 2.8 cm horizontal
    n_checked = 0
    for row in s["results"]:
        assert row["outages"] == 4                          # 40, 100, 160, 220 s; 280 s: GNSS never returns
        est = s["estimates"][row["name"]]
        for o in row["per_outage"]:
            tf = o["start_imu_clock"] + np.asarray(o["t"])
            assert np.all(np.isin(np.round(tf, 6), np.round(held.t, 6)))
            # independent: the estimate against the exact truth at those epochs (IMU position,
            # metrics.nav_errors); the antenna lever arm (1.2 m) turns attitude errors of
            # < 0.5 deg into < 1 cm, far below the noise band
            err = nav_errors(est, truth, t=tf)["horizontal"]
            assert o["n"] == len(err) == 40                 # 20 s of 2 Hz fixes (OB_GINS rule)
            assert abs(o["max_horizontal"] - err.max()) < 4 * sig_h
            assert abs(o["final_horizontal"] - err[-1]) < 4 * sig_h
            n_checked += 1
    # the test means something: the errors are far above the noise band
    ekf = next(r for r in s["results"] if r["name"] == "ekf")
    assert ekf["max_horizontal"]["mean"] > 20 * 4 * sig_h
    assert n_checked == 8


def test_antenna_distance_applies_the_lever_arm(car):
    """The truth itself, moved to the antenna, lies on the exact (noise-free) antenna fixes."""
    from fusion.simulate import antenna
    fl = car["flight"]
    kin = fl.meta["kinematics"]
    t_run = np.arange(50.0, 250.0, 0.5)
    lat, lon, h, v_n, _, _ = antenna(kin, t_run, fl.meta["antlever"])
    from fusion.types import GnssData
    g = GnssData(t_run + fl.meta["sow0"], lat, lon, h, np.full((len(t_run), 3), 0.01), v_n)
    ok, d = antenna_distance(fl.truth, g, fl.meta["antlever"])
    assert ok.all() and np.max(d) < 2e-3                    # interpolation at 100 Hz
    _, d0 = antenna_distance(fl.truth, g, np.zeros(3))      # without it: the horizontal lever arm
    lever_h = float(np.hypot(*fl.meta["antlever"][:2]))     # 0.39 m (the car leans < 1 deg)
    assert np.median(d0) == pytest.approx(lever_h, abs=0.03)


def test_latency_calibration_recovers_an_injected_delay(car, tmp_path):
    folder = Path(car["config"]).parent
    g = read_gnss(folder / "gnss.txt")
    g.t = g.t + 0.2                                          # fixes time-tagged 0.2 s late
    write_gnss(tmp_path / "gnss.txt", g)
    text = Path(car["config"]).read_text().replace('"./imu.txt"', f'"{folder / "imu.txt"}"')
    (tmp_path / "late.yaml").write_text(text)
    s = validate(tmp_path / "late.yaml", tmp_path / "out", outage=OUTAGE, estimators=["ekf"], quiet=True,
                 figure=False)
    # tolerance 10 ms: measured 0.2031 (0.1032, 0.302 for 0.1, 0.3 s), standard error 2.7 ms
    assert s["latency"]["value"] == pytest.approx(0.2, abs=0.01)
    # the same drive without the delay: no latency found (measured 0.0023)
    s0 = validate(car["config"], tmp_path / "out0", outage=OUTAGE, estimators=["ekf"], quiet=True, figure=False)
    assert abs(s0["latency"]["value"]) < 0.01


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "fusion.cli", *map(str, args)], cwd=ROOT, capture_output=True,
                          text=True)


def test_cli_on_the_px4_flight_writes_one_row_per_estimator(tmp_path):
    out = tmp_path / "v"
    r = _cli("validate", PX4, "--out", out, "--outage", 30, 20, 40, "--estimators", "batch", "rts", "ekf")
    assert r.returncode == 0, r.stderr
    js = json.loads((out / "validate.json").read_text())
    assert [x["name"] for x in js["results"]] == ["batch", "rts", "ekf"]
    md = (out / "validate.md").read_text()
    for label in ("batch smoother", "EKF + RTS", "EKF forward"):
        assert sum(line.startswith(f"| {label} |") for line in md.splitlines()) == 1
    png = (out / "validate.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    # the first outage (30 s) lies in the alignment (motion from 42 s): skipped, GNSS kept
    assert [round(x["start"]) for x in js["outages"]["skipped"]] == [30]
    rows = {x["name"]: x for x in js["results"]}
    assert rows["batch"]["outages"] == rows["ekf"]["outages"] == 2
    # a smoother bridges the outage from both ends; the forward filter cannot
    assert rows["batch"]["max_horizontal"]["mean"] < rows["ekf"]["max_horizontal"]["mean"] / 4


@pytest.mark.parametrize("args, what", [
    (("--outage", 30, 0, 40), "LEN > 0"),
    (("--outage", 30, 20, 20), "PERIOD must exceed LEN"),
    (("--outage", 500, 20, 40), "after the end of the data"),
    (("--set", "no_such_knob=1"), "no_such_knob"),
])
def test_bad_arguments_exit_2_with_a_clear_message(tmp_path, args, what):
    r = _cli("validate", PX4, "--out", tmp_path / "v", "--estimators", "ekf", *args)
    assert r.returncode == 2, r.stderr
    assert what in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "v" / "validate.json").exists()


def test_unknown_estimator_is_an_argument_error(tmp_path):
    r = _cli("validate", PX4, "--out", tmp_path / "v", "--estimators", "kalman")
    assert r.returncode == 2 and "invalid choice" in r.stderr


def test_fixed_lag_smoothed_row_is_the_same_runs_second_output(car, tmp_path):
    # one fixed-lag run gives two rows: its causal output and its smoothed one (each keyframe
    # as it left the window). With a window longer than the 20 s outages every in-outage
    # keyframe has seen the returning fixes before it left: the smoothed error is a small
    # part of the causal one (issue 13: at most 1/2 on the real logs)
    s = validate(car["config"], tmp_path, outage=OUTAGE, estimators=["fixed_lag", "fixed_lag_smoothed"], lag=25.0,
                 quiet=True, figure=False, keep_estimates=True)
    R = {r["name"]: r for r in s["results"]}
    assert R["fixed_lag_smoothed"]["wall_s"] is None and R["fixed_lag"]["wall_s"] > 0
    assert R["fixed_lag_smoothed"]["label"] == "fixed lag 25 s (smoothed)"
    est = s["estimates"]
    assert est["fixed_lag_smoothed"] is est["fixed_lag"].meta["smoothed"]
    c, m = R["fixed_lag"]["max_horizontal"], R["fixed_lag_smoothed"]["max_horizontal"]
    assert R["fixed_lag"]["outages"] == R["fixed_lag_smoothed"]["outages"] == 4
    assert m["mean"] <= c["mean"] / 2 and m["max"] <= c["max"] / 2      # 0.26 / 0.44 m against 4.32 / 6.74 m
