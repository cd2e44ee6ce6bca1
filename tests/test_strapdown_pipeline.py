"""``fusion navigate`` end to end: KF-GINS config + i2Nav IMU file in, ``.nav`` out, and
the free-inertial accuracy on the clean synthetic A15 drive (slow)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fusion import earth
from fusion import strapdown as sd
from fusion.attitude import euler_to_dcm
from fusion.io import i2nav
from fusion.types import ImuData

from datapaths import shared_path

ROOT = Path(__file__).resolve().parents[1]
LAT, LON, H = np.deg2rad(30.4447873701), np.deg2rad(114.4718632047), 20.899
DEG_H = np.pi / 180 / 3600


def drive_imu(t0: float, n: int, dt: float, yaw: float) -> ImuData:
    """Exact increments: 2 s at rest on the rotating Earth, then a constant forward
    specific-force pulse (approximate motion; both runs below see the same data)."""
    st = sd.StrapdownState.from_nav(t0, LAT, LON, H, np.zeros(3), [0.0, 0.0, yaw])
    R_be = st.R_eb.T
    w_b = R_be @ earth.W_IE_E
    f_b = -R_be @ earth.gravity_ecef(st.p_e)
    t = t0 + dt * np.arange(1, n + 1)
    dvel = np.tile(f_b * dt, (n, 1))
    dvel[t > t0 + 2.0, 0] += 0.5 * dt
    return ImuData(t, np.tile(w_b * dt, (n, 1)), dvel, None, t0)


def write_config(path: Path, imu_file: Path, start: float, end: float, yaw_deg: float, extra: str = "") -> None:
    path.write_text(f"""imupath: "{imu_file.name}"
imudatalen: 7
imudatarate: 200
starttime: {start}
endtime: {end}
initpos: [ {np.rad2deg(LAT):.11f}, {np.rad2deg(LON):.11f}, {H} ]
initvel: [ 0.0, 0.0, 0.0 ]
initatt: [ 0.0, 0.0, {yaw_deg} ]
initposstd: [ 0.005, 0.004, 0.008 ]
initvelstd: [ 0.003, 0.004, 0.004 ]
initattstd: [ 0.003, 0.003, 0.023 ]
imunoise:
  arw: 0.003
  vrw: 0.03
  gbstd: 0.027
  abstd: 15.0
  gsstd: 300.0
  asstd: 300.0
  corrtime: 4.0
