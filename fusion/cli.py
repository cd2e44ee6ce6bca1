"""The ``fusion`` command: one subcommand per job, each with ``--help``."""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

# One BLAS thread (set before numpy loads): the estimators' numpy work is small vectors and
# matrices, and idle OpenBLAS workers spinning on the second core stalled GTSAM updates
# (fixed-lag 10 s on A15: largest update 35-45 ms with them, 6-12 ms without)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from fusion.errors import InputError, OptionError  # noqa: E402

GRADES = ["navigation", "tactical", "industrial", "consumer"]


def _is_config(path) -> bool:
    return Path(path).suffix.lower() in (".yaml", ".yml")


def _overrides(pairs):
    """``--set KEY=VALUE`` pairs as a dict, values read as YAML scalars or lists."""
    import yaml
    out = {}
    for item in pairs or []:
        key, sep, val = item.partition("=")
        if not sep or not key:
            raise InputError(f"--set needs KEY=VALUE, got {item!r}")
        out[key.strip()] = yaml.safe_load(val)
    return out


def _from_log(args, estimator, **kw):
    from fusion.logsetup import run_log
    run_log(args.config, estimator, args.out, grade=args.grade, overrides=_overrides(args.set),
            quiet=args.quiet, **kw)


def _cmd_navigate(args):
    if not _is_config(args.config):
        return _from_log(args, "navigate")
    from fusion.pipeline import navigate
    navigate(args.config, args.out, quiet=args.quiet)


def _cmd_filter(args):
    if not _is_config(args.config):
        return _from_log(args, "filter", smooth=args.smooth)
    from fusion.ekf.run import run_filter
    run_filter(args.config, args.out, smooth=args.smooth, quiet=args.quiet)


def _cmd_smooth(args):
    if not _is_config(args.config):
        return _from_log(args, "smooth")
    from fusion.graph.run import run_graph
    run_graph(args.config, args.out, estimator="batch", quiet=args.quiet)


def _cmd_online(args):
    if not _is_config(args.config):
        return _from_log(args, "online", lag=args.lag)
    from fusion.graph.run import run_graph
    run_graph(args.config, args.out, estimator="isam2" if args.lag is None else "fixed_lag", lag=args.lag,
              quiet=args.quiet)


def _cmd_report(args):
    from fusion.report import run_from_args
    run_from_args(args)


def _input_args(p):
    """The shared input options: a KF-GINS YAML config, or a recorded log with a grade."""
    p.add_argument("config", metavar="CONFIG_OR_LOG",
                   help="KF-GINS-style YAML config (.yaml), or a log: PX4 .ulg, ArduPilot .mat, InertialNav "
                        "zip/folder, comma2k19 segment, KITTI folder, i2Nav IMU file")
    p.add_argument("--grade", choices=GRADES, default="consumer",
                   help="IMU noise defaults for a log without a config (default: consumer)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a default for a log, e.g. --set antlever=[0.1,0,0] --set noise.arw=0.3 "
                        "(repeatable; see fusion.logsetup)")


def _cmd_simulate(args):
    from fusion.simulate import write_dataset
    write_dataset(args.out, profile=args.profile, grade=args.grade, seed=args.seed,
                  duration=args.duration)


# --- fusion fleet (one self-contained block) -------------------------------------------------
def _cmd_fleet(args):
    from fusion.fleet import run_fleet
    run_fleet(args.source, args.estimator, args.out, workers=args.workers, scheduler=args.scheduler,
              grade=args.grade, overrides=args.set or (), dashboard=args.dashboard, report=args.report,
              quiet=args.quiet)


