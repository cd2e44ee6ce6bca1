"""Many flights at once: ``fusion fleet DIR_OR_MANIFEST --estimator E --out DIR`` on Dask.

The unit of work is one flight run through the ``fusion`` command itself:
:func:`run_flight` builds the command line (:func:`flight_argv`, the only place that
knows the subcommands' arguments) and calls :func:`fusion.cli.main` in-process, so a
flight's ``.nav`` is byte for byte the file ``fusion smooth LOG --out X.nav`` writes when
run alone. Dask workers receive file paths and return small dicts; every GTSAM object is
built and dropped inside the worker (pickling GTSAM parameters loses ``omegaCoriolis``).

Inputs (:func:`find_flights`): a folder, searched recursively for everything the readers
recognise (:func:`fusion.io.detect.detect_format`: KF-GINS configs, ``.ulg``, ``.mat``,
InertialNav zips/folders, comma2k19 segments, KITTI files, i2Nav IMU files), or a
manifest (:func:`read_manifest`, CSV or YAML: ``path``, optional ``grade``, ``set`` and
``name`` per flight).

Outputs: ``DIR/<flight>/`` holds what the subcommand wrote (``<flight>.nav`` and
``<flight>_std.txt``, or ``validate.md/json/png``) and ``<flight>.log`` (the command's
printed lines). A flight's folder appears in one rename when the flight has finished
(``DIR/.tmp/`` holds the work in progress), so a killed worker or client never leaves
half a result. ``DIR/.fleet_state.json`` records per flight a key -- a SHA-256 over the
input files' contents, the command line and the fusion version -- and the result;
re-running skips a flight whose key is unchanged and whose files all exist. Input errors
(:class:`~fusion.errors.InputError`: deterministic for the same input) are remembered the
same way; crashes and lost workers are run again next time.

Inputs: :mod:`fusion.fleet_inputs`. Engine (:func:`run_fleet`): a
:class:`distributed.LocalCluster` of ``workers`` processes (default: the CPU count) with
one thread and one BLAS thread each, no dashboard unless asked, the scheduler's ``allowed-failures`` at 1 (a task whose worker dies is run once
more on another worker, a second death marks it failed); or a running cluster
(``scheduler="tcp://HOST:8786"``), whose workers must see the same paths. Flights are
run longest expected first (:func:`schedule`, :mod:`fusion.fleet_cost`): the client submits
one flight per worker thread and the next as one finishes, so a free worker always takes the
longest one left, on a local or a running cluster alike. Summaries: :mod:`fusion.fleet_summary`.
"""
from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import re
import shutil
import sys
import time
import traceback
import uuid
import warnings
from pathlib import Path

import numpy as np

from fusion import __version__
from fusion.cli import COMMANDS, main
from fusion.earth import geodetic_to_ecef
from fusion.errors import InputError, OptionError
from fusion.fleet_cost import expected_cost
from fusion.fleet_inputs import (FlightSpec, _file_hash, find_flights, flights_from, input_files,  # noqa: F401
                                 read_manifest)
from fusion.fleet_summary import write_summary
from fusion.io.i2nav import read_nav

ESTIMATORS = ("smooth", "filter", "online", "validate")
STATE_FILE = ".fleet_state.json"
TMP_DIR = ".tmp"
STATE_EVERY = 0.5          #: least time between two state-file writes while results come in [s]
#: the LocalCluster's scheduler: a task whose worker dies is run once more on another worker
SCHEDULER_CONFIG = {"distributed.scheduler.allowed-failures": 1}
#: one BLAS / OpenMP / numba thread per worker process (idle OpenBLAS threads stall GTSAM)
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
              "NUMBA_NUM_THREADS": "1"}


# --- the command line of one flight (the only place that knows the subcommands) -------------
def has_subcommand(name: str) -> bool:
    """Whether the ``fusion`` command has subcommand ``name`` (:data:`fusion.cli.COMMANDS`)."""
    return name in COMMANDS


