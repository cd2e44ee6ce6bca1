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


def _readme_job():
    """The fusion commands of the README's set-up section (step 1 and step 2), as argv lists."""
    import re
    import shlex
    text = (ROOT / "README.md").read_text()
    section = text.split("## Set-up on a fresh machine", 1)[1].split("\n## ", 1)[0]
    cmds = []
    for block in re.findall(r"```\n(.*?)```", section, re.S):
        for part in block.replace("\n", " ").split("&&"):
            words = shlex.split(part)
            if words and words[0] == "fusion":
                cmds.append(words[1:])
    return cmds


def _without_out(argv):
    out, skip = [], False
    for w in argv:
        if skip:
            skip = False
        elif w == "--out":
            skip = True
        else:
            out.append(w)
    return out


def test_the_install_step_runs_the_readmes_main_job():
    """The shares of fusion.precompile are the README's commands (outputs elsewhere), and
    together run every estimator of validate's default set: a kernel the job uses is one the
    install step compiled."""
    from fusion.precompile import shares, PX4
    from fusion.validate import DEFAULT_ESTIMATORS
    readme = _readme_job()
    assert [c[0] for c in readme] == ["validate", "smooth", "report"]
    rel = lambda argv: [w.replace(str(ROOT) + "/", "") for w in argv]  # noqa: E731
    jobs = {name: rel(args) for s in shares(Path("/o")) for name, args in s}
    est = []
    for name, args in jobs.items():
        cmd = args[0]
        ref = next(c for c in readme if c[0] == cmd)
        if cmd == "validate":
            i = args.index("--estimators")
            est += args[i + 1:]
            args = args[:i]
        if cmd == "report":         # the report reads the .nav smooth wrote: the path differs
            assert args[1].endswith(".nav") and ref[1].endswith(".nav")
            args, ref = args[2:], ref[2:]
        assert _without_out(args) == _without_out(ref), name
    assert sorted(est) == sorted(DEFAULT_ESTIMATORS)
    assert PX4.exists()
