"""Compiled Earth-model and rotation kernels shared by the strapdown navigator, the Kalman
filter and the factor graph: the numba twin of :mod:`fusion.earth` (the readable numpy
reference, which ``tests/test_earth_kernels.py`` holds these against), as KF-GINS's one
``earth.h`` serves both its mechanization and its filter.

Scalar in, scalar tuple out: vectors are carried as ``x, y, z`` triples so that LLVM keeps
them in registers inside the per-sample loops that call these; a few ``*_array`` loops give
the same functions over ``(N, 3)`` arrays. Every function compiles on its first call only
(no eager signatures), so a command compiles what it uses.

Gravity model codes (``gk``, :data:`GRAVITY_CODES` for the named ones):
0 WGS84 normal gravity (Somigliana), 1 GRS80 series (KF-GINS / OB_GINS), 2 zonal J2..J8
potential (+ centrifugal), 3 central gravitation ``-GM p/|p|^3`` (spherical Earth, memo
fig. 7), 4 a constant vector (flat Earth, memo fig. 5).

Angles in radians, lengths in metres; ECEF position ``p_e``, NED frame ``n``; quaternions
Hamilton, scalar first; ``R_ab`` maps frame-b coordinates to frame a (ARCHITECTURE.md).

Numba alone keys a caller's on-disk cache (``cache=True``) on the caller's own source file;
:mod:`fusion.jitcache` adds every numba module of fusion to the key, so the strapdown,
filter and graph kernels compiled with an old version of a kernel here are rebuilt.
"""
from __future__ import annotations

import math

from fusion.jitcache import njit

from fusion import earth as _earth

A = _earth.A
B = _earth.B
F = _earth.F
E2 = _earth.E2
EP2 = E2 / (1.0 - E2)             #: second eccentricity squared
GM = _earth.GM
OMEGA_E = _earth.OMEGA_E
GAMMA_E = _earth.GAMMA_E
SOMIGLIANA_K = _earth.SOMIGLIANA_K
M_RATIO = _earth.M_RATIO
J2, J4, J6, J8 = (float(j) for j in _earth.J_ZONAL)

G_WGS84, G_GRS80, G_ZONAL, G_CENTRAL, G_CONSTANT = 0, 1, 2, 3, 4
#: codes of the named models of :data:`fusion.earth.GRAVITY_MODELS`
GRAVITY_CODES = {"wgs84": G_WGS84, "grs80": G_GRS80, "zonal": G_ZONAL}

_JIT = dict(cache=True, nogil=True)


# --- geodesy ---------------------------------------------------------------------------
@njit(**_JIT)
def unit_sc(s, c):
    """(s, c) scaled to unit length: the sine and cosine of atan2(s, c) without trig."""
    r = math.sqrt(s * s + c * c)
    if r == 0.0:
        return 0.0, 1.0
    return s / r, c / r


@njit(**_JIT)
def geodetic_sc(x, y, z):
    """sin(lat), cos(lat) and height [m] of an ECEF point (WGS84), without trig calls.

    Bowring's (1976) parametric-latitude iteration, two passes from the reduced-latitude
    start ``tan(beta) = a z / (b rho)``, every angle carried as a (sin, cos) pair: below
    1e-15 rad in latitude and 1e-8 m in height from the Earth's surface to GNSS orbits;
    height from the well-conditioned ``rho cos(lat) + z sin(lat) - a sqrt(1 - e^2 sin^2)``.
    Valid at the poles.
    """
    rho = math.sqrt(x * x + y * y)
    sb, cb = unit_sc(A * z, B * rho)
    sl, cl = 0.0, 1.0
    for _ in range(2):
        sl, cl = unit_sc(z + EP2 * B * sb * sb * sb, rho - E2 * A * cb * cb * cb)
        sb, cb = unit_sc((1.0 - F) * sl, cl)
    h = rho * cl + z * sl - A * math.sqrt(1.0 - E2 * sl * sl)
    return sl, cl, h


@njit(**_JIT)
def lon_sc(x, y):
    """sin(lon), cos(lon) of an ECEF point from ``(y, x) / rho``; (0, 1) on the axis."""
    rho = math.sqrt(x * x + y * y)
    if rho > 0.0:
        return y / rho, x / rho
    return 0.0, 1.0


