"""Rotating-Earth preintegration in ECEF (memo fig. 9): GTSAM's prediction against an
exact closed-form motion, the rough model's miss, the numba replica of GTSAM's
preintegration, the prediction kernel and the keyframe/sample bookkeeping."""
import gtsam
import numpy as np
import pytest

from fusion import earth
from fusion.attitude import rotvec_to_dcm
from fusion.config import ImuNoise
from fusion.graph import _kernels
from fusion.graph.preintegration import (ImuModel, Preintegrator, build_stream, compensate_increments,
                                         gm_random_walk_psd, keyframe_times, make_params, pim_from_arrays)
from fusion.types import ImuData

GL_X, GL_W = np.polynomial.legendre.leggauss(6)


def closed_form_imu(p0, v_e, R0, w_eb_b, T, rate=200.0, t0=1000.0, gravity_model="wgs84"):
    """Exact IMU increments of a constant ECEF velocity ``v_e`` and a constant body rate
    ``w_eb_b`` over the Earth, ``R_eb(t) = R0 Exp(w_eb_b t)``:
    ``w_ib_b = w_eb_b + R_be w_ie``, ``f_b = R_be (2 w_ie x v_e - g_e(p(t)))`` (memo eq. 4
    with zero ECEF acceleration; ``g_e`` normal gravity incl. the centrifugal term),
    integrated by Gauss-Legendre quadrature over each sample."""
    n = int(round(T * rate))
    edges = np.linspace(0.0, T, n + 1)
    a, b = edges[:-1], edges[1:]
    tq = (0.5 * (b - a))[:, None] * GL_X[None, :] + (0.5 * (a + b))[:, None]   # (n, q)
    wq = (0.5 * (b - a))[:, None] * GL_W[None, :]
    R_eb = R0 @ rotvec_to_dcm(tq.reshape(-1, 1) * np.asarray(w_eb_b, float))
    R_be = np.swapaxes(R_eb, -1, -2)
    p = p0 + tq.reshape(-1, 1) * v_e
    g = earth.gravity_ecef(p, gravity_model)
    f_b = np.einsum("nij,nj->ni", R_be, 2.0 * np.cross(earth.W_IE_E, v_e) - g)
    w_b = np.asarray(w_eb_b, float) + np.einsum("nij,j->ni", R_be, earth.W_IE_E)
    dvel = (f_b.reshape(n, -1, 3) * wq[..., None]).sum(1)
    dth = (w_b.reshape(n, -1, 3) * wq[..., None]).sum(1)
    imu = ImuData(t0 + b, dth, dvel, t0=t0)
    return imu, (p0 + T * v_e, v_e, R0 @ rotvec_to_dcm(T * np.asarray(w_eb_b, float)))


def _model():
    return ImuModel(np.full(3, 1e-6), np.full(3, 1e-10), np.full(3, 1e-12), np.full(3, 1e-16))


def _predict_segment(imu, p0, v0, R0, earth_rotation, T, combine=1):
    stream, idx, kf = build_stream(imu, [imu.t0, imu.t0 + T])
    pre = Preintegrator(stream, idx, _model(), earth_rotation=earth_rotation, p_start=p0, combine=combine)
    pim, _ = pre.segment(0, p0, v0, np.zeros(6))
    return pim.predict(gtsam.NavState(gtsam.Rot3(R0), p0, v0), gtsam.imuBias.ConstantBias())


def _errors(pred, truth):
    p1, v1, R1 = truth
    dp = np.linalg.norm(pred.position() - p1)
    dv = np.linalg.norm(pred.velocity() - v1)
    dr = np.linalg.norm(gtsam.Rot3.Logmap(gtsam.Rot3(R1).between(pred.attitude())))
    return dp, dv, dr


