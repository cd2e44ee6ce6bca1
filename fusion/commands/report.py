"""``fusion report``: figures and summary tables of results against a reference
(:mod:`fusion.report`), optionally one interactive page (``--html``, :mod:`fusion.report_html`)."""
from __future__ import annotations

from pathlib import Path

from fusion import report
from fusion.report_html import write_html


def add_arguments(p) -> None:
    """The options of :func:`fusion.report.add_arguments` and ``--html``."""
    report.add_arguments(p)
    p.add_argument("--html", action="store_true",
                   help="also write OUT/report.html: one self-contained interactive page (map, zoomable plots)")


def run(args) -> None:
    summary = report.run_from_args(args)
    if getattr(args, "html", False):
        page = write_html(args.results, args.reference, Path(args.out) / "report.html", labels=args.labels,
                          summary=summary, gnss=args.gnss)
        if not args.quiet:
            print(f"report: interactive page -> {page}")
