"""Benchmark of ``fusion fleet``: wall time with 1 and 2 workers, and the engine's overhead per flight.

1. Speed-up: the same fleet (the shared real logs plus simulated drives) through
   :func:`fusion.fleet.run_fleet` on a LocalCluster of 1, then 2 worker processes (fresh
   output folders, cold workers: the imports and numba cache loads of each worker count).
   The cluster's start is timed apart. ``--rounds`` rounds of (control, 1 worker,
   2 workers, control) alternate; after the first 1-worker run, the 2-worker makespan that list
   scheduling gives with its measured per-flight CPU times, for the old order (largest input
   first) and the expected-cost order (:func:`fusion.fleet.schedule`): load-independent.
2. Overhead: ``--tiny`` tiny flights (5 s simulated drives) through the fleet engine on
   one warmed worker (Dask task, content hash, state file, summary) against a plain loop
   of :func:`fusion.fleet.run_flight` in this process (also warmed); the difference over
   the number of flights is the engine's cost per flight.

The machine's load average is printed with each figure, and a control measures the
parallel headroom itself (a CPU burn in 1 and 2 processes, no Dask): on a shared machine
the speed-up is bounded by the cores the other users leave.

    python scripts/bench_fleet.py [--estimator smooth] [--sims 6] [--rounds 2] [--tiny 40] [--skip-speedup]
"""
from __future__ import annotations

import argparse
import contextlib
import io
import os
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fusion import cli  # noqa: E402
from fusion.fleet import fleet_client, flights_from, run_fleet, run_flight  # noqa: E402

SHARED = next((p for p in (ROOT.parent / "shared" / "data", ROOT.parents[1] / "shared" / "data") if p.is_dir()), None)


def load() -> str:
    return "load avg " + " ".join(f"{x:.1f}" for x in os.getloadavg())


def simulate(folder: Path, n: int, duration: float, prefix: str) -> None:
    grades = ["navigation", "tactical", "industrial", "consumer"]
    for i in range(n):
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            assert cli.main(["simulate", "--profile", "car", "--seed", str(100 + i), "--grade", grades[i % 4],
                             "--duration", str(duration), "--out", str(folder / f"{prefix}{i:03d}")]) == 0


def build_fleet(folder: Path, sims: int) -> None:
    real = folder / "real"
    real.mkdir(parents=True)
    if SHARED is not None:
        for p in sorted((SHARED / "inertialnav").glob("*.zip")) + sorted((SHARED / "inertialnav").glob("*.mat")) \
                + sorted((SHARED / "px4_ulog").glob("*.ulg")):
            shutil.copy(p, real / p.name)
        if (SHARED / "comma2k19_example1").is_dir():
            shutil.copytree(SHARED / "comma2k19_example1", real / "comma2k19_example1")
    else:
        shutil.copy(ROOT / "data" / "px4_fixedwing" / "InputFilesPX4_flow.zip", real)
    simulate(folder / "sim", sims, 240.0, "car")


def _burn(n: int = 20_000_000) -> float:
    t, s = time.perf_counter(), 0
    for i in range(n):
        s += i
    return time.perf_counter() - t


def headroom() -> float:
    """The machine's own ceiling: a pure-Python CPU burn twice in one process, then in two
    processes at once (no Dask, no fusion). On an idle 2-core machine ~2x; lower means the
    other users hold the cores."""
    import multiprocessing as mp
    before = load()
    t = time.perf_counter()
    _burn(), _burn()
    t1 = time.perf_counter() - t
    with mp.get_context("spawn").Pool(2) as pool:
        pool.map(_noop, [0, 1])
        t = time.perf_counter()
        pool.map(_burn_arg, [0, 1])
        t2 = time.perf_counter() - t
    print(f"control (CPU burn, no Dask): 2 burns in 1 process {t1:.2f} s, in 2 processes {t2:.2f} s: "
          f"{t1 / t2:.2f}x available; {before} -> {load()}", flush=True)
    return t1 / t2


def _noop(_):
    return None


def _burn_arg(_):
    return _burn()


def list_schedule(costs, workers: int) -> float:
    """Makespan of greedy list scheduling: each flight, in the given order, goes to the
    worker that frees first (what the fleet's scheduler does with worker-saturation 1.0)."""
    import heapq
    free = [0.0] * workers
    for c in costs:
        heapq.heappush(free, heapq.heappop(free) + c)
    return max(free)


def orders(folder: Path, rows: list[dict]) -> None:
    """The 2-worker makespan each submission order gives with the measured per-flight runtimes
    of a 1-worker run (load-independent: the per-flight CPU times): the previous order (largest
    input first), the probed expected cost (fusion.fleet.schedule) and the bound max(sum/2, max)."""
    from fusion.fleet import schedule
    specs = flights_from(folder)
    cpu = {r["flight"]: r["cpu_s"] for r in rows}
    by_size = [cpu[s.name] for s in sorted(specs, key=lambda s: -s.size())]
    planned = schedule(specs, "smooth", {"flights": {}})
    by_cost = [cpu[s.name] for s, _ in planned]
    total = sum(by_size)
    bound = max(total / 2, max(by_size))
    print("expected cost [s] / measured CPU [s], in submission order: " + ", ".join(
        f"{s.name} {c:.2f}/{cpu[s.name]:.2f}" for s, c in planned), flush=True)
    print(f"2 workers, list scheduling of the measured CPU times (sum {total:.1f} s): largest input first "
          f"{list_schedule(by_size, 2):.2f} s, expected cost first {list_schedule(by_cost, 2):.2f} s, "
          f"bound {bound:.2f} s -> ideal speed-ups {total / list_schedule(by_size, 2):.2f}x / "
          f"{total / list_schedule(by_cost, 2):.2f}x / {total / bound:.2f}x", flush=True)


