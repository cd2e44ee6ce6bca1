"""The install step ``python -m fusion.precompile`` leaves nothing to compile for the README's
main job (validate, smooth, report on the bundled PX4 flight): every numba dispatcher the
job calls is loaded from the cache (docs/first_run.md). Slow: it compiles everything once."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# the main job in one process, printing each numba compilation at once (cache loads are no
# compile event; validate's forked child, which runs the fixed lag, prints its own)
_JOB = r"""
import sys
from numba.core import event
class _L(event.Listener):
    def on_start(self, ev):
        d = ev.data["dispatcher"]
        print("COMPILED", f"{d.py_func.__module__}.{d.py_func.__qualname__}", flush=True)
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
print("DONE", flush=True)
"""


@pytest.mark.slow
def test_main_job_compiles_nothing_after_the_install_step(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), PYTHONPATH=str(ROOT))
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    subprocess.run([sys.executable, "-m", "fusion.precompile", "--quiet"], cwd=ROOT, env=env, check=True)
    p = subprocess.run([sys.executable, "-c", _JOB, str(tmp_path)], cwd=ROOT, env=env, capture_output=True,
                       text=True)
    assert p.returncode == 0 and "DONE" in p.stdout, p.stderr[-3000:]
    compiled = sorted({ln.split()[1] for ln in p.stdout.splitlines() if ln.startswith("COMPILED ")})
    assert compiled == [], f"compiled after the install step: {compiled}"


def test_the_listener_sees_compiles_in_validates_forked_child(tmp_path):
    """The check above would be blind to the fixed lag's kernels if a compile in validate's
    forked child went unseen: a kernel compiled only in a forked child is printed."""
    code = _JOB.split("from fusion.cli import main")[0] + r"""
import numba
from fusion.validate import _Forked
def job():
    numba.njit(lambda x: x + 1)(1)
    return 0
assert _Forked(job).result() == 0
print("DONE", flush=True)
"""
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert p.returncode == 0 and "DONE" in p.stdout, p.stderr[-3000:]
    assert sum(ln.startswith("COMPILED ") for ln in p.stdout.splitlines()) == 1
