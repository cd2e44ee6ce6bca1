"""Errors against a reference, summaries, OB_GINS outage statistics and NEES."""
import numpy as np
import pytest
from scipy import stats

from fusion import metrics as Mx
from fusion.attitude import dcm_to_euler, euler_to_dcm, rot_z, rotvec_to_dcm
from fusion.earth import ecef_to_geodetic, geodetic_to_ecef, rot_ne
from fusion.types import Trajectory

D2R = np.pi / 180


def _reference(t, lat0=30.5, lon0=114.3):
    """A curving, climbing drive with rolling, pitching and turning attitude."""
    w = 2 * np.pi / 120
    lat = D2R * (lat0 + 1e-3 * np.sin(w * t))
    lon = D2R * (lon0 + 2e-3 * (1 - np.cos(w * t)))
    h = 50 + 0.5 * t
    vel = np.stack([10 * np.cos(w * t), 8 * np.sin(w * t), -0.5 + 0 * t], -1)
    eul = np.stack([0.1 * np.sin(0.3 * t), 0.05 * np.cos(0.2 * t), 3.0 * np.sin(w * t)], -1)
    return Trajectory(t, lat, lon, h, vel, eul)


def _displace(ref, d_ned, d_vel, yaw):
    """The reference moved by NED offsets, with velocity offsets and a yaw rotation about down."""
    p_e = geodetic_to_ecef(ref.lat, ref.lon, ref.h)
    R_en = np.swapaxes(rot_ne(ref.lat, ref.lon), -1, -2)
    lat, lon, h = ecef_to_geodetic(p_e + R_en @ np.asarray(d_ned, float))
    R = euler_to_dcm(*ref.euler.T)
    Rz = np.swapaxes(rot_z(yaw), -1, -2)                 # active rotation about NED down
    eul = np.stack(dcm_to_euler(Rz @ R), -1)
    return Trajectory(ref.t.copy(), lat, lon, h, ref.vel_n + d_vel, eul)


def test_known_offsets_and_yaw_rotation_are_recovered_exactly():
    t = np.arange(0.0, 200.0, 0.1)
    ref = _reference(t)
    d_ned, d_vel = np.array([3.0, -4.0, 2.0]), np.array([0.1, -0.2, 0.05])
    est = _displace(ref, d_ned, d_vel, 0.01)
    e = Mx.nav_errors(est, ref)
    assert np.allclose(e["pos"], d_ned, atol=1e-6)
    assert np.allclose(e["horizontal"], 5.0, atol=1e-6)
    assert np.allclose(e["vel"], d_vel, atol=1e-12)
    assert np.allclose(e["att"], [0, 0, 0.01], atol=1e-10)
    assert np.allclose(e["rot_n"], [0, 0, 0.01], atol=1e-10)
    R_bn = np.swapaxes(euler_to_dcm(*ref.euler.T), -1, -2)
    assert np.allclose(e["rot_b"], R_bn @ [0, 0, 0.01], atol=1e-10)
    s = Mx.summary(e)
    assert np.isclose(s["rms"]["north"], 3.0) and np.isclose(s["max"]["east"], 4.0)
    assert np.isclose(s["rms"]["horizontal"], 5.0) and np.isclose(s["rms"]["vd"], 0.05)
    assert np.isclose(s["max"]["yaw"], 0.01) and s["rms"]["roll"] < 1e-10 and s["n"] == len(t)
    assert "horizontal [m]" in Mx.format_summary(s)