@pytest.mark.parametrize("combine", [1, 2, 4])
@pytest.mark.parametrize("w_eb_b", [(0.0, 0.0, 0.0), (0.02, -0.03, 0.05)])
def test_rotating_earth_prediction_is_exact_at_250_mps(w_eb_b, combine):
    # 1 s at 250 m/s, 45 deg N, 3 km: the rotating-Earth factor model to < 1e-4 m, 1e-5 m/s
    lat, lon = np.deg2rad(45.0), np.deg2rad(10.0)
    p0 = earth.geodetic_to_ecef(lat, lon, 3000.0)
    R_en = earth.rot_ne(lat, lon).T
    v_e = R_en @ np.array([200.0, 150.0, 0.0])                  # 250 m/s level
    R0 = R_en @ rotvec_to_dcm(np.array([0.05, -0.02, 0.6]))
    imu, truth = closed_form_imu(p0, v_e, R0, np.array(w_eb_b), 1.0)
    # ``combine`` samples merged per GTSAM step (exact rotation/velocity composition)
    dp, dv, dr = _errors(_predict_segment(imu, p0, v_e, R0, True, 1.0, combine), truth)
    assert dp < 1e-4 and dv < 1e-5 and dr < 1e-7, (dp, dv, dr)
    # the rough model (no Earth rate, constant normal gravity) misses by the Coriolis term
    dp_r, dv_r, _ = _errors(_predict_segment(imu, p0, v_e, R0, False, 1.0), truth)
    assert dp_r > 1e-3, dp_r
    assert dp_r > 100 * dp


@pytest.mark.parametrize("combine", [2, 4])
def test_merged_steps_keep_the_prediction_under_fast_rotation(combine):
    # 0.7 rad/s about a skew axis: merging samples into one GTSAM step composes rotation
    # and velocity exactly; what is left is GTSAM's own first-order tangent update of the
    # rotation (error linear in the step) and the position shape inside a step
    lat, lon = np.deg2rad(30.0), np.deg2rad(-60.0)
    p0 = earth.geodetic_to_ecef(lat, lon, 500.0)
    R_en = earth.rot_ne(lat, lon).T
    v_e = R_en @ np.array([60.0, -40.0, 5.0])
    R0 = R_en @ rotvec_to_dcm(np.array([0.3, 0.1, -1.0]))
    imu, truth = closed_form_imu(p0, v_e, R0, np.array([0.5, -0.3, 0.4]), 1.0)
    ref = _predict_segment(imu, p0, v_e, R0, True, 1.0, 1)
    got = _predict_segment(imu, p0, v_e, R0, True, 1.0, combine)
    assert np.linalg.norm(got.position() - ref.position()) < 1e-6
    assert np.linalg.norm(got.velocity() - ref.velocity()) < 1e-6
    dr = np.linalg.norm(gtsam.Rot3.Logmap(ref.attitude().between(got.attitude())))
    assert 0 < dr < 1e-8 * combine, dr
    dp, dv, _ = _errors(got, truth)
    assert dp < 1e-4 and dv < 1e-4, (dp, dv)


def test_normal_gravity_would_count_the_centrifugal_term_twice():
    # GTSAM with omegaCoriolis needs the gravitation; normal gravity is off by ~1 cm in 1 s
    p0 = earth.geodetic_to_ecef(0.7, 0.3, 100.0)
    R0 = earth.rot_ne(0.7, 0.3).T
    imu, truth = closed_form_imu(p0, np.zeros(3), R0, np.zeros(3), 1.0)
    stream, idx, _ = build_stream(imu, [imu.t0, imu.t0 + 1.0])
    x0 = gtsam.NavState(gtsam.Rot3(R0), p0, np.zeros(3))
    errs = []
    for g in (earth.gravitation_ecef(p0), earth.gravity_ecef(p0)):
        params = make_params(_model(), g, True)
        pim = gtsam.PreintegratedImuMeasurements(params)
        for a, w, h in zip(stream.acc, stream.gyr, stream.dt):
            pim.integrateMeasurement(a, w, h)
        errs.append(np.linalg.norm(pim.predict(x0, gtsam.imuBias.ConstantBias()).position() - truth[0]))
    assert errs[0] < 1e-5 and errs[1] > 5e-3, errs


def _random_samples(n, seed=0):
    rng = np.random.default_rng(seed)
    acc = rng.normal(size=(n, 3)) * 0.5 + np.array([0.1, 0.2, -9.8])
    gyr = rng.normal(size=(n, 3)) * 0.3
    dt = np.full(n, 0.005) * (1 + 0.1 * rng.uniform(size=n))
    return acc, gyr, dt


