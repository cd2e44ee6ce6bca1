"""The iterated extended Kalman smoother (fusion.ekf.ieks)."""
from __future__ import annotations

import numpy as np
import pytest

from fusion import earth
from fusion.ekf import EkfOptions, InitialState, Measurements, run_ekf
from fusion.ekf.ieks import K_POS, K_VEL, huber_weights, ieks_smooth, linear_smoother
from fusion.ekf.rts import rts_smooth
from fusion.errors import OptionError

DEG = np.pi / 180.0


def _linear_model(rng, M=7, nx=21):
    phi = np.zeros((M, nx, nx))
    Q = np.zeros((M, nx, nx))
    d = np.zeros((M, nx))
    for i in range(1, M):
        phi[i] = np.eye(nx) + 0.1 * rng.standard_normal((nx, nx))
        A = rng.standard_normal((nx, nx))
        Q[i] = 0.05 * A @ A.T + 0.01 * np.eye(nx)
        d[i] = rng.standard_normal(nx)
    A = rng.standard_normal((nx, nx))
    P0 = A @ A.T + np.eye(nx)
    m0 = rng.standard_normal(nx)
    rows = []
    for i in range(M):
        for _ in range(1 + i % 2):
            H = rng.standard_normal((3, nx))
            B = rng.standard_normal((3, 3))
            rows.append((i, H, rng.standard_normal(3), B @ B.T + 0.1 * np.eye(3)))
    return phi, Q, d, m0, P0, rows


