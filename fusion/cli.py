"""The ``fusion`` command: one subcommand per job, each with ``--help``.

This module is the parser. What a subcommand does is in its own module of
:mod:`fusion.commands`, named by :data:`COMMANDS` and imported with :mod:`importlib` only
when that subcommand runs (or its options, data of its module, are built): ``fusion
smooth`` loads neither the report's figures, the validation, the exports nor the fleet's
Dask. That table is the one place the command line imports a module by name; every other
import of fusion's modules is at the top of its module.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import math
import os
import sys
import warnings

# One BLAS thread (set before numpy loads): the estimators' numpy work is small vectors and
# matrices, and idle OpenBLAS workers spinning on the second core stalled GTSAM updates
# (fixed-lag 10 s on A15: largest update 35-45 ms with them, 6-12 ms without)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from fusion import __version__  # noqa: E402
from fusion.errors import InputError, OptionError  # noqa: E402
from fusion.io.outpath import check_output_path  # noqa: E402
from fusion.sensors import LOG_GRADES as GRADES  # noqa: E402

#: each subcommand's module in :mod:`fusion.commands` (its ``run(args)``), imported when the
#: subcommand runs (:func:`command_module`)
COMMANDS = {
    "navigate": "fusion.commands.estimate", "filter": "fusion.commands.estimate",
    "smooth": "fusion.commands.estimate", "online": "fusion.commands.online", "report": "fusion.commands.report",
    "simulate": "fusion.commands.simulate", "replay": "fusion.commands.replay",
    "validate": "fusion.commands.validate", "export": "fusion.commands.export", "allan": "fusion.commands.allan",
    "convert": "fusion.commands.convert", "fleet": "fusion.commands.fleet",
}


def command_module(name: str):
    """The module of subcommand ``name`` (:data:`COMMANDS`), imported on first use."""
    return importlib.import_module(COMMANDS[name])


def _input_args(p, optional: bool = False):
    """The shared input options: a KF-GINS YAML config, or a recorded log with a grade."""
    p.add_argument("config", metavar="CONFIG_OR_LOG", nargs="?" if optional else None,
                   help="KF-GINS-style YAML config (.yaml), or a log: PX4 .ulg, ArduPilot .mat, InertialNav "
                        "zip/folder, comma2k19 segment, KITTI folder, i2Nav IMU file")
    p.add_argument("--grade", choices=GRADES, default="consumer",
                   help="IMU noise defaults for a log without a config (default: consumer)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a value of the config or the log's set-up, e.g. --set antlever=[0.1,0,0] "
                        "--set imunoise.arw=0.3 (KF-GINS keys in its units), --set noise.arw=1e-4 (SI), "
                        "--set isuseoutage=true --set outagetime=30, --set graph.keyframe_dt=0.5, "
                        "--set ekf.zupt=false (repeatable; see fusion.pipeline)")
    p.add_argument("--allow-unknown-keys", action="store_true",
                   help="unknown top-level config keys warn instead of failing")


def _positive_seconds(text):
    """An argparse type: a positive, finite number of seconds."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"needs a number of seconds, got {text!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text!r}")
    return x


def _verbosity_args(p):
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more messages (-vv: debug)")


def _setup_logging(args) -> None:
    """Messages through :mod:`logging` (logger ``fusion``) on stderr: warnings by default,
    info with ``-v``, debug with ``-vv``, errors only with ``--quiet``."""
    quiet = getattr(args, "quiet", False)
    verbose = getattr(args, "verbose", 0) or 0
    level = logging.ERROR if quiet else (logging.DEBUG if verbose > 1 else logging.INFO if verbose else
                                         logging.WARNING)
    logger = logging.getLogger("fusion")
    logger.setLevel(level)
    if not any(getattr(h, "_fusion_cli", False) for h in logger.handlers):
        h = logging.StreamHandler(sys.stderr)
        h.setFormatter(logging.Formatter("fusion: %(levelname)s: %(message)s"))
        h._fusion_cli = True
        logger.addHandler(h)
    logger.propagate = False

    def show(message, category, filename, lineno, file=None, line=None):
        # library warnings (e.g. an unknown config key with --allow-unknown-keys): the message only
        logger.warning("%s", message)

    warnings.showwarning = show


