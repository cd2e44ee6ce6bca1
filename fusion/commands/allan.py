"""``fusion allan``: IMU noise terms from a static record (:func:`fusion.imunoise.run_allan`)."""
from __future__ import annotations

from fusion.imunoise import run_allan


def run(args) -> None:
    run_allan(args.log, args.out, grade=args.grade, t_start=args.start, t_end=args.end, quiet=args.quiet)