def test_numba_replica_and_archive_equal_gtsam_integration():
    # non-rotating params: the numba kernel + GTSAM's archive give GTSAM's own PIM
    acc, gyr, dt = _random_samples(300)
    model = ImuModel(np.array([1.0, 2.0, 3.0]) * 1e-4, np.array([1.0, 2.0, 3.0]) * 1e-6, np.zeros(3), np.zeros(3),
                     1e-10)
    params = make_params(model, np.array([0.1, 0.2, 9.7]), earth_rotation=False)
    bias = gtsam.imuBias.ConstantBias(np.array([0.01, -0.02, 0.03]), np.array([1e-3, 2e-3, -3e-3]))
    ref = gtsam.PreintegratedImuMeasurements(params, bias)
    for a, w, h in zip(acc, gyr, dt):
        ref.integrateMeasurement(a, w, h)
    T, z, Ha, Hw, P = _kernels.tangent_preintegrate(acc, gyr, dt, bias.accelerometer(), bias.gyroscope(),
                                                   np.diag(model.acc_psd), np.diag(model.gyro_psd),
                                                   np.eye(3) * model.integration_psd)
    pim = pim_from_arrays(params, bias, T, z, Ha, Hw, P)
    assert abs(pim.deltaTij() - ref.deltaTij()) < 1e-15
    assert np.abs(pim.preintegrated() - ref.preintegrated()).max() < 1e-12
    assert np.abs(pim.preintMeasCov() - ref.preintMeasCov()).max() < 1e-12 * np.abs(ref.preintMeasCov()).max()
    # the factors agree in error and Jacobians (so the bias Jacobians agree too)
    vals = gtsam.Values()
    vals.insert(0, gtsam.Pose3(gtsam.Rot3.Ypr(0.3, 0.2, 0.1), np.array([4e6, 3e6, 3e6])))
    vals.insert(1, np.array([100.0, 50.0, 2.0]))
    vals.insert(2, gtsam.Pose3(gtsam.Rot3.Ypr(0.5, 0.1, 0.2), np.array([4e6 + 160, 3e6 + 80, 3e6 + 10])))
    vals.insert(3, np.array([101.0, 51.0, 3.0]))
    vals.insert(4, gtsam.imuBias.ConstantBias(np.array([0.02, -0.01, 0.0]), np.array([0.0, 1e-3, 0.0])))
    A_ref, b_ref = gtsam.ImuFactor(0, 1, 2, 3, 4, ref).linearize(vals).jacobian()
    A, b = gtsam.ImuFactor(0, 1, 2, 3, 4, pim).linearize(vals).jacobian()
    assert np.abs(A - A_ref).max() < 1e-12 * np.abs(A_ref).max()
    assert np.abs(b - b_ref).max() < 1e-12 * max(np.abs(b_ref).max(), 1.0)


def test_archive_refuses_rotating_params():
    params = make_params(_model(), np.array([0.0, 0.0, 9.8]), earth_rotation=True)
    with pytest.raises(ValueError, match="omegaCoriolis"):
        pim_from_arrays(params, np.zeros(6), 1.0, np.zeros(9), np.zeros((9, 3)), np.zeros((9, 3)), np.eye(9))


@pytest.mark.parametrize("rotating", [True, False])
def test_prediction_kernel_equals_gtsam_predict(rotating):
    acc, gyr, dt = _random_samples(200, seed=2)
    g = np.array([0.1, 0.2, 9.7])
    bias = np.array([0.01, -0.02, 0.03, 1e-3, 2e-3, -3e-3])
    params = make_params(_model(), g, rotating)
    pim = gtsam.PreintegratedImuMeasurements(params, gtsam.imuBias.ConstantBias(bias[:3], bias[3:]))
    for a, w, h in zip(acc, gyr, dt):
        pim.integrateMeasurement(a, w, h)
    R0 = gtsam.Rot3.Ypr(0.3, 0.2, 0.1).matrix()
    p0, v0 = np.array([4e6, 3e6, 3e6]), np.array([100.0, 50.0, 2.0])
    y = pim.predict(gtsam.NavState(gtsam.Rot3(R0), p0, v0), gtsam.imuBias.ConstantBias(bias[:3], bias[3:]))
    R, p, v = _kernels.predict_segment_end(R0, p0, v0, bias, acc, gyr, dt, 0, len(dt), g, earth.W_IE_E, rotating)
    assert np.abs(p - y.position()).max() < 1e-8          # 1e-15 relative to 6e6 m
    assert np.abs(v - y.velocity()).max() < 1e-11
    assert np.linalg.norm(gtsam.Rot3.Logmap(gtsam.Rot3(R).between(y.attitude()))) < 1e-12


