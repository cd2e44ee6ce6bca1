"""Finite-difference checks of the EKF's Jacobians, as tests/test_graph_factors.py's
``check_jacobian`` does for the graph: perturb the error state on the nominal, recompute
the innovation of each measurement model (fusion.ekf.measurements) or the error dynamics,
and compare with ``H dx`` / ``F dx``.

Error convention (fusion.ekf.model): ``dx = estimate - truth``, attitude
``R_eb_hat = exp(-[phi x]) R_eb`` (to first order ``(I - [phi x]) R_eb``); the rate and
specific force are compensated as the filter does, ``w_hat = (w_meas - b_g_hat) / (1 +
s_g_hat)``. The nominal scale-factor estimates are zero, where the model's first-order
compensation derivative ``dw = -dbg - diag(w) dsg`` is exact.
"""
from __future__ import annotations

import numpy as np
import pytest

from fusion import earth
from fusion.attitude import euler_to_dcm, rotvec_to_dcm, skew
from fusion.ekf import measurements as M
from fusion.ekf.model import IA, IBA, IBG, IL, IP, ISA, ISG, IV, NX, build_F, build_Qc, propagate_cov, transition

LAT, LON, H = np.radians(30.5), np.radians(114.4), 120.0
OMEGA = earth.OMEGA_E
W_IE = np.array([0.0, 0.0, OMEGA])
N = NX + 3                                   # with the lever-arm states
#: finite-difference step per error-state block [m, m/s, rad, rad/s, m/s^2, -, -, m]
EPS = np.concatenate([np.full(3, 1.0), np.full(3, 1e-2), np.full(3, 1e-4), np.full(3, 1e-5),
                      np.full(3, 1e-3), np.full(3, 1e-4), np.full(3, 1e-4), np.full(3, 1e-3)])


def truth():
    """A moving, turning vehicle: position, velocity, attitude, sensor errors, lever arm and
    raw rate / specific force."""
    p = earth.geodetic_to_ecef(LAT, LON, H)
    R_ne = earth.rot_ne(LAT, LON)
    R_eb = R_ne.T @ euler_to_dcm(np.radians(3.0), np.radians(-4.0), np.radians(130.0))
    v = R_ne.T @ np.array([12.0, -7.0, 0.4])
    return dict(p=p, v=v, R=R_eb, bg=np.array([2e-5, -3e-5, 1e-5]), ba=np.array([0.01, -0.02, 0.015]),
                sg=np.zeros(3), sa=np.zeros(3), lever=np.array([0.8, -0.3, -1.2]),
                w_meas=np.array([0.05, -0.12, 0.3]), f_meas=np.array([0.4, -0.3, -9.6]))


def perturbed(x, dx):
    """The estimate ``x (+) dx`` (error ``dx`` of length 24)."""
    y = dict(x)
    y["p"] = x["p"] + dx[IP:IP + 3]
    y["v"] = x["v"] + dx[IV:IV + 3]
    y["R"] = rotvec_to_dcm(-dx[IA:IA + 3]) @ x["R"]
    for key, i in (("bg", IBG), ("ba", IBA), ("sg", ISG), ("sa", ISA), ("lever", IL)):
        y[key] = x[key] + dx[i:i + 3]
    return y


def rates(x):
    """Compensated rate and specific force (memo appendix B)."""
    return (x["w_meas"] - x["bg"]) / (1.0 + x["sg"]), (x["f_meas"] - x["ba"]) / (1.0 + x["sa"])


def numerical_jacobian(fun, x, n_out):
    """Central differences of ``fun(x (+) dx)`` over each error state."""
    J = np.zeros((n_out, N))
    for j in range(N):
        d = np.zeros(N)
        d[j] = EPS[j]
        J[:, j] = (fun(perturbed(x, d)) - fun(perturbed(x, -d))) / (2.0 * EPS[j])
    return J


