"""The Python API (fusion/api.py, re-exported lazily by fusion/__init__.py) and its example
notebook docs/api_example.ipynb (with its script twin docs/api_example.py)."""
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "data" / "px4_ulog_small" / "sample_log_small.ulg"
SAMPLE = ROOT / "data" / "sample_flight" / "config.yaml"


def test_import_fusion_stays_light():
    code = ("import sys, fusion; a = [m for m in ('numpy', 'gtsam', 'fusion.api') if m in sys.modules]; "
            "fusion.smooth; print(a, 'fusion.api' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "[] True"


def test_filter_on_a_config_is_the_command(tmp_path):
    """fusion.filter(config, rts=False) is `fusion filter CONFIG` (the .nav rounds to 1e-11 deg)."""
    import fusion
    from fusion.pipeline import run_filter
    from fusion.io.i2nav import read_nav
    tr = fusion.filter(SAMPLE, rts=False)
    run_filter(SAMPLE, tmp_path / "f.nav", quiet=True)
    ref = read_nav(tmp_path / "f.nav")
    assert len(tr.t) == len(ref.t) and np.allclose(tr.t, ref.t, atol=1e-6)
    assert np.max(np.abs(np.degrees(tr.lat - ref.lat))) < 1e-10 and np.max(np.abs(tr.h - ref.h)) < 1e-4
    assert tr.pos_std is not None and np.all(np.isfinite(tr.pos_std)) and tr.gyro_bias is not None


def test_estimators_on_a_log():
    import fusion
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ekf = fusion.filter(SMALL, grade="consumer")
        onl = fusion.online(SMALL, lag=5.0)
    assert ekf.week == 2154 and ekf.meta["estimator"] == "filter + RTS"
    assert np.all(ekf.pos_std > 0) and np.all(ekf.pos_std[-1] < 3.0)        # GNSS-aided: metres, not more
    assert len(onl.t) == len(ekf.t) and onl.meta["estimator"] == "online"
    # overrides act on configs as on logs, checked like --set: a misspelt key names the right one
    with pytest.raises(ValueError, match="antlever"):
        fusion.filter(SAMPLE, overrides={"antlevr": [0, 0, 0]})


def test_notebook_and_script_twin_agree():
    sys.path.insert(0, str(ROOT / "scripts"))
    from make_notebook import cells_of
    import nbformat
    nb = nbformat.read(str(ROOT / "docs" / "api_example.ipynb"), as_version=4)
    want = cells_of((ROOT / "docs" / "api_example.py").read_text())
    assert [(c.cell_type, c.source) for c in nb.cells] == want


@pytest.mark.slow
def test_example_notebook_executes(tmp_path):
    """nbclient runs the notebook on the bundled flight (four estimators, ~30 s)."""
    import nbformat
    from nbclient import NotebookClient
    nb = nbformat.read(str(ROOT / "docs" / "api_example.ipynb"), as_version=4)
    env = {"FUSION_ROOT": str(ROOT), "FUSION_OUT": str(tmp_path), "PYTHONPATH": str(ROOT)}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}).execute()
    finally:
        for k, v in old.items():
            os.environ.pop(k) if v is None else os.environ.__setitem__(k, v)
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "batch smoother  horizontal residual to the fixes: RMS" in text
    assert (tmp_path / "api_example.png").stat().st_size > 10000 and (tmp_path / "px4_fixedwing.kml").is_file()


def test_write_validation_returns_the_estimates_it_scored(tmp_path):
    """The API's validation is the command's: the JSON it writes holds the scores it returns,
    and the estimate it returns reproduces the score from the withheld fixes."""
    import json

    import fusion
    from fusion.validate import antenna_distance
    s = fusion.write_validation(SAMPLE, tmp_path, outage=(30.0, 15.0, 45.0), estimators=["ekf"])
    on_disk = json.loads((tmp_path / "validate.json").read_text())
    row = on_disk["results"][0]
    assert row["name"] == "ekf" and row["max_horizontal"]["mean"] == pytest.approx(
        s["results"][0]["max_horizontal"]["mean"])
    from fusion.pipeline import load
    lever = load(SAMPLE)[2].antlever
    inside, d = antenna_distance(s["estimates"]["ekf"], s["withheld"], lever)
    assert np.max(d[inside]) == pytest.approx(row["max_horizontal"]["max"], rel=1e-9)