def test_interpolated_reference_and_common_times():
    """Reference at 10 Hz linear in time (constant-rate attitude about a fixed axis): the
    estimate at in-between times sees exactly its own offsets."""
    t = np.arange(0.0, 60.0, 0.1)
    ax = np.array([0.2, -0.3, 0.9]) / np.linalg.norm([0.2, -0.3, 0.9])
    R0 = euler_to_dcm(0.1, -0.2, 1.0)

    def traj(tt):
        R = R0 @ rotvec_to_dcm(0.02 * tt[:, None] * ax)
        return Trajectory(tt, D2R * (30 + 1e-5 * tt), D2R * (114 + 2e-5 * tt), 10 + 0.3 * tt,
                          np.stack([1 + 0.01 * tt, 2 - 0.02 * tt, 0 * tt], -1), np.stack(dcm_to_euler(R), -1))

    ref = traj(t)
    te = np.arange(0.05, 59.9, 0.2)                      # between reference samples
    est = _displace(traj(te), [1.0, 2.0, -0.5], [0.0, 0.0, 0.1], -0.02)
    e = Mx.nav_errors(est, ref)
    assert np.allclose(e["t"], te)
    assert np.allclose(e["pos"], [1.0, 2.0, -0.5], atol=1e-6)
    assert np.allclose(e["vel"], [0, 0, 0.1], atol=1e-12)
    assert np.allclose(e["att"][:, 2], -0.02, atol=1e-9) and np.allclose(e["rot_n"], [0, 0, -0.02], atol=1e-9)
    # explicit common times: both interpolated, clipped to the overlap
    e2 = Mx.nav_errors(est, ref, t=np.arange(-5.0, 70.0, 1.0))
    assert e2["t"][0] == 1.0 and e2["t"][-1] == 59.0
    assert np.allclose(e2["pos"], [1.0, 2.0, -0.5], atol=1e-3)   # est now interpolated too
    with pytest.raises(ValueError, match="overlap"):
        Mx.nav_errors(traj(te + 1000), ref)


def test_longitude_wrap_is_not_an_error():
    t = np.arange(0.0, 20.0, 1.0)
    lon = D2R * (179.9995 + 1e-4 * t)                   # crosses +180 deg at t = 5 s
    lon = (lon + np.pi) % (2 * np.pi) - np.pi
    z = np.zeros((len(t), 3))
    ref = Trajectory(t, np.full(len(t), 0.3), lon, np.zeros(len(t)), z, z)
    te = t[:-1] + 0.5
    lon_e = (D2R * (179.9995 + 1e-4 * te) + np.pi) % (2 * np.pi) - np.pi
    est = Trajectory(te, np.full(len(te), 0.3), lon_e, np.zeros(len(te)), z[:-1], z[:-1])
    e = Mx.nav_errors(est, ref)
    assert np.abs(e["pos"]).max() < 1e-6


def test_summary_skip_and_values():
    t = np.arange(0.0, 100.0, 1.0)
    pos = np.zeros((100, 3))
    pos[:10, 0] = 100.0                                  # a bad start to be skipped
    pos[10:, 0] = np.where(np.arange(90) % 2, 3.0, -3.0)
    pos[10:, 1] = 4.0
    z = np.zeros((100, 3))
    errs = dict(t=t, pos=pos, vel=z, att=z, horizontal=np.hypot(pos[:, 0], pos[:, 1]))
    s = Mx.summary(errs, skip=10.0)
    assert s["n"] == 90 and s["span"] == (10.0, 99.0)
    assert np.isclose(s["rms"]["north"], 3.0) and np.isclose(s["max"]["north"], 3.0)
    assert np.isclose(s["rms"]["horizontal"], 5.0) and np.isclose(s["max"]["horizontal"], 5.0)
    assert np.isclose(Mx.summary(errs)["max"]["north"], 100.0)
    with pytest.raises(ValueError, match="skipping"):
        Mx.summary(errs, skip=1000)


def test_ob_gins_outage_windows():
    """T0 = 456700, L = 60, P = 150: epochs 456700..456759 go, 456699 is the last kept and
    456760 the first back; then every 150 s."""
    w = Mx.outage_windows(456700, 60, 150, t_end=457300)
    assert w == [(456699.0, 456760.0), (456849.0, 456910.0), (456999.0, 457060.0),
                 (457149.0, 457210.0), (457299.0, 457360.0)]
    assert Mx.outage_windows(456700, 60, 150, t_end=457299.5)[-1] == (457149.0, 457210.0)
    tg = np.arange(456600.0, 457400.0)
    removed = tg[Mx.outage_mask(tg, 456700, 60, 150)]
    assert removed[0] == 456700 and removed[59] == 456759 and removed[60] == 456850
    assert len(removed) == 5 * 60 and 456760 not in removed and 456699 not in removed
    for s, e in w:                                       # the mask and the windows agree
        inside = tg[(tg > s) & (tg < e)]
        assert np.all(np.isin(inside, removed)) and len(inside) == 60