def flight_argv(path, estimator: str, out_dir, name: str, grade=None, overrides=()) -> list[str]:
    """The ``fusion`` arguments that run ``estimator`` on one flight into ``out_dir``.

    ``smooth`` / ``filter`` / ``online`` write ``out_dir/<name>.nav`` (and its
    ``_std.txt``); ``validate`` writes its tables into ``out_dir``. ``grade`` and the
    ``KEY=VALUE`` ``overrides`` are passed on as ``--grade`` / ``--set`` (the command
    ignores them for a KF-GINS config, as when run by hand).
    """
    if estimator not in ESTIMATORS:
        raise OptionError("--estimator", f"unknown {estimator!r}; choose one of {', '.join(ESTIMATORS)}")
    out = Path(out_dir)
    argv = [estimator, str(path), "--out", str(out if estimator == "validate" else out / f"{name}.nav")]
    if grade:
        argv += ["--grade", str(grade)]
    for kv in overrides or ():
        argv += ["--set", str(kv)]
    return argv


def report_argv(path, nav, out_dir) -> list[str] | None:
    """The ``fusion report`` arguments for a flight's ``nav`` against its reference: the
    ``truth.nav`` beside a KF-GINS config (simulated flights), a log's own onboard estimate
    (not truth: another estimator's output); None when the flight has no reference."""
    p = Path(path)
    if p.is_file() and p.suffix.lower() in (".yaml", ".yml"):
        if not (p.parent / "truth.nav").exists():
            return None
        return ["report", str(nav), "--reference", str(p.parent), "--config", str(p), "--out", str(out_dir)]
    return ["report", str(nav), "--reference", str(p), "--out", str(out_dir)]


_ERR_LINE = re.compile(r"^(?P<file>.+?):(?P<line>\d+): (?P<msg>.*)$")


def _parse_error(text: str) -> dict:
    """``fusion: error: FILE:LINE: problem`` (the CLI's InputError line) as a dict."""
    msg = text.strip()
    m = _ERR_LINE.match(msg)
    if m and Path(m["file"]).exists():
        return dict(file=m["file"], line=int(m["line"]), message=m["msg"])
    head, sep, tail = msg.partition(": ")
    if sep and Path(head).exists():
        return dict(file=head, line=None, message=tail)
    return dict(file=None, line=None, message=msg)


def _run_cli(argv) -> tuple[int, str, dict | None]:
    """``fusion.cli.main(argv)`` in-process: (exit code, printed text, error or None).

    Stdout and stderr are captured; warnings are shown once per run (not once per worker
    process). An exception escaping the command is an error of kind ``crash`` at its
    innermost frame (file, line), an argparse rejection one of kind ``usage``.
    """
    buf = io.StringIO()
    err = None
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf), warnings.catch_warnings():
        warnings.simplefilter("default")
        try:
            rc = main(argv)
        except SystemExit as e:             # argparse: usage error, message on stderr
            rc = e.code if isinstance(e.code, int) else 2
            last = buf.getvalue().strip().splitlines()[-1:]
            err = dict(kind="usage", file=None, line=None, message=last[0] if last else "usage error")
        except Exception as e:              # noqa: BLE001 -- a crash of one flight, recorded
            rc = 1
            fr = traceback.extract_tb(e.__traceback__)[-1]
            err = dict(kind="crash", file=fr.filename, line=fr.lineno, message=f"{type(e).__name__}: {e}")
            print(traceback.format_exc(), file=buf)
    text = buf.getvalue()
    if rc == 2 and err is None:
        lines = [ln for ln in text.splitlines() if ln.startswith("fusion: error: ")]
        err = dict(kind="input", **_parse_error(lines[-1][len("fusion: error: "):] if lines else text))
    return rc, text, err