def _add_fleet(sub):
    from fusion.fleet import ESTIMATORS
    fl = sub.add_parser("fleet", help="run an estimator on many flights in parallel (Dask)",
                        description="Run smooth, filter, online or validate on every flight of a folder (searched "
                                    "recursively for the logs and configs the readers recognise) or a manifest "
                                    "(CSV or YAML: path, optional grade, set, name), one Dask task per flight, "
                                    "each exactly as the subcommand run alone. Outputs in OUT/<flight>/; summary "
                                    "OUT/fleet.md, fleet.json, fleet.csv, fleet.png. Flights whose inputs and "
                                    "options are unchanged since the last run are not run again.")
    fl.add_argument("source", metavar="DIR_OR_MANIFEST", help="folder of flights, or a .csv / .yaml manifest")
    fl.add_argument("--estimator", required=True, choices=list(ESTIMATORS), help="the subcommand run per flight")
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
    fl.set_defaults(func=_cmd_fleet)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fusion", description=__doc__.splitlines()[0] if __doc__ else None)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    n = sub.add_parser("navigate", help="free-inertial navigation from a config's initial state",
                       description="Integrate the IMU (strapdown mechanization, memo figs 5/7/9) from the "
                                   "config's initial state over its time window; write a .nav trajectory.")
    _input_args(n)
    n.add_argument("--out", required=True, help="output .nav file (11 columns, degrees)")
    n.add_argument("--quiet", action="store_true", help="print nothing but errors")
    n.set_defaults(func=_cmd_navigate)

    f = sub.add_parser("filter", help="reference error-state Kalman filter (optionally RTS-smoothed)",
                       description="Run the 21-state error-state EKF (memo appendix A) on a KF-GINS-style config "
                                   "with GNSS position/velocity, zero-velocity and height updates; write the .nav at "
                                   "IMU rate and OUT_std.txt (standard deviations, sensor errors, rejected counts). "
                                   "Outage keys isuseoutage/outagetime/outagelen/outageperiod as in OB_GINS.")
    _input_args(f)
    f.add_argument("--out", required=True, help="output .nav file")
    f.add_argument("--smooth", action="store_true", help="add the Rauch-Tung-Striebel backward pass")
    f.add_argument("--quiet", action="store_true", help="print nothing but errors")
    f.set_defaults(func=_cmd_filter)

    g = sub.add_parser("smooth", help="batch factor-graph smoother (GTSAM, rotating Earth)",
                       description="Batch Levenberg-Marquardt over a GTSAM factor graph in ECEF: rotating-Earth "
                                   "preintegrated IMU factors between keyframes (every 1 s and every GNSS epoch), "
                                   "GNSS position/velocity with lever arm, zero-velocity and standstill factors on "
                                   "detected standstills. Writes the smoothed .nav at IMU rate. Options from the "
                                   "config's optional graph: section; outage keys as in OB_GINS.")
    _input_args(g)
    g.add_argument("--out", required=True, help="output .nav file")
    g.add_argument("--quiet", action="store_true", help="print nothing but errors")
    g.set_defaults(func=_cmd_smooth)

    o = sub.add_parser("online", help="causal factor-graph navigation (iSAM2, or fixed-lag with --lag)",
                       description="Incremental factor graph, one update per keyframe (iSAM2, or the incremental "
                                   "fixed-lag smoother with --lag). The .nav is causal: between keyframes k and k+1 "
                                   "the IMU is integrated from keyframe k's first estimate, made before any later "
                                   "measurement arrived. Prints the update latency (mean, p50, p99, max).")
    _input_args(o)
    o.add_argument("--out", required=True, help="output .nav file")
    o.add_argument("--lag", type=float, default=None, metavar="SECONDS",
                   help="use the fixed-lag smoother with this window [s] (bounded time and memory per update)")
    o.add_argument("--quiet", action="store_true", help="print nothing but errors")
    o.set_defaults(func=_cmd_online)

    r = sub.add_parser("report", help="figures and summary tables of results against a reference",
                       description="PNG figures (track, height, N/E/D position, velocity and attitude errors with "
                                   "+-3 sigma, bias/scale estimates against truth, outage windows shaded) and a "
                                   "summary table (RMS, max, outage errors) as Markdown and JSON.")
    from fusion.report import add_arguments
    add_arguments(r)
    r.set_defaults(func=_cmd_report)

    s = sub.add_parser("simulate", help="write a simulated dataset with exact truth",
                       description="Simulate a flight or a car drive on the rotating WGS84 Earth: exact truth, "
                                   "IMU increments with the chosen grade's errors, GNSS; i2Nav formats + config.")
    s.add_argument("--profile", choices=["flight", "car"], default="flight")
    s.add_argument("--grade", choices=["navigation", "tactical", "industrial", "consumer", "perfect"],
                   default="tactical")
    s.add_argument("--seed", type=int, default=1)
    s.add_argument("--duration", type=float, default=None, help="seconds (default: the profile's own)")
    s.add_argument("--out", required=True, help="output folder")
    s.set_defaults(func=_cmd_simulate)
    _add_fleet(sub)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except (InputError, OptionError) as e:
        print(f"fusion: error: {e}", file=sys.stderr)
        return 2
    return 0


def console() -> None:
    """The console-script entry: :func:`main`, then a direct exit.

    Once the outputs are written and closed, the interpreter's own teardown (numba's LLVM
    and GTSAM's C++ objects) would add ~0.3 s to every run; the streams are flushed and
    the process leaves with ``os._exit`` (not under a profiler or tracer, which write
    their results at the normal exit).
    """
    import os
    rc = main()
    if sys.getprofile() is not None or sys.gettrace() is not None:
        sys.exit(rc)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)


if __name__ == "__main__":
    console()
