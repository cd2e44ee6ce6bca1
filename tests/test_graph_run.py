"""``fusion smooth`` and ``fusion online`` on a short simulated car drive
(fusion.simulate.write_dataset, tactical IMU, 120 s with a 30 s standstill at the start):
errors of the written .nav against truth.nav, standstill detection, the causality of the
online output, the graph: config section, and --help."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fusion.cli import main
from fusion.graph.run import latency_stats, options_from_dict
from fusion.pipeline import run_graph
from fusion.io.i2nav import read_gnss, read_nav, write_gnss
from fusion.metrics import nav_errors, summary
from fusion.simulate import write_dataset

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    out = tmp_path_factory.mktemp("graph_run")
    paths = write_dataset(out / "sim", profile="car", grade="tactical", seed=2, duration=120, quiet=True)
    return out, paths


def _summary(nav, truth):
    e = nav_errors(read_nav(nav), read_nav(truth))
    return summary(e), e


@pytest.mark.parametrize("argv, hz_rms, hz_max, down_rms, yaw_rms_deg", [
    (["smooth"], 0.02, 0.05, 0.02, 0.02),                 # measured 0.0074 / 0.017 / 0.0069 m / 0.006 deg
    (["online"], 0.03, 0.10, 0.03, 0.1),                  # measured 0.016 / 0.045 / 0.015 m / 0.046 deg
    (["online", "--lag", "5"], 0.03, 0.10, 0.03, 0.1),    # measured as iSAM2
])
def test_cli_writes_accurate_nav(drive, argv, hz_rms, hz_max, down_rms, yaw_rms_deg, capsys):
    out, paths = drive
    nav = out / ("_".join(argv) + ".nav")
    assert main([argv[0], str(paths["config"]), "--out", str(nav)] + argv[1:]) == 0
    printed = capsys.readouterr().out
    assert "samples/s" in printed and "1 standstills" in printed
    if argv[0] == "online":
        assert "p99" in printed
    s, e = _summary(nav, paths["truth"])
    assert len(e["t"]) == len(read_nav(paths["truth"]).t) - 1          # IMU rate, every epoch after the start
    assert s["rms"]["horizontal"] < hz_rms, s["rms"]
    assert np.max(e["horizontal"]) < hz_max
    assert s["rms"]["down"] < down_rms
    assert np.degrees(s["rms"]["yaw"]) < yaw_rms_deg


def test_standstill_detected_like_the_simulation(drive):
    out, paths = drive
    traj = run_graph(paths["config"], out / "s.nav", quiet=True)
    zs = traj.meta["stats"]["standstills"]
    truth = np.loadtxt(paths["zupt"]).reshape(-1, 2)
    assert zs.shape == truth.shape == (1, 2)
    assert np.abs(zs - truth).max() < 0.1, (zs, truth)      # measured 0.02 s


def test_online_output_is_causal(drive, tmp_path):
    """GNSS shifted 3 m north after T: the online output before T does not change (to the
    last printed digit); after T it does."""
    out, paths = drive
    g = read_gnss(paths["gnss"])
    T = float(g.t[0] + 70.0)
    g.lat = np.where(g.t > T, g.lat + 3.0 / 6.37e6, g.lat)
    folder = tmp_path / "perturbed"
    folder.mkdir()
    write_gnss(folder / "gnss.txt", g)
    cfg = Path(paths["config"]).read_text().replace('gnsspath: "./gnss.txt"',
                                                  f'gnsspath: "{folder / "gnss.txt"}"')
    cfg = cfg.replace('imupath: "./imu.txt"', f'imupath: "{paths["imu"]}"')
    (folder / "config.yaml").write_text(cfg)
    for extra in ([], ["--lag", "5"]):
        a, b = tmp_path / "a.nav", tmp_path / "b.nav"
        assert main(["online", str(paths["config"]), "--out", str(a), "--quiet"] + extra) == 0
        assert main(["online", str(folder / "config.yaml"), "--out", str(b), "--quiet"] + extra) == 0
        na, nb = read_nav(a), read_nav(b)
        before = na.t <= T + 1e-6
        for x in ("lat", "lon", "h"):
            assert np.array_equal(getattr(na, x)[before], getattr(nb, x)[before]), x
        assert np.array_equal(na.euler[before], nb.euler[before])
        assert np.abs(nb.lat[~before] - na.lat[~before]).max() * 6.37e6 > 1.0   # the shift arrived afterwards
    # the batch smoother, in contrast, moves before T
    a, b = tmp_path / "sa.nav", tmp_path / "sb.nav"
    run_graph(paths["config"], a, quiet=True)
    run_graph(folder / "config.yaml", b, quiet=True)
    na, nb = read_nav(a), read_nav(b)
    before = na.t <= T - 1.0
    assert np.abs(nb.lat[before] - na.lat[before]).max() > 0


def test_graph_section_options(drive, tmp_path):
    out, paths = drive
    cfg = Path(paths["config"]).read_text().replace('"./', f'"{Path(paths["config"]).parent}/')
    cfg += "graph:\n  keyframe_dt: 0.5\n  robust: none\n  standstill: false\n  lag: 7\n"
    p = tmp_path / "c.yaml"
    p.write_text(cfg)
    traj = run_graph(p, tmp_path / "o.nav", estimator="fixed_lag", quiet=True)
    st = traj.meta["stats"]
    assert len(st["standstills"]) == 0
    assert st["keyframes"] == 241                 # 1 Hz GNSS epochs plus the 0.5 s grid
    assert len(st["update_ms"]) == st["keyframes"] and st["latency"]["p99"] >= st["latency"]["p50"]
    go, so = options_from_dict({"standstill_sigmas": [1e-4, 1e-2], "standstill_vmax": 0.3, "lm_max_iterations": 5})
    assert go.standstill_sigmas == (1e-4, 1e-2) and so.standstill_vmax == 0.3 and go.lm_max_iterations == 5
    with pytest.raises(ValueError, match="unknown graph option"):
        options_from_dict({"no_such_option": 1})


@pytest.mark.parametrize("section, text, message, estimator", [
    ("graph", "  lag: 5\n  bogus_option: 3\n", "graph.bogus_option: unknown graph option", "fixed_lag"),
    ("graph", "  lag: fast\n", "graph.lag: expected float like 10.0, got 'fast'", "batch"),
    ("graph", "  scale_states: maybe\n", "graph.scale_states: expected", "batch"),
    ("ekf", "  zupt_vmax: 1\n  zupt: maybe\n", "ekf.zupt: expected bool", "filter"),
    ("ekf", "  zupt_vmax: [1, 2]\n", "ekf.zupt_vmax: expected float", "filter"),
])
def test_bad_section_options_name_file_and_line(drive, tmp_path, section, text, message, estimator):
    # an estimator option a user got wrong: an InputError at the option's own line, and
    # no output file written
    from fusion.pipeline import run_filter
    from fusion.errors import InputError
    _, paths = drive
    base = Path(paths["config"]).read_text().replace('"./', f'"{Path(paths["config"]).parent}/')
    lines = base.splitlines()
    keep = [ln for ln in lines if not ln.startswith(("graph:", "ekf:")) and not ln.startswith("  ")] \
        if any(ln.startswith(("graph:", "ekf:")) for ln in lines) else lines
    cfg = "\n".join(keep) + f"\n{section}:\n" + text
    p = tmp_path / "c.yaml"
    p.write_text(cfg)
    bad = cfg.splitlines().index(next(ln for ln in cfg.splitlines()[::-1] if message.split(".")[1].split(":")[0]
                                      in ln)) + 1
    out = tmp_path / "o.nav"
    with pytest.raises(InputError) as e:
        if estimator == "filter":
            run_filter(p, out, quiet=True)
        else:
            run_graph(p, out, estimator=estimator, quiet=True)
    assert message in str(e.value) and e.value.line == bad and e.value.path == str(p.resolve())
    assert not out.exists()


def test_latency_stats():
    s = latency_stats(np.arange(1, 101, dtype=float))
    assert s["max"] == 100 and s["mean"] == 50.5 and abs(s["p50"] - 50.5) < 1e-9 and s["p99"] > 98


@pytest.mark.parametrize("cmd", ["smooth", "online"])
def test_help(cmd):
    r = subprocess.run([sys.executable, "-m", "fusion.cli", cmd, "--help"], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0
    assert "--out" in r.stdout and "--quiet" in r.stdout
    if cmd == "online":
        assert "--lag" in r.stdout and "causal" in r.stdout


def test_console_exit_keeps_outputs_and_codes(drive, tmp_path):
    # the console entry leaves with os._exit after the work: the .nav must be complete and
    # the summary printed (streams flushed); a bad input exits 2 with the message
    out, paths = drive
    nav = tmp_path / "c.nav"
    r = subprocess.run([sys.executable, "-m", "fusion.cli", "smooth", str(paths["config"]), "--out", str(nav)],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "samples/s" in r.stdout and str(nav) in r.stdout
    text = nav.read_text()
    assert text.endswith("\n") and len(text.splitlines()) == len(read_nav(paths["truth"]).t) - 1
    bad = Path(paths["config"]).parent / "bad_lag.yaml"      # relative data paths resolve beside it
    bad.write_text(Path(paths["config"]).read_text() + "graph:\n  lag: soon\n")
    r = subprocess.run([sys.executable, "-m", "fusion.cli", "smooth", str(bad), "--out", str(tmp_path / "x.nav")],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2 and "graph.lag: expected float" in r.stderr and not (tmp_path / "x.nav").exists()


def test_companion_file_for_the_report(drive, tmp_path):
    # the graph writes OUT_std.txt in the EKF's layout: the report reads the bias and scale
    # estimates from it (keyframe rate); standard deviations are NaN without marginals
    from fusion.report import read_companion
    _, paths = drive
    nav = tmp_path / "o.nav"
    traj = run_graph(paths["config"], nav, estimator="fixed_lag", quiet=True)
    comp, notes = read_companion(nav)
    assert not notes and comp is not None and len(comp["files"]) == 1
    kf = traj.meta["keyframes"]
    assert abs(len(comp["sens_t"]) - (len(kf.t) - 1)) <= 1
    i = np.searchsorted(traj.t, comp["sens_t"])
    assert np.allclose(comp["gyro_scale"], traj.gyro_scale[i], atol=1e-9)      # [-], 6 digits of ppm
    assert np.allclose(comp["accel_bias"], traj.accel_bias[i], rtol=1e-6, atol=1e-10)
    assert np.max(np.abs(traj.gyro_scale)) > 1e-6                               # scale states were on
    assert np.all(np.isnan(comp["pos_std"]))
