"""``fusion convert LOG --to i2nav DIR`` (fusion/convert.py): KF-GINS files from a log, and
the round trip: ``fusion filter`` on the converted config matches ``fusion filter LOG``."""
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from fusion.convert import convert, split_gaps
from fusion.earth import geodetic_to_ecef
from fusion.io.i2nav import read_gnss, read_imu, read_nav
from fusion.metrics import outage_mask
from fusion.types import ImuData

ROOT = Path(__file__).resolve().parents[1]
PX4 = ROOT / "data" / "px4_fixedwing" / "InputFilesPX4_flow.zip"
SMALL = ROOT / "data" / "px4_ulog_small" / "sample_log_small.ulg"


def _max_distance(a, b):
    """Largest 3-D distance [m] of two trajectories at their common epochs, and their count."""
    _, ia, ib = np.intersect1d(np.round(a.t, 6), np.round(b.t, 6), return_indices=True)
    d = geodetic_to_ecef(a.lat[ia], a.lon[ia], a.h[ia]) - geodetic_to_ecef(b.lat[ib], b.lon[ib], b.h[ib])
    return float(np.max(np.linalg.norm(d, axis=1))), len(ia)


def test_split_gaps_keeps_the_integral():
    t = np.array([0.01, 0.02, 0.05, 0.06])                 # a 3-interval dropout before 0.05
    imu = ImuData(t, np.arange(12.0).reshape(4, 3), np.ones((4, 3)), t0=0.0)
    s, n = split_gaps(imu, 100.0)
    assert n == 1 and np.allclose(s.t, [0.01, 0.02, 0.03, 0.04, 0.05, 0.06])
    assert np.allclose(s.dtheta.sum(0), imu.dtheta.sum(0)) and np.allclose(s.dvel[2:5], 1 / 3)


def test_round_trip_filter_matches_log_run_to_a_centimetre(tmp_path):
    """PX4 fixed wing (150 s, 148 Hz with 750 logging dropouts): converting, then the EKF on
    the KF-GINS config, against the EKF on the log. The settings are those a KF-GINS config
    can carry: without the barometric heights and the GNSS-confirmed standstills."""
    from fusion.pipeline import run_filter
    from fusion.logsetup import run_log
    sets = {"baro": False, "ekf": {"zupt": False}}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        info = convert(PX4, tmp_path / "conv", overrides=sets, quiet=True)
        log = run_log(PX4, "filter", tmp_path / "log.nav", overrides=sets, quiet=True)
    run_filter(info["config"], tmp_path / "cfg.nav", quiet=True)
    d, n = _max_distance(log, read_nav(tmp_path / "cfg.nav"))
    assert n > 18000 and d < 0.01, d
    assert read_gnss(info["gnss"]).vel_n is not None                   # 13 columns: the log has velocity
    assert info["split_intervals"] > 700 and not info["lost"]


def test_outage_keys_and_cli(tmp_path):
    out = tmp_path / "c"
    r = subprocess.run([sys.executable, "-m", "fusion.cli", "convert", str(SMALL), "--to", "i2nav", "--out",
                        str(out), "--outage", "1", "2", "3", "--quiet"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["isuseoutage"] is True and (cfg["outagelen"], cfg["outageperiod"]) == (2, 3)
    assert cfg["outagetime"] == pytest.approx(cfg["starttime"] + 1.0, abs=1e-6)
    assert cfg["ekf"]["standstill_acc_std"] == 0.15 and "zupt_acc_std" not in cfg["ekf"]
    g = read_gnss(out / "gnss.txt")
    assert len(g) > 20 and g.vel_n is not None
    imu = read_imu(out / "imu.txt", 7, cfg["imudatarate"])           # no gaps left: the config reader takes it
    assert len(imu) > 1300
    from fusion.pipeline import run_filter
    res = run_filter(out / "config.yaml", tmp_path / "o.nav", quiet=True)
    drop = outage_mask(g.t, cfg["outagetime"], 2.0, 3.0)
    assert res.meta["gnss_outage_epochs"] == np.count_nonzero(drop) > 5
    assert "standstill intervals" in (out / "config.yaml").read_text()     # what KF-GINS cannot carry, said
    bad = subprocess.run([sys.executable, "-m", "fusion.cli", "convert", str(SMALL), "--to", "i2nav", "--out",
                          str(tmp_path / "b"), "--outage", "1", "5", "3"], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 2 and "PERIOD > LEN" in bad.stderr