def imbalance(out: Path) -> str:
    """When each worker finished its last flight (from the start times and runtimes the
    state file recorded): the load balance of the run."""
    import json
    res = [e["result"] for e in json.loads((out / ".fleet_state.json").read_text())["flights"].values()]
    t0 = min(r["started"] for r in res)
    ends = {}
    for r in res:
        ends[r["worker_pid"]] = max(ends.get(r["worker_pid"], 0.0), r["started"] - t0 + r["runtime"])
    e = sorted(ends.values())
    return (f"workers' last flight ended at {', '.join(f'{x:.1f}' for x in e)} s after the first start "
            f"(idle at the end: {e[-1] - e[0]:.1f} s)")


def speedup(folder: Path, work: Path, estimator: str, rounds: int = 2) -> None:
    """``rounds`` x (1 worker, 2 workers, control), alternating (the machine's load drifts)."""
    n = len(flights_from(folder))
    ratios = []
    for k in range(rounds):
        walls = {}
        before = headroom()
        for nw in (1, 2):
            t = time.perf_counter()
            with fleet_client(workers=nw) as client:
                t_start = time.perf_counter() - t
                la = load()
                t = time.perf_counter()
                s = run_fleet(folder, estimator, work / f"r{k}w{nw}", client=client, quiet=True)
                walls[nw] = time.perf_counter() - t
            cpu = sum(r["cpu_s"] or 0.0 for r in s["rows"])
            print(f"round {k + 1}: {estimator}, {n} flights, {nw} worker(s): wall {walls[nw]:.1f} s (cluster start "
                  f"{t_start:.1f} s apart), sum of per-flight CPU {cpu:.1f} s, {s['counts']}; {la} -> {load()}",
                  flush=True)
            if nw == 1 and k == 0 and estimator == "smooth":
                orders(folder, s["rows"])
            if nw > 1:
                print(f"round {k + 1}: {imbalance(work / f'r{k}w{nw}')}", flush=True)
        control = (before + headroom()) / 2        # the headroom before and after the round
        ratios.append((walls[1] / walls[2], control))
        print(f"round {k + 1}: speed-up 2 workers / 1 worker {walls[1] / walls[2]:.2f}x, control (mean of before "
              f"and after) {control:.2f}x, "
              f"ratio to the control {walls[1] / walls[2] / control:.2f}", flush=True)
    best = max(ratios)
    print("speed-ups (control): " + ", ".join(f"{a:.2f}x ({c:.2f}x)" for a, c in ratios) +
          f"; best {best[0]:.2f}x", flush=True)


def overhead(work: Path, n: int, rounds: int = 3) -> None:
    """Tiny flights: a plain loop and the engine on one warmed worker, alternating ``rounds``
    times (the machine's load drifts); medians."""
    import statistics
    tiny = work / "tiny"
    simulate(tiny, n, 5.0, "t")
    warm = flights_from(tiny)[0]
    loops, fleets, summaries = [], [], []
    with fleet_client(workers=1) as client, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_flight(warm.path, "filter", work / "warm" / "a" / warm.name, name=warm.name)
        client.submit(run_flight, warm.path, "filter", str(work / "warm" / "b" / warm.name), None, [],
                      warm.name).result()
        for k in range(rounds):
            specs = flights_from(tiny)
            before = load()
            t = time.perf_counter()
            for s in specs:
                r = run_flight(s.path, "filter", work / f"loop{k}" / s.name, name=s.name)
                assert r["status"] == "ok", r["error"]
            loops.append(time.perf_counter() - t)
            t = time.perf_counter()
            s = run_fleet(tiny, "filter", work / f"dask{k}", client=client, quiet=True)
            total = time.perf_counter() - t
            assert s["n_ok"] == n and s["n_ran"] == n, s["counts"]
            summaries.append(s["info"]["t_summary"])
            fleets.append(total - s["info"]["t_summary"])
            print(f"round {k + 1}: {n} tiny flights, plain loop of run_flight {loops[-1]:.2f} s, fleet engine "
                  f"(1 warmed worker) {fleets[-1]:.2f} s + summary {summaries[-1]:.2f} s; {before} -> {load()}",
                  flush=True)
    lo, fl, su = (statistics.median(x) for x in (loops, fleets, summaries))
    print(f"median: plain loop {lo / n:.3f} s per flight, fleet engine {fl / n:.3f} s per flight; "
          f"engine overhead per flight {(fl - lo) / n:.3f} s; summary (tables + figure, once per fleet) {su:.2f} s",
          flush=True)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--estimator", default="smooth", choices=["smooth", "filter", "online"])
    ap.add_argument("--sims", type=int, default=6, help="simulated 240 s drives added to the real logs")
    ap.add_argument("--tiny", type=int, default=40, help="tiny flights of the overhead measurement")
    ap.add_argument("--skip-speedup", action="store_true")
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds of 1 and 2 workers (+ control)")
    ap.add_argument("--keep", default=None, help="work folder to keep (default: a temporary one)")
    a = ap.parse_args(argv)
    work = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="bench_fleet_"))
    print(f"{os.cpu_count()} CPUs; {load()}; work folder {work}", flush=True)
    try:
        if not a.skip_speedup:
            build_fleet(work / "fleet", a.sims)
            speedup(work / "fleet", work, a.estimator, a.rounds)
        overhead(work, a.tiny)
    finally:
        if not a.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
