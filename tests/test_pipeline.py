"""The one pipeline: load -> InitialState / Config, the generic option loader, the result
pair writer, standstill intervals as the one form between stages."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusion import pipeline
from fusion.config import build_options
from fusion.ekf.filter import EkfOptions
from fusion.errors import InputError, OptionError
from fusion.io import navfile
from fusion.standstill import StandstillOptions, flags_from_intervals, runs_to_intervals
from fusion.types import InitialState, Trajectory

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "data" / "sample_flight" / "config.yaml"
DEG = np.pi / 180


def test_load_config_overrides_in_kfgins_and_si_units():
    flight, init, cfg = pipeline.load(CONFIG, overrides={"initatt": [1, 2, 90], "imunoise.arw": 0.6,
                                                         "noise.vrw": 1e-3, "starttime": 300001,
                                                         "graph.keyframe_dt": 0.5, "ekf.zupt": False})
    assert isinstance(init, InitialState) and init.t == 300001.0 == cfg.start_time
    assert np.allclose(init.euler, np.array([1, 2, 90]) * DEG, rtol=0, atol=1e-15)
    assert np.allclose(cfg.noise.arw, 0.6 * DEG / 60.0) and np.allclose(cfg.noise.vrw, 1e-3)  # deg/sqrt(h) -> SI
    assert cfg.graph.keyframe_dt == 0.5 and cfg.ekf.zupt is False
    assert isinstance(cfg.standstill, StandstillOptions) and flight.zupt.shape[1] == 2
    assert flight.heights is None and flight.meta["input"] == "config"


def test_unknown_override_names_the_nearest_keys():
    with pytest.raises(OptionError, match=r"initat.*did you mean.*initatt"):
        pipeline.split_overrides({"initat": [0, 0, 0]}, log=False)
    with pytest.raises(OptionError, match="graph.earth_rotation"):
        pipeline.split_overrides({"earth_rotation": False}, log=True)


def test_generic_option_loader_coerces_and_checks():
    (o,) = build_options((EkfOptions,), {"cov_every": 20.0, "lever_std": [0.1, 0.2, 0.3], "zupt": 0,
                                         "zupt_vmax": "1e-1"}, "ekf")
    assert o.cov_every == 20 and isinstance(o.cov_every, int) and o.lever_std == (0.1, 0.2, 0.3)
    assert o.zupt is False and o.zupt_vmax == 0.1          # YAML 1.1 reads 1e-1 as text
    for bad, msg in (({"cov_every": 2.5}, "expected int"), ({"zupt": "maybe"}, "expected bool"),
                     ({"cov_dt": -0.1}, "positive"), ({"zupt_std": -1.0}, "negative"),
                     ({"zupt_vmx": 1.0}, "did you mean zupt_vmax")):
        with pytest.raises(OptionError, match=msg):
            build_options((EkfOptions,), bad, "ekf")
    with pytest.raises(InputError) as e:
        build_options((EkfOptions,), {"zupt": "maybe"}, "ekf", source="c.yaml", lines={"zupt": 7})
    assert e.value.path == "c.yaml" and e.value.line == 7


def _traj(n=50, t0=100.0):
    t = t0 + 0.1 * np.arange(1, n + 1)
    z = np.zeros((n, 3))
    return Trajectory(t, np.full(n, 0.5), np.full(n, 0.2), np.full(n, 10.0), z, z.copy())


def test_result_pair_written_together_or_not_at_all(tmp_path):
    out = tmp_path / "r.nav"
    tr = _traj()
    table = navfile.sensor_table(tr, tr.t[::10])
    assert np.isnan(table.std).all() and len(table.t) == 5
    navfile.write_result(out, tr, table)
    old = (out.read_bytes(), navfile.std_path(out).read_bytes())
    assert len(out.read_text().splitlines()) == 50 and navfile.read_nav(out).t[0] == pytest.approx(tr.t[0])
    bad = _traj()
    bad.euler = np.zeros((3, 3))                             # fails while writing the .nav
    with pytest.raises(ValueError):
        navfile.write_result(out, bad, table)
    assert (out.read_bytes(), navfile.std_path(out).read_bytes()) == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.nav", "r_std.txt"]   # no temporary left
    navfile.write_result(out, _traj(20))                     # no table: the stale companion goes
    assert not navfile.std_path(out).exists() and len(out.read_text().splitlines()) == 20


def test_standstill_intervals_round_trip_flags():
    # flags -> intervals of sample times -> flags is lossless: one form between stages
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.004, 0.006, 2000))
    flags = np.repeat(rng.random(40) < 0.5, 50)
    iv = runs_to_intervals(flags, t)
    assert np.array_equal(flags_from_intervals(t, iv), flags)


def test_outage_keys_act_on_a_log():
    # OB_GINS outages on a log (used to be ignored): 20 s every 40 s from 30 s of the 5 Hz
    # PX4 fixes -> half of the epochs after 30 s are dropped
    px4 = ROOT / "data" / "px4_fixedwing" / "InputFilesPX4_flow.zip"
    kw = dict(gnss_latency=0.0)
    full, _, _ = pipeline.load(px4, overrides=kw)
    cut, init, cfg = pipeline.load(px4, overrides={**kw, "isuseoutage": True, "outagetime": 30, "outagelen": 20,
                                                   "outageperiod": 40})
    n_out = cut.meta["gnss_outage_epochs"]
    assert cfg.use_outage and n_out == len(full.gnss) - len(cut.gnss) > 0
    t = full.gnss.t
    after = t[t >= 30.0 - 1e-3]
    k = np.floor((after - 30.0 + 1e-3) / 40.0)
    assert n_out == int(np.count_nonzero(after - 30.0 - k * 40.0 < 20.0 - 1e-3))
    assert not np.any(np.isin(cut.gnss.t, after[after - 30.0 - k * 40.0 < 20.0 - 1e-3]))
    assert abs(n_out / len(after) - 0.5) < 0.05
