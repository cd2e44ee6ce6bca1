"""``fusion report --html`` (fusion/report_html.py): one self-contained page, loaded in a
real headless chromium (selenium + chromedriver): the map and the plots render, no console
errors, no network request needed."""
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
DRIVER = shutil.which("chromedriver")
needs_browser = pytest.mark.skipif(CHROMIUM is None or DRIVER is None,
                                   reason="no chromium + chromedriver installed (Debian: apt-get install chromium "
                                          "chromium-driver; .ci/run installs them)")
pytest.importorskip("plotly", reason="plotly (the html extra) is not installed")


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    """The page for a simulated drive: a result 2 m north of the truth, with its std."""
    from fusion.io.i2nav import write_nav
    from fusion.report import report
    from fusion.report_html import write_html
    from fusion.simulate import simulate
    tmp = tmp_path_factory.mktemp("html")
    sys.path.insert(0, str(Path(__file__).parent))
    from sim_drive import moving_profile
    fl = simulate(moving_profile(), grade="tactical", imu_rate=50.0)
    tr = fl.truth
    write_nav(tmp / "truth.nav", tr)
    import dataclasses
    est = dataclasses.replace(tr, lat=tr.lat + 2.0 / 6.37e6, pos_std=np.full((len(tr.t), 3), 0.5), meta={})
    write_nav(tmp / "est.nav", est)
    s = report([tmp / "est.nav"], tmp / "truth.nav", tmp / "rep", quiet=True, figures=False)
    return write_html([est], tmp / "truth.nav", tmp / "rep" / "report.html", labels=["est"], summary=s,
                      gnss=fl.gnss), fl


def test_page_is_self_contained(page):
    p, _ = page
    text = p.read_text()
    assert text.startswith("<!DOCTYPE html>") and "window.FUSION_REPORT" in text
    assert "<script src=" not in text and "cdn.plot.ly" not in text.split("</script>", 1)[1]   # nothing fetched
    import re
    h = float(re.search(r"<td>est</td><td>([0-9.]+) / ", text).group(1))
    assert abs(h - 2.0) < 0.01                   # the 2 m north offset (2 / 6.37e6 rad of latitude)


@needs_browser
def test_page_renders_in_headless_chromium(page, tmp_path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    p, _ = page
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1400,2000",
              "--proxy-server=127.0.0.1:9", "--proxy-bypass-list=<-loopback>"):   # any network fetch would fail
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    drv = webdriver.Chrome(service=Service(DRIVER), options=opts)
    try:
        drv.get(p.as_uri())
        n_plots = drv.execute_script("return document.querySelectorAll('.js-plotly-plot .main-svg').length")
        traces = drv.execute_script("return document.getElementById('fig0').data.length")
        paths = drv.execute_script("return document.querySelectorAll('#fig0 .scatterlayer .trace').length")
        pts = drv.execute_script("return document.getElementById('fig1').calcdata[1].length")  # [0]: GNSS residuals
        errors = [e for e in drv.get_log("browser") if e["level"] == "SEVERE"]
        shot = Path(p).with_name("report_screenshot.png")
        drv.save_screenshot(str(shot))
    finally:
        drv.quit()
    assert not errors, errors
    assert n_plots >= 2 and traces == 3 and paths == 3          # map: reference, GNSS fixes, the result
    assert pts > 1000
    assert shot.stat().st_size > 20000


def test_cli_flag(tmp_path):
    r = subprocess.run([sys.executable, "-m", "fusion.cli", "report", "--help"], cwd=ROOT, capture_output=True,
                       text=True)
    assert "--html" in r.stdout