# --- one flight ---------------------------------------------------------------------------
def run_flight(path, estimator: str, out_dir, grade=None, overrides=(), name: str | None = None,
               report: bool = False) -> dict:
    """Run one flight through the ``fusion`` command and move its outputs to ``out_dir``.

    The command writes into a fresh folder ``<out_dir's parent>/.tmp/<name>-<random>``;
    on success that folder (with ``<name>.log``, the printed lines) replaces ``out_dir``
    in one rename. On failure ``out_dir`` is left as it was and the error is returned.
    ``report``: also ``fusion report`` into ``out_dir/report`` (:func:`report_argv`; a
    failing report is noted in ``report``, the flight stays ``ok``).

    Returns a dict of plain values: ``status`` (``ok``, ``error`` for bad input, ``failed``
    for a crash), ``error`` (kind, file, line, message), ``runtime`` [s] (wall), ``cpu`` [s]
    (the worker process's CPU time: the flight's cost whatever the machine's load),
    ``started`` (UNIX time), ``files``
    (names in ``out_dir``), ``worker_pid`` and the figures of :func:`flight_figures`.
    """
    out_dir = Path(out_dir)
    name = name or out_dir.name
    tmp = out_dir.parent / TMP_DIR / f"{name}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir(parents=True)
    argv = flight_argv(path, estimator, tmp, name, grade, overrides)
    started, t0, c0 = time.time(), time.perf_counter(), time.process_time()
    rc, text, err = _run_cli(argv)
    res = dict(name=name, path=str(path), estimator=estimator, grade=grade, overrides=list(overrides or ()),
               started=started, runtime=time.perf_counter() - t0, cpu=time.process_time() - c0,
               worker_pid=os.getpid(), files=[], error=None)
    if rc != 0:
        shutil.rmtree(tmp, ignore_errors=True)
        res.update(status="error" if err and err["kind"] in ("input", "usage") else "failed",
                   error=err or dict(kind="crash", file=None, line=None, message=f"exit code {rc}"))
        res["log"] = text[-4000:]
        return res
    nav = tmp / f"{name}.nav"
    rargv = report_argv(path, nav, tmp / "report") if report and nav.exists() else None
    if rargv is not None:
        rrc, rtext, rerr = _run_cli(rargv)
        text += rtext
        res["report"] = "report/summary.md" if rrc == 0 else f"failed: {(rerr or {}).get('message')}"
    res["runtime"], res["cpu"] = time.perf_counter() - t0, time.process_time() - c0
    try:
        (tmp / f"{name}.log").write_text(text)
        res.update(status="ok", **flight_figures(tmp, name, estimator, text))
        res["files"] = sorted(p.name for p in tmp.iterdir())
        _replace_dir(tmp, out_dir)
    except Exception as e:                  # noqa: BLE001 -- unreadable output, full disk: recorded
        shutil.rmtree(tmp, ignore_errors=True)
        fr = traceback.extract_tb(e.__traceback__)[-1]
        res.update(status="failed", files=[], error=dict(kind="crash", file=fr.filename, line=fr.lineno,
                                                         message=f"{type(e).__name__}: {e}"))
    return res


