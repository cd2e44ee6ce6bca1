"""``fusion fleet``: an estimator on many flights in parallel (:func:`fusion.fleet.run_fleet`)."""
from __future__ import annotations

from fusion.fleet import ESTIMATORS, run_fleet  # noqa: F401 (ESTIMATORS: the options' data)


def run(args) -> None:
    run_fleet(args.source, args.estimator, args.out, workers=args.workers, scheduler=args.scheduler,
              grade=args.grade, overrides=args.set or (), dashboard=args.dashboard, report=args.report,
              quiet=args.quiet)
