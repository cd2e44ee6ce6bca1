"""What the estimator subcommands share: ``--set`` pairs and one :func:`fusion.pipeline.run`."""
from __future__ import annotations

import yaml

from fusion.errors import OptionError
from fusion.pipeline import run


def overrides(pairs) -> dict:
    """``--set KEY=VALUE`` pairs as a dict, values read as YAML scalars or lists."""
    out = {}
    for item in pairs or []:
        key, sep, val = item.partition("=")
        if not sep or not key.strip():
            raise OptionError("--set", f"needs KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = yaml.safe_load(val)
        except yaml.YAMLError:
            raise OptionError(key.strip(), f"--set value is not a YAML scalar or list: {val!r}") from None
    return out


def run_estimator(args, name: str, **kw):
    """One estimator command: :func:`fusion.pipeline.run` on a config or a log."""
    return run(args.config, name, args.out, grade=args.grade, overrides=overrides(args.set),
               allow_unknown_keys=args.allow_unknown_keys, quiet=args.quiet, **kw)