def _replace_dir(new: Path, target: Path) -> None:
    """Put folder ``new`` at ``target`` (an old ``target`` is moved aside, then deleted)."""
    old = None
    if target.exists():
        old = new.parent / f"{new.name}.old"
        os.replace(target, old)
    os.replace(new, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


# --- figures of one flight's outputs --------------------------------------------------------
_COUNT = re.compile(r"(\w+)=(\d+)")


def _std_counts(path: Path) -> tuple[dict, dict] | None:
    """The ``# accepted`` / ``# rejected`` trailer of an ``_std.txt`` (see fusion.io.navfile)."""
    if not path.exists():
        return None
    acc = rej = None
    with open(path, "rb") as fh:
        fh.seek(max(0, path.stat().st_size - 4096))
        for ln in fh.read().decode("utf-8", "replace").splitlines():
            if ln.startswith("# accepted"):
                acc = {k: int(v) for k, v in _COUNT.findall(ln)}
            elif ln.startswith("# rejected"):
                rej = {k: int(v) for k, v in _COUNT.findall(ln)}
    return (acc, rej) if acc else None


def _printed_counts(text: str) -> tuple[dict, dict] | None:
    """GNSS update counts from the command's summary line (``updates gnss_pos 8, ...; rejected 0``)."""
    acc = {k: int(v) for k, v in re.findall(r"\b(gnss_pos|gnss_vel)[ :=]+(\d+)", text)}
    m = re.search(r"rejected:? (\d+)", text)
    return (acc, {"total": int(m[1])} if m else {}) if acc else None


def flight_figures(folder, name: str, estimator: str, text: str = "") -> dict:
    """Summary figures of one flight's outputs in ``folder``.

    From ``<name>.nav``: ``duration`` [s] and ``distance`` [m] (3-D path length, sum of
    the ECEF chords between epochs). GNSS epochs used / rejected: the EKF's counts
    (``_std.txt`` trailer or the printed summary line; ``gnss_rejected`` is then the total
    of rejected updates of every kind when only the summary line gives it); the factor
    graph rejects no fix (robust weights) and reports no count, so ``None``. From
    ``validate.json``: the fixes seen / withheld and per estimator the withheld-GNSS scores.
    """
    folder = Path(folder)
    out = dict(duration=None, distance=None, gnss_used=None, gnss_rejected=None, scores=None)
    nav = folder / f"{name}.nav"
    if nav.exists():
        tr = read_nav(nav)
        if len(tr.t) > 1:
            p = geodetic_to_ecef(tr.lat, tr.lon, tr.h)        # (N, 3)
            out["duration"] = float(tr.t[-1] - tr.t[0])
            out["distance"] = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))
        counts = _std_counts(folder / f"{name}_std.txt") or _printed_counts(text)
        if counts:
            acc, rej = counts
            out["gnss_used"] = acc.get("gnss_pos", 0)
            out["gnss_rejected"] = rej.get("gnss_pos", rej.get("total")) if rej else None
    vj = folder / "validate.json"
    if vj.exists():
        s = json.loads(vj.read_text())
        fx = s.get("fixes") or {}
        out["gnss_used"], out["gnss_withheld"] = fx.get("seen"), fx.get("withheld")
        out["scores"] = {r.get("name"): {k: _pick(r, k) for k in ("max_horizontal", "final_horizontal", "seen_rms")}
                         for r in s.get("results", [])}
    return out


def _pick(row: dict, key: str):
    v = row.get(key)
    return v.get("mean") if isinstance(v, dict) else v


