"""`fusion validate` runs the online graphs in a forked child beside the other estimators:
the same inputs and code, so the same numbers to the last bit as everything in one process."""
import json
import sys
import threading

import numpy as np
import pytest

from fusion import validate as V
from fusion.simulate import write_dataset

OUTAGE = (40.0, 20.0, 60.0)


@pytest.fixture(scope="module")
def car(tmp_path_factory):
    """A 160 s simulated car drive (consumer IMU, 2 Hz GNSS): two complete outages."""
    out = tmp_path_factory.mktemp("car")
    return write_dataset(out, profile="car", grade="consumer", seed=5, duration=160.0, quiet=True,
                         imu_rate=100.0, gnss_rate=2.0)


def _without_wall(summary):
    s = json.loads(json.dumps(V.jsonable({k: v for k, v in summary.items() if k not in ("estimates", "withheld")})))
    s.pop("wall_s")
    for r in s["results"]:
        r.pop("wall_s")
    return s


def test_forked_fixed_lag_equals_the_one_process_run(car, tmp_path, monkeypatch):
    if not sys.platform.startswith("linux"):
        pytest.skip("validate forks only on Linux")             # pragma: no cover
    assert V._forked_names(["rts", "fixed_lag"], 2) == ["fixed_lag"]
    kw = dict(outage=OUTAGE, estimators=["fixed_lag", "rts"], quiet=True, figure=False, keep_estimates=True)
    one = V.validate(car["config"], tmp_path / "one", workers=1, **kw)
    got = []                                        # what came back from the child, if anything
    result = V._Forked.result
    monkeypatch.setattr(V._Forked, "result", lambda self: got.append(result(self)) or got[-1])
    two = V.validate(car["config"], tmp_path / "two", workers=2, **kw)
    assert len(got) == 1 and got[0] is not None     # the fixed lag ran in the child, not again here
    assert got[0][0]["name"] == "fixed_lag"
    assert _without_wall(one) == _without_wall(two)
    # the estimate handed back from the child is the in-process one, bit for bit
    a, b = one["estimates"]["fixed_lag"], two["estimates"]["fixed_lag"]
    for k in ("t", "lat", "lon", "h", "vel_n", "euler"):
        np.testing.assert_array_equal(np.asarray(getattr(a, k)), np.asarray(getattr(b, k)))
    # and it scores as a causal estimate should here: the fixed lag no better inside the
    # outages than the smoother (both see the same fixes; the RTS bridges from both ends)
    rows = {r["name"]: r for r in two["results"]}
    assert rows["fixed_lag"]["outages"] == rows["rts"]["outages"] == 2
    assert rows["rts"]["max_horizontal"]["mean"] < rows["fixed_lag"]["max_horizontal"]["mean"]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="validate forks only on Linux")
def test_forked_names_leave_work_for_the_parent():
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
        assert V._forked_names(["batch", "fixed_lag"], 2) == []
    finally:
        stop.set()
        th.join()


def test_a_failing_child_is_rerun_here_with_its_own_error():
    def boom(x):
        raise ValueError(f"bad {x}")
    f = V._Forked(boom, 3)
    assert f.result() is None                       # the caller reruns it and gets ValueError
