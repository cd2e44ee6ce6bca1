"""The exact simulator: closed forms, kinematic consistency, strapdown validation, polar
crossing, coordinated turns, GNSS lever arm, standstills and the CLI."""
from __future__ import annotations

import numpy as np
import pytest

from fusion import earth
from fusion.attitude import euler_to_dcm
from fusion.simulate import (EcefKinematics, NedKinematics, ProfileBuilder, antenna, exact_imu,
                             exact_increments, gnss_fixes, make_kinematics, polar_crossing, simulate,
                             truth_trajectory)

D2R = np.pi / 180.0


@pytest.fixture(scope="module")
def flight_kin():
    return make_kinematics("flight")


@pytest.fixture(scope="module")
def car_kin():
    return make_kinematics("car")


def _fd4(f, t, h):
    """Fourth-order central difference of f at t."""
    return (-f(t + 2 * h) + 8 * f(t + h) - 8 * f(t - h) + f(t - 2 * h)) / (12 * h)


# --- exact IMU at rest ------------------------------------------------------------------------
@pytest.mark.parametrize("model", ["wgs84", "grs80", "zonal"])
def test_static_imu_equals_closed_form(model):
    """At rest: w_ib_b = R_be w_ie_e and f_b = -R_be g_e, to 1e-14 relative (measured ~1e-16)."""
    lat, lon, h = 45.3 * D2R, 7.1 * D2R, 250.0
    roll, pitch, yaw = -2.0 * D2R, 3.0 * D2R, 40.0 * D2R
    b = ProfileBuilder(lat, lon, h, yaw, pitch0=pitch, roll0=roll).hold(10.0)
    imu = exact_imu(NedKinematics(b.profile()), rate=100.0, gravity_model=model)
    R_be = (earth.rot_ne(lat, lon).T @ euler_to_dcm(roll, pitch, yaw)).T
    p_e = earth.geodetic_to_ecef(lat, lon, h)
    w_ref = R_be @ earth.W_IE_E * 0.01
    f_ref = -R_be @ earth.gravity_ecef(p_e, model) * 0.01
    assert len(imu) == 1000
    assert np.max(np.abs(imu.dtheta - w_ref)) < 1e-14 * np.linalg.norm(w_ref)
    assert np.max(np.abs(imu.dvel - f_ref)) < 1e-14 * np.linalg.norm(f_ref)

    # the same through the general ECEF entry point
    R_eb = R_be.T
    kin = EcefKinematics(lambda t: np.tile(p_e, (len(t), 1)), lambda t: np.zeros((len(t), 3)),
                         lambda t: np.zeros((len(t), 3)), lambda t: np.tile(R_eb, (len(t), 1, 1)),
                         lambda t: np.zeros((len(t), 3)), duration=1.0)
    imu2 = exact_imu(kin, rate=100.0, gravity_model=model)
    assert np.max(np.abs(imu2.dtheta - w_ref)) < 1e-14 * np.linalg.norm(w_ref)
    assert np.max(np.abs(imu2.dvel - f_ref)) < 1e-14 * np.linalg.norm(f_ref)


def test_quadrature_converged(flight_kin):
    """5-node Gauss-Legendre increments equal 8-node ones to ~1e-14 of the signal."""
    for t0 in (60.0, 300.0, 860.0):        # taxi turns, a cruise roll-in, the landing turn
        _, th5, dv5 = exact_increments(flight_kin, 200.0, n=2000, t_start=t0, nodes=5)
        _, th8, dv8 = exact_increments(flight_kin, 200.0, n=2000, t_start=t0, nodes=8)
        assert np.max(np.abs(th5 - th8)) < 1e-13 * np.max(np.abs(th8))
        assert np.max(np.abs(dv5 - dv8)) < 1e-13 * np.max(np.abs(dv8))


# --- kinematic consistency --------------------------------------------------------------------
def _check_kinematics(kin, t):
    st = kin.state(t)
    a_fd = _fd4(lambda x: kin.state(x).v_e, t, 1e-3)
    v_fd = _fd4(lambda x: kin.state(x).p_e, t, 1e-2)
    R_fd = _fd4(lambda x: kin.state(x).R_eb, t, 1e-3)
    W = np.einsum("nji,njk->nik", st.R_eb, R_fd)              # R_be dR_eb/dt = [w_eb_b x]
    w_fd = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], -1)
    return (np.max(np.abs(st.a_e - a_fd)), np.max(np.abs(st.v_e - v_fd)), np.max(np.abs(st.w_eb_b - w_fd)),
            np.max(np.abs(W + np.swapaxes(W, 1, 2))))


