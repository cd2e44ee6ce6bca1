"""``fusion allan`` (fusion/imunoise.py): noise terms of a static record as a KF-GINS
imunoise block, checked on simulated data with known terms and run on the real PX4 sample."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from fusion import sensors as S
from fusion.imunoise import identify, still_interval
from fusion.io.i2nav import write_imu
from fusion.types import ImuData

ROOT = Path(__file__).resolve().parents[1]
STATIC_ULG = Path("/work/shared/data/px4_ulog/sample.ulg")
if not STATIC_ULG.is_file():
    STATIC_ULG = ROOT.parent.parent / "shared" / "data" / "px4_ulog" / "sample.ulg"
ARW, GB, VRW, AB, TAU = 0.15, 5.0, 0.1, 0.1, 10.0        # deg/sqrt(h), deg/h, m/s/sqrt(h), mg, s


@pytest.fixture(scope="module")
def static_imu():
    """A 30000 s record at rest, 10 Hz: white noise plus a first-order Gauss-Markov bias."""
    dt, n = 0.1, 300_000
    m = S.ImuErrorModel.from_datasheet(arw=ARW, gyro_bias_instability=GB, gyro_corr_time=TAU,
                                       vrw=VRW, accel_bias_instability=AB, accel_corr_time=TAU)
    z = np.zeros((n, 3))
    g, a, _ = S.corrupt(z, z, dt, m, rng=7)
    a[:, 2] -= 9.8 * dt                                    # gravity: a constant, removed with the mean
    return ImuData(np.arange(1, n + 1) * dt, g, a, t0=0.0)


def test_known_terms_within_10_percent(static_imu):
    r = identify(static_imu)
    n = r["imunoise"]
    assert np.allclose(n["arw"], ARW, rtol=0.10), n["arw"]
    assert np.allclose(n["vrw"], VRW, rtol=0.10), n["vrw"]
    assert np.allclose(n["gbstd"], GB, rtol=0.10), n["gbstd"]
    assert np.allclose(n["abstd"], AB * 9.80665e-3 / 1e-5, rtol=0.10), n["abstd"]           # mg -> mGal
    assert n["corrtime"] == pytest.approx(TAU / 3600, rel=0.10)
    assert all(f["gm_identified"] for f in r["gyro"] + r["accel"])
    assert n["gsstd"] == [10000.0] * 3 and any("not observable" in t for t in r["notes"])


def test_still_interval_drops_handling():
    """Handling (a 20 deg/s wobble) before and after: the longest interval at rest is found."""
    rng = np.random.default_rng(3)
    dt, n = 0.01, 12_000
    t = np.arange(1, n + 1) * dt
    w = 1e-3 * rng.standard_normal((n, 3))
    f = 1e-2 * rng.standard_normal((n, 3)) + [0, 0, -9.8]
    move = (t < 20) | (t > 100)
    w[move] += np.radians(20) * np.sin(t[move])[:, None]
    imu = ImuData(t, w * dt, f * dt, t0=0.0)
    a, b = still_interval(imu)
    assert 19.0 <= a <= 21.0 and 99.0 <= b <= 101.0


def test_cli_writes_a_kfgins_block_that_fusion_reads(static_imu, tmp_path):
    write_imu(tmp_path / "static.txt", static_imu.slice(0, 2000.0))
    out = tmp_path / "allan"
    r = subprocess.run([sys.executable, "-m", "fusion.cli", "allan", str(tmp_path / "static.txt"), "--out", str(out),
                        "--quiet"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    for name in ("allan.png", "imunoise.yaml", "allan.txt", "allan.json"):
        assert (out / name).stat().st_size > 100
    block = yaml.safe_load((out / "imunoise.yaml").read_text())["imunoise"]
    assert set(block) == {"arw", "vrw", "gbstd", "abstd", "gsstd", "asstd", "corrtime"}
    assert np.allclose(block["arw"], ARW, rtol=0.10)       # the white noise is well determined in 2000 s


@pytest.mark.skipif(not STATIC_ULG.is_file(), reason=f"shared PX4 static log not found at {STATIC_ULG}")
def test_px4_static_ulog(tmp_path):
    """The real PX4 board at rest (62 s after ~7 s of handling): an InvenSense-class MEMS IMU,
    whose data sheets give ~0.24 deg/sqrt(h) (4 mdps/sqrt(Hz)) and ~0.06 m/s/sqrt(h)
    (100 ug/sqrt(Hz)); the record is too short for a Gauss-Markov correlation time."""
    r = identify(__import__("fusion.io.detect", fromlist=["x"]).read_log(STATIC_ULG).imu)
    assert 60.0 < r["duration"] < 63.0 and r["t_start"] > 119.0
    n = r["imunoise"]
    assert np.all((np.array(n["arw"]) > 0.1) & (np.array(n["arw"]) < 0.5)), n["arw"]
    assert np.all((np.array(n["vrw"]) > 0.03) & (np.array(n["vrw"]) < 0.2)), n["vrw"]
    assert not any(f["gm_identified"] for f in r["gyro"] + r["accel"])
