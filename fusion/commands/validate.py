"""``fusion validate``: estimators scored on GNSS withheld in outages (:func:`fusion.validate.validate`)."""
from __future__ import annotations

from fusion.commands.common import overrides
from fusion.validate import DEFAULT_ESTIMATORS, DEFAULT_OUTAGES, ESTIMATORS, validate  # noqa: F401 (the options' data)


def run(args) -> None:
    validate(args.config, args.out, outage=args.outage, estimators=args.estimators, grade=args.grade,
             overrides=overrides(args.set), lag=args.lag, quiet=args.quiet)