def test_ned_kinematics_consistent(flight_kin):
    """a_e (analytic) = d v_e/dt, v_e = d p_e/dt (ODE), dR_eb/dt = R_eb [w_eb_b x], numerically."""
    rng = np.random.default_rng(0)
    t = np.sort(np.concatenate([rng.uniform(62.0, 930.0, 300),
                                [82.0, 224.5, 228.0, 305.0, 335.1, 463.0, 868.0]]))   # inside transitions
    da, dv, dw, skew = _check_kinematics(flight_kin, t)
    assert da < 1e-7          # m/s^2 (measured ~1e-9)
    assert dv < 1e-6          # m/s (measured 4e-7: roundoff of 6e6 m positions over 10 ms)
    assert dw < 1e-9          # rad/s
    assert skew < 1e-9


def test_polar_kinematics_consistent():
    kin = polar_crossing(roll_amp=10 * D2R)
    t = np.linspace(1.0, kin.duration - 1.0, 200)
    da, dv, dw, skew = _check_kinematics(kin, t)
    assert da < 1e-7 and dv < 2e-6 and dw < 1e-9 and skew < 1e-9


# --- validation through the strapdown --------------------------------------------------------
def _init(kin, t):
    tr = truth_trajectory(kin, np.array([t]))
    return dict(t0=t, lat=tr.lat[0], lon=tr.lon[0], h=tr.h[0], v_n=tr.vel_n[0], euler=tr.euler[0])


def test_exact_imu_through_strapdown_reproduces_truth(flight_kin):
    """10 min of take-off, climb, level-off and coordinated turns: the strapdown fed the exact
    IMU stays on the truth to < 1 cm (measured ~1e-5 m), vertical channel free."""
    from fusion import strapdown
    t0 = 180.0
    imu = exact_imu(flight_kin, 200.0, n=600 * 200, t_start=t0)
    nav = strapdown.navigate(imu, _init(flight_kin, t0), earth_model="rotating", gravity_model="wgs84",
                             vertical="free")
    tr = truth_trajectory(flight_kin, imu.t)
    assert np.allclose(nav.t, tr.t)
    err = np.linalg.norm(earth.geodetic_to_ecef(nav.lat, nav.lon, nav.h) - tr.meta["p_e"], axis=1)
    assert err.max() < 0.01
    assert np.max(np.abs(nav.vel_n - tr.vel_n)) < 1e-4
    datt = np.angle(np.exp(1j * (nav.euler - tr.euler)))
    assert np.max(np.abs(datt)) < 1e-7


def test_polar_crossing_navigates_over_the_pole():
    """Memo: an ECEF mechanization navigates across the poles. 200 km straight over the North
    Pole (rolling +-10 deg): latitude and longitude recover on the far side, error < 1 m."""
    from fusion import strapdown
    lon0 = 20 * D2R
    kin = polar_crossing(distance=200e3, speed=250.0, height=3000.0, lon0=lon0, roll_amp=10 * D2R)
    imu = exact_imu(kin, 100.0)
    nav = strapdown.navigate(imu, _init(kin, 0.0))
    tr = truth_trajectory(kin, imu.t)
    assert np.max(nav.lat) > 89.99 * D2R                       # went over the pole
    assert np.ptp(tr.h) < 0.01                                 # constant height, to mm
    err = np.linalg.norm(earth.geodetic_to_ecef(nav.lat, nav.lon, nav.h) - tr.meta["p_e"], axis=1)
    k_pole = np.argmin(np.abs(imu.t - kin.t_pole))
    assert err[k_pole] < 1.0 and err[-1] < 1.0                # measured ~2e-7 m
    # far side: longitude lon0 + 180 deg, heading south, lat/lon agree with the truth
    assert abs(np.angle(np.exp(1j * (tr.lon[-1] - lon0 - np.pi)))) < 1e-9
    assert abs(nav.lat[-1] - tr.lat[-1]) < 1e-7 and abs(np.angle(np.exp(1j * (nav.lon[-1] - tr.lon[-1])))) < 1e-5
    assert abs(abs(nav.euler[-1, 2]) - np.pi) < 1e-6


# --- segments ----------------------------------------------------------------------------------
def test_coordinated_turn(flight_kin, car_kin):
    """Level cruise turn at 3 deg/s, 110 m/s: body-y specific force ~0, tan(bank) = V psi_dot / g."""
    pr = flight_kin.profile
    t, _, dvel = exact_increments(flight_kin, 200.0, n=20 * 200, t_start=310.0)   # on the plateau
    f_b = dvel * 200.0
    tr = truth_trajectory(flight_kin, t)
    V = np.linalg.norm(tr.vel_n, axis=1)
    psi_dot = pr.angles(t).yaw_d
    a_lat = V * psi_dot
    assert np.min(np.abs(a_lat)) > 5.0                         # a real turn: 5.8 m/s^2, bank 30 deg
    assert np.max(np.abs(f_b[:, 1])) < 0.01                    # coordinated (measured 0.003)
    g = earth.normal_gravity(tr.lat, tr.h)
    assert np.max(np.abs(np.tan(tr.euler[:, 0]) / (a_lat / g) - 1.0)) < 1e-3
    # the car leans out of its turns instead: lateral specific force ~ V psi_dot
    car = car_kin
    tc = np.linspace(50.5, 55.0, 50)                           # the first 90 deg turn, 12 deg/s
    _, _, dv_car = exact_increments(car, 200.0, n=900, t_start=50.5)
    assert np.min(np.abs(dv_car[:, 1] * 200.0)) > 2.0
    assert np.all(car.profile.angles(tc).roll * car.profile.angles(tc).yaw_d <= 0)