@njit(**_JIT)
def geodetic_from_ecef(x, y, z):
    """Geodetic latitude, longitude [rad] and height [m] of an ECEF point (WGS84); see
    :func:`geodetic_sc`."""
    sl, cl, h = geodetic_sc(x, y, z)
    return math.atan2(sl, cl), math.atan2(y, x), h


@njit(**_JIT)
def ecef_from_geodetic(lat, lon, h):
    """ECEF position of a geodetic point: ``((R_n + h) cos lat cos lon, (R_n + h) cos lat
    sin lon, (R_n (1 - e^2) + h) sin lat)`` with ``R_n`` the prime-vertical radius (E5)."""
    sl, cl = math.sin(lat), math.cos(lat)
    rn = A / math.sqrt(1.0 - E2 * sl * sl)
    return (rn + h) * cl * math.cos(lon), (rn + h) * cl * math.sin(lon), (rn * (1.0 - E2) + h) * sl


@njit(**_JIT)
def radii(sl):
    """Meridian and prime-vertical radii of curvature ``R_m, R_n`` [m] at ``sin(lat)``,
    memo eq. (E5) (:func:`fusion.earth.radii`)."""
    w = 1.0 - E2 * sl * sl
    sw = math.sqrt(w)
    return A * (1.0 - E2) / (w * sw), A / sw


@njit(**_JIT)
def earth_rate_n(sl, cl):
    """Earth rate ``w_ie_n`` in NED, memo eq. (E7): ``(W cos lat, 0, -W sin lat)``."""
    return OMEGA_E * cl, 0.0, -OMEGA_E * sl


@njit(**_JIT)
def transport_rate_n(sl, cl, h, vn, ve):
    """Transport rate ``w_en_n`` of the NED frame, memo eq. (E6):
    ``(ve / (R_n + h), -vn / (R_m + h), -ve tan(lat) / (R_n + h))``."""
    rm, rn = radii(sl)
    return ve / (rn + h), -vn / (rm + h), -ve * sl / (cl * (rn + h))


# --- gravity ---------------------------------------------------------------------------
@njit(**_JIT)
def normal_gravity_wgs84(sl2, h):
    """WGS84 normal gravity at ``sin^2(lat)``, height ``h``: Somigliana with the 2nd-order
    height term (TR8350.2 eqs. 4-1, 4-3), as ``earth.normal_gravity(model="wgs84")``."""
    g0 = GAMMA_E * (1.0 + SOMIGLIANA_K * sl2) / math.sqrt(1.0 - E2 * sl2)
    return g0 * (1.0 - 2.0 / A * (1.0 + F + M_RATIO - 2.0 * F * sl2) * h + 3.0 * h * h / A ** 2)


@njit(**_JIT)
def normal_gravity_grs80(sl2, h):
    """The GRS80 series of KF-GINS / OB_GINS (Torge & Mueller 2012), as
    ``earth.normal_gravity(model="grs80")``."""
    s4 = sl2 * sl2
    g0 = 9.7803267715 * (1 + 0.0052790414 * sl2 + 0.0000232718 * s4 + 0.0000001262 * sl2 * s4
                         + 0.0000000007 * s4 * s4)
    return g0 - (3.0877e-6 - 4.3e-9 * sl2) * h + 0.72e-12 * h * h


