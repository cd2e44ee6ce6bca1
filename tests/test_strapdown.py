"""The strapdown mechanization against memo physics (figs. 5, 7, 9; appendices D, E) and
closed-form motions. Every IMU here is exact, computed in closed form in the test."""
from __future__ import annotations

import numpy as np
import pytest

from fusion import earth
from fusion import strapdown as sd
from fusion.attitude import dcm_to_quat, dcm_to_rotvec, euler_to_dcm, quat_to_dcm, rotvec_to_dcm
from fusion.strapdown import _kernels as K
from fusion.types import ImuData

LAT, LON, H = np.deg2rad(45.0), np.deg2rad(10.0), 100.0


def rest_imu(state: sd.StrapdownState, n: int, dt: float) -> ImuData:
    """Exact increments of an IMU at rest at the state's true position and attitude:
    ``w_ib_b = R_be w_ie_e``, ``f_b = -R_be g_e`` (both constant, increments = rate * dt)."""
    m = state.mech
    R_be = state.R_eb.T
    p = state.p_e
    if m.earth_model == "rotating":
        w_e = np.array([0.0, 0.0, m.omega_e])
        g_e = earth.gravity_ecef(p, m.gravity_model)
    elif m.earth_model == "spherical":
        w_e = np.zeros(3)
        g_e = -m.g * m.radius ** 2 * p / np.linalg.norm(p) ** 3
    else:
        w_e = np.zeros(3)
        g_e = m.g * m.R_ne0[2]
    t = state.t + dt * np.arange(1, n + 1)
    return ImuData(t, np.tile(R_be @ w_e * dt, (n, 1)), np.tile(-R_be @ g_e * dt, (n, 1)), None, state.t)


def ned_error(traj, lat, lon, h):
    """North, east, down position errors [m] of a trajectory against a fixed point."""
    R_m, R_n = earth.radii(lat)
    return np.stack([(traj.lat - lat) * (R_m + h), (traj.lon - lon) * (R_n + h) * np.cos(lat), -(traj.h - h)], -1)


def zero_crossings(t, x):
    """Linearly interpolated times where ``x`` changes sign."""
    s = np.flatnonzero(np.sign(x[:-1]) * np.sign(x[1:]) < 0)
    return t[s] - x[s] * (t[s + 1] - t[s]) / (x[s + 1] - x[s])


# --- 1. rest on the rotating Earth ------------------------------------------------------
def test_rest_one_hour_rotating_wgs84():
    """1 h at rest, exact IMU (200 Hz), vertical held: < 1 cm horizontal, < 1e-6 rad attitude."""
    euler = np.array([0.01, -0.02, 1.0])
    st = sd.StrapdownState.from_nav(0.0, LAT, LON, H, np.zeros(3), euler, vertical="hold")
    imu = rest_imu(st, 720_000, 0.005)
    traj = sd.navigate(imu, st)
    err = ned_error(traj, LAT, LON, H)
    assert np.hypot(err[:, 0], err[:, 1]).max() < 0.01
    R_err = euler_to_dcm(*traj.euler[-1]) @ euler_to_dcm(*euler).T
    assert np.linalg.norm(dcm_to_rotvec(R_err)) < 1e-6
    assert np.abs(traj.euler - euler).max() < 1e-6