def check_h(model, x, atol=1e-7):
    """The model's ``H`` against central differences of its own ``z``; returns both."""
    z, Hm, R = np.zeros(3), np.zeros((3, N)), np.zeros((3, 3))
    m = model(x, z, Hm, R)
    z0 = z[:m].copy()
    Ha = Hm[:m].copy()

    def innovation(y):
        zz, HH, RR = np.zeros(3), np.zeros((3, N)), np.zeros((3, 3))
        model(y, zz, HH, RR)
        return zz[:m]

    Hn = numerical_jacobian(innovation, x, m)
    return z0, Ha, Hn, R[:m, :m]


def geodetic_rot(p):
    lat, lon, h = earth.ecef_to_geodetic(p)
    return earth.rot_ne(float(lat), float(lon)), float(h)


# --- measurement models -------------------------------------------------------------------
X0 = truth()
STD = np.array([0.02, 0.03, 0.05])


def gnss_pos_model(x, z, Hm, R, fix=X0["p"] + X0["R"] @ X0["lever"]):
    R_ne, _ = geodetic_rot(x["p"])
    return M.gnss_position(x["p"], x["R"], R_ne, x["lever"], fix, STD, z, Hm, R)


def antenna_velocity_n(x):
    w, _ = rates(x)
    w_eb = w - x["R"].T @ W_IE
    R_ne, _ = geodetic_rot(x["p"])
    return R_ne @ (x["v"] + x["R"] @ np.cross(w_eb, x["lever"]))


def gnss_vel_model(x, z, Hm, R, meas=antenna_velocity_n(X0)):
    R_ne, _ = geodetic_rot(x["p"])
    w, _ = rates(x)
    return M.gnss_velocity(x["v"], x["R"], R_ne, x["lever"], w, OMEGA, meas, STD, z, Hm, R)


def height_model(x, z, Hm, R, meas=H):
    R_ne, h = geodetic_rot(x["p"])
    return M.height(h, R_ne, meas, 0.5, z, Hm, R)


def test_gnss_position_model():
    z, Ha, Hn, R = check_h(gnss_pos_model, X0)
    assert np.abs(z).max() < 1e-8                            # the truth predicts the fix
    # |H| ~ 1; the innovation differences ECEF coordinates (~1e-9 m rounding): 1e-5 as
    # check_jacobian
    np.testing.assert_allclose(Ha, Hn, rtol=0, atol=1e-5)
    np.testing.assert_allclose(np.diag(R), STD ** 2)
    # the lever-arm columns are R_ne R_eb, and the attitude columns [(R_eb l) x] seen in NED
    R_ne, _ = geodetic_rot(X0["p"])
    np.testing.assert_allclose(Ha[:, IL:IL + 3], R_ne @ X0["R"], atol=1e-12)
    # without the lever-arm states the same rows, 21 columns
    z21, H21, R21 = np.zeros(3), np.zeros((3, NX)), np.zeros((3, 3))
    gnss_pos_model(X0, z21, H21, R21)
    np.testing.assert_array_equal(H21, Ha[:, :NX])