@njit(**_JIT)
def gravitation_zonal(x, y, z):
    """Gradient of the normal potential ``V = GM/r [1 - sum J2n (a/r)^2n P2n(z/r)]`` (point
    mass + J2..J8) at an ECEF point, as :func:`fusion.earth.gravitation_zonal`."""
    r = math.sqrt(x * x + y * y + z * z)
    rx, ry, rz = x / r, y / r, z / r
    u = rz
    u2 = u * u
    # grad u = (zhat - u rhat) / r
    gux, guy, guz = -u * rx / r, -u * ry / r, (1.0 - u * rz) / r
    k0 = -GM / (r * r)
    ax, ay, az = k0 * rx, k0 * ry, k0 * rz
    p2 = (3 * u2 - 1) / 2
    p4 = (35 * u2 ** 2 - 30 * u2 + 3) / 8
    p6 = (231 * u2 ** 3 - 315 * u2 ** 2 + 105 * u2 - 5) / 16
    p8 = (6435 * u2 ** 4 - 12012 * u2 ** 3 + 6930 * u2 ** 2 - 1260 * u2 + 35) / 128
    d2 = 3 * u
    d4 = (140 * u2 * u - 60 * u) / 8
    d6 = (1386 * u2 ** 2 * u - 1260 * u2 * u + 210 * u) / 16
    d8 = (51480 * u2 ** 3 * u - 72072 * u2 ** 2 * u + 27720 * u2 * u - 2520 * u) / 128
    for n in range(1, 5):
        if n == 1:
            jn, pn, dpn = J2, p2, d2
        elif n == 2:
            jn, pn, dpn = J4, p4, d4
        elif n == 3:
            jn, pn, dpn = J6, p6, d6
        else:
            jn, pn, dpn = J8, p8, d8
        k = 2 * n + 1
        c = GM * jn * A ** (2 * n)
        t1 = -k * r ** (-k - 1) * pn
        t2 = r ** (-k) * dpn
        ax -= c * (t1 * rx + t2 * gux)
        ay -= c * (t1 * ry + t2 * guy)
        az -= c * (t1 * rz + t2 * guz)
    return ax, ay, az


@njit(**_JIT)
def gravity_vector(x, y, z, gk, gprm):
    """Gravity ``g_e`` (gravitation + centrifugal, or a teaching model's field) at ``p_e``.

    ``gk`` 0/1: normal gravity along the ellipsoid normal (down), ``earth.gravity_ecef``;
    2: zonal gravitation plus the centrifugal term of rate ``gprm[4]``; 3: central
    gravitation of ``GM = gprm[0]``; 4: the constant vector ``gprm[1:4]``.
    """
    if gk == G_WGS84 or gk == G_GRS80:
        sl, cl, h = geodetic_sc(x, y, z)
        sl2 = sl * sl
        g = normal_gravity_wgs84(sl2, h) if gk == G_WGS84 else normal_gravity_grs80(sl2, h)
        so, co = lon_sc(x, y)
        return -g * cl * co, -g * cl * so, -g * sl
    if gk == G_ZONAL:
        ax, ay, az = gravitation_zonal(x, y, z)
        w2 = gprm[4] * gprm[4]
        return ax + w2 * x, ay + w2 * y, az
    if gk == G_CENTRAL:
        r2 = x * x + y * y + z * z
        k = -gprm[0] / (r2 * math.sqrt(r2))
        return k * x, k * y, k * z
    return gprm[1], gprm[2], gprm[3]


@njit(**_JIT)
def gravitation_vector(x, y, z, gk):
    """Gravitation ``G_e = g_e + w_ie x (w_ie x p)`` (mass attraction alone) of the named
    models ``gk`` 0..2 at ``p_e``, as ``earth.gravitation_ecef``: the ``n_gravity`` of an
    ECEF preintegration with ``omegaCoriolis = w_ie``."""
    if gk == G_ZONAL:
        return gravitation_zonal(x, y, z)
    sl, cl, h = geodetic_sc(x, y, z)
    sl2 = sl * sl
    g = normal_gravity_wgs84(sl2, h) if gk == G_WGS84 else normal_gravity_grs80(sl2, h)
    so, co = lon_sc(x, y)
    w2 = OMEGA_E * OMEGA_E
    return -g * cl * co - w2 * x, -g * cl * so - w2 * y, -g * sl