# --- 2. Schuler oscillation (memo appendix D) vs flat-Earth growth --------------------------
def test_schuler_period_spherical_and_unbounded_flat():
    """A 1e-4 rad roll error, perfect sensors, vertical held (1 s increments: the Schuler
    dynamics are slow, so dt = 1 s keeps the test fast without changing the period).

    Sphere: the east error oscillates with period 2 pi sqrt(R/g) = 84.4 min (+-1 %), bounded
    by 2 R tilt. Flat Earth: the same tilt gives an east error 0.5 g tilt t^2, unbounded.
    """
    tilt, dt = 1e-4, 1.0
    true = sd.StrapdownState.from_nav(0.0, LAT, LON, 0.0, np.zeros(3), np.zeros(3), earth_model="spherical")
    T_s = true.mech.schuler_period
    assert T_s == pytest.approx(2 * np.pi * np.sqrt(true.mech.radius / true.mech.g))
    assert T_s / 60.0 == pytest.approx(84.4, rel=0.01)           # memo: 84.4 min
    n = int(3.2 * T_s / dt)
    imu = rest_imu(true, n, dt)
    nav = sd.StrapdownState.from_nav(0.0, LAT, LON, 0.0, np.zeros(3), [tilt, 0.0, 0.0],
                                     earth_model="spherical", vertical="hold")
    traj = sd.navigate(imu, nav)
    R = true.mech.radius
    east = (traj.lon - LON) * R * np.cos(LAT)
    north = (traj.lat - LAT) * R
    # bounded: -R tilt (1 - cos w t) for a roll error; the east velocity error is the sine
    assert np.abs(east).max() < 2.0 * R * tilt * 1.02
    assert np.abs(east).max() > 2.0 * R * tilt * 0.98
    assert np.abs(north).max() < 1e-3 * R * tilt
    ve = traj.vel_n[:, 1]
    zc = zero_crossings(traj.t, ve)
    assert len(zc) >= 5                                            # >= 2 full periods
    period = 2.0 * np.mean(np.diff(zc))
    assert period == pytest.approx(T_s, rel=0.01)
    assert period / 60.0 == pytest.approx(84.4, rel=0.01)

    # flat Earth, same tilt: east error grows as 0.5 g tilt t^2 (no Schuler feedback)
    true_f = sd.StrapdownState.from_nav(0.0, LAT, LON, 0.0, np.zeros(3), np.zeros(3), earth_model="flat")
    nav_f = sd.StrapdownState.from_nav(0.0, LAT, LON, 0.0, np.zeros(3), [tilt, 0.0, 0.0],
                                       earth_model="flat", vertical="hold")
    _, out = sd.propagate(nav_f, rest_imu(true_f, n, dt))
    x_ned = (out.p_e - nav_f.mech.origin_e) @ nav_f.mech.R_ne0.T
    expected = 0.5 * nav_f.mech.g * np.sin(tilt) * out.t ** 2
    assert np.abs(x_ned[:, 1]) == pytest.approx(expected, rel=1e-6, abs=1e-6)
    k = np.searchsorted(out.t, 600.0)
    assert abs(x_ned[k, 1]) == pytest.approx(0.5 * 9.8062 * 1e-4 * 600.0 ** 2, rel=1e-3)   # 176.5 m
    assert abs(x_ned[-1, 1]) > 100 * np.abs(east).max()           # unbounded vs Schuler-bounded


# --- 3. vertical channel ---------------------------------------------------------------
def test_vertical_channel_diverges_with_time_constant():
    """Rotating WGS84, at rest, exact IMU, free vertical: a +1 m height error grows as
    cosh(t / tau), tau = sqrt(R / 2g) ~ 570 s (earth.vertical_time_constant), +-5 %."""
    from scipy.optimize import curve_fit

    dt = 0.05
    true = sd.StrapdownState.from_nav(0.0, LAT, LON, H, np.zeros(3), np.zeros(3))
    n = int(2000.0 / dt)
    nav = sd.StrapdownState.from_nav(0.0, LAT, LON, H + 1.0, np.zeros(3), np.zeros(3))
    traj = sd.navigate(rest_imu(true, n, dt), nav)
    dh = traj.h - H
    tau = earth.vertical_time_constant()
    assert tau == pytest.approx(570.0, rel=0.01)
    (a, tau_fit), _ = curve_fit(lambda t, a, tau: a * np.cosh(t / tau), traj.t, dh, p0=(1.0, 500.0))
    assert a == pytest.approx(1.0, rel=0.01)
    assert tau_fit == pytest.approx(tau, rel=0.05)
    assert dh[-1] == pytest.approx(np.cosh(2000.0 / tau), rel=0.05)   # ~16 m after 2000 s


# --- 4. heading error and acceleration (memo eq. 3) ------------------------------------
def test_heading_error_needs_acceleration_flat():
    """Flat Earth: at constant velocity a heading error causes no position error; a
    forward acceleration giving dV causes a cross-track velocity error dpsi * dV."""
    dpsi, v0, dt = 1e-3, 10.0, 0.01
    nav = sd.StrapdownState.from_nav(0.0, LAT, LON, 0.0, [v0, 0.0, 0.0], [0.0, 0.0, dpsi], earth_model="flat")
    g0 = nav.mech.g
    # true: level, heading north, 60 s cruise then 10 s at 1 m/s^2 forward (dV = 10 m/s)
    n1, n2, acc = 6000, 1000, 1.0
    f_b = np.vstack([np.tile([0.0, 0.0, -g0], (n1, 1)), np.tile([acc, 0.0, -g0], (n2, 1))])
    t = dt * np.arange(1, n1 + n2 + 1)
    imu = ImuData(t, np.zeros((n1 + n2, 3)), f_b * dt, None, 0.0)
    _, out = sd.propagate(nav, imu)
    x = (out.p_e - nav.mech.origin_e) @ nav.mech.R_ne0.T
    v = out.v_e @ nav.mech.R_ne0.T
    true_north = v0 * t + 0.5 * acc * np.clip(t - 60.0, 0, None) ** 2
    cruise = t <= 60.0 + 1e-9
    assert np.abs(x[cruise, 0] - true_north[cruise]).max() < 1e-6
    assert np.abs(x[cruise, 1]).max() < 1e-6
    dV = acc * 10.0
    assert v[-1, 1] == pytest.approx(dpsi * dV, rel=0.01)         # eq. (3): delta V_E = dpsi dV_N
    assert v[-1, 0] == pytest.approx(v0 + dV, rel=1e-6)


