"""The expected work of a flight, for scheduling a fleet longest first (see :mod:`fusion.fleet`).

A fleet's wall time on ``W`` workers is at least ``max(sum(c) / W, max(c))`` over the
flights' costs ``c``; greedy list scheduling in order of decreasing cost (Graham's LPT
rule) stays within ``4/3 - 1/(3W)`` of the optimum, whereas an order that puts a long
flight last can leave the other workers idle for its whole run. File size is a poor proxy
(``docs/fleet.md``: a 16 MB simulated drive takes 0.5 s, a 2.1 MB DataFlash ``.mat`` 6 s):
what costs is the factor graph, one keyframe per GNSS epoch, plus the IMU samples.

:func:`probe` counts both from headers and metadata only (the KF-GINS config's files and
rate, a zip's member sizes, a ``.mat``'s array shapes, a comma2k19 segment's ``.npy``
shapes; a text file's lines from its size over the mean length of its first lines), never
parsing a whole file. :func:`expected_cost` turns the counts into seconds with the per-item
costs :data:`COST_KEYFRAME` and :data:`COST_IMU` (measured: ``docs/fleet.md``); a runtime
the state file recorded for the same flight in an earlier run takes precedence
(:func:`fusion.fleet.run_fleet`).
"""
from __future__ import annotations

import contextlib
import zipfile
from pathlib import Path

import numpy as np
from fusion.io.detect import detect_format

#: CPU seconds per keyframe (GNSS epoch), per IMU sample and per flight of ``fusion smooth``:
#: rounded from the CPU times of the 11 probed flights of scripts/bench_fleet.py on a warm
#: worker (0.36-0.51 s for 240 fixes / 48,000 samples, 5.2-5.3 s for 3,050-3,341 fixes /
#: 31-33k samples; table in docs/fleet.md). Only the order they give matters for scheduling
COST_KEYFRAME = 1.5e-3
COST_IMU = 3e-6
COST_FLIGHT = 0.05
#: seconds per input byte where no count can be probed (ULog, tlog, DataFlash .bin, CSV, ...):
#: the two shared ULogs, 0.9 and 4.1 MB, take 0.10 and 0.25 s
COST_BYTE = 0.1e-6

_SAMPLE = 1 << 16          #: bytes read from the start of a text file to measure its line length


def text_lines(head: bytes, size: int) -> int:
    """Lines of a text file of ``size`` bytes whose first bytes are ``head``: all of them when
    ``head`` is the whole file, else ``size`` over the mean length of the complete lines in
    ``head`` (numeric logs have near-constant line lengths)."""
    n = head.count(b"\n")
    if len(head) >= size:
        return n + (1 if head and not head.endswith(b"\n") else 0)
    if n == 0:
        return 1
    return int(round(size / ((head.rfind(b"\n") + 1) / n)))


def _file_lines(path: Path) -> int:
    with open(path, "rb") as fh:
        head = fh.read(_SAMPLE)
    return text_lines(head, path.stat().st_size)


def _member_lines(zf: zipfile.ZipFile, name: str) -> int:
    info = zf.getinfo(name)
    with zf.open(info) as fh:
        head = fh.read(_SAMPLE)
    return text_lines(head, info.file_size)


def _kfgins(path: Path) -> dict:
    import yaml
    cfg = yaml.load(path.read_text(), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader)) or {}

    def member(key):
        v = cfg.get(key)
        if not isinstance(v, str):
            return None
        q = Path(v).expanduser()
        q = q if q.is_absolute() else path.parent / q
        return q if q.is_file() else None

    imu_f, gnss_f = member("imupath"), member("gnsspath")
    imu = _file_lines(imu_f) if imu_f else 0
    gnss = _file_lines(gnss_f) if gnss_f else 0
    with contextlib.suppress(TypeError, ValueError):
        rate, t0, t1 = float(cfg.get("imudatarate")), float(cfg.get("starttime")), float(cfg.get("endtime"))
        if imu and rate > 0 and t1 > t0:          # a time window: that share of the samples and epochs
            share = min(1.0, (t1 - t0) * rate / imu)
            imu, gnss = int(imu * share), int(gnss * share)
    return dict(imu=imu, gnss=gnss)


def _inertialnav(path: Path) -> dict:
    out = dict(imu=0, gnss=0)
    if path.is_dir():
        names = {c.name.lower(): c for c in path.iterdir() if c.is_file()}
        for key, member in (("imu", "imu.txt"), ("gnss", "gps.txt")):
            if member in names:
                out[key] = _file_lines(names[member])
        return out
    with zipfile.ZipFile(path) as zf:
        names = {Path(n).name.lower(): n for n in zf.namelist()}
        for key, member in (("imu", "imu.txt"), ("gnss", "gps.txt")):
            if member in names:
                out[key] = _member_lines(zf, names[member])
    return out


def _dataflash_mat(path: Path) -> dict:
    import scipy.io
    shapes = {name: shape for name, shape, _ in scipy.io.whosmat(str(path))}
    return dict(imu=int(shapes.get("IMU", (0,))[0]), gnss=int(shapes.get("GPS", (0,))[0]))


def _npy_len(f: Path) -> int:
    if not f.is_file():
        return 0
    return int(np.load(f, mmap_mode="r", allow_pickle=False).shape[0])


def _comma2k19(path: Path) -> dict:
    seg = path if (path / "processed_log").is_dir() else path / "segment"
    log = seg / "processed_log"
    return dict(imu=_npy_len(log / "IMU" / "accelerometer" / "t"), gnss=_npy_len(log / "GNSS" / "live_gnss_ublox" / "t"))


_PROBES = {"kfgins": _kfgins, "inertialnav": _inertialnav, "dataflash_mat": _dataflash_mat,
           "comma2k19": _comma2k19}


def probe(path) -> dict | None:
    """IMU samples and GNSS epochs of a flight (``dict(imu=, gnss=)``) from its headers and
    metadata (module docstring), or None for a format without a cheap count or an input
    the probe cannot read (the flight itself will report what is wrong with it)."""
    p = Path(path)
    try:
        fmt = detect_format(p)
        fn = _PROBES.get(fmt)
        if fn is None:
            return None
        if fmt == "kfgins" and p.is_dir():
            p = next(c for c in sorted(p.iterdir()) if c.suffix.lower() in (".yaml", ".yml"))
        return fn(p)
    except Exception:       # noqa: BLE001 -- a probe never fails a fleet: the flight reports its own errors
        return None


def expected_cost(spec, previous: float | None = None) -> float:
    """Expected CPU seconds of one flight: ``previous`` (the runtime an earlier run recorded)
    when given, else :data:`COST_FLIGHT` + :data:`COST_KEYFRAME` x GNSS epochs +
    :data:`COST_IMU` x IMU samples of :func:`probe`, else :data:`COST_BYTE` x input bytes."""
    if previous is not None and np.isfinite(previous) and previous > 0:
        return float(previous)
    counts = probe(spec.path)
    if counts is None:
        return COST_FLIGHT + COST_BYTE * spec.size()
    return COST_FLIGHT + COST_KEYFRAME * counts["gnss"] + COST_IMU * counts["imu"]
