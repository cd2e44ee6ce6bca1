"""Attitude mathematics against the memo's appendix C equations."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fusion import attitude as A

rng = np.random.default_rng(7)


def memo_c5(roll, pitch, yaw):
    """C_N^B written out as the three factors of eq. (C5)."""
    cf, sf = np.cos(roll), np.sin(roll)
    ct, st = np.cos(pitch), np.sin(pitch)
    cp, sp = np.cos(yaw), np.sin(yaw)
    Rx = np.array([[1, 0, 0], [0, cf, sf], [0, -sf, cf]])
    Ry = np.array([[ct, 0, -st], [0, 1, 0], [st, 0, ct]])
    Rz = np.array([[cp, sp, 0], [-sp, cp, 0], [0, 0, 1]])
    return Rx @ Ry @ Rz


def test_R_bn_is_eq_c5_and_R_nb_its_inverse_c6():
    for _ in range(20):
        r, p, y = rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5), rng.uniform(-np.pi, np.pi)
        R_nb = A.euler_to_dcm(r, p, y)
        assert np.allclose(R_nb.T, memo_c5(r, p, y), atol=1e-15)
        assert np.allclose(R_nb @ memo_c5(r, p, y), np.eye(3), atol=1e-15)
        assert np.allclose(A.rot_x(r) @ A.rot_y(p) @ A.rot_z(y), R_nb.T, atol=1e-15)
        assert np.allclose(A.dcm_to_euler(R_nb), (r, p, y), atol=1e-12)


def test_euler_vectorized():
    e = rng.uniform(-1.2, 1.2, (50, 3))
    R = A.euler_to_dcm(e[:, 0], e[:, 1], e[:, 2])
    assert R.shape == (50, 3, 3)
    assert np.allclose(np.stack(A.dcm_to_euler(R), -1), e, atol=1e-12)


def test_c9_from_quaternion_equals_dcm():
    for _ in range(20):
        e = rng.uniform(-1.4, 1.4, 3)
        R_nb = A.euler_to_dcm(*e)
        q_nb = A.dcm_to_quat(R_nb)
        assert np.allclose(A.quat_to_dcm(q_nb), R_nb, atol=1e-14)
        assert np.allclose(A.memo_c9(q_nb), R_nb.T, atol=1e-14)   # (C9) is C_N^B


def test_c8_product_composes_rotations():
    q1, q2 = A.rotvec_to_quat(rng.normal(size=3)), A.rotvec_to_quat(rng.normal(size=3))
    assert np.allclose(A.quat_to_dcm(A.quat_multiply(q1, q2)), A.quat_to_dcm(q1) @ A.quat_to_dcm(q2), atol=1e-14)


def test_c10_integrates_constant_rate_exactly():
    # constant body rate w and NED rate W: q(t) = exp(-W t/2) * q0 * exp(w t/2) in closed form
    w_ib_b = np.array([0.3, -0.2, 0.5])
    w_in_n = np.array([7e-5, 0.0, -4e-5])
    q0 = A.rotvec_to_quat(np.array([0.1, 0.4, -0.3]))
    M = A.memo_c10_matrix(w_ib_b, w_in_n)
    T = 10.0
    sol = solve_ivp(lambda t, q: M @ q, (0, T), q0, rtol=1e-12, atol=1e-14, method="DOP853")
    exact = A.quat_multiply(A.quat_multiply(A.rotvec_to_quat(-w_in_n * T), q0), A.rotvec_to_quat(w_ib_b * T))
    assert np.allclose(sol.y[:, -1], exact, atol=1e-10)
    # equivalently with the matrix exponential of the linear equation (C10)
    from scipy.linalg import expm
    assert np.allclose(expm(M * T) @ q0, exact, atol=1e-12)


def test_c7_rotation_vector_round_trip():
    for _ in range(20):
        phi = rng.normal(size=3)
        phi *= rng.uniform(0.0, 3.1) / np.linalg.norm(phi)
        R = A.rotvec_to_dcm(phi)
        assert np.allclose(A.memo_c7(phi), R.T, atol=1e-14)       # (C7) is the transformation
        assert np.allclose(A.dcm_to_rotvec(R), phi, atol=1e-10)
        assert np.allclose(A.quat_to_rotvec(A.rotvec_to_quat(phi)), phi, atol=1e-12)
    # the axis n = theta/|theta| is unchanged by the rotation (same components in both frames)
    phi = np.array([0.2, -0.5, 0.7])
    assert np.allclose(A.memo_c7(phi) @ phi, phi, atol=1e-15)
    # small angles: series branch
    tiny = np.array([1e-10, -2e-10, 3e-10])
    assert np.allclose(A.rotvec_to_dcm(tiny), np.eye(3) + A.skew(tiny), atol=1e-19)


def test_rotations_do_not_commute_appendix_c_example():
    th, ps = np.deg2rad(30.0), np.deg2rad(60.0)
    a = A.rot_y(th) @ A.rot_z(ps)
    b = A.rot_z(ps) @ A.rot_y(th)
    assert np.max(np.abs(a - b)) > 0.2


def test_c11_dcm_derivative():
    # d/dt C_A^B = -[w_AB^B x] C_A^B for C_A^B = R_ab^T (rate of B wrt A in B)
    w = np.array([0.2, -0.1, 0.4])
    R0 = A.rotvec_to_dcm(np.array([0.3, 0.2, -0.1]))
    dt = 1e-6
    C = lambda t: (R0 @ A.rotvec_to_dcm(w * t)).T  # noqa: E731
    dC = (C(dt) - C(-dt)) / (2 * dt)
    assert np.allclose(dC, -A.skew(w) @ C(0.0), atol=1e-9)


def test_c16_euler_rates_to_body_rates():
    e = np.array([0.3, -0.2, 1.1])
    ed = np.array([0.05, -0.02, 0.1])
    dt = 1e-6
    R = lambda x: A.euler_to_dcm(*x)  # noqa: E731
    dR = (R(e + ed * dt) - R(e - ed * dt)) / (2 * dt)
    W = R(e).T @ dR                                  # [w_nb_b x]
    w_fd = np.array([W[2, 1], W[0, 2], W[1, 0]])
    r, p = e[0], e[1]
    w_c16 = np.array([ed[0] - ed[2] * np.sin(p),
                      ed[1] * np.cos(r) + ed[2] * np.sin(r) * np.cos(p),
                      ed[2] * np.cos(r) * np.cos(p) - ed[1] * np.sin(r)])
    assert np.allclose(w_fd, w_c16, atol=1e-9)


def test_wrap_angle():
    assert A.wrap_angle(3 * np.pi / 2) == pytest.approx(-np.pi / 2)
    assert A.wrap_angle(-np.pi) == pytest.approx(np.pi)