def test_height_returns_to_field_and_profile_parts(flight_kin):
    pr = flight_kin.profile
    t = np.arange(0.0, pr.duration, 1.0)
    lat, lon, h = flight_kin.position(t)
    assert abs(h[-1] - pr.h0) < 1e-6                           # flare to touchdown exactly
    assert h.max() > pr.h0 + 700.0
    an = pr.angles(t)
    assert an.s.max() == pytest.approx(110.0)
    assert np.degrees(np.abs(an.roll)).max() > 25.0
    assert 600.0 < pr.duration < 1200.0
    from fusion.simulate import car_profile, flight_profile
    assert flight_profile(1200.0).static[-1, 1] == 1200.0        # a longer run rests at the end
    assert flight_profile(400.0).duration == 400.0 and car_profile(1300.0).duration == 1300.0


def test_gnss_lever_arm_and_errors(car_kin):
    kin = car_kin
    l_b = np.array([0.3, -0.25, -1.1])
    t = np.arange(1.0, 300.0, 1.0)
    g = gnss_fixes(kin, t, l_b)                                # error-free
    st = kin.state(t)
    p_ant = earth.geodetic_to_ecef(g.lat, g.lon, g.h)
    assert np.max(np.abs(p_ant - st.p_e - np.einsum("nij,j->ni", st.R_eb, l_b))) < 1e-6
    v_fd = _fd4(lambda x: antenna(kin, x, l_b)[4], t, 1e-2)    # derivative of the antenna position
    v_ant = np.einsum("nji,nj->ni", earth.rot_ne(g.lat, g.lon), g.vel_n)
    assert np.max(np.abs(v_ant - v_fd)) < 2e-6
    assert np.max(np.linalg.norm(v_ant - st.v_e, axis=1)) > 0.1     # the lever arm matters in turns

    # white noise of the given NED std, outages and a glitch
    t10 = np.arange(1.0, 600.0, 0.1)
    std = np.array([0.5, 0.3, 0.8])
    gl = dict(t=100.0, duration=3.0, dpos=(20.0, 0.0, 0.0), dvel=(0.0, 5.0, 0.0))
    gn = gnss_fixes(kin, t10, l_b, pos_std=std, vel_std=0.1 * std, rng=np.random.default_rng(5),
                    outages=[(200.0, 260.0)], glitches=[gl])
    g0 = gnss_fixes(kin, t10, l_b, pos_std=std, vel_std=0.1 * std, outages=[(200.0, 260.0)])
    assert len(gn) == len(t10) - 600 and not np.any((gn.t >= 200.0) & (gn.t < 260.0))
    R_m, R_n = earth.radii(g0.lat)
    dn = np.stack([(gn.lat - g0.lat) * (R_m + g0.h), (gn.lon - g0.lon) * (R_n + g0.h) * np.cos(g0.lat),
                   g0.h - gn.h], -1)
    glitch = (gn.t >= 100.0) & (gn.t < 103.0)
    assert np.allclose(np.std(dn[~glitch], axis=0) / std, 1.0, atol=0.05)
    assert np.allclose(np.std((gn.vel_n - g0.vel_n)[~glitch], axis=0) / (0.1 * std), 1.0, atol=0.05)
    assert np.mean(dn[glitch, 0]) == pytest.approx(20.0, abs=0.5)
    assert np.mean((gn.vel_n - g0.vel_n)[glitch, 1]) == pytest.approx(5.0, abs=0.1)


@pytest.mark.parametrize("name", ["flight", "car"])
def test_zero_velocity_intervals_match_rest(name, flight_kin, car_kin):
    kin = flight_kin if name == "flight" else car_kin
    st = kin.static
    assert len(st) >= 3
    t = np.arange(0.0, kin.duration, 0.02)
    s = kin.state(t)
    speed = np.linalg.norm(s.v_e, axis=1)
    rate = np.linalg.norm(s.w_eb_b, axis=1)
    inside = np.zeros(len(t), bool)
    edge = np.zeros(len(t), bool)
    near = np.zeros(len(t), bool)
    for a, b in st:
        inside |= (t >= a) & (t <= b)
        edge |= (t > a - 0.015) & (t < b + 0.015)
        near |= (t > a - 3.0) & (t < b + 3.0)
    assert np.max(speed[inside]) < 1e-12 and np.max(rate[inside]) < 1e-15
    assert np.min(speed[~edge]) > 1e-14                        # moving everywhere else
    assert np.min(speed[~near]) > 0.01                         # (smooth starts: ~u^5 at first)


