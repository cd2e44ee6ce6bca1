"""Helpers of the bad-input catalogue: the ``fusion`` command run as a user runs it (a
subprocess), file mutations and the checks every case makes."""
from __future__ import annotations

import os
import resource
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "data" / "sample_flight"
OLD = b"an earlier result that a failed run must leave as it was\n"


def run_cli(*args, timeout=120, mem_limit=None, **kw):
    """``python -m fusion.cli ARGS`` from the repository root: (returncode, stdout, stderr).

    ``timeout`` [s] kills a hanging run (a test failure, not a timing assertion);
    ``mem_limit`` [bytes] caps the child's address space (a run needing more fails)."""
    def limit():
        if mem_limit:
            resource.setrlimit(resource.RLIMIT_AS, (mem_limit, mem_limit))
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-m", "fusion.cli", *map(str, args)], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=timeout, preexec_fn=limit, **kw)
    return r.returncode, r.stdout, r.stderr


def set_field(path, line, field, value):
    """Replace field ``field`` (1-based) of line ``line`` (1-based) of a text file."""
    lines = Path(path).read_text().splitlines(keepends=True)
    f = lines[line - 1].split()
    f[field - 1] = value
    lines[line - 1] = " ".join(f) + "\n"
    Path(path).write_text("".join(lines))


def assert_clean_error(rc, err, *needles):
    """Exit 2, one ``fusion: error:`` line naming each of ``needles``, no traceback, short."""
    assert rc == 2, err
    assert "Traceback" not in err, err
    line = [ln for ln in err.splitlines() if ln.startswith("fusion: error:")]
    assert len(line) == 1, err
    for n in needles:
        assert n in line[0], line[0]
    assert len(line[0]) < 300, line[0]
    return line[0]
