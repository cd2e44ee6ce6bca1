"""The compiled Earth / rotation kernels (fusion.earth_kernels) against the readable numpy
reference (fusion.earth, fusion.attitude): the one module strapdown, filter and graph use."""
import numpy as np
import pytest

from fusion import attitude, earth
from fusion import earth_kernels as ek

RNG = np.random.default_rng(11)
N = 300
# latitudes: random, plus the equator, the poles and within 1e-7 rad (0.6 m) of them
LAT = np.concatenate([RNG.uniform(-np.pi / 2, np.pi / 2, N),
                      [0.0, np.pi / 2, -np.pi / 2, np.pi / 2 - 1e-7, -np.pi / 2 + 1e-7, 1e-12]])
LON = RNG.uniform(-np.pi, np.pi, LAT.size)
H_NEAR = RNG.uniform(-1000.0, 20_000.0, LAT.size)
H_ORBIT = RNG.uniform(20_000.0, 3.6e7, LAT.size)      # up to geostationary height


def _rows(fun, *cols):
    """A scalar kernel applied row by row -> (N, k) array."""
    return np.array([fun(*a) for a in zip(*cols)], float)


def test_normal_gravity_models_match_reference():
    """Somigliana (WGS84) and the GRS80 series equal earth.normal_gravity to 1e-15 relative."""
    for h in (H_NEAR, H_ORBIT[:50] / 100.0):
        s2 = np.sin(LAT) ** 2
        for model, fun in (("wgs84", ek.normal_gravity_wgs84), ("grs80", ek.normal_gravity_grs80)):
            ref = earth.normal_gravity(LAT[:h.size], h, model)
            got = _rows(fun, s2[:h.size], h)
            assert np.abs(got / ref - 1.0).max() < 1e-15, model


@pytest.mark.parametrize("h", [H_NEAR, H_ORBIT], ids=["near", "orbit"])
def test_gravity_and_gravitation_vectors_match_reference(h):
    """Gravity g_e and gravitation G_e = g_e - centrifugal at the geodetic point: the normal
    models along the ellipsoid normal (earth.normal_gravity x the down axis of
    earth.rot_ne, i.e. independent of any ECEF -> geodetic inversion), the zonal J2..J8
    field as earth.gravitation_zonal; all to 2e-15 relative (the normal-gravity height
    polynomials, extrapolated to orbit, reach 800 m/s^2 there)."""
    p = earth.geodetic_to_ecef(LAT, LON, h)
    down = earth.rot_ne(LAT, LON)[..., 2, :]
    cen = earth.centrifugal_ecef(p)
    gprm = np.array([0.0, 0.0, 0.0, 0.0, earth.OMEGA_E])
    for model, code in ek.GRAVITY_CODES.items():
        if model == "zonal":
            G_ref = earth.gravitation_zonal(p)
        else:
            G_ref = earth.normal_gravity(LAT, h, model)[:, None] * down - cen
        g = np.empty_like(p)
        G = np.empty_like(p)
        ek.gravity_array(p, code, gprm, g)
        ek.gravitation_array(p, code, G)
        tol = 2e-15 * np.linalg.norm(G_ref, axis=1)[:, None]
        assert np.all(np.abs(G - G_ref) <= tol), model
        assert np.all(np.abs(g - (G_ref + cen)) <= tol), model


def test_teaching_gravity_fields():
    """Central field -GM p / |p|^3 of the sphere (memo fig. 7) and the flat Earth's constant."""
    p = earth.geodetic_to_ecef(LAT, LON, H_NEAR)
    gm = 3.9e14
    g = np.empty_like(p)
    ek.gravity_array(p, ek.G_CENTRAL, np.array([gm, 0, 0, 0, 0.0]), g)
    r = np.linalg.norm(p, axis=1)
    assert np.abs(g + gm * p / r[:, None] ** 3).max() < 1e-14
    ek.gravity_array(p[:3], ek.G_CONSTANT, np.array([0.0, 1.0, -2.0, 9.8, 0.0]), g[:3])
    assert np.array_equal(g[:3], np.tile([1.0, -2.0, 9.8], (3, 1)))


