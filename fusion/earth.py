"""The rotating-Earth model: WGS84 ellipsoid, radii of curvature, gravity and gravitation,
Earth and transport rates (memo appendix E), and geodetic <-> ECEF conversion: the readable
numpy reference of the compiled kernels in :mod:`fusion.earth_kernels`.

All angles in radians, all lengths in metres, SI everywhere. Functions broadcast over
numpy arrays; vectors carry their frame as a suffix (``p_e`` ECEF position, ``v_n`` NED
velocity).

Gravity vocabulary (memo eq. 4 and its discussion):

* *gravitation* ``G`` is the mass attraction of the Earth alone;
* *gravity* ``g = G - w_ie x (w_ie x p)`` adds the centrifugal term of the rotating
  Earth and is what a plumb line (and an accelerometer at rest, negated) shows.
  *Normal gravity* is the gravity of the WGS84 level ellipsoid (Somigliana).

A navigator mechanized in the inertial or ECEF frame with explicit Coriolis and
centrifugal terms must add *gravitation*; a local-level one adds *gravity*.
"""
from __future__ import annotations

import numpy as np
import pymap3d

# --- WGS84 defining and derived constants (NIMA TR8350.2) ---------------------------
A = 6378137.0                      #: semi-major axis a [m]
F = 1.0 / 298.257223563            #: flattening f
E2 = F * (2.0 - F)                 #: first eccentricity squared (memo: 0.00669438)
B = A * (1.0 - F)                  #: semi-minor axis b [m]
GM = 3.986004418e14                #: Earth's gravitational constant [m^3/s^2]
OMEGA_E = 7.292115e-5              #: Earth rotation rate w_ie [rad/s] (memo eq. E7)
W_IE_E = np.array([0.0, 0.0, OMEGA_E])   #: Earth rate in ECEF [rad/s]

GAMMA_E = 9.7803253359             #: normal gravity at the equator [m/s^2]
GAMMA_P = 9.8321849378             #: normal gravity at the poles [m/s^2]
SOMIGLIANA_K = B * GAMMA_P / (A * GAMMA_E) - 1.0
M_RATIO = OMEGA_E ** 2 * A ** 2 * B / GM   #: m = w^2 a^2 b / GM

# Even zonal harmonics of the WGS84 normal field (Moritz 1980 / TR8350.2 eq. 3-51):
# J2 from the normalized C20, higher ones from the closed-form series.
J2 = 0.484166774985e-3 * np.sqrt(5.0)


def _j2n(n: int) -> float:
    return (-1) ** (n + 1) * 3.0 * E2 ** n / ((2 * n + 1) * (2 * n + 3)) * (1.0 - n + 5.0 * n * J2 / E2)


J_ZONAL = (J2, _j2n(2), _j2n(3), _j2n(4))   #: J2, J4, J6, J8 of the normal field

#: gravity models selectable by name: "wgs84" (Somigliana closed form, the default),
#: "grs80" (the GRS80 series of Torge & Mueller used by KF-GINS / OB_GINS),
#: "zonal" (gravitation from the J2..J8 normal potential, plumb-line curvature included).
GRAVITY_MODELS = ("wgs84", "grs80", "zonal")

# --- Memo's own constants (appendix D and E), for the teaching checks -------------------
FT = 0.3048
MEMO_G = 32.17 * FT                #: g used in appendix D [m/s^2]
MEMO_R = 20925646.0 * FT           #: Earth radius used in appendix D [m]


def radii(lat):
    """Meridian and prime-vertical radii of curvature, memo eq. (E5).

    Returns
    -------
    R_m, R_n : meridian radius (memo R_m) and prime-vertical radius (memo R_p) [m].
    """
    s2 = np.sin(lat) ** 2
    w = 1.0 - E2 * s2
    return A * (1.0 - E2) / (w * np.sqrt(w)), A / np.sqrt(w)


def normal_gravity(lat, h=0.0, model: str = "wgs84"):
    """Magnitude of normal gravity [m/s^2] at geodetic latitude ``lat`` and height ``h``.

    ``wgs84``: Somigliana's closed form with the second-order height correction
    (TR8350.2 eq. 4-1 and 4-3). ``grs80``: the series expansion used by KF-GINS and
    OB_GINS (Torge & Mueller 2012), which the i2Nav synthetic drives were made with.
    """
    s2 = np.sin(lat) ** 2
    if model == "grs80":
        s4 = s2 * s2
        g0 = 9.7803267715 * (1 + 0.0052790414 * s2 + 0.0000232718 * s4 + 0.0000001262 * s2 * s4
                             + 0.0000000007 * s4 * s4)
        return g0 - (3.0877e-6 - 4.3e-9 * s2) * h + 0.72e-12 * h * h
    if model not in ("wgs84", "zonal"):
        raise ValueError(f"unknown gravity model {model!r}; choose one of {GRAVITY_MODELS}")
    g0 = GAMMA_E * (1.0 + SOMIGLIANA_K * s2) / np.sqrt(1.0 - E2 * s2)
    return g0 * (1.0 - 2.0 / A * (1.0 + F + M_RATIO - 2.0 * F * s2) * h + 3.0 * h * h / A ** 2)