gravity: grs80
{extra}""")


def test_pipeline_matches_library_and_window(tmp_path, capsys):
    """The command reads the config's window (start, end], starts from its initial state and
    writes the same trajectory as fusion.strapdown.navigate (to the .nav text precision);
    it prints one line with the sample count, throughput and output path."""
    from fusion.pipeline import navigate

    t0, dt, n, yaw = 456250.0, 0.005, 3000, 185.70235133
    imu = drive_imu(t0, n, dt, np.deg2rad(yaw))
    i2nav.write_imu(tmp_path / "imu.txt", imu)
    start, end = 456250.5, 456264.0
    write_config(tmp_path / "run.yaml", tmp_path / "imu.txt", start, end, yaw)
    out = tmp_path / "out.nav"
    navigate(tmp_path / "run.yaml", out)
    line = capsys.readouterr().out.strip().splitlines()
    assert len(line) == 1 and "2700 IMU samples" in line[0] and str(out) in line[0]
    nav = i2nav.read_nav(out)
    assert nav.t[0] == pytest.approx(start + dt) and nav.t[-1] == pytest.approx(end)
    assert len(nav.t) == 2700
    # the library on the file's own numbers
    imu_f = i2nav.read_imu(tmp_path / "imu.txt", 7, 200)
    ref = sd.navigate(imu_f.slice(start, end), dict(t0=start, lat=LAT, lon=LON, h=H, v_n=np.zeros(3),
                                                   euler=[0.0, 0.0, np.deg2rad(yaw)]), gravity_model="grs80")
    assert np.abs(nav.lat - ref.lat).max() * earth.A < 1e-5
    assert np.abs(nav.lon - ref.lon).max() * earth.A < 1e-5
    assert np.abs(nav.h - ref.h).max() < 1e-5
    assert np.abs(nav.vel_n - ref.vel_n).max() < 1e-6
    assert nav.vel_n[-1, 0] == pytest.approx(0.5 * 12.0 * np.cos(np.deg2rad(yaw)), rel=1e-3)

    navigate(tmp_path / "run.yaml", tmp_path / "quiet.nav", quiet=True)
    assert capsys.readouterr().out == ""


def test_pipeline_removes_initial_imu_errors(tmp_path):
    """The config's initial gyro/accel bias and scale estimates are removed from the IMU
    (as KF-GINS does): a biased, scaled file with matching estimates navigates like the
    clean one."""
    from fusion.pipeline import navigate

    t0, dt, n, yaw = 1000.0, 0.005, 2000, 30.0
    imu = drive_imu(t0, n, dt, np.deg2rad(yaw))
    bg, ba = np.array([100.0, -50.0, 20.0]), np.array([500.0, 300.0, -200.0])   # deg/h, mGal
    sg, sa = np.array([1000.0, -500.0, 200.0]), np.array([-300.0, 800.0, 100.0])  # ppm
    bad = ImuData(imu.t, imu.dtheta * (1 + sg * 1e-6) + bg * DEG_H * dt,
                  imu.dvel * (1 + sa * 1e-6) + ba * 1e-5 * dt, None, imu.t0)
    i2nav.write_imu(tmp_path / "clean.txt", imu)
    i2nav.write_imu(tmp_path / "bad.txt", bad)
    fmt = lambda v: "[ " + ", ".join(f"{x:g}" for x in v) + " ]"  # noqa: E731
    write_config(tmp_path / "clean.yaml", tmp_path / "clean.txt", t0, -1, yaw)
    write_config(tmp_path / "bad.yaml", tmp_path / "bad.txt", t0, -1, yaw,
                 f"initgyrbias: {fmt(bg)}\ninitaccbias: {fmt(ba)}\ninitgyrscale: {fmt(sg)}\n"
                 f"initaccscale: {fmt(sa)}\n")
    a = navigate(tmp_path / "clean.yaml", tmp_path / "clean.nav", quiet=True)
    b = navigate(tmp_path / "bad.yaml", tmp_path / "bad.nav", quiet=True)
    assert len(a.t) == n
    assert np.abs(a.lat - b.lat).max() * earth.A < 1e-6
    assert np.abs(a.vel_n - b.vel_n).max() < 1e-6
    assert np.abs(a.euler - b.euler).max() < 1e-8


def test_cli_navigate(tmp_path):
    """``fusion navigate CONFIG --out OUT.nav --quiet`` through the CLI entry point."""
    from fusion.cli import main

    imu = drive_imu(200.0, 400, 0.005, 0.0)
    i2nav.write_imu(tmp_path / "imu.txt", imu)
    write_config(tmp_path / "run.yaml", tmp_path / "imu.txt", 200.0, -1, 0.0)
    assert main(["navigate", str(tmp_path / "run.yaml"), "--out", str(tmp_path / "o.nav"), "--quiet"]) == 0
    assert len(i2nav.read_nav(tmp_path / "o.nav").t) == 400
    assert main(["navigate", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "x.nav")]) == 2
    assert not (tmp_path / "x.nav").exists()


def _short_clean_a15(folder, t1):
    """The shared generator's clean A15 drive ending at ``t1`` (its plan of manoeuvres is
    drawn for that span: a shorter, equally exact drive)."""
    import importlib.util
    gen = shared_path("tools/i2nav_synth/gen_synth.py")
    spec = importlib.util.spec_from_file_location("gen_synth_short", gen)
    mod = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(gen.parent))
    try:
        spec.loader.exec_module(mod)
        mod.PROFILES["A15"] = dict(mod.PROFILES["A15"], imu_t1=t1)
        argv, sys.argv = sys.argv, ["gen_synth.py", "A15", str(folder), "--clean"]
        try:
            import contextlib
            import io
            with contextlib.redirect_stdout(io.StringIO()):
                mod.main()
        finally:
            sys.argv = argv
    finally:
        sys.path.remove(str(gen.parent))


def test_clean_a15_free_inertial_300s(tmp_path):
    """The short version of the 1200 s check below (default set): 300 s of a clean drive of
    the independent generator (120 s static, then ~170 s of driving, 0.9 km), free-inertial
    from truth.

    * With the generator's gravity (GRS80 series) the only differences are the Earth rates
      (1.5e-12 rad/s apart) and the files' rounding: < 1 mm horizontal and vertical
      (the 1200 s run: < 1 cm; KF-GINS 2.3 mm), attitude at the rounding level.
    * With WGS84 gravity (ours) the height error is the vertical channel's response to the
      gravity difference dg: dh = dg tau^2 (cosh(t / tau) - 1), tau = sqrt(R / 2g) (memo
      fig. 9's unstable vertical loop), within 10 %.
    """
    _short_clean_a15(tmp_path, 456640.0)
    imu = i2nav.read_imu(tmp_path / "Leador-A15.txt", 7, 200)
    truth = i2nav.read_nav(tmp_path / "truth.nav")
    k0 = int(np.searchsorted(truth.t, 456300.0 - 1e-7))
    init = dict(t0=truth.t[k0], lat=truth.lat[k0], lon=truth.lon[k0], h=truth.h[k0], v_n=truth.vel_n[k0],
                euler=truth.euler[k0])
    out = {}
    for gm in ("grs80", "wgs84"):
        traj = sd.navigate(imu.slice(456300.0, 456600.0), init, gravity_model=gm)
        ref = slice(k0 + 1, k0 + 1 + len(traj.t))
        np.testing.assert_allclose(truth.t[ref], traj.t, atol=1e-6)
        R_m, R_n = earth.radii(truth.lat[ref])
        dn = (traj.lat - truth.lat[ref]) * (R_m + truth.h[ref])
        de = (traj.lon - truth.lon[ref]) * (R_n + truth.h[ref]) * np.cos(truth.lat[ref])
        R = euler_to_dcm(*traj.euler[-1].T) @ euler_to_dcm(*truth.euler[ref][-1].T).T
        out[gm] = np.hypot(dn, de).max(), traj.h[-1] - truth.h[ref][-1], np.abs(R - np.eye(3)).max()
    assert out["grs80"][0] < 1e-3 and abs(out["grs80"][1]) < 1e-3 and out["grs80"][2] < 1e-7, out
    lat0, h0 = truth.lat[k0], truth.h[k0]
    dg = earth.normal_gravity(lat0, h0, "wgs84") - earth.normal_gravity(lat0, h0, "grs80")
    tau = earth.vertical_time_constant()
    T = 300.0
    dh = dg * tau ** 2 * (np.cosh(T / tau) - 1.0)       # weaker model gravity (dg < 0): the height rises
    assert abs(dg) > 1e-7
    assert -out["wgs84"][1] == pytest.approx(dh, rel=0.1), (out["wgs84"], dh)


@pytest.mark.slow
def test_clean_a15_free_inertial_1200s(tmp_path):
    """Clean synthetic A15 drive (exact kinematics, rotating WGS84, GRS80-series gravity),
    free-inertial from truth at 456300 s: < 1 cm horizontal over the first 1200 s
    (KF-GINS: 2.3 mm). Regenerates the drive with the shared generator."""
    gen = shared_path("tools/i2nav_synth/gen_synth.py")
    subprocess.run([sys.executable, str(gen), "A15", str(tmp_path), "--clean"], check=True,
                   stdout=subprocess.DEVNULL)
    imu = i2nav.read_imu(tmp_path / "Leador-A15.txt", 7, 200)
    truth = i2nav.read_nav(tmp_path / "truth.nav")
    k0 = int(np.searchsorted(truth.t, 456300.0 - 1e-7))
    init = dict(t0=truth.t[k0], lat=truth.lat[k0], lon=truth.lon[k0], h=truth.h[k0], v_n=truth.vel_n[k0],
                euler=truth.euler[k0])
    traj = sd.navigate(imu.slice(456300.0, 457500.0), init, gravity_model="grs80")
    ref = slice(k0 + 1, k0 + 1 + len(traj.t))
    np.testing.assert_allclose(truth.t[ref], traj.t, atol=1e-6)
    R_m, R_n = earth.radii(truth.lat[ref])
    dn = (traj.lat - truth.lat[ref]) * (R_m + truth.h[ref])
    de = (traj.lon - truth.lon[ref]) * (R_n + truth.h[ref]) * np.cos(truth.lat[ref])
    assert np.hypot(dn, de).max() < 0.01
    assert np.abs(traj.h - truth.h[ref]).max() < 0.01
    # attitude stays at the truth file's rounding level
    R = euler_to_dcm(*traj.euler[-1].T) @ euler_to_dcm(*truth.euler[ref][-1].T).T
    assert np.abs(R - np.eye(3)).max() < 1e-7