def test_gnss_velocity_model():
    """H of the antenna velocity, including the lever-arm rate term ``R_eb (w_eb x l)`` on
    attitude, gyro bias, gyro scale and lever arm. The model leaves out two small terms,
    which the finite differences must show exactly, and nothing else:

    * the Earth-rate part of ``w_eb = w_ib - R_eb^T w_ie`` turns with the attitude error:
      ``-R_ne R_eb [l x] R_eb^T [w_ie x]`` on attitude (size Omega |l|, ~1e-4 m/s/rad);
    * the NED frame turns with the position error: ``[v_n x] D R_ne`` on position, ``D``
      mapping a NED displacement to the frame's rotation, ``(dE / (R_N + h),
      -dN / (R_M + h), -dE tan(lat) / (R_N + h))`` (size |v| / R, ~2e-6 m/s/m here).
    """
    z, Ha, Hn, R = check_h(gnss_vel_model, X0)
    assert np.abs(z).max() < 1e-12
    R_ne, _ = geodetic_rot(X0["p"])
    R_eb, lev = X0["R"], X0["lever"]
    earth_rate_term = -R_ne @ R_eb @ skew(lev) @ R_eb.T @ skew(W_IE)
    R_m, R_n = earth.radii(LAT)
    D = np.array([[0.0, 1.0 / (R_n + H), 0.0], [-1.0 / (R_m + H), 0.0, 0.0], [0.0, -np.tan(LAT) / (R_n + H), 0.0]])
    frame_term = skew(antenna_velocity_n(X0)) @ D @ R_ne
    assert 5e-5 < np.abs(earth_rate_term).max() < OMEGA * np.linalg.norm(lev)
    assert 1e-6 < np.abs(frame_term).max() < 2 * np.linalg.norm(X0["v"]) / R_m
    Hn_model = Hn.copy()
    Hn_model[:, IA:IA + 3] -= earth_rate_term
    Hn_model[:, IP:IP + 3] -= frame_term
    np.testing.assert_allclose(Ha, Hn_model, rtol=0, atol=1e-8)
    # the lever arm and gyro-bias columns are not zero (a turning vehicle)
    assert np.abs(Ha[:, IL:IL + 3]).max() > 0.1 and np.abs(Ha[:, IBG:IBG + 3]).max() > 0.5


def test_height_model():
    z, Ha, Hn, R = check_h(height_model, X0)
    assert abs(z[0]) < 1e-6
    np.testing.assert_allclose(Ha, Hn, rtol=0, atol=1e-8)
    assert abs(Ha[0, IP:IP + 3] @ X0["p"] / np.linalg.norm(X0["p"]) - 1.0) < 1e-5   # ~ up


def test_zero_velocity_model():
    rest = dict(X0, v=np.zeros(3))
    z, Ha, Hn, R = check_h(lambda x, z, Hm, R: M.zero_velocity(x["v"], 0.02, z, Hm, R), rest)
    assert np.abs(z).max() == 0.0
    np.testing.assert_allclose(Ha, Hn, rtol=0, atol=1e-10)
    np.testing.assert_allclose(R, 0.02 ** 2 * np.eye(3))


def test_zero_rate_model():
    """At rest the gyros measure ``(1 + s_g) R_eb^T w_ie + b_g``; the compensated rate minus
    the projected Earth rate is zero at the truth and H is its Jacobian."""
    rest = dict(X0, v=np.zeros(3))
    rest["w_meas"] = rest["R"].T @ W_IE + rest["bg"]

    def model(x, z, Hm, R):
        w, _ = rates(x)
        return M.zero_rate(w, x["R"], OMEGA, 1e-12, z, Hm, R)

    z, Ha, Hn, R = check_h(model, rest)
    assert np.abs(z).max() < 1e-18
    np.testing.assert_allclose(Ha, Hn, rtol=0, atol=1e-10)
    assert np.abs(Ha[:, IA:IA + 3]).max() > 0.9 * OMEGA * np.cos(LAT)    # heading seen through w_ie


# --- the error dynamics F -------------------------------------------------------------------
TAU = 3600.0


def state_rate(x):
    """Time derivative of the ECEF mechanization and the Gauss-Markov sensor errors (their
    mean dynamics): ``p' = v``, ``v' = R_eb f - 2 [w_ie x] v + g(p)``,
    ``R_eb' = R_eb [w x] - [w_ie x] R_eb``, ``b' = -b / T``; lever arm constant."""
    w, f = rates(x)
    return dict(p=x["v"], v=x["R"] @ f - 2.0 * np.cross(W_IE, x["v"]) + earth.gravity_ecef(x["p"]),
                R=x["R"] @ skew(w) - skew(W_IE) @ x["R"],
                **{k: -x[k] / TAU for k in ("bg", "ba", "sg", "sa")}, lever=np.zeros(3))


