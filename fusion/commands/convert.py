"""``fusion convert``: a recorded log as KF-GINS / OB_GINS input files (:func:`fusion.convert.convert`)."""
from __future__ import annotations

from fusion.commands.common import overrides
from fusion.convert import convert


def run(args) -> None:
    convert(args.config, args.out, to=args.to, grade=args.grade, overrides=overrides(args.set), outage=args.outage,
            quiet=args.quiet)