def _add_replay(sub):
    r = sub.add_parser("replay", help="send a log as a live MAVLink stream (UDP/TCP)",
                       description="Send a log's IMU (HIGHRES_IMU) and GNSS (GPS_RAW_INT) as MAVLink packets at "
                                   "the log's pace (--speed 1), faster, or as fast as possible (--speed 0), with "
                                   "optional packet faults; a live consumer (or a .tlog) sees what an autopilot sends.")
    r.add_argument("log", metavar="LOG", help="any log or config fusion reads")
    r.add_argument("--to", required=True, metavar="URL", help="udp://HOST:PORT (or udpout:, tcp://HOST:PORT)")
    r.add_argument("--speed", type=float, default=1.0, help="pace relative to the log's clock (0: no waiting)")
    r.add_argument("--faults", default=None, metavar="SPEC",
                   help="packet faults, e.g. drop=0.05,duplicate=0.01,reorder=0.01,gnss_gap=100:120")
    r.add_argument("--seed", type=int, default=0, help="random draw of the faults")
    r.add_argument("--tlog", default=None, help="also write the packets sent as a .tlog file")
    r.add_argument("--quiet", action="store_true", help="print nothing but errors")


# --- fusion validate (one self-contained block) ---------------------------------------------
def _add_validate(sub, full=True):
    v = sub.add_parser("validate", help="score estimators on GNSS withheld in outages (real flights: no truth)",
                       description="Withhold GNSS (position and velocity) in outages (OB_GINS rule: fixes at "
                                   "T0+kP <= t < T0+kP+LEN, T0 from the start of the data), run the estimators and "
                                   "score each at the antenna on the fixes it never saw: per outage the largest "
                                   "horizontal distance and the one at its last fix, mean / max over the outages, "
                                   "and the RMS residual on the fixes it saw. The GNSS latency is calibrated once "
                                   "on the seen fixes. Writes validate.md, validate.json and validate.png into OUT.")
    if not full:
        return
    m = command_module("validate")
    dflt = ", ".join(f"{g} {L:g} s every {P:g} s from {T0:g} s" for g, (T0, L, P) in m.DEFAULT_OUTAGES.items())
    _input_args(v)
    v.add_argument("--out", required=True, metavar="DIR", help="output folder")
    v.add_argument("--outage", nargs=3, type=float, metavar=("T0", "LEN", "PERIOD"), default=None,
                   help=f"outages [s]; default by grade: {dflt}")
    v.add_argument("--estimators", nargs="+", choices=list(m.ESTIMATORS), default=list(m.DEFAULT_ESTIMATORS),
                   metavar="NAME", help=f"any of {', '.join(m.ESTIMATORS)} (default: {' '.join(m.DEFAULT_ESTIMATORS)})")
    v.add_argument("--lag", type=float, default=10.0, metavar="SECONDS", help="fixed-lag window (default 10 s)")
    v.add_argument("--quiet", action="store_true", help="print nothing but errors")

# --- fusion export (eco) ---------------------------------------------------------------
def _add_export(sub, full=True):
    e = sub.add_parser("export", help="a .nav result as CSV, KML, GPX or GeoJSON",
                       description="Write a .nav trajectory for other tools: CSV with a header naming every "
                                   "column and unit, a KML 2.2 or GPX 1.1 track (Google Earth, QGIS), or a GeoJSON "
                                   "LineString (lon, lat, h) with properties. Heights are ellipsoidal.")
    if not full:
        return
    e.add_argument("result", metavar="RESULT.nav", help="a .nav trajectory (11 columns)")
    e.add_argument("--format", required=True, choices=command_module("export").FORMATS)
    e.add_argument("--out", required=True, help="output file")
    e.add_argument("--rate", type=float, default=None, metavar="HZ", help="at most this many epochs per second")
    e.add_argument("--name", default=None, help="track name (default: the file name)")
    e.add_argument("--quiet", action="store_true", help="print nothing but errors")
# --- end fusion export ------------------------------------------------------------------