def test_stream_cuts_samples_at_keyframes_and_keeps_increments():
    n = 1000
    rng = np.random.default_rng(0)
    t = 100 + 0.005 * np.arange(1, n + 1)
    imu = ImuData(t, rng.normal(size=(n, 3)) * 1e-3, rng.normal(size=(n, 3)) * 1e-2, t0=100.0)
    kf = keyframe_times(100.0, t[-1], gnss_t=np.array([101.0, 102.0023, 103.5]), keyframe_dt=1.0)
    np.testing.assert_allclose(kf, [100, 101, 102.0023, 103, 103.5, 104, 105])
    stream, idx, kft = build_stream(imu, kf, compensate=False)
    assert len(stream) == n + 1                              # one sample split at 102.0023
    np.testing.assert_allclose(stream.t[idx[1:] - 1], kf[1:], atol=1e-12)
    np.testing.assert_allclose(np.bincount(stream.src, stream.dt), imu.dt, atol=1e-12)
    np.testing.assert_allclose(np.add.reduceat(stream.acc * stream.dt[:, None], [0])[0], imu.dvel.sum(0), atol=1e-13)
    assert stream.is_end.sum() == n
    # keyframes within the snap tolerance move to the sample end
    _, _, kft = build_stream(imu, [100.0, 101.0 + 1e-8, 105.0])
    assert kft[1] == t[199]


def test_coning_sculling_compensation_matches_a_rotating_body():
    # a spinning body with a body-fixed specific force: the compensated increments,
    # integrated GTSAM's way (constant rates per sample), track the exact velocity
    w = np.array([0.0, 0.0, 2.0])
    f = np.array([1.0, 0.0, 0.0])
    rate, T = 100.0, 1.0
    n = int(rate * T)
    dt = 1 / rate
    dth = np.tile(w * dt, (n, 1))
    # dvel = int R(t_k -> t) f dt in the body frame at the sample start ... as measured:
    # the increment is the body-frame integral of f (constant in body) = f dt
    dvel = np.tile(f * dt, (n, 1))
    exact_v = np.array([np.sin(2 * T), 1 - np.cos(2 * T)]) / 2.0        # int_0^T Rz(2t) f dt
    err = {}
    for comp in (False, True):
        th, dv = compensate_increments(dth, dvel) if comp else (dth, dvel)
        v = np.zeros(3)
        R = np.eye(3)
        for k in range(n):
            v += R @ dv[k]                        # GTSAM: attitude at the sample start
            R = R @ rotvec_to_dcm(th[k])
        err[comp] = np.linalg.norm(v[:2] - exact_v)
    assert err[False] > 5e-3 and err[True] < 1e-4 and err[True] < err[False] / 100, err


def test_gauss_markov_random_walk_density():
    noise = ImuNoise(np.full(3, 1e-4), np.full(3, 1e-3), np.full(3, 1e-5), np.full(3, 1e-3), np.zeros(3),
                     np.zeros(3), 3600.0)
    m = ImuModel.from_noise(noise)
    np.testing.assert_allclose(m.gyro_bias_psd, 2 * 1e-10 / 3600.0)
    np.testing.assert_allclose(m.acc_bias_psd, 2 * 1e-6 / 3600.0)
    np.testing.assert_allclose(m.bias_sigmas(1.0)[3:], np.sqrt(2 * 1e-10 / 3600.0))
    assert np.all(gm_random_walk_psd(np.ones(3), np.inf) == 0)


def test_bias_random_walk_floor_below_navigation_grade():
    # A15-like navigation-grade IMU: 0.027 deg/h, 15 mGal, tau 4 h; the floors must not bind
    gb, ab, tau = np.radians(0.027) / 3600, 15e-5, 4 * 3600.0
    noise = ImuNoise(np.full(3, 5e-5), np.full(3, 5e-4), np.full(3, gb), np.full(3, ab), np.zeros(3),
                     np.zeros(3), tau)
    m = ImuModel.from_noise(noise)
    np.testing.assert_allclose(m.gyro_bias_psd, 2 * gb ** 2 / tau)
    np.testing.assert_allclose(m.acc_bias_psd, 2 * ab ** 2 / tau)


