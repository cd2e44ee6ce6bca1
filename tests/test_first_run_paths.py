"""What a command compiles and imports (docs/first_run.md, fifth session).

* ``fusion smooth``'s parser does not import the modules of the other subcommands' options
  (``fusion.report``, ``fusion.validate``, ``fusion.io.export``, ``fusion.fleet``); every
  subcommand stays listed and a subcommand's own options are complete.
* The EKF without odometer / non-holonomic constraints does not compile their models: the
  branch is pruned by numba when ``odo`` is None (:func:`fusion.ekf.loop.filter_loop`).
* :func:`fusion.plots.png_bytes` is a valid PNG whose decoded pixels are the input's.
"""
from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "sample_flight" / "config.yaml"


def _child(code: str, env=None) -> dict:
    import os
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=900,
                       env=None if env is None else dict(os.environ, **env))
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def _filter_kernels(out):
    return ("import json\n"
            "from fusion.cli import main\n"
            "import fusion.ekf.loop as L, fusion.ekf.measurements as M\n"
            f"rc = main(['filter', {str(SAMPLE)!r}, '--out', {str(out)!r}, '--quiet'])\n"
            "print(json.dumps({'rc': rc, 'loop': [str(s[-1]) for s in L._filter_loop.signatures],\n"
            "                  'vv': len(M.vehicle_velocity.signatures), 'odo': len(L._odometer.signatures),\n"
            "                  'pos': len(M.gnss_position.signatures)}))\n")


def test_smooth_parser_imports_no_other_command_module():
    r = _child(
        "import sys, json, argparse\n"
        "from fusion.cli import build_parser\n"
        "p = build_parser(['smooth', 'x.zip', '--out', 'y.nav'])\n"
        "a = p.parse_args(['smooth', 'x.zip', '--out', 'y.nav'])\n"
        "sub = next(x for x in p._actions if isinstance(x, argparse._SubParsersAction))\n"
        "print(json.dumps({'mods': sorted(m for m in sys.modules if m.startswith('fusion')),\n"
        "                  'cmds': sorted(sub.choices), 'out': a.out, 'command': a.command}))\n")
    for heavy in ("fusion.report", "fusion.validate", "fusion.io.export", "fusion.fleet", "fusion.io.textparse"):
        assert heavy not in r["mods"]
    assert {"report", "validate", "export", "fleet", "smooth", "filter"} <= set(r["cmds"])
    assert r["out"] == "y.nav" and r["command"] == "smooth"
    assert "fusion.commands.estimate" not in r["mods"]           # the parser only: run() imports it


def test_report_options_complete_when_report_runs():
    from fusion.cli import build_parser
    argv = ["report", "a.nav", "--reference", "ref.zip", "--out", "d", "--skip", "5", "--labels", "x"]
    a = build_parser(argv).parse_args(argv)
    assert (a.results, a.reference, a.skip, a.labels, a.command) == (["a.nav"], "ref.zip", 5.0, ["x"], "report")
    v = ["validate", "log.zip", "--out", "d", "--outage", "30", "20", "40"]
    b = build_parser(v).parse_args(v)
    assert b.outage == [30.0, 20.0, 40.0] and b.lag == 10.0


def test_ekf_without_odometer_passes_no_odometer_data(tmp_path):
    """The sample flight has no odometer: the loop is specialised for odo=None."""
    r = _child(_filter_kernels(tmp_path / "f.nav"))
    assert r["rc"] == 0 and r["loop"] == ["none"]


@pytest.mark.slow
def test_ekf_without_odometer_compiles_no_odometer_model(tmp_path):
    """In a fresh numba cache (everything compiles, ~30 s CPU) the odometer models are not
    compiled, while the GNSS position model the run uses is."""
    r = _child(_filter_kernels(tmp_path / "f.nav"), env={"NUMBA_CACHE_DIR": str(tmp_path / "cache")})
    assert r["rc"] == 0 and r["loop"] == ["none"]
    assert r["vv"] == 0 and r["odo"] == 0
    assert r["pos"] == 1


def test_png_bytes_decode_to_the_pixels():
    from PIL import Image

    from fusion.plots import png_bytes
    rng = np.random.default_rng(3)
    rgba = rng.integers(0, 256, size=(37, 53, 4), dtype=np.uint8)
    data = png_bytes(rgba, 150)
    im = Image.open(io.BytesIO(data))
    im.load()                                 # decodes every chunk (CRC and zlib checked)
    assert im.size == (53, 37) and im.mode == "RGBA"
    assert np.array_equal(np.asarray(im), rgba)
    assert abs(im.info["dpi"][0] - 150) < 0.05     # stored as whole pixels per metre


def test_parse_table_careful_fields_after_fast_rows():
    """A file whose first rows take the fast path and a later one needs the careful path
    (word, 22 digits, huge exponent): the block is parsed again with it, rows and line
    numbers as if parsed once; a bad field after them is still reported with its line."""
    from fusion.io.textparse import parse_table
    text = b"# header\n1.5 -2 3e2\n\n4 NaN -inf\n1234567890123456789012 1e-320 7\n"
    r = parse_table(io.BytesIO(text), 3)
    want = [[1.5, -2.0, 300.0], [4.0, float("nan"), float("-inf")], [1234567890123456789012.0, 1e-320, 7.0]]
    assert np.array_equal(r.values, np.array(want), equal_nan=True)
    assert r.lines.tolist() == [2, 4, 5] and r.ncols.tolist() == [3, 3, 3] and r.bad_line == 0
    bad = parse_table(io.BytesIO(text + b"8 9x 1\n"), 3)
    assert (bad.bad_line, bad.bad_field, len(bad)) == (6, 2, 3)
    assert "'9x'" in bad.problem
