"""``fusion fleet`` on a real Dask LocalCluster: a fleet of >= 12 flights (the shared real
logs, ``fusion simulate`` flights of several seeds and grades, one broken file) whose
results are byte for byte those of each flight run alone, while a worker is killed
mid-run; a second run does no work, a changed input re-runs only its flight."""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import threading
import time
import warnings
from pathlib import Path

import pytest

from fusion import cli
from fusion.errors import InputError, OptionError
from fusion.fleet import (find_flights, fleet_client, flight_argv, flight_key, has_subcommand, read_manifest,
                          run_fleet, run_flight, schedule)
from fusion.fleet_cost import COST_FLIGHT, COST_IMU, COST_KEYFRAME, probe, text_lines

ROOT = Path(__file__).resolve().parents[1]
# ../shared/data beside the project (main checkout) or beside the worktrees' folder
SHARED = next((p for p in (ROOT.parent / "shared" / "data", ROOT.parents[1] / "shared" / "data") if p.is_dir()), None)

# (profile, seed, grade, duration [s]): short drives, the car moves after 30 s
SIMS = [("car", 1, "navigation", 45.0), ("car", 2, "tactical", 45.0), ("car", 3, "industrial", 40.0),
        ("car", 4, "consumer", 40.0), ("flight", 5, "tactical", 30.0)]


def _real_logs() -> list[Path]:
    """The shared real logs, or the bundled copy in data/ when ../shared is missing."""
    if SHARED is None:
        return [ROOT / "data" / "px4_fixedwing" / "InputFilesPX4_flow.zip"]
    logs = sorted((SHARED / "inertialnav").glob("*.zip")) + sorted((SHARED / "inertialnav").glob("*.mat"))
    logs += sorted((SHARED / "px4_ulog").glob("*.ulg"))
    if (SHARED / "comma2k19_example1").is_dir():
        logs.append(SHARED / "comma2k19_example1")
    return logs


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory):
    """A folder tree of flights: real logs (copied), simulated drives, the bundled sample
    flight, and a copy of one drive whose IMU file has a non-number on line 50."""
    d = tmp_path_factory.mktemp("fleet") / "flights"
    (d / "real").mkdir(parents=True)
    for p in _real_logs():
        (shutil.copytree if p.is_dir() else shutil.copy)(p, d / "real" / p.name)
    sims = list(SIMS) + ([] if SHARED is not None else [("car", s, "tactical", 40.0) for s in (6, 7, 8, 9, 10)])
    for prof, seed, grade, dur in sims:
        assert cli.main(["simulate", "--profile", prof, "--seed", str(seed), "--grade", grade, "--duration",
                         str(dur), "--out", str(d / "sim" / f"{prof}{seed}_{grade}")]) == 0
    shutil.copytree(ROOT / "data" / "sample_flight", d / "sample_flight")
    bad = d / "broken" / "car_bad_imu"
    shutil.copytree(d / "sim" / "car1_navigation", bad)
    lines = (bad / "imu.txt").read_text().splitlines(keepends=True)
    lines[49] = "1.0 abc 0 0 0 0 0\n"
    (bad / "imu.txt").write_text("".join(lines))
    return d


def _kill_one_busy_worker(client, done: threading.Event, record: dict):
    """SIGKILL the process of a worker that has been running the same flight for 0.5 s."""
    while not done.is_set():
        busy = {w: set(k) for w, k in client.processing().items() if k}
        if busy:
            time.sleep(0.5)
            now = {w: set(k) for w, k in client.processing().items() if k}
            for w, keys in now.items():
                same = keys & busy.get(w, set())
                if same:
                    pid = client.run(os.getpid, workers=[w])[w]
                    record.update(pid=pid, key=next(iter(same)))
                    os.kill(pid, signal.SIGKILL)
                    return
        time.sleep(0.05)


