"""The ``fusion`` command: one subcommand per job, each with ``--help``."""
from __future__ import annotations

import argparse
import sys


from fusion.errors import InputError


def _cmd_navigate(args):
    from fusion.pipeline import navigate
    navigate(args.config, args.out, quiet=args.quiet)


def _cmd_filter(args):
    from fusion.ekf.run import run_filter
    run_filter(args.config, args.out, smooth=args.smooth, quiet=args.quiet)


def _cmd_smooth(args):
    from fusion.graph.run import run_graph
    run_graph(args.config, args.out, estimator="batch", quiet=args.quiet)


def _cmd_online(args):
    from fusion.graph.run import run_graph
    run_graph(args.config, args.out, estimator="isam2" if args.lag is None else "fixed_lag", lag=args.lag,
              quiet=args.quiet)


def _cmd_simulate(args):
    from fusion.simulate import write_dataset
    write_dataset(args.out, profile=args.profile, grade=args.grade, seed=args.seed,
                  duration=args.duration)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fusion", description=__doc__.splitlines()[0] if __doc__ else None)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    n = sub.add_parser("navigate", help="free-inertial navigation from a config's initial state",
                       description="Integrate the IMU (strapdown mechanization, memo figs 5/7/9) from the "
                                   "config's initial state over its time window; write a .nav trajectory.")
    n.add_argument("config", help="KF-GINS-style YAML config")
    n.add_argument("--out", required=True, help="output .nav file (11 columns, degrees)")
    n.add_argument("--quiet", action="store_true", help="print nothing but errors")
    n.set_defaults(func=_cmd_navigate)

    f = sub.add_parser("filter", help="reference error-state Kalman filter (optionally RTS-smoothed)",
                       description="Run the 21-state error-state EKF (memo appendix A) on a KF-GINS-style config "
                                   "with GNSS position/velocity, zero-velocity and height updates; write the .nav at "
                                   "IMU rate and OUT_std.txt (standard deviations, sensor errors, rejected counts). "
                                   "Outage keys isuseoutage/outagetime/outagelen/outageperiod as in OB_GINS.")
    f.add_argument("config", help="KF-GINS-style YAML config")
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
    g.add_argument("config", help="KF-GINS-style YAML config")
    g.add_argument("--out", required=True, help="output .nav file")
    g.add_argument("--quiet", action="store_true", help="print nothing but errors")
    g.set_defaults(func=_cmd_smooth)

    o = sub.add_parser("online", help="causal factor-graph navigation (iSAM2, or fixed-lag with --lag)",
                       description="Incremental factor graph, one update per keyframe (iSAM2, or the incremental "
                                   "fixed-lag smoother with --lag). The .nav is causal: between keyframes k and k+1 "
                                   "the IMU is integrated from keyframe k's first estimate, made before any later "
                                   "measurement arrived. Prints the update latency (mean, p50, p99, max).")
    o.add_argument("config", help="KF-GINS-style YAML config")
    o.add_argument("--out", required=True, help="output .nav file")
    o.add_argument("--lag", type=float, default=None, metavar="SECONDS",
                   help="use the fixed-lag smoother with this window [s] (bounded time and memory per update)")
    o.add_argument("--quiet", action="store_true", help="print nothing but errors")
    o.set_defaults(func=_cmd_online)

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
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except InputError as e:
        print(f"fusion: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