# --- fusion allan (eco) ----------------------------------------------------------------
def _add_allan(sub):
    a = sub.add_parser("allan", help="IMU noise terms from a static record: Allan deviation, KF-GINS imunoise",
                       description="Overlapping Allan deviation of each gyro and accelerometer axis of a record at "
                                   "rest (the longest still interval, or --start/--end), fitted with white noise and "
                                   "a first-order Gauss-Markov bias (or the bias-instability floor); writes "
                                   "allan.png (log-log, fitted slopes), imunoise.yaml (a KF-GINS imunoise: block in "
                                   "its units), allan.txt and allan.json to DIR.")
    a.add_argument("log", metavar="STATIC_LOG", help="a log (PX4 .ulg, ArduPilot .mat, ...), an i2Nav IMU file "
                                                     "or a KF-GINS config")
    a.add_argument("--out", required=True, metavar="DIR", help="output folder")
    a.add_argument("--grade", choices=GRADES, default="consumer",
                   help="preset for what a static record cannot show (scale factors; corrtime if unidentified)")
    a.add_argument("--start", type=float, default=None, help="start of the interval at rest [s]")
    a.add_argument("--end", type=float, default=None, help="end of the interval at rest [s]")
    a.add_argument("--quiet", action="store_true", help="print nothing but errors")
# --- end fusion allan -------------------------------------------------------------------


# --- fusion convert (eco) --------------------------------------------------------------
def _add_convert(sub):
    c = sub.add_parser("convert", help="a recorded log as KF-GINS / OB_GINS input files",
                       description="Write a log's IMU increments, its GNSS fixes (13 columns with velocity where the "
                                   "log has it) and a KF-GINS config with the initial state from fusion's alignment "
                                   "(optionally OB_GINS outage keys) to DIR, for KF-GINS / OB_GINS or fusion itself.")
    _input_args(c)
    c.add_argument("--to", required=True, choices=["i2nav"], help="target format")
    c.add_argument("--out", required=True, metavar="DIR", help="output folder")
    c.add_argument("--outage", nargs=3, type=float, metavar=("T0", "LEN", "PERIOD"), default=None,
                   help="withhold GNSS LEN s every PERIOD s from T0 s after the start (OB_GINS keys)")
    c.add_argument("--quiet", action="store_true", help="print nothing but errors")
# --- end fusion convert -----------------------------------------------------------------

# --- fusion fleet (one self-contained block) -------------------------------------------------
def _add_fleet(sub, full=True):
    fl = sub.add_parser("fleet", help="run an estimator on many flights in parallel (Dask)",
                        description="Run smooth, filter, online or validate on every flight of a folder (searched "
                                    "recursively for the logs and configs the readers recognise) or a manifest "
                                    "(CSV or YAML: path, optional grade, set, name), one Dask task per flight, "
                                    "each exactly as the subcommand run alone. Outputs in OUT/<flight>/; summary "
                                    "OUT/fleet.md, fleet.json, fleet.csv, fleet.png. Flights whose inputs and "
                                    "options are unchanged since the last run are not run again.")
    if not full:
        return
    fl.add_argument("source", metavar="DIR_OR_MANIFEST", help="folder of flights, or a .csv / .yaml manifest")
    fl.add_argument("--estimator", required=True, choices=list(command_module("fleet").ESTIMATORS),
                    help="the subcommand run per flight")
    fl.add_argument("--out", required=True, metavar="DIR", help="output folder")
    where = fl.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None, metavar="N",
                       help="worker processes of a local cluster (default: the CPU count)")
    where.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                       help="use a running Dask cluster (`dask scheduler`, `dask worker`) instead")
    fl.add_argument("--grade", choices=GRADES, default=None,
                    help="IMU noise defaults for logs (default: the subcommand's; a manifest's grade wins)")
    fl.add_argument("--set", action="append", metavar="KEY=VALUE", help="override for every log (repeatable)")
    fl.add_argument("--report", action="store_true",
                    help="also `fusion report` per flight into OUT/<flight>/report, against the truth.nav beside a "
                         "config or a log's onboard estimate")
    fl.add_argument("--dashboard", action="store_true", help="serve the Dask dashboard (local cluster: :8787)")
    fl.add_argument("--quiet", action="store_true", help="print nothing but errors (no progress bar)")


#: subcommands whose options come from their own (heavier) module
_MODULE_OPTIONS = ("report", "validate", "export", "fleet")