# --- array loops (tests, per-keyframe calls) --------------------------------------------
@njit(**_JIT)
def geodetic_array(p, out):
    """:func:`geodetic_from_ecef` over an (N, 3) array -> ``out`` (N, 3) lat, lon, h."""
    for i in range(p.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = geodetic_from_ecef(p[i, 0], p[i, 1], p[i, 2])


@njit(**_JIT)
def gravity_array(p, gk, gprm, out):
    """:func:`gravity_vector` over an (N, 3) array -> ``out`` (N, 3)."""
    for i in range(p.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = gravity_vector(p[i, 0], p[i, 1], p[i, 2], gk, gprm)


@njit(**_JIT)
def gravitation_array(p, gk, out):
    """:func:`gravitation_vector` over an (N, 3) array -> ``out`` (N, 3)."""
    for i in range(p.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = gravitation_vector(p[i, 0], p[i, 1], p[i, 2], gk)


# --- rotations ---------------------------------------------------------------------------
@njit(**_JIT)
def rot_ne_sc(sl, cl, so, co, R):
    """``R_ne`` (ECEF -> NED, memo eq. E1) from the sines and cosines of lat, lon, into ``R``."""
    R[0, 0], R[0, 1], R[0, 2] = -sl * co, -sl * so, cl
    R[1, 0], R[1, 1], R[1, 2] = -so, co, 0.0
    R[2, 0], R[2, 1], R[2, 2] = -cl * co, -cl * so, -sl


@njit(**_JIT)
def rot_ne(lat, lon, R):
    """``R_ne`` (ECEF -> NED, memo eq. E1) into ``R`` (:func:`fusion.earth.rot_ne`)."""
    rot_ne_sc(math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon), R)


@njit(**_JIT)
def quat_to_dcm(q, R):
    """Rotation matrix of the Hamilton quaternion ``q`` into ``R`` (3x3), memo eq. (C9)
    transposed (:func:`fusion.attitude.quat_to_dcm`)."""
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    R[0, 0] = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3
    R[0, 1] = 2.0 * (q1 * q2 - q0 * q3)
    R[0, 2] = 2.0 * (q1 * q3 + q0 * q2)
    R[1, 0] = 2.0 * (q1 * q2 + q0 * q3)
    R[1, 1] = q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3
    R[1, 2] = 2.0 * (q2 * q3 - q0 * q1)
    R[2, 0] = 2.0 * (q1 * q3 - q0 * q2)
    R[2, 1] = 2.0 * (q2 * q3 + q0 * q1)
    R[2, 2] = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3


@njit(**_JIT)
def set_skew(M, r, c, x, y, z, s):
    """``M[r:r+3, c:c+3] = s * [(x, y, z) x]``, the cross-product matrix
    (:func:`fusion.attitude.skew`)."""
    M[r, c] = 0.0
    M[r, c + 1] = -s * z
    M[r, c + 2] = s * y
    M[r + 1, c] = s * z
    M[r + 1, c + 1] = 0.0
    M[r + 1, c + 2] = -s * x
    M[r + 2, c] = -s * y
    M[r + 2, c + 1] = s * x
    M[r + 2, c + 2] = 0.0


@njit(**_JIT)
def qmul(a0, a1, a2, a3, b0, b1, b2, b3):
    """Hamilton product ``a b`` (:func:`fusion.attitude.quat_multiply`)."""
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


@njit(**_JIT)
def qexp(x, y, z):
    """Quaternion of the rotation vector (x, y, z) (:func:`fusion.attitude.rotvec_to_quat`);
    series below 1e-2 rad (error < 1e-22)."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-4:
        c = 1.0 - a2 / 8.0 + a2 * a2 / 384.0 - a2 * a2 * a2 / 46080.0
        s = 0.5 - a2 / 48.0 + a2 * a2 / 3840.0 - a2 * a2 * a2 / 645120.0
    else:
        a = math.sqrt(a2)
        c = math.cos(0.5 * a)
        s = math.sin(0.5 * a) / a
    return c, s * x, s * y, s * z


@njit(**_JIT)
def qrot(q0, q1, q2, q3, x, y, z):
    """``R(q) @ (x, y, z)`` without forming the matrix."""
    # t = 2 qv x v ; v' = v + q0 t + qv x t
    tx = 2.0 * (q2 * z - q3 * y)
    ty = 2.0 * (q3 * x - q1 * z)
    tz = 2.0 * (q1 * y - q2 * x)
    return (x + q0 * tx + q2 * tz - q3 * ty,
            y + q0 * ty + q3 * tx - q1 * tz,
            z + q0 * tz + q1 * ty - q2 * tx)
