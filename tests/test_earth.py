"""WGS84 Earth model (memo appendix E) against published values and independent models."""
import numpy as np
import pytest

from fusion import earth as E

LATS = np.deg2rad([0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 89.9])


def test_normal_gravity_equator_and_pole():
    # WGS84 (NIMA TR8350.2 table 3.4): 9.7803253359 and 9.8321849378 m/s^2
    assert E.normal_gravity(0.0) == pytest.approx(9.7803253359, abs=1e-10)
    assert E.normal_gravity(np.pi / 2) == pytest.approx(9.8321849378, abs=1e-10)


def test_normal_gravity_decreases_with_height_free_air_gradient():
    # free-air gradient about -3.086e-6 (m/s^2)/m at mid latitudes
    lat = np.deg2rad(45.0)
    grad = (E.normal_gravity(lat, 100.0) - E.normal_gravity(lat, 0.0)) / 100.0
    assert grad == pytest.approx(-3.086e-6, rel=2e-3)


def test_gravitation_plus_centrifugal_is_normal_gravity():
    # J2..J8 potential gradient (independent of Somigliana) + centrifugal == normal gravity
    for h in (0.0, 1000.0, 10000.0):
        p = E.geodetic_to_ecef(LATS, 0.7, h)
        g_zonal = E.gravitation_zonal(p) + E.centrifugal_ecef(p)
        dmag = np.linalg.norm(g_zonal, axis=-1) - E.normal_gravity(LATS, h)
        assert np.max(np.abs(dmag)) < 1e-6
    p0 = E.geodetic_to_ecef(LATS, 0.7, 0.0)
    assert np.max(np.linalg.norm(E.gravitation_zonal(p0) + E.centrifugal_ecef(p0) - E.gravity_ecef(p0), axis=-1)) < 1e-9


def test_plumb_line_curvature_of_normal_field():
    # Off the ellipsoid the normal plumb line is curved: the gravity vector leaves the
    # ellipsoid normal by about 0.17" per km of height times sin(2 lat) (Heiskanen &
    # Moritz 1967, sec. 5-6), its down direction tilting toward the equator.
    for lat_deg, sign in ((45.0, -1.0), (-45.0, 1.0)):
        lat = np.deg2rad(lat_deg)
        p = E.geodetic_to_ecef(lat, 0.0, 5000.0)
        g_n = E.rot_ne(lat, 0.0) @ E.gravity_ecef(p, "zonal")
        tilt_arcsec = np.rad2deg(np.arctan2(g_n[0], g_n[2])) * 3600   # + = down tilts north
        assert tilt_arcsec == pytest.approx(sign * 0.17 * 5.0, rel=0.05)


def test_gravitation_is_normal_gravity_minus_centrifugal():
    p = E.geodetic_to_ecef(np.deg2rad(30.0), 1.0, 500.0)
    G = E.gravitation_ecef(p)
    w = E.W_IE_E
    assert np.allclose(G - np.cross(w, np.cross(w, p)), E.gravity_ecef(p), atol=1e-15)
    # the centrifugal term is what GTSAM would count twice: ~1.7e-2 m/s^2 at 30 deg
    assert np.linalg.norm(G - E.gravity_ecef(p)) == pytest.approx(E.OMEGA_E ** 2 * np.hypot(p[0], p[1]), rel=1e-12)


def test_grs80_series_close_to_wgs84():
    # KF-GINS's GRS80 series and WGS84 Somigliana differ by the GM/ellipsoid change: ~1.4e-6
    d = E.normal_gravity(LATS, 0.0, "grs80") - E.normal_gravity(LATS, 0.0)
    assert np.all(np.abs(d - 1.44e-6) < 0.1e-6)


def test_radii_of_curvature_eq_e5():
    Rm, Rn = E.radii(np.array([0.0, np.pi / 2]))
    assert Rn[0] == pytest.approx(E.A)                     # equator: prime vertical = a
    assert Rm[0] == pytest.approx(E.A * (1 - E.E2))        # b^2/a
    assert Rm[1] == pytest.approx(Rn[1])                   # pole: both a/sqrt(1-e2)
    assert Rn[1] == pytest.approx(E.A / np.sqrt(1 - E.E2))


def test_schuler_period_from_memo_constants():
    # memo appendix D: g = 32.17 ft/s^2, R = 20,925,646 ft -> 84.46 min
    assert E.schuler_period(E.MEMO_G, E.MEMO_R) / 60 == pytest.approx(84.46, abs=0.005)
    assert E.schuler_period() / 60 == pytest.approx(84.4, abs=0.2)


def test_vertical_time_constant():
    assert E.vertical_time_constant() == pytest.approx(570.0, rel=0.01)


def test_earth_rate_ned_eq_e7():
    lat = np.deg2rad(40.0)
    w_n = E.earth_rate_n(lat)
    assert np.allclose(w_n, E.rot_ne(lat, 1.2) @ E.W_IE_E, atol=1e-18)
    assert np.rad2deg(E.OMEGA_E) * 3600 == pytest.approx(15.041067, abs=1e-5)


def test_rot_ne_is_eq_e1_product():
    lat, lon = 0.6, -2.1
    M1 = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]])
    c, s = np.cos(lat), np.sin(lat)
    M2 = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    c, s = np.cos(lon), np.sin(lon)
    M3 = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])
    assert np.allclose(E.rot_ne(lat, lon), M1 @ M2 @ M3, atol=1e-15)


def test_transport_rate_eq_e6_matches_dcm_derivative():
    # d/dt R_ne = -[w_en_n x] R_ne (memo eq. E2/C11) checked by finite differences
    lat, lon, h, v_n = 0.5, 0.2, 300.0, np.array([120.0, -80.0, 5.0])
    Rm, Rn = E.radii(lat)
    dt = 1e-3
    lat2 = lat + v_n[0] / (Rm + h) * dt
    lon2 = lon + v_n[1] / ((Rn + h) * np.cos(lat)) * dt
    dR = (E.rot_ne(lat2, lon2) - E.rot_ne(lat, lon)) / dt
    W = -dR @ E.rot_ne(lat, lon).T
    w_fd = np.array([W[2, 1], W[0, 2], W[1, 0]])
    assert np.allclose(w_fd, E.transport_rate_n(lat, h, v_n), rtol=1e-4, atol=1e-12)


def test_geodetic_ecef_round_trip():
    lat = np.deg2rad(np.array([-89.0, -30.0, 0.0, 45.0, 89.999]))
    lon = np.deg2rad(np.array([-179.0, 10.0, 0.0, 120.0, 33.0]))
    h = np.array([-100.0, 0.0, 10.0, 12000.0, 500.0])
    p = E.geodetic_to_ecef(lat, lon, h)
    la, lo, hh = E.ecef_to_geodetic(p)
    assert np.allclose(la, lat, atol=1e-11) and np.allclose(lo, lon, atol=1e-11)
    assert np.allclose(hh, h, atol=1e-6)