def test_stream_rates_kernel_equals_reference_compensation():
    rng = np.random.default_rng(5)
    n = 500
    t = 10 + 0.005 * np.arange(1, n + 1)
    imu = ImuData(t, rng.normal(size=(n, 3)) * 1e-3, rng.normal(size=(n, 3)) * 1e-2, t0=10.0)
    stream, _, _ = build_stream(imu, [10.0, 10.5, t[-1]])
    dth, dv = compensate_increments(imu.dtheta, imu.dvel)
    np.testing.assert_allclose(stream.acc, dv[stream.src] / imu.dt[stream.src, None], rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(stream.gyr, dth[stream.src] / imu.dt[stream.src, None], rtol=1e-14, atol=1e-16)


def test_set_gravity_reaches_the_factor():
    # the IMU factor holds the PIM, the PIM a pointer to its params: re-centring gravity
    # on a solved trajectory needs no re-preintegration
    acc, gyr, dt = _random_samples(200, seed=4)
    imu = ImuData(np.cumsum(dt) + 5.0, gyr * dt[:, None], acc * dt[:, None], t0=5.0)
    stream, idx, _ = build_stream(imu, [5.0, imu.t[-1]], compensate=False)
    pre = Preintegrator(stream, idx, _model(), True)
    p0 = earth.geodetic_to_ecef(0.5, 0.5, 0.0)
    pim, g = pre.segment(0, p0, np.zeros(3), np.zeros(6))
    f = gtsam.ImuFactor(0, 1, 2, 3, 4, pim)
    vals = gtsam.Values()
    vals.insert(0, gtsam.Pose3(gtsam.Rot3(), p0))
    vals.insert(1, np.zeros(3))
    vals.insert(2, gtsam.Pose3(gtsam.Rot3(), p0))
    vals.insert(3, np.zeros(3))
    vals.insert(4, gtsam.imuBias.ConstantBias())
    e0 = f.unwhitenedError(vals)
    pre.set_gravity(0, g + np.array([0.0, 0.0, 1e-3]))
    e1 = f.unwhitenedError(vals)
    T = pre.T[0]
    # the velocity residual moves by T * 1e-3 along z (body = ECEF axes here; the Earth
    # rotation during T turns it by ~1e-4 rad)
    assert abs(abs((e1 - e0)[8]) - T * 1e-3) < 1e-7, e1 - e0


def test_scale_noise_covers_a_one_sigma_scale_error():
    """Counting an unmodelled gyro scale factor (sigma gs) as white noise over a segment
    must give the preintegrated rotation the variance of a 1-sigma scale error,
    ``(gs * omega * T)^2``, about the turning axis, and nothing about the others."""
    from fusion.graph.preintegration import scale_noise_mats
    noise = ImuNoise(arw=np.full(3, 1e-4), vrw=np.full(3, 1e-3), gb_std=np.full(3, 1e-5),
                     ab_std=np.full(3, 1e-3), gs_std=np.full(3, 0.01), as_std=np.full(3, 0.0),
                     corr_time=3600.0)
    base = ImuModel.from_noise(noise)
    scaled = base.with_scale_noise(noise)
    n, T, omega = 200, 1.0, np.deg2rad(60.0)
    dt = np.full(n, T / n)
    gyr = np.tile([0.0, 0.0, omega], (n, 1))
    acc = np.tile([0.0, 0.0, -9.8], (n, 1))

    def rot_cov(mats):
        pim = gtsam.PreintegratedImuMeasurements(make_params(base, [0, 0, -9.8], False, _mats=mats),
                                                 gtsam.imuBias.ConstantBias())
        for k in range(n):
            pim.integrateMeasurement(acc[k], gyr[k], dt[k])
        return np.asarray(pim.preintMeasCov())[:3, :3]

    d = rot_cov(scale_noise_mats(scaled, acc, gyr, dt)) - rot_cov(scale_noise_mats(base, acc, gyr, dt))
    assert d[2, 2] == pytest.approx((0.01 * omega * T) ** 2, rel=0.02)
    assert abs(d[0, 0]) < 1e-3 * d[2, 2] and abs(d[1, 1]) < 1e-3 * d[2, 2]