def test_radii_and_rates_match_reference():
    """Radii of curvature (E5), Earth rate (E7) and transport rate (E6) equal earth.py's."""
    sl, cl = np.sin(LAT), np.cos(LAT)
    rm, rn = earth.radii(LAT)
    got = _rows(ek.radii, sl)
    assert np.abs(got[:, 0] / rm - 1.0).max() < 1e-15
    assert np.abs(got[:, 1] / rn - 1.0).max() < 1e-15
    assert np.abs(_rows(ek.earth_rate_n, sl, cl) - earth.earth_rate_n(LAT)).max() < 1e-20
    v_n = RNG.normal(0.0, 100.0, (LAT.size, 3))
    ok = np.abs(LAT) < np.pi / 2 - 1e-3            # tan(lat) is singular at the poles
    ref = earth.transport_rate_n(LAT[ok], H_NEAR[ok], v_n[ok])
    got = _rows(ek.transport_rate_n, sl[ok], cl[ok], H_NEAR[ok], v_n[ok, 0], v_n[ok, 1])
    assert np.abs(got - ref).max() < 1e-12 * np.abs(ref).max()


@pytest.mark.parametrize("h", [H_NEAR, H_ORBIT], ids=["near", "orbit"])
def test_ecef_geodetic_round_trip(h):
    """ECEF -> geodetic returns the generating geodetic point, from below the ellipsoid to
    geostationary height, poles included: latitude to 2e-15 rad, height and longitude to
    4 ulp of the ECEF coordinates (the rounding of the input itself: 3.7 nm at the surface,
    30 nm at 42000 km); geodetic -> ECEF equals earth.geodetic_to_ecef as closely; the
    (sin, cos) of latitude is a unit pair to 4 ulp."""
    p = earth.geodetic_to_ecef(LAT, LON, h)
    out = np.empty_like(p)
    ek.geodetic_array(p, out)
    assert np.abs(out[:, 0] - LAT).max() < 2e-15
    ulp4 = 4.0 * np.spacing(np.linalg.norm(p, axis=1))
    assert np.all(np.abs(out[:, 2] - h) <= ulp4)
    rho = np.hypot(p[:, 0], p[:, 1])
    dlon = np.abs(np.angle(np.exp(1j * (out[:, 1] - LON))))
    assert np.all(dlon * rho <= ulp4)
    back = _rows(ek.ecef_from_geodetic, LAT, LON, h)
    assert np.all(np.linalg.norm(back - p, axis=1) <= ulp4)
    la, lo, hh = earth.ecef_to_geodetic(p)            # the numpy reference, same accuracy
    assert np.abs(la - LAT).max() < 2e-15
    assert np.all(np.abs(hh - h) <= ulp4)
    assert np.all(np.abs(np.angle(np.exp(1j * (lo - LON)))) * rho <= ulp4)
    sc = _rows(ek.geodetic_sc, p[:, 0], p[:, 1], p[:, 2])
    assert np.abs(sc[:, 0] ** 2 + sc[:, 1] ** 2 - 1.0).max() <= 4 * np.finfo(float).eps


def test_rotations_match_reference():
    """R_ne (E1), quaternion -> DCM, product, exponential (both sides of its series
    threshold), rotation of a vector and the skew matrix equal fusion.earth / attitude."""
    R = np.empty((3, 3))
    for la, lo in zip(LAT[:50], LON[:50]):
        ek.rot_ne(la, lo, R)
        assert np.abs(R - earth.rot_ne(la, lo)).max() < 1e-15
    q = RNG.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    r = RNG.normal(size=(50, 4))
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    v = RNG.normal(size=(50, 3))
    for i in range(50):
        ek.quat_to_dcm(q[i], R)
        assert np.abs(R - attitude.quat_to_dcm(q[i])).max() < 1e-15
        assert np.abs(np.array(ek.qmul(*q[i], *r[i])) - attitude.quat_multiply(q[i], r[i])).max() < 1e-15
        assert np.abs(np.array(ek.qrot(*q[i], *v[i])) - R @ v[i]).max() < 1e-14
    for ang in (0.0, 1e-9, 3e-3, 9.9e-3, 1.01e-2, 0.5, 3.0):
        phi = ang * np.array([0.6, -0.8, 0.0])
        assert np.abs(np.array(ek.qexp(*phi)) - attitude.rotvec_to_quat(phi)).max() < 1e-16
    M = np.zeros((6, 6))
    ek.set_skew(M, 2, 3, *v[0], -2.0)
    assert np.array_equal(M[2:5, 3:6], -2.0 * attitude.skew(v[0]))
    assert np.abs(M[2:5, 3:6] @ v[1] + 2.0 * np.cross(v[0], v[1])).max() < 1e-14
    assert np.count_nonzero(M) == 6