def error_rate(est, tru):
    """``d/dt (estimate - truth)``; the attitude error's rate from
    ``exp([phi x]) = R_true R_hat^T``: ``[phi' x] = A' A^T`` (first order in phi)."""
    de, dt = state_rate(est), state_rate(tru)
    out = np.zeros(N)
    for key, i in (("p", IP), ("v", IV), ("bg", IBG), ("ba", IBA), ("sg", ISG), ("sa", ISA), ("lever", IL)):
        out[i:i + 3] = de[key] - dt[key]
    A = tru["R"] @ est["R"].T
    Adot = dt["R"] @ est["R"].T + tru["R"] @ de["R"].T
    S = Adot @ A.T
    out[IA:IA + 3] = 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])
    return out


def test_error_dynamics_F():
    """Every entry of ``build_F`` against the finite-difference error dynamics; the gravity
    gradient ``G = (g/r)(3 u u^T - I)`` is the point-mass one (the J2 and centrifugal parts of
    the normal-gravity gradient are each ~0.3 % of it), so that block is held to 2 %."""
    x = truth()
    w, f = rates(x)
    g_mag = float(np.linalg.norm(earth.gravity_ecef(x["p"])))
    F = np.zeros((N, N))
    build_F(F, x["R"], f, w, x["p"], g_mag, OMEGA, TAU, TAU, TAU, TAU)
    # truth = estimate (-) dx: the error rate is the derivative at the estimate x
    Fn = np.zeros((N, N))
    for j in range(N):
        d = np.zeros(N)
        d[j] = EPS[j]
        Fn[:, j] = (error_rate(x, perturbed(x, -d)) - error_rate(x, perturbed(x, d))) / (2.0 * EPS[j])
    G = (slice(IV, IV + 3), slice(IP, IP + 3))
    g_scale = g_mag / np.linalg.norm(x["p"])
    assert np.abs(F[G] - Fn[G]).max() < 0.02 * 2 * g_scale, (F[G], Fn[G])
    F[G] = Fn[G] = 0.0
    # every other entry to 1e-6 of itself (Coriolis 1.5e-4 and -1/T = 2.8e-4 included)
    np.testing.assert_allclose(F, Fn, rtol=1e-6, atol=1e-9)
    assert np.all(F[IL:, :] == 0.0) and np.all(F[:, IL:] == 0.0)       # the lever arm: a constant


def test_covariance_step_is_the_dense_formula():
    """``transition`` / ``propagate_cov`` (sparse products) against the dense
    ``Phi (P + Q dt/2) Phi^T + Q dt/2`` with ``Phi = I + F dt + (F dt)^2 / 2``, which is
    ``expm(F dt)`` to third order."""
    from scipy.linalg import expm
    x = truth()
    w, f = rates(x)
    F = np.zeros((N, N))
    build_F(F, x["R"], f, w, x["p"], 9.79, OMEGA, TAU, TAU, TAU, TAU)
    Qc = np.zeros((N, N))
    build_Qc(Qc, x["R"], np.full(3, 1e-8), np.full(3, 1e-6), np.full(12, 1e-10), 1e-6)
    dt = 0.1
    Phi = np.zeros((N, N))
    rows, cols, vals = np.empty(N * N, np.int64), np.empty(N * N, np.int64), np.empty(N * N)
    nnz = transition(F, dt, Phi, rows, cols, vals)
    np.testing.assert_allclose(Phi, np.eye(N) + F * dt + F @ F * dt ** 2 / 2, rtol=0, atol=1e-15)
    E = expm(F * dt)
    assert np.abs(Phi - E).max() < np.abs(F * dt).max() ** 3
    rng = np.random.default_rng(1)
    A = rng.standard_normal((N, N))
    P = A @ A.T
    P_ref = Phi @ (P + Qc * dt / 2) @ Phi.T + Qc * dt / 2
    propagate_cov(P, Qc, dt, rows, cols, vals, nnz, np.zeros((N, N)), np.zeros((N, N)))
    np.testing.assert_allclose(P, P_ref, rtol=1e-12, atol=1e-12 * np.abs(P_ref).max())
