"""Exports (fusion/io/export.py): CSV with named columns and units, KML 2.2, GPX 1.1 and
GeoJSON tracks, the pandas-readable ``_std.txt`` header and ``Trajectory.to_dataframe``."""
import json
import subprocess
import sys
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pytest
import xml.etree.ElementTree as etree

from fusion.io.export import GPX_NS, KML_NS, export, trajectory_columns
from fusion.io.i2nav import read_nav, write_nav
from fusion.types import Trajectory

ROOT = Path(__file__).resolve().parents[1]
pd = pytest.importorskip("pandas", reason="pandas (optional dependency) is not installed")


def _traj(n=50, week=2000, t0=0.0):
    t = t0 + np.arange(n) * 0.1
    lat = np.radians(30.5) + 1e-7 * np.arange(n)
    lon = np.radians(114.3) + 2e-7 * np.arange(n)
    h = 20.0 + 0.05 * np.arange(n)
    vel = np.column_stack([np.full(n, 1.0), np.full(n, 2.0), np.full(n, -0.5)])
    eul = np.column_stack([np.full(n, 0.01), np.full(n, -0.02), np.linspace(-0.5, 0.5, n)])
    return Trajectory(t, lat, lon, h, vel, eul, week=week, pos_std=np.full((n, 3), 0.5),
                      gyro_bias=np.full((n, 3), np.radians(10.0) / 3600), meta={"source": "x.nav"})


def test_csv_header_names_every_column_with_unit(tmp_path):
    tr = _traj()
    export(tr, "csv", tmp_path / "x.csv")
    df = pd.read_csv(tmp_path / "x.csv")
    assert list(df.columns) == list(trajectory_columns(tr))
    assert all("[" in c for c in df.columns if c != "gps_week")         # every quantity carries its unit
    assert df.shape == (50, 5 + 3 + 3 + 3 + 3)
    assert np.allclose(df["lat[deg]"], np.degrees(tr.lat), atol=1e-10)
    assert np.allclose(df["lon[deg]"], np.degrees(tr.lon), atol=1e-10)
    assert np.allclose(df["yaw[deg]"], np.degrees(tr.euler[:, 2]), rtol=1e-6)
    assert np.allclose(df["gyro_bias_x[deg/h]"], 10.0, rtol=1e-6)       # rad/s -> deg/h at the edge
    assert (df["gps_week"] == 2000).all()


def test_kml_is_a_kml22_linestring_lon_lat_h(tmp_path):
    tr = _traj()
    export(tr, "kml", tmp_path / "x.kml", name="flight <1>")
    root = etree.parse(str(tmp_path / "x.kml")).getroot()
    assert root.tag == f"{{{KML_NS}}}kml"
    ns = {"k": KML_NS}
    assert root.findtext("k:Document/k:name", namespaces=ns) == "flight <1>"     # escaped, parsed back
    coords = root.findtext("k:Document/k:Placemark/k:LineString/k:coordinates", namespaces=ns).split()
    assert len(coords) == 50
    lon, lat, h = map(float, coords[7].split(","))
    assert (lon, lat) == pytest.approx((np.degrees(tr.lon[7]), np.degrees(tr.lat[7])), abs=1e-9)
    assert h == pytest.approx(tr.h[7], abs=1e-3)
    assert root.findtext("k:Document/k:Placemark/k:LineString/k:altitudeMode", namespaces=ns) == "absolute"


def test_gpx_is_gpx11_with_utc_times(tmp_path):
    tr = _traj(week=2000, t0=3600.0)
    export(tr, "gpx", tmp_path / "x.gpx")
    root = etree.parse(str(tmp_path / "x.gpx")).getroot()
    assert root.tag == f"{{{GPX_NS}}}gpx" and root.get("version") == "1.1" and root.get("creator")
    pts = root.findall(f"{{{GPX_NS}}}trk/{{{GPX_NS}}}trkseg/{{{GPX_NS}}}trkpt")
    assert len(pts) == 50
    assert float(pts[3].get("lat")) == pytest.approx(np.degrees(tr.lat[3]), abs=1e-9)
    assert float(pts[3].get("lon")) == pytest.approx(np.degrees(tr.lon[3]), abs=1e-9)
    # GPS week 2000 + 3600.3 s = 2018-05-06 01:00:00.3 GPS; UTC = GPS - 18 leap seconds
    want = datetime(1980, 1, 6, tzinfo=timezone.utc) + timedelta(weeks=2000, seconds=3600.3 - 18)
    got = pts[3].findtext(f"{{{GPX_NS}}}time")
    assert got == want.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z" == "2018-05-06T00:59:42.300Z"
    # no GPS week (boot time): no <time>, which GPX 1.1 allows
    export(_traj(week=0), "gpx", tmp_path / "y.gpx")
    assert b"<time>" not in (tmp_path / "y.gpx").read_bytes()


