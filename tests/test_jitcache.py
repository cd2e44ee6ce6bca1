"""fusion's numba cache stamp (fusion/jitcache.py): a kernel's cache entry holds its callees'
machine code, so an edit of any numba module must invalidate it (numba alone keys only on the
caller's own file: docs/first_run.md)."""
import os
import subprocess
import sys
from pathlib import Path

import fusion.jitcache as jc

ROOT = Path(__file__).resolve().parents[1]

_PROBE = """
import sys
import fusion.jitcache as jc
if len(sys.argv) > 1:
    jc._digest = sys.argv[1]          # as if a numba module of fusion had been edited
import numpy as np
from fusion.ekf.model import ned_std
ned_std(np.eye(21), np.eye(3), np.zeros(21))
print(sum(ned_std.stats.cache_hits.values()), sum(ned_std.stats.cache_misses.values()))
"""


def _run(cache, *args):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, "-c", _PROBE, *args], cwd=ROOT, env=env, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    hits, misses = p.stdout.split()
    return int(hits), int(misses)


def test_kernel_sources_are_the_numba_modules():
    names = {Path(p).relative_to(ROOT / "fusion").as_posix() for p in jc.kernel_sources()}
    for f in ("ekf/loop.py", "ekf/measurements.py", "ekf/model.py", "earth_kernels.py", "strapdown/_kernels.py",
              "graph/_kernels.py", "io/textparse.py"):
        assert f in names
    assert "pipeline.py" not in names and "cli.py" not in names


def test_an_edit_of_any_numba_module_invalidates_the_cache(tmp_path):
    assert _run(tmp_path) == (0, 1)                      # compiled, written
    assert _run(tmp_path) == (1, 0)                      # loaded from the cache
    assert _run(tmp_path, "another digest") == (0, 1)    # another module's content: compiled again