# --- 5. kernel checks ------------------------------------------------------------------
def coning_imu(alpha, w, dt, n):
    """Exact increments of the classic coning motion ``R(t) = exp([alpha u(t) x])``,
    ``u = (0, cos wt, sin wt)``: ``w_b = (-2 w sin^2(alpha/2), -w sin(alpha) sin wt,
    w sin(alpha) cos wt)``."""
    t = dt * np.arange(n + 1)
    dth = np.stack([np.full(n, -2 * w * np.sin(alpha / 2) ** 2 * dt),
                    np.sin(alpha) * np.diff(np.cos(w * t)),
                    np.sin(alpha) * np.diff(np.sin(w * t))], -1)
    return t, dth


def test_coning_correction_reduces_drift():
    """Classic coning, half-angle 1 deg at 5 Hz, 200 Hz increments, 60 s. Without the
    coning term the attitude drifts at the classic rate
    ``w sin^2(a) / 2 (1 - sin(w dt)/(w dt))`` (1 %); the two-sample term leaves
    ``a^2 w (w dt)^4 / 60`` (10 %), 200x less."""
    alpha, w, dt, n = np.deg2rad(1.0), 2 * np.pi * 5.0, 0.005, 12_000
    t, dth = coning_imu(alpha, w, dt, n)
    imu = ImuData(t[1:], dth, np.zeros_like(dth), None, 0.0)
    R_true = rotvec_to_dcm(alpha * np.array([0.0, np.cos(w * t[-1]), np.sin(w * t[-1])]))
    R0 = rotvec_to_dcm(alpha * np.array([0.0, 1.0, 0.0]))
    rate = {}
    for corr in ("none", "two-sample", "savage"):
        st = sd.StrapdownState(0.0, np.array([1e7, 0.0, 0.0]), np.zeros(3), dcm_to_quat(R0),
                               mech=sd.Mechanization(earth_model="flat", g=0.0, corrections=corr))
        end, _ = sd.propagate(st, imu, store=False)
        rate[corr] = np.linalg.norm(dcm_to_rotvec(quat_to_dcm(end.q_eb) @ R_true.T)) / t[-1]
    x = w * dt
    assert rate["none"] == pytest.approx(0.5 * w * np.sin(alpha) ** 2 * (1 - np.sin(x) / x), rel=0.01)
    assert rate["two-sample"] == pytest.approx(alpha ** 2 * w * x ** 4 / 60.0, rel=0.1)
    assert rate["none"] / rate["two-sample"] > 100.0
    assert rate["savage"] == rate["two-sample"]          # the attitude algorithm is the same


def test_rotation_compensation_exact_for_constant_rate():
    """Constant body rate and constant body specific force, no gravity: the velocity is
    ``[t I + (1-cos wt)/w^2 K + (t - sin(wt)/w)/w^2 K^2] R0 f`` (K = [w x] in body).
    Savage's exact rotation compensation reproduces it to 1e-9 m/s; the first-order one
    (KF-GINS) does not (error ~ (w dt)^2 / 6 per step)."""
    w_b = np.array([0.3, -0.5, 1.0])
    f_b = np.array([2.0, 1.0, -3.0])
    dt, n = 0.01, 1000
    T = dt * n
    imu = ImuData(dt * np.arange(1, n + 1), np.tile(w_b * dt, (n, 1)), np.tile(f_b * dt, (n, 1)), None, 0.0)
    wn = np.linalg.norm(w_b)
    Kb = np.array([[0, -w_b[2], w_b[1]], [w_b[2], 0, -w_b[0]], [-w_b[1], w_b[0], 0]])
    v_true = (T * np.eye(3) + (1 - np.cos(wn * T)) / wn ** 2 * Kb + (T - np.sin(wn * T) / wn) / wn ** 2 * Kb @ Kb) @ f_b
    errs = {}
    for corr in ("two-sample", "savage"):
        st = sd.StrapdownState(0.0, np.array([1e7, 0.0, 0.0]), np.zeros(3), np.array([1.0, 0, 0, 0]),
                               mech=sd.Mechanization(earth_model="flat", g=0.0, corrections=corr))
        end, _ = sd.propagate(st, imu, store=False)
        errs[corr] = np.linalg.norm(end.v_e - v_true)
        assert np.linalg.norm(dcm_to_rotvec(quat_to_dcm(end.q_eb).T @ rotvec_to_dcm(w_b * T))) < 1e-12
    assert errs["savage"] < 1e-9
    assert errs["two-sample"] > 1e-6