def test_linear_smoother_is_the_least_squares_solution():
    """Kalman filter + RTS on a linear-Gaussian chain = the dense weighted least-squares
    solution of the same model (Rauch, Tung and Striebel 1965), and its covariance is the
    inverse of the information matrix."""
    rng = np.random.default_rng(3)
    phi, Q, d, m0, P0, rows = _linear_model(rng)
    M, nx = d.shape
    K = len(rows)
    node = np.array([r[0] for r in rows], np.int64)
    H = np.array([r[1] for r in rows])
    z = np.array([r[2] for r in rows])
    R = np.array([r[3] for r in rows])
    ms, Ps = np.zeros((M, nx)), np.zeros((M, nx, nx))
    acc = np.zeros(K, np.bool_)
    linear_smoother(phi, Q, d, m0, P0, node, np.full(K, K_POS, np.int64), np.full(K, 3, np.int64), z, H, R,
                    np.zeros(K, np.bool_), np.zeros(3), 0, ms, Ps, acc)
    assert acc.all()
    # dense normal equations: blocks of residuals r = A e - b with weights W
    A_blocks, b_blocks, W_blocks = [], [], []

    def add(cols, b, W):
        row = np.zeros((len(b), M * nx))
        for j, Aj in cols:
            row[:, j * nx:(j + 1) * nx] = Aj
        A_blocks.append(row)
        b_blocks.append(b)
        W_blocks.append(np.linalg.inv(W))

    add([(0, np.eye(nx))], m0, P0)
    for i in range(1, M):
        add([(i, np.eye(nx)), (i - 1, -phi[i])], d[i], Q[i])
    for k in range(K):
        add([(node[k], H[k])], z[k], R[k])
    N = sum(a.T @ w @ a for a, w in zip(A_blocks, W_blocks))
    g = sum(a.T @ w @ b for a, w, b in zip(A_blocks, W_blocks, b_blocks))
    e = np.linalg.solve(N, g).reshape(M, nx)
    np.testing.assert_allclose(ms, e, rtol=1e-7, atol=1e-7 * np.abs(e).max())
    C = np.linalg.inv(N)
    for i in (0, M // 2, M - 1):
        np.testing.assert_allclose(Ps[i], C[i * nx:(i + 1) * nx, i * nx:(i + 1) * nx], rtol=1e-6, atol=1e-9)


def test_huber_weights_match_the_loss():
    """IRLS weight of Huber's loss: w = min(1, k / u) on the whitened residual norm u
    (position: the 3-vector; velocity: each axis), so R / w."""
    kind = np.array([K_POS, K_POS, K_VEL, 2], np.int64)
    z = np.array([[0.3, 0.4, 0.0], [3.0, 4.0, 0.0], [0.5, 6.0, 0.0], [10.0, 0, 0]])
    R = np.array([np.eye(3)] * 4)
    Rw, gated = huber_weights(kind, z, R, 1.345)
    np.testing.assert_allclose(Rw[0], np.eye(3))                          # u = 0.5 < k
    np.testing.assert_allclose(Rw[1], np.eye(3) * 5.0 / 1.345)            # u = 5
    np.testing.assert_allclose(np.diag(Rw[2]), [1.0, 6.0 / 1.345, 1.0])   # per axis
    np.testing.assert_allclose(Rw[3], np.eye(3))                          # a height: gated instead
    assert gated.tolist() == [False, False, False, True]


def _car_smoothed(grade, yaw_sigma_deg):
    """A simulated 300 s car drive with a 60 s GNSS outage, the EKF forward (no gate) and its
    RTS: ``(flight, init, meas, opts, noise, result)``."""
    from fusion.simulate import simulate
    fl = simulate("car", grade=grade, seed=11, duration=300.0, imu_rate=100.0, outages=[(120.0, 180.0)])
    init = InitialState.from_truth(fl, [0.02, 0.02, 0.04], 0.05, np.array([0.1, 0.1, yaw_sigma_deg]) * DEG)
    meas = Measurements.build(fl.gnss)
    opts = EkfOptions(gate_prob=0.0)
    noise = fl.meta["error_model"].to_noise()
    res = run_ekf(fl.imu, init, noise, meas, lever=fl.meta["antlever"], options=opts, store_nodes=True)
    res.smoothed = rts_smooth(res)
    return fl, init, meas, opts, noise, res


@pytest.fixture(scope="module")
def tactical_car():
    return _car_smoothed("tactical", 0.5)


def _horizontal(a, b):
    lat_a, lon_a, *_ = a.nav()
    lat_b, lon_b, *_ = b.nav()
    R_m, R_n = earth.radii(lat_a)
    return np.hypot((lat_a - lat_b) * R_m, (lon_a - lon_b) * R_n * np.cos(lat_a))


def test_ieks_equals_rts_when_the_linearization_holds(tactical_car):
    """Tactical IMU, a 60 s outage (the forward drifts ~1 m, attitude errors of millirad):
    the linearization error is negligible, so the RTS already is the MAP of the filter's
    model and Gauss-Newton from it moves the estimate by far less than the 5 cm the
    smoother is from the truth in the outage (measured: 0.046 m)."""
    fl, init, meas, opts, noise, res = tactical_car
    sm = ieks_smooth(res, fl.imu, init, noise, meas, fl.meta["antlever"], opts, iterations=5, robust_k=None)
    assert sm.meta["iterations"] < 5                              # converged (correction < 1 mm)
    assert sm.meta["history"][0]["max_dp"] < 0.01
    np.testing.assert_array_equal(sm.t, res.smoothed.t)
    assert _horizontal(sm, res.smoothed).max() < 0.01               # measured 0.004 m
    # in the outage the smoothed covariance is the RTS's (same model, same linearization)
    i = np.searchsorted(sm.node_t, fl.meta["sow0"] + 150.0)
    j = np.searchsorted(res.smoothed.node_t, sm.node_t[i])
    np.testing.assert_allclose(sm.node_std[i, :3], res.smoothed.node_std[j, :3], rtol=0.01)


def test_ieks_refuses_what_it_does_not_model(tactical_car):
    fl, init, meas, opts, noise, res = tactical_car
    import dataclasses
    with pytest.raises(OptionError, match="lever"):
        ieks_smooth(res, fl.imu, init, noise, meas, options=dataclasses.replace(opts, estimate_lever=True))


def test_ieks_converges_to_one_map_from_any_linearization():
    """Consumer IMU, a 60 s outage: the forward filter drifts 30 m. Gauss-Newton started
    from the forward nominal (30 m off) and from the EKF + RTS reaches the same trajectory
    (the MAP of the model: Bell 1994) to well under a millimetre, while the RTS, whose
    linearization is the forward's, differs from it by centimetres (measured 8.5 cm)."""
    fl, init, meas, opts, noise, res = _car_smoothed("consumer", 2.0)
    assert _horizontal(res, res.smoothed).max() > 10.0
    kw = dict(options=opts, iterations=20, robust_k=None)
    a = ieks_smooth(res, fl.imu, init, noise, meas, fl.meta["antlever"], **kw)
    b = ieks_smooth(res, fl.imu, init, noise, meas, fl.meta["antlever"], start="forward", **kw)
    assert a.meta["iterations"] < 20 and b.meta["iterations"] < 20
    assert b.meta["history"][0]["max_dp"] > 10.0                     # a distant start
    assert _horizontal(a, b).max() < 1e-4
    assert _horizontal(a, res.smoothed).max() > 0.01