def rot_ne(lat, lon):
    """``R_ne``: ECEF -> NED coordinate transformation, the memo's C_E^N of eq. (E1).

    Shape ``(..., 3, 3)``; ``R_en = swapaxes(R_ne, -1, -2)``.
    """
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    if np.size(sl) == 1 and np.size(so) == 1:      # one point: the same numbers, no stacking
        shape = np.shape(sl * so)
        sl, cl, so, co = (float(np.ravel(x)[0]) for x in (sl, cl, so, co))
        R = np.array([[-sl * co, -sl * so, cl + 0.0], [-so + 0.0, co + 0.0, 0.0], [-cl * co, -cl * so, -sl + 0.0]])
        return R.reshape(shape + (3, 3))
    z = np.zeros_like(sl * so)
    return np.stack([
        np.stack([-sl * co, -sl * so, cl + z], -1),
        np.stack([-so + z, co + z, z], -1),
        np.stack([-cl * co, -cl * so, -sl + z], -1)], -2)


def geodetic_to_ecef(lat, lon, h):
    """ECEF position ``p_e`` (..., 3) [m] of a geodetic point (WGS84, via pymap3d)."""
    x, y, z = pymap3d.geodetic2ecef(lat, lon, h, deg=False)
    return np.stack(np.broadcast_arrays(x, y, z), -1).astype(float)


def ecef_to_geodetic(p_e):
    """Geodetic latitude, longitude [rad] and ellipsoidal height [m] of ``p_e`` (WGS84).

    Bowring's (1976) iteration on the parametric latitude ``beta``: from
    ``tan(beta) = a z / (b rho)``, ``tan(lat) = (z + e'^2 b sin^3 beta) / (rho - e^2 a cos^3 beta)``
    and ``tan(beta) = (1 - f) tan(lat)``, twice (below 1e-15 rad from the surface to GNSS
    orbits); then ``h = rho cos(lat) + z sin(lat) - a sqrt(1 - e^2 sin^2 lat)``, well
    conditioned at every latitude, the poles included. The compiled twin is
    :func:`fusion.earth_kernels.geodetic_sc`, which carries the angles as (sin, cos) pairs.
    """
    p_e = np.asarray(p_e, float)
    x, y, z = p_e[..., 0], p_e[..., 1], p_e[..., 2]
    rho = np.hypot(x, y)
    ep2 = E2 / (1.0 - E2)
    beta = np.arctan2(A * z, B * rho)
    for _ in range(2):
        lat = np.arctan2(z + ep2 * B * np.sin(beta) ** 3, rho - E2 * A * np.cos(beta) ** 3)
        beta = np.arctan2((1.0 - F) * np.sin(lat), np.cos(lat))
    sl = np.sin(lat)
    h = rho * np.cos(lat) + z * sl - A * np.sqrt(1.0 - E2 * sl * sl)
    return np.asarray(lat, float), np.asarray(np.arctan2(y, x), float), np.asarray(h, float)


def centrifugal_ecef(p_e):
    """Centrifugal acceleration ``-w_ie x (w_ie x p)`` of the rotating Earth, ECEF [m/s^2]."""
    p_e = np.asarray(p_e, float)
    out = np.zeros_like(p_e)
    out[..., 0] = OMEGA_E ** 2 * p_e[..., 0]
    out[..., 1] = OMEGA_E ** 2 * p_e[..., 1]
    return out


def gravity_ecef(p_e, model: str = "wgs84"):
    """Normal gravity vector ``g_e`` (..., 3) [m/s^2] at ECEF position ``p_e``.

    ``wgs84`` and ``grs80`` put the normal-gravity magnitude along the ellipsoid normal
    (down), the convention of local-level navigators; ``zonal`` is the gradient of the
    J2..J8 normal potential plus the centrifugal term.
    """
    if model == "zonal":
        return gravitation_zonal(p_e) + centrifugal_ecef(p_e)
    lat, lon, h = ecef_to_geodetic(p_e)
    down_e = rot_ne(lat, lon)[..., 2, :]
    return normal_gravity(lat, h, model)[..., None] * down_e


