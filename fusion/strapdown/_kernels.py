"""Numba kernel of the strapdown mechanization: the per-sample integration loop and the
output conversion. Nothing here allocates inside its loop; vectors are carried as scalar
triples so that LLVM keeps them in registers. The Earth model (gravity, geodesy) and the
quaternion algebra are the shared kernels of :mod:`fusion.earth_kernels`.

The public API is :mod:`fusion.strapdown`; these kernels take plain arrays and codes:

* gravity kind ``gk``: the codes of :mod:`fusion.earth_kernels` (0 WGS84, 1 GRS80, 2 zonal,
  3 central, 4 constant);
* vertical hold ``hk``: 0 free, 1 ellipsoidal height (rotating), 2 radius (sphere),
  3 depth along the fixed down axis (flat).
"""
from __future__ import annotations

import math

from fusion.jitcache import njit

# the Earth model the filter loop also reaches through this module (fusion.ekf.loop)
from fusion.earth_kernels import (G_CENTRAL, G_CONSTANT, G_GRS80, G_WGS84, G_ZONAL,  # noqa: F401
                                  geodetic_from_ecef, geodetic_sc, gravity_vector, lon_sc, qexp, qmul, qrot,
                                  unit_sc)

HOLD_FREE, HOLD_ELLIPSOID, HOLD_SPHERE, HOLD_FLAT = 0, 1, 2, 3

_JIT = dict(cache=True, fastmath=False, nogil=True)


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
        fx, fy, fz = qrot(q0, q1, q2, q3, sx, sy, sz)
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
        r0, r1, r2, r3 = qexp(bx, by, bz)
        q0, q1, q2, q3 = qmul(q0, q1, q2, q3, r0, r1, r2, r3)
        if zeta != 0.0:
            e0, _e1, _e2, e3 = qexp(0.0, 0.0, -zeta)
            q0, q1, q2, q3 = qmul(e0, 0.0, 0.0, e3, q0, q1, q2, q3)
        nq = 1.0 / math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        q0, q1, q2, q3 = q0 * nq, q1 * nq, q2 * nq, q3 * nq
        # -- vertical hold
        if hk != HOLD_FREE:
            if hk == HOLD_ELLIPSOID:
                sl, cl, hh = geodetic_sc(px, py, pz)
                so, co = lon_sc(px, py)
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
            sl, cl = unit_sc(z, rho)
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