# --- complete runs -------------------------------------------------------------------------------
def test_simulate_grades_and_perfect():
    fl = simulate("car", grade="tactical", seed=3, duration=60.0)
    ex = fl.meta["imu_exact"]
    assert len(fl.imu) == 12000 and fl.imu.t[0] == pytest.approx(300000.005)
    assert fl.truth.week == 2200 and np.allclose(fl.truth.t, fl.imu.t)
    bg = fl.meta["imu_errors"]["gyro_bias"]
    assert bg.shape == (12000, 3) and np.all(np.abs(bg) < 50 * D2R / 3600)
    assert 0 < np.max(np.abs(fl.imu.dtheta - ex.dtheta)) < 1e-4
    assert fl.zupt[0, 0] == pytest.approx(300000.0) and fl.zupt[0, 1] == pytest.approx(300030.0)
    p = simulate("car", grade="perfect", seed=3, duration=60.0)
    assert np.array_equal(p.imu.dtheta, p.meta["imu_exact"].dtheta)
    g0 = gnss_fixes(p.meta["kinematics"], p.gnss.t - 300000.0, p.meta["antlever"])
    assert np.array_equal(p.gnss.lat, g0.lat) and np.array_equal(p.gnss.vel_n, g0.vel_n)


def test_cli_simulate_car_perfect(tmp_path, capsys):
    """`fusion simulate --profile car --grade perfect --duration 120` writes files that read back."""
    from fusion.io import i2nav
    from fusion.io import kfgins_yaml as kfy
    from fusion.cli import main
    out = tmp_path / "car"
    assert main(["simulate", "--profile", "car", "--grade", "perfect", "--duration", "120", "--out", str(out)]) == 0
    assert "imu.txt" in capsys.readouterr().out
    cfg = kfy.load_config(out / "config.yaml")
    imu = i2nav.read_imu(cfg.imu_path, columns=cfg.imu_columns, rate=cfg.imu_rate)
    assert len(imu) == 120 * 200
    gnss = i2nav.read_gnss(cfg.gnss_path)
    assert len(gnss) == 120 and gnss.vel_n is not None
    truth = i2nav.read_nav(out / "truth.nav")
    assert len(truth) == len(imu) and truth.t[0] == pytest.approx(cfg.start_time)
    assert np.allclose([truth.lat[0], truth.lon[0]], cfg.init_pos[:2], atol=1e-11)
    assert truth.h[0] == pytest.approx(cfg.init_pos[2], abs=1e-4)
    assert np.allclose(truth.vel_n[0], cfg.init_vel, atol=1e-6)
    assert np.allclose(truth.euler[0], cfg.init_att, atol=1e-9)
    assert np.allclose(cfg.antlever, [0.30, -0.25, -1.10])
    err = np.loadtxt(out / "imu_error_truth.txt")
    assert err.shape == (120 * 200, 7) and np.all(err[:, 1:] == 0)
    assert np.loadtxt(out / "zupt.txt", ndmin=2)[0, 1] == pytest.approx(300030.0)


@pytest.mark.slow
@pytest.mark.parametrize("profile", ["flight", "car"])
def test_written_perfect_dataset_navigates_on_truth(tmp_path, profile):
    """The whole written run (text files, config initial state) through the strapdown stays on
    truth.nav: < 1 cm over the full ~15 min flight / 10 min drive (measured ~5e-5 m)."""
    from fusion import strapdown
    from fusion.io import i2nav
    from fusion.io import kfgins_yaml as kfy
    from fusion.simulate import write_dataset
    write_dataset(tmp_path, profile=profile, grade="perfect", quiet=True)
    cfg = kfy.load_config(tmp_path / "config.yaml")
    imu = i2nav.read_imu(cfg.imu_path, columns=cfg.imu_columns, rate=cfg.imu_rate)
    truth = i2nav.read_nav(tmp_path / "truth.nav")
    init = dict(t0=cfg.start_time, lat=cfg.init_pos[0], lon=cfg.init_pos[1], h=cfg.init_pos[2],
                v_n=cfg.init_vel, euler=cfg.init_att)
    nav = strapdown.navigate(imu, init, gravity_model=cfg.gravity_model)
    assert np.allclose(nav.t, truth.t[1:])
    err = np.linalg.norm(earth.geodetic_to_ecef(nav.lat, nav.lon, nav.h)
                         - earth.geodetic_to_ecef(truth.lat[1:], truth.lon[1:], truth.h[1:]), axis=1)
    assert err.max() < 0.01
