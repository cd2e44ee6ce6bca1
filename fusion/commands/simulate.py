"""``fusion simulate``: a simulated dataset with exact truth (:func:`fusion.simulate.write_dataset`)."""
from __future__ import annotations

from fusion.simulate import write_dataset


def run(args) -> None:
    write_dataset(args.out, profile=args.profile, grade=args.grade, seed=args.seed,
                  duration=args.duration, **({"odometer": True} if getattr(args, "odometer", False) else {}))