# --- content hashes and the state file ------------------------------------------------------
def flight_key(spec: FlightSpec, estimator: str, cache: dict, report: bool = False) -> str:
    """SHA-256 over the flight's input contents, its command line and the fusion version."""
    root = Path(spec.path)
    files = spec.files()
    base = root if root.is_dir() else root.parent
    content = [[os.path.relpath(f, base), _file_hash(f, cache)] for f in files]
    argv = flight_argv("INPUT", estimator, "OUT", spec.name, spec.grade, spec.overrides)
    blob = json.dumps(dict(inputs=content, argv=argv, report=bool(report),
                           version=__version__), sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def atomic_write_bytes(path, data: bytes, fsync: bool = True) -> None:
    """Write ``data`` to ``path`` through a temporary file (same folder) renamed over it;
    ``fsync``: flush it to the disk before the rename (durable across a power loss)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            if fsync:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def atomic_write_text(path, text: str, fsync: bool = True) -> None:
    """:func:`atomic_write_bytes` of UTF-8 text."""
    atomic_write_bytes(path, text.encode("utf-8"), fsync)


def save_state(out, state: dict) -> None:
    """The state file, atomically (not fsynced: it is a cache, a lost one means re-runs)."""
    atomic_write_text(Path(out) / STATE_FILE, json.dumps(state, separators=(",", ":"), default=str), fsync=False)


def load_state(out) -> dict:
    p = Path(out) / STATE_FILE
    try:
        st = json.loads(p.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return {"flights": {}, "hashes": {}}
    st.setdefault("flights", {})
    st.setdefault("hashes", {})
    return st


def is_current(entry: dict | None, key: str, out_dir: Path) -> bool:
    """A state entry is current when its key matches and (after a success) all its files exist."""
    if not entry or entry.get("key") != key:
        return False
    res = entry.get("result") or {}
    if res.get("status") == "error":            # bad input: the same input fails the same way
        return True
    return res.get("status") == "ok" and all((out_dir / f).exists() for f in res.get("files", ()))


# --- the engine -----------------------------------------------------------------------------
@contextlib.contextmanager
def fleet_client(workers: int | None = None, scheduler: str | None = None, dashboard: bool = False):
    """A :class:`distributed.Client`: on a running scheduler (``tcp://HOST:8786``), or on a
    new :class:`~distributed.LocalCluster` of ``workers`` processes (default: the CPU count),
    one thread and one BLAS thread each, a task retried once when its worker dies."""
    import logging

    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError:
        raise InputError("fusion fleet needs Dask: pip install 'fusion[fleet]' (dask, distributed)") from None
    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as e:
            raise OptionError("--scheduler", f"cannot reach {scheduler}: {e}") from None
        with client:
            yield client
        return
    if dashboard:
        import importlib.util
        if importlib.util.find_spec("bokeh") is None:
            raise OptionError("--dashboard", "Dask's dashboard needs bokeh: pip install 'bokeh>=3.1'")
    n = int(workers or os.cpu_count() or 1)
    if n < 1:
        raise OptionError("--workers", f"must be at least 1, got {n}")
    with dask.config.set(SCHEDULER_CONFIG):
        # without a dashboard the scheduler's plain HTTP routes (health, metrics) take a free
        # port rather than 8787, which another user's cluster may hold
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=":8787" if dashboard else None,
                               scheduler_kwargs=None if dashboard else {"dashboard": False, "dashboard_address": ":0"},
                               env=dict(WORKER_ENV), silence_logs=logging.CRITICAL)
        with cluster, Client(cluster) as client:
            yield client


def _lost(spec: FlightSpec, estimator: str, exc: BaseException) -> dict:
    """The result of a flight whose task did not come back (its worker died twice)."""
    return dict(name=spec.name, path=spec.path, estimator=estimator, grade=spec.grade, overrides=spec.overrides,
                status="failed", runtime=None, worker_pid=None, files=[],
                error=dict(kind="lost", file=None, line=None, message=f"{type(exc).__name__}: {exc}"))


def run_fleet(source, estimator: str, out, workers: int | None = None, scheduler: str | None = None,
              grade: str | None = None, overrides=(), dashboard: bool = False, quiet: bool = False,
              report: bool = False, client=None) -> dict:
    """Run ``estimator`` on every flight of ``source`` (folder or manifest) into ``out``.

    ``grade`` and ``overrides`` (``KEY=VALUE``) apply to every flight; a manifest's own
    grade wins, its ``set`` pairs come after (and so win). ``report``: a ``fusion report``
    per flight too (:func:`report_argv`). ``client``: an existing
    :class:`distributed.Client` to use instead of creating one (tests, notebooks).
    Flights whose state entry is current (:func:`is_current`) are not run again.

    Returns the summary (:func:`fusion.fleet_summary.write_summary`): ``rows`` (one dict
    per flight, in input order), counts and timings; ``DIR/fleet.md|json|csv|png`` written.
    """
    if estimator not in ESTIMATORS:
        raise OptionError("--estimator", f"unknown {estimator!r}; choose one of {', '.join(ESTIMATORS)}")
    if estimator == "validate" and not has_subcommand("validate"):
        raise OptionError("--estimator", "validate needs the `fusion validate` subcommand, which this "
                                         "installation does not have")
    t_wall = time.perf_counter()
    specs = flights_from(source)
    for s in specs:
        s.grade = s.grade or grade
        s.overrides = [*(overrides or ()), *s.overrides]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    state = load_state(out)
    report = bool(report) and estimator != "validate"
    keys = {s.name: flight_key(s, estimator, state["hashes"], report) for s in specs}
    results, todo = {}, []
    for s in specs:
        entry = state["flights"].get(s.name)
        if is_current(entry, keys[s.name], out / s.name):
            results[s.name] = dict(entry["result"], ran=False)
        else:
            todo.append(s)
    say = (lambda m: None) if quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    say(f"fleet: {len(specs)} flights, {len(specs) - len(todo)} up to date, {len(todo)} to run ({estimator})")
    info = dict(estimator=estimator, source=str(source), workers=None, scheduler=scheduler,
                t_prepare=time.perf_counter() - t_wall)
    t = time.perf_counter()
    if todo:
        ctx = contextlib.nullcontext(client) if client is not None else fleet_client(workers, scheduler, dashboard)
        with ctx as c:
            info["workers"] = len(c.scheduler_info().get("workers", {}))
            if dashboard and getattr(c, "dashboard_link", None):
                say(f"fleet: dashboard {c.dashboard_link}")
            _compute(c, todo, estimator, out, keys, state, results, quiet, report)
    shutil.rmtree(out / TMP_DIR, ignore_errors=True)
    info["t_compute"] = time.perf_counter() - t
    t = time.perf_counter()
    info["wall"] = time.perf_counter() - t_wall
    summary = write_summary([results[s.name] for s in specs], out, info)
    info["t_summary"] = time.perf_counter() - t
    say(f"fleet: {summary['counts']} in {time.perf_counter() - t_wall:.1f} s -> {out / 'fleet.md'}")
    return summary


def schedule(todo, estimator: str, state: dict) -> list[tuple[FlightSpec, float]]:
    """The flights in order of decreasing expected cost (longest processing time first), each
    with its cost [s]: the CPU time an earlier run of the same flight and estimator recorded in
    the state file, else :func:`fusion.fleet_cost.expected_cost` from a probe of its inputs."""
    costs = []
    for s in todo:
        old = (state["flights"].get(s.name) or {}).get("result") or {}
        prev = old.get("cpu") if old.get("estimator") == estimator and old.get("status") == "ok" else None
        costs.append((s, expected_cost(s, prev)))
    return sorted(costs, key=lambda sc: -sc[1])


def _slots(client) -> int:
    """Flights the cluster runs at once: its worker threads (at least 1)."""
    return max(1, sum(client.nthreads().values()))


def _compute(client, todo, estimator, out, keys, state, results, quiet, report=False):
    """Run the flights in :func:`schedule` order (longest expected first), collect them as
    they finish and record each in the state file at once (a client stopped half-way keeps
    what has finished).

    The client keeps the queue: it submits as many flights as the cluster has worker threads
    and the next one each time a flight finishes, so a free worker always takes the longest
    flight left (greedy list scheduling). Submitted all at once, Dask would hand the first
    flights to the workers as they arrive, before its queue (which only holds "root-ish"
    task groups, larger than twice the thread count) and the priorities take effect: the
    third flight then waits behind the first on a busy worker while another worker idles
    (measured: docs/fleet.md).
    """
    from distributed import as_completed
    from tqdm import tqdm
    order = schedule(todo, estimator, state)
    cost_of = {s.name: c for s, c in order}
    futs = {}
    pending = iter(enumerate(order))

    def submit_next(ac) -> bool:
        nxt = next(pending, None)
        if nxt is None:
            return False
        rank, (s, _) = nxt
        f = client.submit(run_flight, s.path, estimator, str(out / s.name), s.grade, list(s.overrides), s.name, report,
                          key=f"flight-{s.name}-{keys[s.name][:12]}-{uuid.uuid4().hex[:6]}",
                          priority=len(order) - rank, pure=False)
        futs[f] = s
        ac.add(f)
        return True

    ac = as_completed()
    for _ in range(_slots(client)):
        if not submit_next(ac):
            break
    bar = tqdm(total=len(order), unit="flight", disable=True if quiet else None, file=sys.stderr)
    saved = time.perf_counter()
    try:
        for f in ac:
            s = futs.pop(f)
            try:
                res = f.result()
            except Exception as e:          # noqa: BLE001 -- KilledWorker (died twice), lost scheduler
                res = _lost(s, estimator, e)
            res["ran"] = True
            res["cost_expected"] = cost_of[s.name]
            results[s.name] = res
            if res["status"] in ("ok", "error"):
                state["flights"][s.name] = dict(key=keys[s.name], result=res)
            else:
                state["flights"].pop(s.name, None)
            if time.perf_counter() - saved > STATE_EVERY:
                save_state(out, state)
                saved = time.perf_counter()
            bar.set_postfix_str(f"{s.name}: {res['status']}", refresh=False)
            bar.update()
            slots = _slots(client)
            while ac.count() < slots and submit_next(ac):
                pass
    finally:
        save_state(out, state)
        bar.close()
