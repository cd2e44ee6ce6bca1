"""``fusion export``: a ``.nav`` result as CSV, KML, GPX or GeoJSON (:func:`fusion.io.export.export`)."""
from __future__ import annotations

from fusion.io.export import FORMATS, export  # noqa: F401 (FORMATS: the options' data)


def run(args) -> None:
    n = export(args.result, args.format, args.out, rate=args.rate, name=args.name)
    if not args.quiet:
        print(f"export: {n} epochs as {args.format} -> {args.out}")
