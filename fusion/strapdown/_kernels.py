"""Numba kernels of the strapdown mechanization: scalar Earth-model functions and the
per-sample integration loop. Nothing here allocates inside its loop; vectors are
carried as scalar triples so that LLVM keeps them in registers.

The public API is :mod:`fusion.strapdown`; these kernels take plain arrays and codes:

* gravity kind ``gk``: 0 WGS84 normal gravity, 1 GRS80 series, 2 zonal J2..J8 potential
  (+ centrifugal), 3 central gravitation ``-GM p/|p|^3`` (spherical Earth, memo fig. 7),
  4 a constant vector (flat Earth, memo fig. 5);
* vertical hold ``hk``: 0 free, 1 ellipsoidal height (rotating), 2 radius (sphere),
  3 depth along the fixed down axis (flat).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from fusion import earth as _earth

A = _earth.A
B = _earth.B
F = _earth.F
E2 = _earth.E2
EP2 = E2 / (1.0 - E2)             # second eccentricity squared
GM = _earth.GM
OMEGA_E = _earth.OMEGA_E
GAMMA_E = _earth.GAMMA_E
SOMIGLIANA_K = _earth.SOMIGLIANA_K
M_RATIO = _earth.M_RATIO
J2, J4, J6, J8 = (float(j) for j in _earth.J_ZONAL)

G_WGS84, G_GRS80, G_ZONAL, G_CENTRAL, G_CONSTANT = 0, 1, 2, 3, 4
HOLD_FREE, HOLD_ELLIPSOID, HOLD_SPHERE, HOLD_FLAT = 0, 1, 2, 3

_JIT = dict(cache=True, fastmath=False, nogil=True)


# --- geodesy ---------------------------------------------------------------------------
@njit(**_JIT)
def _unit(s, c):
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
    sb, cb = _unit(A * z, B * rho)
    sl, cl = 0.0, 1.0
    for _ in range(2):
        sl, cl = _unit(z + EP2 * B * sb * sb * sb, rho - E2 * A * cb * cb * cb)
        sb, cb = _unit((1.0 - F) * sl, cl)
    h = rho * cl + z * sl - A * math.sqrt(1.0 - E2 * sl * sl)
    return sl, cl, h


@njit(**_JIT)
def geodetic_from_ecef(x, y, z):
    """Geodetic latitude, longitude [rad] and height [m] of an ECEF point (WGS84); see
    :func:`geodetic_sc`."""
    sl, cl, h = geodetic_sc(x, y, z)
    return math.atan2(sl, cl), math.atan2(y, x), h


@njit(**_JIT)
def normal_gravity_wgs84(sl2, h):
    """WGS84 normal gravity (Somigliana + 2nd-order height term), as earth.normal_gravity."""
    g0 = GAMMA_E * (1.0 + SOMIGLIANA_K * sl2) / math.sqrt(1.0 - E2 * sl2)
    return g0 * (1.0 - 2.0 / A * (1.0 + F + M_RATIO - 2.0 * F * sl2) * h + 3.0 * h * h / A ** 2)


@njit(**_JIT)
def normal_gravity_grs80(sl2, h):
    """The GRS80 series of KF-GINS / OB_GINS (Torge & Mueller 2012), as earth.normal_gravity."""
    s4 = sl2 * sl2
    g0 = 9.7803267715 * (1 + 0.0052790414 * sl2 + 0.0000232718 * s4 + 0.0000001262 * sl2 * s4
                         + 0.0000000007 * s4 * s4)
    return g0 - (3.0877e-6 - 4.3e-9 * sl2) * h + 0.72e-12 * h * h


@njit(**_JIT)
def gravitation_zonal(x, y, z):
    """Gradient of the J2..J8 normal potential at an ECEF point (earth.gravitation_zonal)."""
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
    """Gravity (gravitation + centrifugal, or the teaching models' field) at ``p``.

    ``gprm``: for ``G_CENTRAL`` ``gprm[0]`` is GM of the sphere; for ``G_CONSTANT``
    ``gprm[1:4]`` is the constant vector. Earth's rotation rate for the centrifugal term
    of the zonal model is ``gprm[4]``.
    """
    if gk == G_WGS84 or gk == G_GRS80:
        sl, cl, h = geodetic_sc(x, y, z)
        sl2 = sl * sl
        g = normal_gravity_wgs84(sl2, h) if gk == G_WGS84 else normal_gravity_grs80(sl2, h)
        rho = math.sqrt(x * x + y * y)
        if rho > 0.0:
            co, so = x / rho, y / rho
        else:
            co, so = 1.0, 0.0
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
def gravity_array(p, gk, gprm, out):
    """``gravity_vector`` over an (N, 3) array (for tests and the filter)."""
    for i in range(p.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = gravity_vector(p[i, 0], p[i, 1], p[i, 2], gk, gprm)


@njit(**_JIT)
def geodetic_array(p, out):
    """``geodetic_from_ecef`` over an (N, 3) array -> (N, 3) lat, lon, h."""
    for i in range(p.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = geodetic_from_ecef(p[i, 0], p[i, 1], p[i, 2])


# --- quaternion helpers (Hamilton, scalar first) ---------------------------------------
@njit(**_JIT)
def _qmul(a0, a1, a2, a3, b0, b1, b2, b3):
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


@njit(**_JIT)
def _qexp(x, y, z):
    """Quaternion of the rotation vector (x, y, z); series below 1e-2 rad (error < 1e-22)."""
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
def _qrot(q0, q1, q2, q3, x, y, z):
    """``R(q) @ (x, y, z)`` without forming the matrix."""
    # t = 2 qv x v ; v' = v + q0 t + qv x t
    tx = 2.0 * (q2 * z - q3 * y)
    ty = 2.0 * (q3 * x - q1 * z)
    tz = 2.0 * (q1 * y - q2 * x)
    return (x + q0 * tx + q2 * tz - q3 * ty,
            y + q0 * ty + q3 * tx - q1 * tz,
            z + q0 * tz + q1 * ty - q2 * tx)


# --- the mechanization -----------------------------------------------------------------
@njit(**_JIT)
def mechanize(dt, dth, dvl, p, v, q, dthp, dvlp, has_prev, omega, gk, gprm, hk, hprm, level,
              out_p, out_v, out_q):
    """Integrate N IMU increments from the state (p, v, q) in a (possibly rotating) e-frame.

    Per interval k (Savage 1998 parts 1-2; the same corrections as KF-GINS):

    * attitude: body rotation vector ``phi = dth_k + dth_{k-1} x dth_k / 12`` (two-sample
      coning), e-frame rotation ``zeta = omega dt`` about z:
      ``q_eb(k) = q(-zeta) q_eb(k-1) q(phi)``;
    * specific-force velocity increment in b(k-1): ``dv_b = dv_k + dv_rot + dv_scul`` with
      the rotation compensation ``dv_rot = c1 dth x dv + c2 dth x (dth x dv)``,
      ``c1 = (1 - cos a)/a^2``, ``c2 = (1 - sin(a)/a)/a^2``, ``a = |dth|`` (Savage 1998
      part 2, exact for a constant rate and specific force; ``level < 2`` keeps only
      ``c1 = 1/2``, as KF-GINS) and the two-sample sculling
      ``dv_scul = (dth_{k-1} x dv_k + dv_{k-1} x dth_k) / 12``; resolved in e as
      ``(I - [zeta x]/2) R_eb(k-1) dv_b``;
    * gravity and Coriolis at the mid-interval state, extrapolated from the previous
      interval's acceleration: ``dv_g = (g(p_mid) - 2 w_ie x v_mid) dt``;
    * position: trapezoid ``p_k = p_{k-1} + (v_{k-1} + v_k) dt / 2`` (compensated sum);
    * optional vertical hold (memo's external-altitude stabilization) after each step.

    ``p, v, q, dthp, dvlp`` (the state and the previous increments) are updated in place;
    ``out_*`` receive the state after every sample when they have N rows (else nothing).
    ``hprm``: [h/r/d hold value, v_down hold value, origin x, y, z, down x, y, z].
    ``level``: 0 first-order rotation term only (no coning/sculling), 1 two-sample coning
    and sculling (KF-GINS), 2 the same plus the exact rotation compensation (default).
    """
    n = dt.shape[0]
    store = out_p.shape[0] == n
    px, py, pz = p[0], p[1], p[2]
    cx, cy, cz = 0.0, 0.0, 0.0            # Kahan compensation of the position sums
    vx, vy, vz = v[0], v[1], v[2]
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    if has_prev:
        tpx, tpy, tpz = dthp[0], dthp[1], dthp[2]
        upx, upy, upz = dvlp[0], dvlp[1], dvlp[2]
    else:
        tpx, tpy, tpz = dth[0, 0], dth[0, 1], dth[0, 2]
        upx, upy, upz = dvl[0, 0], dvl[0, 1], dvl[0, 2]
    cc = 1.0 / 12.0 if level >= 1 else 0.0
    exact_rot = level >= 2
    # acceleration (gravity + Coriolis) at the start, the predictor for the first mid-point
    gx, gy, gz = gravity_vector(px, py, pz, gk, gprm)
    ax, ay, az = gx + 2.0 * omega * vy, gy - 2.0 * omega * vx, gz
    for k in range(n):
        h = dt[k]
        tx, ty, tz = dth[k, 0], dth[k, 1], dth[k, 2]
        ux, uy, uz = dvl[k, 0], dvl[k, 1], dvl[k, 2]
        # -- velocity: specific-force increment in b(k-1): rotation compensation
        #    c1 dth x dv + c2 dth x (dth x dv), exact for constant rate and specific force
        #    (Savage 1998 part 2; c1 = 1/2, c2 = 0 to first order), plus two-sample sculling
        wx = ty * uz - tz * uy
        wy = tz * ux - tx * uz
        wz = tx * uy - ty * ux
        c1, c2 = 0.5, 0.0
        if exact_rot:
            a2 = tx * tx + ty * ty + tz * tz
            if a2 < 1e-4:
                c1 = 0.5 - a2 / 24.0 + a2 * a2 / 720.0 - a2 * a2 * a2 / 40320.0
                c2 = 1.0 / 6.0 - a2 / 120.0 + a2 * a2 / 5040.0 - a2 * a2 * a2 / 362880.0
            else:
                al = math.sqrt(a2)
                c1 = (1.0 - math.cos(al)) / a2
                c2 = (1.0 - math.sin(al) / al) / a2
        sx = ux + c1 * wx + c2 * (ty * wz - tz * wy) + cc * ((tpy * uz - tpz * uy) + (upy * tz - upz * ty))
        sy = uy + c1 * wy + c2 * (tz * wx - tx * wz) + cc * ((tpz * ux - tpx * uz) + (upz * tx - upx * tz))
        sz = uz + c1 * wz + c2 * (tx * wy - ty * wx) + cc * ((tpx * uy - tpy * ux) + (upx * ty - upy * tx))
        fx, fy, fz = _qrot(q0, q1, q2, q3, sx, sy, sz)
        zeta = omega * h
        # (I - [zeta_e x]/2) with zeta_e = (0, 0, zeta)
        fx, fy = fx + 0.5 * zeta * fy, fy - 0.5 * zeta * fx
        # -- mid-interval state for gravity and Coriolis
        mvx = vx + 0.5 * (fx + ax * h)
        mvy = vy + 0.5 * (fy + ay * h)
        mvz = vz + 0.5 * (fz + az * h)
        mpx = px + 0.25 * h * (vx + mvx)
        mpy = py + 0.25 * h * (vy + mvy)
        mpz = pz + 0.25 * h * (vz + mvz)
        gx, gy, gz = gravity_vector(mpx, mpy, mpz, gk, gprm)
        ax, ay, az = gx + 2.0 * omega * mvy, gy - 2.0 * omega * mvx, gz
        nvx = vx + fx + ax * h
        nvy = vy + fy + ay * h
        nvz = vz + fz + az * h
        # -- position (trapezoid), Kahan-compensated: an ECEF coordinate (~6e6 m) has a
        #    0.5 ulp = 5e-10 m rounding that would add up systematically over many steps
        yx = 0.5 * h * (vx + nvx) - cx
        yy = 0.5 * h * (vy + nvy) - cy
        yz = 0.5 * h * (vz + nvz) - cz
        sx_, sy_, sz_ = px + yx, py + yy, pz + yz
        cx, cy, cz = (sx_ - px) - yx, (sy_ - py) - yy, (sz_ - pz) - yz
        px, py, pz = sx_, sy_, sz_
        vx, vy, vz = nvx, nvy, nvz
        # -- attitude: body rotation (coning) then e-frame rotation
        bx = tx + cc * (tpy * tz - tpz * ty)
        by = ty + cc * (tpz * tx - tpx * tz)
        bz = tz + cc * (tpx * ty - tpy * tx)
        r0, r1, r2, r3 = _qexp(bx, by, bz)
        q0, q1, q2, q3 = _qmul(q0, q1, q2, q3, r0, r1, r2, r3)
        if zeta != 0.0:
            e0, _e1, _e2, e3 = _qexp(0.0, 0.0, -zeta)
            q0, q1, q2, q3 = _qmul(e0, 0.0, 0.0, e3, q0, q1, q2, q3)
        nq = 1.0 / math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        q0, q1, q2, q3 = q0 * nq, q1 * nq, q2 * nq, q3 * nq
        # -- vertical hold
        if hk != HOLD_FREE:
            if hk == HOLD_ELLIPSOID:
                sl, cl, hh = geodetic_sc(px, py, pz)
                rho = math.sqrt(px * px + py * py)
                co, so = (px / rho, py / rho) if rho > 0.0 else (1.0, 0.0)
                dx, dy, dz = -cl * co, -cl * so, -sl
                dd = hh - hprm[0]          # moving along the normal keeps lat, lon
            elif hk == HOLD_SPHERE:
                r = math.sqrt(px * px + py * py + pz * pz)
                dx, dy, dz = -px / r, -py / r, -pz / r
                dd = r - hprm[0]
            else:
                dx, dy, dz = hprm[5], hprm[6], hprm[7]
                dd = hprm[0] - ((px - hprm[2]) * dx + (py - hprm[3]) * dy + (pz - hprm[4]) * dz)
            px += dd * dx
            py += dd * dy
            pz += dd * dz
            dv = hprm[1] - (vx * dx + vy * dy + vz * dz)
            vx += dv * dx
            vy += dv * dy
            vz += dv * dz
        tpx, tpy, tpz, upx, upy, upz = tx, ty, tz, ux, uy, uz
        if store:
            out_p[k, 0], out_p[k, 1], out_p[k, 2] = px - cx, py - cy, pz - cz
            out_v[k, 0], out_v[k, 1], out_v[k, 2] = vx, vy, vz
            out_q[k, 0], out_q[k, 1], out_q[k, 2], out_q[k, 3] = q0, q1, q2, q3
    p[0], p[1], p[2] = px - cx, py - cy, pz - cz
    v[0], v[1], v[2] = vx, vy, vz
    q[0], q[1], q[2], q[3] = q0, q1, q2, q3
    dthp[0], dthp[1], dthp[2] = tpx, tpy, tpz
    dvlp[0], dvlp[1], dvlp[2] = upx, upy, upz


# --- output conversion -----------------------------------------------------------------
@njit(**_JIT)
def nav_outputs(p, v, q, kind, R_ne0, radius, out_pos, out_vel, out_eul):
    """Per-sample lat, lon, h; v_n; roll, pitch, yaw from (p_e, v_e, q_eb) arrays.

    ``kind`` 0: WGS84 geodetic position, velocity and attitude in the local NED (rotating
    Earth, memo fig. 9); 1: spherical latitude/longitude, ``h = |p| - radius`` and the
    sphere's local NED (fig. 7); 2: WGS84 geodetic of the tangent-plane point, velocity
    and attitude in the fixed NED ``R_ne0`` of the start (flat Earth, fig. 5).
    """
    n = p.shape[0]
    for i in range(n):
        x, y, z = p[i, 0], p[i, 1], p[i, 2]
        rho = math.sqrt(x * x + y * y)
        if kind == 1:
            sl, cl = _unit(z, rho)
            h = math.sqrt(rho * rho + z * z) - radius
        else:
            sl, cl, h = geodetic_sc(x, y, z)
        co, so = (x / rho, y / rho) if rho > 0.0 else (1.0, 0.0)
        out_pos[i, 0], out_pos[i, 1], out_pos[i, 2] = math.atan2(sl, cl), math.atan2(y, x), h
        if kind == 2:
            m00, m01, m02 = R_ne0[0, 0], R_ne0[0, 1], R_ne0[0, 2]
            m10, m11, m12 = R_ne0[1, 0], R_ne0[1, 1], R_ne0[1, 2]
            m20, m21, m22 = R_ne0[2, 0], R_ne0[2, 1], R_ne0[2, 2]
        else:
            m00, m01, m02 = -sl * co, -sl * so, cl
            m10, m11, m12 = -so, co, 0.0
            m20, m21, m22 = -cl * co, -cl * so, -sl
        vx, vy, vz = v[i, 0], v[i, 1], v[i, 2]
        out_vel[i, 0] = m00 * vx + m01 * vy + m02 * vz
        out_vel[i, 1] = m10 * vx + m11 * vy + m12 * vz
        out_vel[i, 2] = m20 * vx + m21 * vy + m22 * vz
        q0, q1, q2, q3 = q[i, 0], q[i, 1], q[i, 2], q[i, 3]
        # columns 0..2 of R_eb needed for rows of R_nb = R_ne R_eb: only R_nb[0,0], [1,0],
        # [2,0], [2,1], [2,2]
        e00 = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3
        e10 = 2.0 * (q1 * q2 + q0 * q3)
        e20 = 2.0 * (q1 * q3 - q0 * q2)
        e01 = 2.0 * (q1 * q2 - q0 * q3)
        e11 = q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3
        e21 = 2.0 * (q2 * q3 + q0 * q1)
        e02 = 2.0 * (q1 * q3 + q0 * q2)
        e12 = 2.0 * (q2 * q3 - q0 * q1)
        e22 = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3
        n00 = m00 * e00 + m01 * e10 + m02 * e20
        n10 = m10 * e00 + m11 * e10 + m12 * e20
        n20 = m20 * e00 + m21 * e10 + m22 * e20
        n21 = m20 * e01 + m21 * e11 + m22 * e21
        n22 = m20 * e02 + m21 * e12 + m22 * e22
        out_eul[i, 0] = math.atan2(n21, n22)
        out_eul[i, 1] = math.atan2(-n20, math.sqrt(n21 * n21 + n22 * n22))
        out_eul[i, 2] = math.atan2(n10, n00)
