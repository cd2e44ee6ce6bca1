"""``fusion online``: causal factor-graph navigation of a config or log (the pipeline's
iSAM2, or the fixed lag with ``--lag``), or the live estimator on a stream
(``--source URL``) or on a recorded log (``--setup causal``; :mod:`fusion.live`)."""
from __future__ import annotations

import signal
import sys

import numpy as np

from fusion.commands.common import overrides, run_estimator
from fusion.errors import InputError
from fusion.io.navfile import write_nav, write_result
from fusion.io.outpath import check_output_path
from fusion.live import LiveEstimator
from fusion.live_sources import NdjsonSink, realtime_priority, run_source, write_tlog
from fusion.pipeline import is_config


def run(args) -> None:
    """``fusion online``: a config or log through the pipeline's iSAM2 / fixed lag, or the live estimator."""
    if args.source is not None:
        return run_live(args)
    if args.config is None:
        raise InputError("online needs CONFIG_OR_LOG, or --source URL for a live stream")
    if args.setup == "causal":
        return run_live(args, causal_file=True)
    if args.out is None:
        raise InputError("online needs --out FILE.nav (or --source URL, whose estimates go to stdout)")
    if args.smoothed_out is not None:
        if args.lag is None:
            raise InputError("--smoothed-out needs --lag (the fixed-lag smoother's second output)")
        check_output_path(args.smoothed_out)
    traj = run_estimator(args, "isam2" if args.lag is None else "fixed_lag", lag=args.lag)
    if not args.quiet and not is_config(args.config):
        print("  set-up on the whole log (alignment, GNSS latency and noise, standstills): not causal; "
              "--setup causal gives the live estimator's causal set-up")
    if args.smoothed_out is not None:
        write_nav(args.smoothed_out, traj.meta["smoothed"])
        if not args.quiet:
            print(f"  smoothed output (each keyframe as it left the {args.lag:g} s window) -> {args.smoothed_out}")


def run_live(args, causal_file: bool = False):
    """``fusion online --source URL``: the live estimator (:mod:`fusion.live`), NDJSON per
    keyframe to stdout or ``--emit``; ``--out`` the full-rate causal .nav at the end (also
    after Ctrl-C); ``--smoothed-out`` (with ``--lag``) the fixed lag's smoothed .nav,
    written as the keyframes leave the window (``--emit-smoothed``: their NDJSON records);
    ``--tlog`` the datagrams received. ``causal_file``: ``fusion online LOG --setup
    causal``, the same run on a recorded log (records in time order; NDJSON only with
    ``--emit``)."""
    if causal_file:
        if is_config(args.config):
            raise InputError("--setup causal is for a recorded log: a config gives the initial state and noise "
                             "(nothing is set up from the log)", args.config)
        if args.out is None:
            raise InputError("online needs --out FILE.nav")
        args.source = args.config
    elif args.config is not None:
        raise InputError("give either CONFIG_OR_LOG or --source, not both")
    if args.smoothed_out is not None or args.emit_smoothed is not None:
        if args.lag is None:
            raise InputError("--smoothed-out / --emit-smoothed need --lag (the fixed-lag smoother's second output)")
    if args.smoothed_out is not None:
        check_output_path(args.smoothed_out)
    if args.rt_priority is not None:
        realtime_priority(args.rt_priority)
    sink = NdjsonSink(args.emit) if (args.emit or not causal_file) else None
    smoothed_sink = None
    if args.emit_smoothed is not None:
        smoothed_sink = NdjsonSink(None if args.emit_smoothed == "-" else args.emit_smoothed)
    live = LiveEstimator(args.source, grade=args.grade, overrides=overrides(args.set), lag=args.lag,
                         setup_seconds=args.setup_seconds, emit=sink if sink is not None else (lambda rec: None),
                         sigmas=not args.no_sigmas, emit_smoothed=smoothed_sink, smoothed_nav=args.smoothed_out)
    received: list | None = [] if args.tlog else None
    interrupted = False
    decoder = None

    def ready():
        if not args.quiet and not causal_file:
            print(f"online --source: listening on {args.source}", file=sys.stderr, flush=True)
    try:
        decoder = run_source(args.source, live, idle_timeout=args.idle_timeout, tlog=received, ready=ready,
                             reader=args.reader)
    except KeyboardInterrupt:
        interrupted = True
    # the rest is finished even on a second Ctrl-C: a result is written completely
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        traj = live.close()
        if args.tlog:
            write_tlog(args.tlog, received)
        if traj is not None and args.out:
            write_result(args.out, traj)
    finally:
        signal.signal(signal.SIGINT, old)
        for sk in (sink, smoothed_sink):
            if sk is not None:
                sk.close()
    if not args.quiet:
        n = 0 if live.problem is None else live.online.k
        t_kf = live.problem.kf_t[:n] if n else np.zeros(0)
        lat = 1e3 * np.asarray(live.latencies, float)[t_kf > live.t_setup + 1.0] if n else np.zeros(0)
        msg = f"online {'--setup causal' if causal_file else '--source'}: {n} keyframes"
        if len(lat):
            msg += (f"; arrival to estimate p50 {np.percentile(lat, 50):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms,"
                    f" max {lat.max():.2f} ms (after the set-up catch-up)")
        if decoder is not None and not causal_file:
            c = decoder.counts
            msg += f"; stream: {c.imu} IMU, {c.gnss} GNSS records, {c.duplicates} duplicates, {c.late} late"
        if traj is not None and args.out:
            msg += f"; {len(traj.t)} epochs -> {args.out}"
        if traj is not None and args.smoothed_out:
            msg += f"; smoothed (each keyframe as it left the {args.lag:g} s window) -> {args.smoothed_out}"
        if live.problem is not None:
            lat = " -> ".join(f"{x:.3f}" for _, x in live.latency_log) or f"{live.latency:.3f}"
            msg += (f"; causal set-up on the first {live.t_setup - live.imu_t0:.1f} s: t_init "
                    f"{live.config.start_time:.3f}, GNSS latency {lat} s (re-estimated over the run)")
        print(msg + (" (interrupted)" if interrupted else ""), file=sys.stderr)
    if traj is None:
        raise InputError("the stream ended before the set-up had data", args.source)
