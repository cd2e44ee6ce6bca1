"""``fusion replay``: a log as a live MAVLink stream (:mod:`fusion.io.mavlink`)."""
from __future__ import annotations

import sys

from fusion.errors import InputError
from fusion.io.detect import read_log
from fusion.io.mavlink import Faults, connection_string, replay


def run(args) -> None:
    if args.speed < 0:
        raise InputError(f"--speed {args.speed:g}: must be >= 0 (0: as fast as possible)")
    connection_string(args.to, listen=False)
    faults = Faults.parse(args.faults)
    flight = read_log(args.log)
    res = replay(flight, args.to, speed=args.speed, faults=faults, seed=args.seed, tlog=args.tlog)
    if not args.quiet:
        print(f"replay: {res['packets']} packets ({res['imu']} IMU, {res['gnss']} GNSS) to {args.to} "
              f"in {res['seconds']:.2f} s", file=sys.stderr)