def build_parser(argv=None) -> argparse.ArgumentParser:
    """The ``fusion`` parser. With ``argv`` naming a subcommand, the subcommands whose
    options are defined in their own module (:data:`_MODULE_OPTIONS`) other than that one
    get their name and help only, so their modules are not imported (``fusion smooth``
    does not import ``fusion.report``, ``fusion.validate``, ``fusion.io.export`` or
    ``fusion.fleet``); without ``argv`` (or without a subcommand in it) every subcommand
    is complete."""
    command = next((a for a in (argv or ()) if not a.startswith("-")), None)

    def full(name):
        return command is None or command == name or command not in _MODULE_OPTIONS + _LIGHT_COMMANDS
    p = argparse.ArgumentParser(prog="fusion", description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("--version", action="version", version=f"fusion {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    n = sub.add_parser("navigate", help="free-inertial navigation from a config's initial state",
                       description="Integrate the IMU (strapdown mechanization, memo figs 5/7/9) from the "
                                   "config's initial state over its time window; write a .nav trajectory.")
    _input_args(n)
    _verbosity_args(n)
    n.add_argument("--out", required=True, help="output .nav file (11 columns, degrees)")

    f = sub.add_parser("filter", help="reference error-state Kalman filter (optionally RTS-smoothed)",
                       description="Run the 21-state error-state EKF (memo appendix A) on a KF-GINS-style config "
                                   "with GNSS position/velocity, zero-velocity and height updates; write the .nav at "
                                   "IMU rate and OUT_std.txt (standard deviations, sensor errors, rejected counts). "
                                   "Outage keys isuseoutage/outagetime/outagelen/outageperiod as in OB_GINS.")
    _input_args(f)
    _verbosity_args(f)
    f.add_argument("--out", required=True, help="output .nav file")
    f.add_argument("--smooth", action="store_true", help="add the Rauch-Tung-Striebel backward pass")

    g = sub.add_parser("smooth", help="batch factor-graph smoother (GTSAM, rotating Earth)",
                       description="Batch Levenberg-Marquardt over a GTSAM factor graph in ECEF: rotating-Earth "
                                   "preintegrated IMU factors between keyframes (every 1 s and every GNSS epoch), "
                                   "GNSS position/velocity with lever arm, zero-velocity and standstill factors on "
                                   "detected standstills. Writes the smoothed .nav at IMU rate. Options from the "
                                   "config's optional graph: section; outage keys as in OB_GINS.")
    _input_args(g)
    _verbosity_args(g)
    g.add_argument("--out", required=True, help="output .nav file")

    o = sub.add_parser("online", help="causal factor-graph navigation (iSAM2, or fixed-lag with --lag)",
                       description="Incremental factor graph, one update per keyframe (iSAM2, or the incremental "
                                   "fixed-lag smoother with --lag). The .nav is causal: between keyframes k and k+1 "
                                   "the IMU is integrated from keyframe k's first estimate, made before any later "
                                   "measurement arrived. Prints the update latency (mean, p50, p99, max).")
    _input_args(o, optional=True)
    _verbosity_args(o)
    o.add_argument("--out", default=None, help="output .nav file (with --source: written at the end of the "
                                               "stream or on Ctrl-C)")
    o.add_argument("--lag", type=_positive_seconds, default=None, metavar="SECONDS",
                   help="use the fixed-lag smoother with this window [s] (bounded time and memory per update)")
    o.add_argument("--smoothed-out", default=None, metavar="FILE.nav",
                   help="with --lag: also write the fixed lag's smoothed output (each state as it leaves the "
                        "window, LAG seconds late; with --source or --setup causal written as they leave)")
    o.add_argument("--setup", choices=["whole-log", "causal"], default="whole-log",
                   help="a recorded log's set-up: whole-log (default: alignment, GNSS latency and noise, "
                        "standstills estimated on the whole log, so the run is not causal) or causal (the "
                        "live estimator's: estimated on the first --setup-seconds, then frozen; the run is "
                        "what a live stream of the log would give, = --source LOG)")
    lv = o.add_argument_group("live input (instead of CONFIG_OR_LOG; docs/live.md)")
    lv.add_argument("--source", default=None, metavar="URL",
                    help="udp://HOST:PORT or udpin:HOST:PORT (MAVLink), a .tlog file, - or tcp://HOST:PORT (i2Nav "
                         "IMU and GNSS text lines); one NDJSON line per keyframe to stdout")
    lv.add_argument("--emit", default=None, metavar="udp://HOST:PORT", help="send the NDJSON lines as UDP datagrams")
    lv.add_argument("--tlog", default=None, metavar="FILE.tlog", help="also keep the MAVLink datagrams received")
    lv.add_argument("--setup-seconds", type=_positive_seconds, default=30.0, metavar="S",
                    help="data the set-up (alignment, GNSS latency and noise) runs on before estimation starts")
    lv.add_argument("--idle-timeout", type=_positive_seconds, default=None, metavar="S",
                    help="end when no data came for S seconds (default: run until Ctrl-C)")
    lv.add_argument("--no-sigmas", action="store_true", help="NDJSON without the marginal sigmas (faster)")
    lv.add_argument("--emit-smoothed", default=None, metavar="udp://HOST:PORT|-",
                    help="with --lag: the smoothed keyframes (as they leave the window) as NDJSON lines with "
                         "\"smoothed\": true, to UDP or - (stdout)")
    lv.add_argument("--rt-priority", type=int, default=None, metavar="N",
                    help="run under the real-time FIFO scheduling policy at priority N (1-99; needs root or "
                         "CAP_SYS_NICE): a packet's wake-up preempts ordinary processes (a shared machine's "
                         "latency tail)")
    lv.add_argument("--reader", choices=["direct", "process"], default="direct",
                    help="UDP: read the socket on the estimator's thread (lowest latency; the kernel buffers "
                         "~30 s of a 200 Hz link) or in a reader process that buffers any burst in memory "
                         "(a sender faster than real time, e.g. replay --speed 0)")

    r = sub.add_parser("report", help="figures and summary tables of results against a reference",
                       description="PNG figures (track, height, N/E/D position, velocity and attitude errors with "
                                   "+-3 sigma, bias/scale estimates against truth, outage windows shaded) and a "
                                   "summary table (RMS, max, outage errors) as Markdown and JSON.")
    if full("report"):
        command_module("report").add_arguments(r)

    s = sub.add_parser("simulate", help="write a simulated dataset with exact truth",
                       description="Simulate a flight or a car drive on the rotating WGS84 Earth: exact truth, "
                                   "IMU increments with the chosen grade's errors, GNSS; i2Nav formats + config.")
    s.add_argument("--profile", choices=["flight", "car"], default="flight")
    s.add_argument("--grade", choices=["navigation", "tactical", "industrial", "consumer", "perfect"],
                   default="tactical")
    s.add_argument("--seed", type=int, default=1)
    s.add_argument("--duration", type=_positive_seconds, default=None, help="seconds (default: the profile's own)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--odometer", action="store_true",
                   help="add a wheel-speed column (8th IMU column: 0.1 %% scale error, 2 cm/s noise, lever arm "
                        "(0, -0.8, 0.35) m; fusion.simulate.odometer)")
    _add_replay(sub)
    _add_validate(sub, full("validate"))
    _add_export(sub, full("export"))                                    # eco
    _add_allan(sub)                                                     # eco
    _add_convert(sub)                                                   # eco
    _add_fleet(sub, full("fleet"))
    return p


#: subcommands whose options are all defined here
_LIGHT_COMMANDS = ("navigate", "filter", "smooth", "online", "simulate", "replay", "allan", "convert")

#: commands whose --out is one file (the others write a folder, or either)
FILE_OUTPUT_COMMANDS = ("navigate", "filter", "smooth", "online")


def main(argv=None) -> int:
    """Run one command: 0 on success, 2 on a bad input or option (one line naming the file,
    line or key, no traceback), 130 on Ctrl-C (one line; a result is written completely
    or not at all, :func:`fusion.io.navfile.write_result`)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(argv).parse_args(argv)
    _setup_logging(args)
    try:
        if getattr(args, "out", None) is not None:        # before any work: exit 2 on an unusable --out
            check_output_path(args.out, folder_ok=args.command not in FILE_OUTPUT_COMMANDS)
        command_module(args.command).run(args)
    except (InputError, OptionError) as e:
        print(f"fusion: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fusion: interrupted; no result written for this run", file=sys.stderr)
        return 130
    return 0


def console() -> None:
    """The console-script entry: :func:`main`, then a direct exit.

    Once the outputs are written and closed, the interpreter's own teardown (numba's LLVM
    and GTSAM's C++ objects) would add ~0.3 s to every run; the streams are flushed and
    the process leaves with ``os._exit`` (not under a profiler or tracer, which write
    their results at the normal exit).
    """
    rc = main()
    if sys.getprofile() is not None or sys.gettrace() is not None:
        sys.exit(rc)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)


if __name__ == "__main__":
    console()
