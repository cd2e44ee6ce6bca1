"""Where the tests find their data, and what a missing file does.

The project's shared folder (``../shared`` next to the repository: real logs in ``data/``,
the i2Nav generator in ``tools/``) is looked up in ``$FUSION_SHARED``, next to the
repository, and next to its parent (a worktree in ``/work/wt/NAME`` shares ``/work/shared``).
Files with a copy in the repository's ``data/`` fall back to it. A file found nowhere skips
the test — or FAILS it when ``FUSION_REQUIRE_DATA=1`` (set by ``.ci/run``), so a CI run never
passes by skipping the checks that matter.
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: shared-relative path -> the repository's copy
BUNDLED = {
    "data/inertialnav/InputFilesPX4_flow.zip": ROOT / "data" / "px4_fixedwing" / "InputFilesPX4_flow.zip",
}


def required() -> bool:
    """True when missing data must fail the tests (``FUSION_REQUIRE_DATA=1``)."""
    return os.environ.get("FUSION_REQUIRE_DATA", "") == "1"


def shared_roots() -> list[Path]:
    roots = []
    if os.environ.get("FUSION_SHARED"):
        roots.append(Path(os.environ["FUSION_SHARED"]))
    roots += [ROOT.parent / "shared", ROOT.parent.parent / "shared"]
    return roots


def find_shared(rel: str) -> Path | None:
    """The first existing ``ROOT/rel`` of the shared roots, else the bundled copy, else None."""
    for r in shared_roots():
        if (r / rel).exists():
            return r / rel
    b = BUNDLED.get(rel)
    return b if b is not None and b.exists() else None


def missing(what: str):
    """Skip (or fail under ``FUSION_REQUIRE_DATA=1``) for data that is not there."""
    msg = f"{what} not available (looked in {', '.join(map(str, shared_roots()))} and data/)"
    if required():
        pytest.fail(msg + "; FUSION_REQUIRE_DATA=1", pytrace=False)
    pytest.skip(msg)


def shared_path(rel: str) -> Path:
    """``find_shared(rel)``, or :func:`missing`."""
    p = find_shared(rel)
    if p is None:
        missing(rel)
    return p


def shared_dir(rel: str = "data") -> Path:
    """A shared folder (e.g. ``data``) for path building; its files are checked by the caller.
    Falls back to the first candidate root when none exists (the caller's checks then skip
    or fail)."""
    p = find_shared(rel)
    return p if p is not None else shared_roots()[0] / rel
