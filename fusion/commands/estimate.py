"""``fusion navigate``, ``fusion filter [--smooth]``, ``fusion smooth``: one estimator of
:mod:`fusion.pipeline` on a config or a log, written as a ``.nav``."""
from __future__ import annotations

from fusion.commands.common import run_estimator


def run(args) -> None:
    """The pipeline estimator the subcommand names (``filter --smooth``: the RTS pass)."""
    name = {"navigate": "navigate", "smooth": "smooth",
            "filter": "filter_rts" if getattr(args, "smooth", False) else "filter"}[args.command]
    run_estimator(args, name)
