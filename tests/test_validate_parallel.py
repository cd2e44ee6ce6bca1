"""`fusion validate` runs the online graphs in a forked child beside the other estimators:
the same inputs and code, so the same numbers to the last bit as everything in one process."""
import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from fusion import validate as V
from fusion.simulate import write_dataset

ROOT = Path(__file__).resolve().parents[1]
OUTAGE = (40.0, 20.0, 60.0)
linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="validate forks only on Linux")

# in a fresh interpreter (single-threaded: validate never forks beside other threads, and the
# test process may have some from earlier tests): one-process and forked runs, compared there
_COMPARE = r"""
import json, sys
import numpy as np
from fusion import validate as V
cfg, out = sys.argv[1], sys.argv[2]
kw = dict(outage=(40.0, 20.0, 60.0), estimators=["fixed_lag", "rts"], quiet=True, figure=False,
          keep_estimates=True)
def plain(s):
    s = json.loads(json.dumps(V.jsonable({k: v for k, v in s.items() if k not in ("estimates", "withheld")})))
    s.pop("wall_s")
    for r in s["results"]:
        r.pop("wall_s")
    return s
one = V.validate(cfg, out + "/one", workers=1, **kw)
got, result = [], V._Forked.result
V._Forked.result = lambda self: got.append(result(self)) or got[-1]
two = V.validate(cfg, out + "/two", workers=2, **kw)
a, b = one["estimates"]["fixed_lag"], two["estimates"]["fixed_lag"]
same_traj = all(np.array_equal(np.asarray(getattr(a, k)), np.asarray(getattr(b, k)))
                for k in ("t", "lat", "lon", "h", "vel_n", "euler"))
print("RESULT " + json.dumps(dict(same=plain(one) == plain(two), same_traj=same_traj,
      from_child=[g[0]["name"] for g in got if g is not None], n_results=len(got),
      rows={r["name"]: [r["outages"], r["max_horizontal"]["mean"]] for r in two["results"]})))
"""


@pytest.fixture(scope="module")
def car(tmp_path_factory):
    """A 160 s simulated car drive (consumer IMU, 2 Hz GNSS): two complete outages."""
    out = tmp_path_factory.mktemp("car")
    return write_dataset(out, profile="car", grade="consumer", seed=5, duration=160.0, quiet=True,
                         imu_rate=100.0, gnss_rate=2.0)


@linux
def test_forked_fixed_lag_equals_the_one_process_run(car, tmp_path):
    p = subprocess.run([sys.executable, "-c", _COMPARE, str(car["config"]), str(tmp_path)], cwd=ROOT,
                       capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert p.returncode == 0, p.stderr[-3000:]
    r = json.loads(p.stdout.split("RESULT ", 1)[1])
    assert r["n_results"] == 1 and r["from_child"] == ["fixed_lag"]   # it ran in the child, not again here
    assert r["same"] and r["same_traj"]                               # every figure, and the estimate, to the bit
    # and it scores as a causal estimate should here: the fixed lag no better inside the
    # outages than the smoother (both see the same fixes; the RTS bridges from both ends)
    (n_fl, fl), (n_rts, rts) = r["rows"]["fixed_lag"], r["rows"]["rts"]
    assert n_fl == n_rts == 2
    assert rts < fl


@linux
def test_forked_names_leave_work_for_the_parent(monkeypatch):
    monkeypatch.setattr(V, "_single_threaded", lambda: True)
    assert V._forked_names(["batch", "rts", "ekf", "fixed_lag"], 1) == []
    assert V._forked_names(["batch", "rts", "ekf", "fixed_lag"], 2) == ["fixed_lag"]
    assert V._forked_names(["fixed_lag", "isam2"], 2) == ["fixed_lag"]     # the other runs here
    assert V._forked_names(["fixed_lag", "isam2", "ekf"], 3) == ["fixed_lag", "isam2"]
    assert V._forked_names(["batch", "ekf"], 2) == []


def test_no_fork_beside_other_threads():
    """A fork copies only the calling thread: with another one running (a Dask worker in
    ``fusion fleet``) everything runs in this process."""
    stop = threading.Event()
    th = threading.Thread(target=stop.wait)
    th.start()
    try:
        assert not V._single_threaded()
        assert V._forked_names(["batch", "fixed_lag"], 2) == []
    finally:
        stop.set()
        th.join()


def test_a_failing_child_is_rerun_here_with_its_own_error():
    def boom(x):
        raise ValueError(f"bad {x}")
    f = V._Forked(boom, 3)
    assert f.result() is None                       # the caller reruns it and gets ValueError