def test_outage_errors_final_and_max():
    t = np.arange(456600.0, 457400.0)
    w = Mx.outage_windows(456700, 60, 150, t_end=457300)
    pos = np.zeros((len(t), 3))
    att = np.zeros((len(t), 3))
    for k, (s, e) in enumerate(w):                       # error grows through each gap
        inside = (t > s) & (t < e)
        grow = (k + 1) * 0.1 * (t[inside] - s)
        pos[inside, 0] = grow
        pos[inside, 2] = -0.5 * grow
        att[inside, 2] = -1e-4 * grow
        pos[inside, 1] = np.where(t[inside] == s + 30, 50.0 * (k + 1), 0.0)   # a mid-outage spike
        pos[t == e, 0] = 1e3                             # GNSS back: not part of the outage
    errs = dict(t=t, pos=pos, vel=np.zeros_like(pos), att=att, horizontal=np.hypot(pos[:, 0], pos[:, 1]))
    o = Mx.outage_errors(errs, w)
    k = np.arange(1, 6)
    assert np.allclose(o["final_horizontal"], k * 0.1 * 60)          # at T0 + kP + L - 1
    assert np.allclose(o["max_horizontal"], np.hypot(k * 0.1 * 30, 50.0 * k))
    assert np.allclose(o["max_down"], 0.5 * k * 6.0) and np.allclose(o["max_yaw"], 1e-4 * k * 6.0)
    assert np.isclose(o["mean"]["final_horizontal"], 18.0) and np.isclose(o["max"]["final_horizontal"], 30.0)
    assert o["windows"].shape == (5, 2)
    # a window past the data is dropped
    assert len(Mx.outage_errors(errs, w + [(5e5, 5e5 + 60)])["final_horizontal"]) == 5


def test_nees_of_consistent_samples_lies_in_the_chi_square_band():
    rng = np.random.default_rng(7)
    N, n = 4000, 3
    A = rng.standard_normal((N, n, n))
    P = A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(n)     # a different covariance each epoch
    L = np.linalg.cholesky(P)
    err = np.einsum("nij,nj->ni", L, rng.standard_normal((N, n)))
    r = Mx.nees(err, P)
    lo, hi = r["band"]
    assert np.isclose(lo, stats.chi2.ppf(0.025, n * N) / N) and np.isclose(hi, stats.chi2.ppf(0.975, n * N) / N)
    assert 2.92 < lo < 2.93 and 3.07 < hi < 3.08          # 3 -+ 1.96 sqrt(2 * 3 / N)
    assert r["consistent"] and lo < r["mean"] < hi and r["nees"].shape == (N,)
    # 10 % optimistic covariance: inconsistent
    assert not Mx.nees(1.1 * err, P)["consistent"]
    # diagonal covariance through std
    sd = np.sqrt(np.diagonal(P, axis1=1, axis2=2))
    P_diag = np.eye(n) * sd[:, None, :] ** 2
    assert np.allclose(Mx.nees(err, std=sd)["nees"], Mx.nees(err, P_diag)["nees"])
    assert np.allclose(Mx.nees(err, std=sd)["nees"], np.sum((err / sd) ** 2, -1))
    # one epoch, one run: the familiar chi-square(3) band
    assert np.allclose(Mx.nees_band(3), (0.2158, 9.3484), atol=1e-4)


def test_nees_monte_carlo_epoch_average():
    rng = np.random.default_rng(8)
    M, N, n = 50, 200, 2
    sd = np.array([0.5, 2.0])
    err = sd * rng.standard_normal((M, N, n))
    r = Mx.nees(err, np.diag(sd ** 2))
    lo, hi = r["epoch_band"]
    assert np.isclose(lo, stats.chi2.ppf(0.025, n * M) / M)
    inside = np.mean((r["epoch_mean"] >= lo) & (r["epoch_mean"] <= hi))
    assert 0.90 < inside <= 1.0 and r["consistent"] and r["nees"].shape == (M, N)