def gravitation_ecef(p_e, model: str = "wgs84"):
    """Gravitation (mass attraction) ``G_e = g_e + w_ie x (w_ie x p)`` at ``p_e`` [m/s^2].

    This, not normal gravity, is the ``n_gravity`` of an ECEF preintegration with
    ``omegaCoriolis = w_ie``: normal gravity already holds the centrifugal term.
    """
    if model == "zonal":
        return gravitation_zonal(p_e)
    return gravity_ecef(p_e, model) - centrifugal_ecef(p_e)


def _legendre_even(u):
    """P2, P4, P6, P8 and their derivatives at ``u``."""
    u2 = u * u
    p = (
        (3 * u2 - 1) / 2,
        (35 * u2 ** 2 - 30 * u2 + 3) / 8,
        (231 * u2 ** 3 - 315 * u2 ** 2 + 105 * u2 - 5) / 16,
        (6435 * u2 ** 4 - 12012 * u2 ** 3 + 6930 * u2 ** 2 - 1260 * u2 + 35) / 128,
    )
    dp = (
        3 * u,
        (140 * u2 * u - 60 * u) / 8,
        (1386 * u2 ** 2 * u - 1260 * u2 * u + 210 * u) / 16,
        (51480 * u2 ** 3 * u - 72072 * u2 ** 2 * u + 27720 * u2 * u - 2520 * u) / 128,
    )
    return p, dp


def gravitation_zonal(p_e):
    """Gravitation from the normal potential ``V = GM/r [1 - sum J2n (a/r)^2n P2n(z/r)]``.

    The gradient of the point-mass plus J2..J8 zonal terms; truncation error below
    1e-8 m/s^2. Independent of :func:`normal_gravity`, which it checks.
    """
    p_e = np.asarray(p_e, float)
    r = np.linalg.norm(p_e, axis=-1)
    rhat = p_e / r[..., None]
    u = rhat[..., 2]
    zhat = np.zeros_like(p_e)
    zhat[..., 2] = 1.0
    grad_u = (zhat - u[..., None] * rhat) / r[..., None]
    # V = GM [ r^-1 - sum_n J2n a^2n r^-(2n+1) P2n(u) ]
    acc = -GM / r[..., None] ** 2 * rhat
    p, dp = _legendre_even(u)
    for n, (jn, pn, dpn) in enumerate(zip(J_ZONAL, p, dp), start=1):
        k = 2 * n + 1
        c = GM * jn * A ** (2 * n)
        # grad(r^-k P(u)) = -k r^-(k+1) P rhat + r^-k P'(u) grad u
        term = -k * r[..., None] ** (-k - 1) * pn[..., None] * rhat + r[..., None] ** (-k) * dpn[..., None] * grad_u
        acc = acc - c * term
    return acc


def earth_rate_n(lat):
    """Earth rate in NED, memo eq. (E7): ``(W cos(lat), 0, -W sin(lat))`` [rad/s]."""
    lat = np.asarray(lat, float)
    return np.stack([OMEGA_E * np.cos(lat), np.zeros_like(lat), -OMEGA_E * np.sin(lat)], -1)


def transport_rate_n(lat, h, v_n):
    """Transport rate ``w_en_n`` of the NED frame over the Earth, memo eq. (E6) [rad/s]."""
    v_n = np.asarray(v_n, float)
    R_m, R_n = radii(lat)
    vn, ve = v_n[..., 0], v_n[..., 1]
    return np.stack([ve / (R_n + h), -vn / (R_m + h), -ve * np.tan(lat) / (R_n + h)], -1)


def schuler_period(g=None, R=None):
    """Schuler period ``2 pi sqrt(R/g)`` [s] (memo appendix D); WGS84 mean values by default."""
    g = normal_gravity(np.deg2rad(45.0)) if g is None else g
    R = np.sqrt(np.prod(radii(np.deg2rad(45.0)))) if R is None else R
    return 2.0 * np.pi * np.sqrt(R / g)


def vertical_time_constant(g=None, R=None):
    """Time constant ``sqrt(R / 2g)`` [s] of the unaided vertical channel's divergence."""
    g = normal_gravity(np.deg2rad(45.0)) if g is None else g
    R = np.sqrt(np.prod(radii(np.deg2rad(45.0)))) if R is None else R
    return np.sqrt(R / (2.0 * g))