def test_kernel_gravity_matches_earth():
    """The numba gravity kernels reproduce earth.gravity_ecef to < 1e-12 m/s^2 near the
    Earth (all three models), and the exact normal-gravity formula at the true geodetic
    point everywhere up to GNSS heights."""
    rng = np.random.default_rng(7)
    n = 5000
    lat = rng.uniform(-np.pi / 2, np.pi / 2, n)
    lat[:4] = [np.pi / 2, -np.pi / 2, 0.0, 1e-9]
    lon = rng.uniform(-np.pi, np.pi, n)
    h = rng.uniform(-500.0, 20_000.0, n)
    p = earth.geodetic_to_ecef(lat, lon, h)
    for model in earth.GRAVITY_MODELS:
        assert np.abs(sd.gravity(p, model) - earth.gravity_ecef(p, model)).max() < 1e-12, model
    h_hi = rng.uniform(0.0, 2.5e7, n)
    p_hi = earth.geodetic_to_ecef(lat, lon, h_hi)
    down = earth.rot_ne(lat, lon)[..., 2, :]
    for model in ("wgs84", "grs80"):
        exact = earth.normal_gravity(lat, h_hi, model)[:, None] * down
        assert np.abs(sd.gravity(p_hi, model) - exact).max() < 1e-12, model
    assert np.abs(sd.gravity(p_hi, "zonal") - earth.gravity_ecef(p_hi, "zonal")).max() < 1e-12


def test_kernel_geodetic_matches_earth():
    """Kernel ECEF -> geodetic agrees with earth.ecef_to_geodetic (< 1e-6 m) from -1 km to
    20 km, and returns the generating point (< 1e-6 m, 1e-14 rad) up to GNSS orbits
    (where a one-step closed form such as pymap3d's drifts), poles included."""
    rng = np.random.default_rng(3)
    n = 5000
    lat = rng.uniform(-np.pi / 2, np.pi / 2, n)
    lat[:3] = [np.pi / 2, -np.pi / 2, 0.0]
    lon = rng.uniform(-np.pi, np.pi, n)
    h = rng.uniform(-1000.0, 20_000.0, n)
    p = earth.geodetic_to_ecef(lat, lon, h)
    la, lo, hh = sd.geodetic(p)
    la2, lo2, hh2 = earth.ecef_to_geodetic(p)
    r = earth.A + 20_000.0
    assert np.abs(la - la2).max() * r < 1e-6
    assert np.abs(hh - hh2).max() < 1e-6
    dlon = np.abs(np.angle(np.exp(1j * (lo - lo2))))
    assert (dlon * r * np.cos(lat)).max() < 1e-6
    h_hi = rng.uniform(-1000.0, 2.5e7, n)
    p_hi = earth.geodetic_to_ecef(lat, lon, h_hi)
    la, lo, hh = sd.geodetic(p_hi)
    assert np.abs(la - lat).max() < 1e-14
    assert np.abs(hh - h_hi).max() < 1e-6
    assert np.linalg.norm(earth.geodetic_to_ecef(la, lo, hh) - p_hi, axis=-1).max() < 1e-6


