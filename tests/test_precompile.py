"""The install step ``python -m fusion.precompile`` leaves nothing to compile for the README's
main job (validate, smooth, report on the bundled PX4 flight): every numba dispatcher the
job calls is loaded from the cache (docs/first_run.md). Slow: it compiles everything once."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# the main job in one process, counting numba compilations (cache loads are no compile event)
_JOB = r"""
import sys
from numba.core import event
compiled = []
class _L(event.Listener):
    def on_start(self, ev):
        d = ev.data["dispatcher"]
        compiled.append(f"{d.py_func.__module__}.{d.py_func.__qualname__}")
    def on_end(self, ev):
        pass
event.register("numba:compile", _L())
from fusion.cli import main
out = sys.argv[1]
log = "data/px4_fixedwing/InputFilesPX4_flow.zip"
for args in (["validate", log, "--out", out + "/v", "--outage", "30", "20", "40"],
             ["smooth", log, "--out", out + "/px4.nav"],
             ["report", out + "/px4.nav", "--reference", log, "--out", out + "/r"]):
    assert main([*args, "--quiet"]) == 0
print("COMPILED", ",".join(sorted(set(c for c in compiled if c.startswith("fusion.")))))
"""


@pytest.mark.slow
def test_main_job_compiles_nothing_after_the_install_step(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), PYTHONPATH=str(ROOT))
    subprocess.run([sys.executable, "-m", "fusion.precompile", "--quiet"], cwd=ROOT, env=env, check=True)
    p = subprocess.run([sys.executable, "-c", _JOB, str(tmp_path)], cwd=ROOT, env=env, capture_output=True,
                       text=True)
    assert p.returncode == 0, p.stderr[-3000:]
    compiled = p.stdout.split("COMPILED", 1)[1].strip()
    assert compiled == "", f"compiled after the install step: {compiled}"