def test_geojson_linestring_longitude_first(tmp_path):
    tr = _traj()
    export(tr, "geojson", tmp_path / "x.geojson")
    fc = json.loads((tmp_path / "x.geojson").read_text())
    assert fc["type"] == "FeatureCollection"
    f = fc["features"][0]
    assert f["geometry"]["type"] == "LineString"
    c = np.array(f["geometry"]["coordinates"])
    assert c.shape == (50, 3)
    assert np.allclose(c[:, 0], np.degrees(tr.lon), atol=1e-9) and np.allclose(c[:, 1], np.degrees(tr.lat), atol=1e-9)
    p = f["properties"]
    assert p["gps_week"] == 2000 and p["count"] == 50 and len(p["coordTimes"]) == 50 and len(p["t_gps_sow"]) == 50


def test_decimation_and_cli(tmp_path):
    tr = _traj(n=100)              # 10 Hz over 10 s
    write_nav(tmp_path / "r.nav", tr)
    r = subprocess.run([sys.executable, "-m", "fusion.cli", "export", str(tmp_path / "r.nav"), "--format", "kml",
                        "--rate", "1", "--out", str(tmp_path / "r.kml")], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    root = etree.parse(str(tmp_path / "r.kml")).getroot()
    assert len(root.findtext(f".//{{{KML_NS}}}coordinates").split()) == 10
    bad = subprocess.run([sys.executable, "-m", "fusion.cli", "export", str(tmp_path / "none.nav"), "--format",
                          "csv", "--out", str(tmp_path / "n.csv")], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 2 and "none.nav" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "n.csv").exists()


def test_std_file_header_reads_with_pandas(tmp_path):
    from fusion.io.navfile import write_std
    from fusion.report import read_companion
    k = 7
    std = np.tile(np.r_[np.full(3, 0.5), np.full(3, 0.1), np.full(3, np.radians(1.0)),
                        np.full(3, np.radians(2.0) / 3600), np.full(3, 1e-4), np.full(6, 1e-4)], (k, 1))
    x = np.tile(np.r_[np.full(3, np.radians(5.0) / 3600), np.full(3, 2e-3), np.full(6, 3e-4)], (k, 1))
    write_nav(tmp_path / "e.nav", _traj(n=k))
    write_std(tmp_path / "e_std.txt", np.arange(k) * 0.1, std, x, {"gnss_pos": 3}, {"gnss_pos": 1})
    df = pd.read_csv(tmp_path / "e_std.txt", sep=r"\s+", comment="#")
    assert df.shape == (k, 34)
    assert list(df.columns[:4]) == ["t[s]", "pos_std_N[m]", "pos_std_E[m]", "pos_std_D[m]"]
    assert np.allclose(df["att_std_yaw[deg]"], 1.0) and np.allclose(df["bg_x[deg/h]"], 5.0)
    assert np.allclose(df["ba_z[mGal]"], 200.0) and np.allclose(df["sa_std_z[ppm]"], 100.0)
    assert np.allclose(df["bg_std_y[deg/h]"], 2.0)
    comp, notes = read_companion(tmp_path / "e.nav")                      # fusion report still reads it
    assert not notes and np.allclose(comp["gyro_bias"], np.radians(5.0) / 3600)


def test_to_dataframe_and_missing_pandas(monkeypatch):
    df = _traj().to_dataframe()
    assert df["gps_week"].dtype == np.int64 and "pos_std_N[m]" in df.columns and len(df) == 50
    monkeypatch.setitem(sys.modules, "pandas", None)            # pandas not installed: a clear message
    with pytest.raises(ImportError, match="pip install pandas"):
        _traj().to_dataframe()


def test_nav_round_trip_through_export(tmp_path):
    tr = _traj()
    write_nav(tmp_path / "a.nav", tr)
    export(tmp_path / "a.nav", "csv", tmp_path / "a.csv")
    df = pd.read_csv(tmp_path / "a.csv")
    back = read_nav(tmp_path / "a.nav")
    assert np.allclose(df["t_gps_sow[s]"], back.t) and np.allclose(df["h[m]"], back.h, atol=1e-4)


def test_csv_of_a_filter_result_carries_its_companion(tmp_path):
    """`fusion filter` writes OUT_std.txt beside the .nav: the CSV export carries its std and
    sensor errors, each epoch with the companion's last row at or before it."""
    from fusion.pipeline import run_filter
    cfg = ROOT / "data" / "sample_flight" / "config.yaml"
    res = run_filter(cfg, tmp_path / "f.nav", quiet=True)
    export(tmp_path / "f.nav", "csv", tmp_path / "f.csv", rate=1.0)
    df = pd.read_csv(tmp_path / "f.csv")
    std = pd.read_csv(tmp_path / "f_std.txt", sep=r"\s+", comment="#")
    assert "pos_std_N[m]" in df.columns and "accel_scale_z[ppm]" in df.columns
    ts = std["t[s]"].to_numpy()
    k = np.clip(np.searchsorted(ts, df["t_gps_sow[s]"].to_numpy() + 1e-9, side="right") - 1, 0, None)
    assert np.allclose(df["pos_std_E[m]"], std["pos_std_E[m]"].to_numpy()[k], rtol=1e-5)
    assert np.allclose(df["gyro_bias_z[deg/h]"], std["bg_z[deg/h]"].to_numpy()[k], rtol=1e-5)
    assert len(res.t) > len(df) > 10