def test_chunked_propagation_equals_one_pass():
    """Propagating in 1 s chunks (as a filter does between measurements) equals the single
    pass: the previous increments travel in the state (only the sub-ulp position
    compensation restarts at a chunk boundary)."""
    alpha, w, dt, n = np.deg2rad(2.0), 2 * np.pi * 0.5, 0.005, 4000
    t, dth = coning_imu(alpha, w, dt, n)
    dvl = np.tile([0.01, 0.0, -9.8 * dt], (n, 1)) + 1e-3 * np.sin(t[1:, None] * [1.0, 2.0, 3.0])
    imu = ImuData(t[1:] + 100.0, dth, dvl, None, 100.0)
    st = sd.StrapdownState.from_nav(100.0, LAT, LON, H, [3.0, 1.0, 0.0], [0.1, 0.2, 0.3])
    one, out1 = sd.propagate(st, imu)
    cur = st
    for k in range(0, n, 200):
        cur, _ = sd.propagate(cur, ImuData(imu.t[k:k + 200], dth[k:k + 200], dvl[k:k + 200]))
    assert cur.t == one.t
    assert np.abs(cur.p_e - one.p_e).max() < 1e-8
    assert np.abs(cur.v_e - one.v_e).max() < 1e-11
    assert np.abs(cur.q_eb - one.q_eb).max() < 1e-14
    np.testing.assert_array_equal(out1.p_e[-1], one.p_e)


def test_state_round_trip_and_partial_interval():
    """from_nav -> nav returns the initial values for all three models; a state time inside
    the first IMU interval uses the matching fraction of its increments."""
    for model in sd.EARTH_MODELS:
        st = sd.StrapdownState.from_nav(5.0, LAT, LON, H, [1.0, 2.0, 3.0], [0.1, -0.2, 2.5], earth_model=model)
        lat, lon, h, v_n, eul = st.nav()
        assert (lat, lon) == (pytest.approx(LAT, abs=1e-15), pytest.approx(LON, abs=1e-15))
        assert h == pytest.approx(H, abs=1e-8)
        np.testing.assert_allclose(v_n, [1.0, 2.0, 3.0], atol=1e-14)
        np.testing.assert_allclose(eul, [0.1, -0.2, 2.5], atol=1e-14)
    # rest, rotating Earth: start 0.002 s into a 0.005 s interval
    st = sd.StrapdownState.from_nav(0.0, LAT, LON, H, np.zeros(3), np.zeros(3))
    imu = rest_imu(st, 100, 0.005)
    late = sd.StrapdownState.from_nav(0.002, LAT, LON, H, np.zeros(3), np.zeros(3))
    end, _ = sd.propagate(late, ImuData(imu.t, imu.dtheta, imu.dvel, None, 0.0))
    # with the fraction applied the vehicle stays at rest (< 1 um/s); the whole first
    # increment over 0.003 s would leave 0.002 s * g = 2 cm/s
    assert np.abs(end.nav()[3]).max() < 1e-6


def test_flat_model_reports_tangent_plane():
    """Flat Earth: positions map through the start's tangent plane (pymap3d.ned2geodetic),
    velocity and attitude stay in the fixed start NED."""
    import pymap3d

    st = sd.StrapdownState.from_nav(0.0, LAT, LON, H, [10.0, -5.0, 0.0], [0.0, 0.0, 0.3], earth_model="flat")
    g0 = st.mech.g
    n, dt = 1000, 0.1
    R_bn = euler_to_dcm(0.0, 0.0, 0.3).T
    imu = ImuData(dt * np.arange(1, n + 1), np.zeros((n, 3)), np.tile(R_bn @ [0, 0, -g0] * dt, (n, 1)), None, 0.0)
    traj = sd.navigate(imu, st)
    lat, lon, h = pymap3d.ned2geodetic(10.0 * traj.t, -5.0 * traj.t, 0.0, LAT, LON, H, deg=False)
    assert np.abs(traj.lat - lat).max() * earth.A < 1e-6
    assert np.abs(traj.lon - lon).max() * earth.A < 1e-6
    assert np.abs(traj.h - h).max() < 1e-6
    np.testing.assert_allclose(traj.vel_n, np.tile([10.0, -5.0, 0.0], (n, 1)), atol=1e-9)
    np.testing.assert_allclose(traj.euler[:, 2], 0.3, atol=1e-12)


def test_bad_arguments():
    with pytest.raises(ValueError, match="earth_model"):
        sd.StrapdownState.from_nav(0.0, LAT, LON, H, np.zeros(3), np.zeros(3), earth_model="hollow")
    with pytest.raises(ValueError, match="gravity_model"):
        sd.StrapdownState.from_nav(0.0, LAT, LON, H, np.zeros(3), np.zeros(3), gravity_model="egm2008")
    st = sd.StrapdownState.from_nav(1.0, LAT, LON, H, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="not after"):
        sd.propagate(st, ImuData(np.array([0.5, 1.5]), np.zeros((2, 3)), np.zeros((2, 3))))