def test_fleet_alone_identical_killed_worker_rerun(fleet_dir, tmp_path):
    out = tmp_path / "out"
    specs = find_flights(fleet_dir)
    names = {s.name for s in specs}
    assert len(specs) >= 12
    assert "car_bad_imu" in names and "sample_flight" in names

    done, killed = threading.Event(), {}
    with fleet_client(workers=2) as client:
        th = threading.Thread(target=_kill_one_busy_worker, args=(client, done, killed), daemon=True)
        th.start()
        try:
            summary = run_fleet(fleet_dir, "filter", out, client=client, quiet=True)
        finally:
            done.set()
            th.join()
        rows = {r["flight"]: r for r in summary["rows"]}

        # the summary is complete: every flight, the broken one reported with file and line
        assert set(rows) == names and summary["n_flights"] == len(specs)
        bad = rows.pop("car_bad_imu")
        assert bad["status"] == "error"
        assert bad["error_file"].endswith("car_bad_imu/imu.txt") and bad["error_line"] == 50
        assert "not a number" in bad["error"]
        assert all(r["status"] == "ok" for r in rows.values()), {k: r["error"] for k, r in rows.items()}

        # the killed worker's flight was run again elsewhere and finished
        assert killed, "no worker was killed"
        victim = killed["key"][len("flight-"):].rsplit("-", 2)[0]       # flight-<name>-<key>-<nonce>
        state = json.loads((out / ".fleet_state.json").read_text())
        assert state["flights"][victim]["result"]["status"] == ("error" if victim == "car_bad_imu" else "ok")
        assert state["flights"][victim]["result"]["worker_pid"] != killed["pid"]

        # longest expected first, one flight per worker thread at a time: a flight never
        # starts before one two places ahead of it in the schedule (the killed one aside)
        planned = [s.name for s, _ in schedule(specs, "filter", {"flights": {}}) if s.name != victim]
        started = [state["flights"][n]["result"]["started"] for n in planned]
        assert all(started[i + 2] >= started[i] for i in range(len(started) - 2)), list(zip(planned, started))

        # byte-identical to each flight alone, through the command's own entry point
        for s in specs:
            if s.name == "car_bad_imu":
                continue
            alone = tmp_path / "alone" / f"{s.name}.nav"
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                assert cli.main(flight_argv(s.path, "filter", alone.parent, s.name)) == 0
            assert (out / s.name / f"{s.name}.nav").read_bytes() == alone.read_bytes(), s.name
        # the simulated drives move (the car leaves its 30 s standstill), the EKF used their fixes
        car = rows["car2_tactical"]
        assert car["gnss_used"] == 45 and car["distance_m"] > 100.0

        # a second run does no work; the summary still lists every flight
        mtimes = {p: p.stat().st_mtime_ns for p in out.rglob("*.nav")}
        again = run_fleet(fleet_dir, "filter", out, client=client, quiet=True)
        assert again["n_ran"] == 0 and again["n_flights"] == len(specs)
        assert {r["flight"]: r["status"] for r in again["rows"]} == {r["flight"]: r["status"]
                                                                     for r in summary["rows"]}
        assert mtimes == {p: p.stat().st_mtime_ns for p in out.rglob("*.nav")}

        # a changed input re-runs that flight only
        sim = fleet_dir / "sim" / "car3_industrial" / "gnss.txt"
        lines = sim.read_text().splitlines(keepends=True)
        del lines[len(lines) // 2]                          # one fix fewer, mid-drive
        sim.write_text("".join(lines))
        before = {r["flight"]: r for r in again["rows"]}["car3_industrial"]["gnss_used"]
        third = run_fleet(fleet_dir, "filter", out, client=client, quiet=True)
        ran = [r["flight"] for r in third["rows"] if r["ran"]]
        assert ran == ["car3_industrial"]
        assert {r["flight"]: r for r in third["rows"]}["car3_industrial"]["gnss_used"] == before - 1

    for f in ("fleet.md", "fleet.json", "fleet.csv", "fleet.png"):
        assert (out / f).stat().st_size > 0
    csv_lines = (out / "fleet.csv").read_text().splitlines()
    assert len(csv_lines) == 1 + len(specs)
    assert not (out / ".tmp").exists()


def test_schedule_probes_the_work_and_prefers_recorded_runtimes(fleet_dir):
    """The cost probe counts IMU samples and GNSS epochs from headers and metadata only; the
    counts must be those the readers get (text files: lines from the size over the mean length
    of the first 64 KB, within 0.5 %); a CPU time recorded by an earlier run takes precedence."""
    from fusion.io.detect import read_log
    specs = [s for s in find_flights(fleet_dir) if s.name != "car_bad_imu"]
    probed = 0
    for s in specs:
        c = probe(s.path)
        if c is None:                       # ULog: no cheap count, its size stands in
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fl = read_log(s.path)
        n_gnss = 0 if fl.gnss is None else len(fl.gnss.t)
        assert c["imu"] == pytest.approx(len(fl.imu.t), rel=5e-3, abs=2), s.name
        assert c["gnss"] == pytest.approx(n_gnss, rel=5e-3, abs=2), s.name
        probed += 1
    assert probed >= len(specs) - 2
    # a text file's line count: exact when the head is the whole file, else size / mean line length
    assert text_lines(b"1 2\n3 4\n5 6", 11) == 3 and text_lines(b"1 2\n3 4\n", 4000) == 1000
    order = schedule(specs, "smooth", {"flights": {}})
    costs = [c for _, c in order]
    assert costs == sorted(costs, reverse=True)
    first, c0 = order[0]
    p0 = probe(first.path)
    assert c0 == pytest.approx(COST_FLIGHT + COST_KEYFRAME * p0["gnss"] + COST_IMU * p0["imu"])
    # the shortest flight, recorded as long by an earlier smooth run, goes first; a record of
    # another estimator or of a failure is not used
    last = order[-1][0]
    rec = {"flights": {last.name: {"result": {"estimator": "smooth", "status": "ok", "cpu": 1e3}}}}
    assert schedule(specs, "smooth", rec)[0] == (last, 1e3)
    assert schedule(specs, "filter", rec)[0][0] == first
    rec["flights"][last.name]["result"]["status"] = "failed"
    assert schedule(specs, "smooth", rec)[0][0] == first


def test_run_flight_failure_leaves_previous_outputs(tmp_path):
    """A failing run never touches the flight's folder; a good one replaces it whole."""
    cfg = ROOT / "data" / "sample_flight" / "config.yaml"
    target = tmp_path / "f" / "sample"
    target.mkdir(parents=True)
    (target / "old.txt").write_text("previous result")
    res = run_flight(tmp_path / "missing.ulg", "filter", target)
    assert res["status"] == "error" and res["error"]["message"]
    assert (target / "old.txt").read_text() == "previous result"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_flight(cfg, "filter", target, report=True)
    assert res["status"] == "ok" and res["report"] == "report/summary.md"
    assert sorted(os.listdir(target)) == ["report", "sample.log", "sample.nav", "sample_std.txt"]
    # the report scores against the truth.nav beside the config: the filter, combining 1 Hz
    # fixes of 5 cm (1 sigma per axis), must beat a single fix
    rms = json.loads((target / "report" / "summary.json").read_text())["results"][0]["rms"]
    assert rms["horizontal"] < 0.05
    assert res["duration"] == pytest.approx(300120 - 300000.005, abs=0.01)     # the config's window
    assert not list((tmp_path / "f" / ".tmp").iterdir())


def test_manifests_csv_and_yaml(tmp_path):
    cfg = ROOT / "data" / "sample_flight" / "config.yaml"
    log = ROOT / "data" / "px4_fixedwing" / "InputFilesPX4_flow.zip"
    (tmp_path / "m.csv").write_text(f"path,grade,set,name\n{log},tactical,\"antlever=[0.1,0,0];baro=false\",px4\n"
                                    f"{cfg},,,\n")
    a, b = read_manifest(tmp_path / "m.csv")
    assert (a.name, a.grade, a.overrides) == ("px4", "tactical", ["antlever=[0.1,0,0]", "baro=false"])
    assert b.name == "sample_flight" and b.grade is None
    (tmp_path / "m.yaml").write_text(f"flights:\n  - {log}\n  - path: {cfg}\n    grade: consumer\n"
                                     f"    set: {{antlever: [0.1, 0, 0], baro: false}}\n")
    a, b = read_manifest(tmp_path / "m.yaml")
    assert a.name == "InputFilesPX4_flow" and b.overrides == ["antlever=[0.1, 0, 0]", "baro=false"]
    assert flight_argv(b.path, "online", "/o", b.name, b.grade, b.overrides) == [
        "online", b.path, "--out", "/o/sample_flight.nav", "--grade", "consumer", "--set", "antlever=[0.1, 0, 0]",
        "--set", "baro=false"]
    # the state key follows the inputs and the command line (estimator, grade, --set)
    k = flight_key(b, "filter", {})
    assert k == flight_key(b, "filter", {}) and k != flight_key(b, "smooth", {})
    assert k != flight_key(dataclasses.replace(b, grade="tactical"), "filter", {})
    assert k != flight_key(dataclasses.replace(b, overrides=[]), "filter", {})
    # problems name the manifest's line
    (tmp_path / "bad.csv").write_text(f"path,grade\n{log},tactical\n{tmp_path / 'nope.ulg'},consumer\n")
    with pytest.raises(InputError) as e:
        read_manifest(tmp_path / "bad.csv")
    assert e.value.line == 3 and "no such file" in e.value.problem
    (tmp_path / "bad.yaml").write_text(f"- {log}\n- path: {cfg}\n  grade: military\n")
    with pytest.raises(InputError) as e:
        read_manifest(tmp_path / "bad.yaml")
    assert e.value.line == 2 and "military" in e.value.problem
    assert cli.main(["fleet", str(tmp_path / "bad.yaml"), "--estimator", "filter", "--out", str(tmp_path / "o")]) == 2


def test_validate_estimator_through_the_subcommand(tmp_path):
    if not has_subcommand("validate"):
        with pytest.raises(OptionError, match="validate"):
            run_fleet(ROOT / "data" / "sample_flight", "validate", tmp_path / "o", quiet=True)
        pytest.xfail("needs the validate subcommand (fusion validate), absent from this build")
    man = tmp_path / "m.yaml"
    man.write_text(f"- {ROOT / 'data' / 'px4_fixedwing' / 'InputFilesPX4_flow.zip'}\n")
    s = run_fleet(man, "validate", tmp_path / "o", workers=1, quiet=True)
    row = s["rows"][0]
    assert row["status"] == "ok", row["error"]
    assert row["gnss_withheld"] > 0 and any(k.startswith("withheld_max_m[") and row[k] > 0 for k in row)
