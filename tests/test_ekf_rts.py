"""RTS smoother over the closed-loop filter, and the ``fusion filter`` plumbing (run_filter)."""
from __future__ import annotations

import re

import numpy as np
import pytest

from fusion import earth
from fusion.ekf import EkfOptions, InitialState, Measurements, run_ekf
from fusion.ekf.rts import rts_smooth
from fusion.pipeline import run_filter
from fusion.io.navfile import std_path

DEG = np.pi / 180.0


def _horizontal_error(lat, lon, tr, k):
    R_m, R_n = earth.radii(tr.lat[k])
    return np.hypot((lat - tr.lat[k]) * R_m, (lon - tr.lon[k]) * R_n * np.cos(tr.lat[k]))


@pytest.fixture(scope="module")
def car():
    from fusion.simulate import simulate
    return simulate("car", grade="tactical", seed=11, duration=300.0, imu_rate=100.0, outages=[(120.0, 180.0)])


def test_rts_bridges_a_gnss_outage(car):
    fl = car
    tr = fl.truth
    m = fl.meta["error_model"]
    init = InitialState.from_truth(fl, [0.02, 0.02, 0.04], 0.05, np.array([0.1, 0.1, 0.5]) * DEG)
    meas = Measurements.build(fl.gnss)
    res = run_ekf(fl.imu, init, m.to_noise(), meas, lever=fl.meta["antlever"], options=EkfOptions(),
                  store_nodes=True)
    sm = rts_smooth(res)
    k = np.searchsorted(tr.t, res.t - 1e-9)
    lat_f, lon_f, h_f, _, eul_f = res.nav()
    lat_s, lon_s, h_s, _, eul_s = sm.nav()
    e_f = _horizontal_error(lat_f, lon_f, tr, k)
    e_s = _horizontal_error(lat_s, lon_s, tr, k)
    t_rel = res.t - fl.meta["sow0"]
    out = (t_rel > 120.0) & (t_rel < 180.0)
    assert e_f[out].max() > 0.3                          # the forward filter drifts in the outage
    assert e_s[out].max() < 0.25 * e_f[out].max()        # the smoother bridges it
    assert np.sqrt(np.mean(e_s ** 2)) < np.sqrt(np.mean(e_f ** 2))
    dyaw_f = np.abs(np.angle(np.exp(1j * (eul_f[:, 2] - tr.euler[k, 2]))))
    dyaw_s = np.abs(np.angle(np.exp(1j * (eul_s[:, 2] - tr.euler[k, 2]))))
    assert np.sqrt(np.mean(dyaw_s ** 2)) <= np.sqrt(np.mean(dyaw_f ** 2))
    # smoothed uncertainty far below the forward one late in the outage (the car stops in it)
    i_mid = np.searchsorted(sm.node_t, fl.meta["sow0"] + 170.0)
    j_mid = np.searchsorted(res.cov_t, sm.node_t[i_mid])
    assert sm.node_std[i_mid, 0] < 0.25 * res.cov_std[j_mid, 0]
    # the smoothed error is consistent with its sigma (horizontal, in the outage)
    nees = e_s[out] ** 2 / np.interp(res.t[out], sm.node_t, sm.node_std[:, 0] ** 2 + sm.node_std[:, 1] ** 2)
    assert np.mean(nees) < 4.0


def test_run_filter_writes_nav_std_and_outages(tmp_path):
    from fusion.io.i2nav import read_nav
    from fusion.simulate import write_dataset
    d = write_dataset(tmp_path / "run", profile="car", grade="tactical", duration=200.0, quiet=True)
    cfg = d["config"]
    text = open(cfg).read()
    text = re.sub(r"isuseoutage: false", "isuseoutage: true", text)
    text = re.sub(r"outagetime: 0\b", f"outagetime: {d['flight'].meta['sow0'] + 60.0}", text)
    text = re.sub(r"outagelen: 0\b", "outagelen: 30", text)
    text = re.sub(r"outageperiod: 0\b", "outageperiod: 100", text)
    text += "ekf:\n  cov_every: 10\n"
    open(cfg, "w").write(text)
    out = tmp_path / "ekf.nav"
    res = run_filter(cfg, out, smooth=False, quiet=True)
    assert res.meta["gnss_outage_epochs"] == 60            # 2 outages of 30 epochs at 1 Hz
    nav = read_nav(out)
    assert len(nav.t) == len(res.t) and np.all(np.diff(nav.t) > 0)
    lines = open(std_path(out)).read().splitlines()
    rows = [ln for ln in lines if not ln.startswith("#")]
    assert len(rows[0].split()) == 34 and abs(len(rows) - 10 * (res.t[-1] - res.t[0])) < 20
    assert any(ln.startswith("# rejected") for ln in lines)
    out_s = tmp_path / "rts.nav"
    res_s = run_filter(cfg, out_s, smooth=True, quiet=True)
    nav_s = read_nav(out_s)
    assert len(nav_s.t) == len(nav.t) and res_s.smoothed is not None
    tr = d["flight"].truth
    k = np.searchsorted(tr.t, nav.t - 1e-6)
    e_f = _horizontal_error(nav.lat, nav.lon, tr, k)
    e_s = _horizontal_error(nav_s.lat, nav_s.lon, tr, k)
    assert e_s.max() < e_f.max()
