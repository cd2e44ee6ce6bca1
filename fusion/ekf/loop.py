"""The compiled forward pass of the error-state Kalman filter: mechanization, covariance
propagation, measurement updates and feedback for every IMU sample, in one numba loop.

The mechanization is :func:`fusion.strapdown._kernels.mechanize` (coning/sculling, ECEF),
called on each covariance step's compensated increments; the filter never integrates the
navigation equations itself.

Step structure. A *covariance step* is up to ``ncov`` IMU samples; a measurement epoch
that falls inside an IMU interval ends the step there: that sample's increments are split
in proportion to time (as KF-GINS does), the state is propagated exactly to the epoch,
updated, and the rest of the sample follows in the next step. Each step's covariance is
propagated with the mean compensated rate and specific force of the step.

Smoother nodes (for :mod:`fusion.ekf.rts`) are stored at the start, at every step that
applied a correction, at least every ``node_dt`` seconds and at the end: the composite
transition ``Phi`` since the previous node, ``P-`` before and ``P+`` after the updates, and
the total correction ``dx`` fed back there.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from fusion.strapdown import _kernels as _k
from fusion.ekf.model import (IA, IBG, IL, IP, ISG, IV, NX, accumulate_phi, apply_correction, build_F,
                              build_Qc, kalman_update, ned_std, propagate_cov, quat_to_dcm, rot_ne, transition)

# float parameters
F_OMEGA, F_NODE_DT, F_ZUPT_VMAX, F_ZUPT_STD, F_ZUPT_DT, F_ZARU_STD, F_GATE1, F_GATE2, F_GATE3, F_TOL, \
    F_ARW_ZARU, F_ZUPT_DVMAX, F_FEJ_ANGLE, F_ROT_GATE, F_FEJ_SIGMAS = range(15)
NF = 15
# int parameters
I_NCOV, I_ZUPT, I_ZARU, I_NODES, I_MAXREJ, I_LEVEL, I_GK, I_HK, I_GRAD, I_ZWIN, I_FEJ = range(11)
NI = 11
# measurement kinds (counters)
K_POS, K_VEL, K_HGT, K_ZUPT, K_ZARU = range(5)
NK = 5


@njit(cache=True, nogil=True)
def _gate(fprm, m, consec, maxrej):
    if maxrej > 0 and consec >= maxrej:
        return 0.0
    if m == 1:
        return fprm[F_GATE1]
    if m == 2:
        return fprm[F_GATE2]
    return fprm[F_GATE3]


@njit(cache=True, nogil=True)
def _book(d2, kind, counts, consec, dx, dx_tot, p, v, q, bg, ba, sg, sa, lever):
    """Count an update of ``kind`` (accepted when ``d2 >= 0``) and feed its correction back."""
    if d2 < 0.0:
        counts[1, kind] += 1
        consec[kind] += 1
        return False
    counts[0, kind] += 1
    consec[kind] = 0
    for a in range(dx.shape[0]):
        dx_tot[a] += dx[a]
    apply_correction(dx, p, v, q, bg, ba, sg, sa, lever)
    return True


@njit(cache=True, nogil=True)
def filter_loop(t, dt, dth, dvl, static, t_start,
                te, ep_pos, ep_pos_std, ep_vel, ep_vel_std, ep_hgt, ep_hgt_std,
                p, v, q, xs, P,
                fprm, iprm, arw2, vrw2, qgm, taus, lever, qlev, gprm, hprm,
                out_p, out_v, out_q,
                cov_t, cov_std, cov_x,
                node_t, node_phi, node_pm, node_pp, node_dx, node_x,
                counts, cumdv, cumth):
    """Run the filter over all samples ending after ``t_start``.

    State (updated in place): ``p, v`` (3,) ECEF, ``q`` (4,) ``q_eb``, ``xs`` (12,) gyro
    bias, accel bias, gyro scale, accel scale, ``P`` (n, n) with n = 21, or 24 with the
    lever-arm states; ``lever`` (3,) the body-frame antenna lever arm, estimated (corrected
    in place) when n = 24, with random-walk PSD ``qlev`` [m^2/s].

    Measurement epochs ``te`` (M,) sorted; per epoch ECEF antenna position ``ep_pos``
    (NaN row: none) with NED std, NED antenna velocity ``ep_vel`` (NaN: none) with std,
    ellipsoidal height of the IMU ``ep_hgt`` (NaN: none) with std.

    Outputs: IMU-rate ``out_p, out_v, out_q`` (rows of samples before ``t_start`` are left
    untouched); per covariance step ``cov_t``, ``cov_std`` (NED std of p, v, phi and the
    sensor errors' std, and the lever arm's when n = 24), ``cov_x`` (the 12 sensor errors,
    then the lever-arm estimate when n = 24: ``12 + n - 21`` columns); smoother nodes
    (``node_x`` like ``cov_x``); ``counts`` (2, NK):
    accepted and rejected measurements per kind. ``cumdv`` (N, 3) is scratch: the running
    sum of the mechanization's own velocity changes (corrections excluded) per sample, for
    the standstill test "the inertial velocity changed by less than ``zupt_dvmax`` over the
    detector window" (a vibration-free vehicle setting off looks static to a variance test).

    Returns ``(number of covariance steps, number of nodes)``; a node count of -1 flags a
    node-array overflow (the smoother is then unavailable).
    """
    n = t.shape[0]
    M = te.shape[0]
    ncov = iprm[I_NCOV]
    omega = fprm[F_OMEGA]
    tol = fprm[F_TOL]
    store_nodes = iprm[I_NODES] != 0
    nmax_nodes = node_t.shape[0]
    bg = xs[0:3]
    ba = xs[3:6]
    sg = xs[6:9]
    sa = xs[9:12]
    nx = P.shape[0]       # NX, or NX + 3 with the lever-arm states

    # scratch
    s_dt = np.empty(ncov + 1)
    s_th = np.empty((ncov + 1, 3))
    s_dv = np.empty((ncov + 1, 3))
    s_raw = np.zeros(3)
    s_idx = np.empty(ncov + 1, np.int64)
    o_p = np.empty((ncov + 1, 3))
    o_v = np.empty((ncov + 1, 3))
    o_q = np.empty((ncov + 1, 4))
    dthp = np.zeros(3)
    dvlp = np.zeros(3)
    has_prev = False
    F = np.zeros((nx, nx))
    Qc = np.zeros((nx, nx))
    Phi = np.zeros((nx, nx))
    M1 = np.zeros((nx, nx))
    M2 = np.zeros((nx, nx))
    Pacc = np.eye(nx)
    Pm = np.zeros((nx, nx))
    rows = np.empty(nx * nx, np.int64)
    cols = np.empty(nx * nx, np.int64)
    vals = np.empty(nx * nx)
    work = np.zeros((3, nx, nx))
    dx = np.zeros(nx)
    dx_tot = np.zeros(nx)
    H = np.zeros((3, nx))
    z = np.zeros(3)
    Rm = np.zeros((3, 3))
    C = np.zeros((3, 3))
    C2 = np.zeros((3, 3))
    Rne = np.zeros((3, 3))
    std = np.zeros(nx)
    CW = np.zeros((3, 3))
    w_b = np.zeros(3)
    f_b = np.zeros(3)
    consec = np.zeros(NK, np.int64)
    seg_th = np.zeros(3)      # raw increments summed over the current standstill
    seg_dv = np.zeros(3)
    seg_t = 0.0
    f_F = np.zeros(3)
    C_seg = np.zeros((3, 3))  # linearization attitude held over a standstill
    seg_frozen = False
    w_F = np.zeros(3)

    # first sample after t_start
    k = 0
    while k < n and t[k] <= t_start + tol:
        k += 1
    ie = 0
    while ie < M and te[ie] <= t_start + tol:
        ie += 1
    t_cur = t_start
    rem = 1.0             # share of sample k not yet integrated
    if k < n and t[k] - t_start < dt[k]:
        rem = (t[k] - t_start) / dt[k]
    pbuf = np.zeros(3)
    cdx, cdy, cdz = 0.0, 0.0, 0.0
    zwin = iprm[I_ZWIN]
    ncs = 0
    nnodes = 0
    t_node = t_start
    t_zupt = -1e300
    if store_nodes and nmax_nodes > 0:
        node_t[0] = t_start
        node_phi[0] = np.eye(nx)
        node_pm[0] = P
        node_pp[0] = P
        node_dx[0, :] = 0.0
        for a in range(12):
            node_x[0, a] = xs[a]
        for a in range(nx - NX):
            node_x[0, 12 + a] = lever[a]
        nnodes = 1
    while k < n:
        # ---- gather the pieces of this covariance step
        while ie < M and te[ie] < t_cur - tol:
            ie += 1           # stale epoch (duplicate time): skipped
        nb = 0
        end_epoch = False
        last_full = False
        while nb < ncov and k < n:
            tk = t[k]
            if ie < M and te[ie] > t_cur + tol and te[ie] < tk - tol:
                # epoch inside the rest of sample k: integrate up to it
                share = (te[ie] - t_cur) / dt[k]
                s_dt[nb] = te[ie] - t_cur
                s_idx[nb] = -1
                rem -= share
                t_cur = te[ie]
                end_epoch = True
                last_full = False
            else:
                share = rem
                s_dt[nb] = tk - t_cur
                s_idx[nb] = k
                rem = 1.0
                t_cur = tk
                k += 1
                last_full = True
            kk = k - 1 if last_full else k
            for a in range(3):
                s_th[nb, a] = dth[kk, a] * share
                s_dv[nb, a] = dvl[kk, a] * share
            if static[kk]:
                for a in range(3):
                    seg_th[a] += s_th[nb, a]
                    seg_dv[a] += s_dv[nb, a]
                seg_t += s_dt[nb]
            else:
                for a in range(3):
                    seg_th[a] = 0.0
                    seg_dv[a] = 0.0
                seg_t = 0.0
            nb += 1
            if end_epoch:
                break
            if ie < M and abs(te[ie] - t_cur) <= tol:
                end_epoch = True
                break
        # ---- compensate and mechanize
        hstep = 0.0
        for a in range(3):
            s_raw[a] = 0.0
            w_b[a] = 0.0
            f_b[a] = 0.0
        for i in range(nb):
            h = s_dt[i]
            hstep += h
            for a in range(3):
                s_raw[a] += s_th[i, a]
                s_th[i, a] = (s_th[i, a] - bg[a] * h) / (1.0 + sg[a])
                s_dv[i, a] = (s_dv[i, a] - ba[a] * h) / (1.0 + sa[a])
                w_b[a] += s_th[i, a]
                f_b[a] += s_dv[i, a]
        for a in range(3):
            w_b[a] /= hstep
            f_b[a] /= hstep
        quat_to_dcm(q, C)
        p0x, p0y, p0z = p[0], p[1], p[2]
        v0x, v0y, v0z = v[0], v[1], v[2]
        _k.mechanize(s_dt[:nb], s_th[:nb], s_dv[:nb], p, v, q, dthp, dvlp, has_prev,
                     omega, iprm[I_GK], gprm, iprm[I_HK], hprm, iprm[I_LEVEL],
                     o_p[:nb], o_v[:nb], o_q[:nb])
        has_prev = True
        cdx += v[0] - v0x
        cdy += v[1] - v0y
        cdz += v[2] - v0z
        for i in range(nb):
            j = s_idx[i]
            if j >= 0:
                cumdv[j, 0], cumdv[j, 1], cumdv[j, 2] = cdx, cdy, cdz
                cumth[j, 0] = cumth[j - 1, 0] + dth[j, 0] if j > 0 else dth[j, 0]
                cumth[j, 1] = cumth[j - 1, 1] + dth[j, 1] if j > 0 else dth[j, 1]
                cumth[j, 2] = cumth[j - 1, 2] + dth[j, 2] if j > 0 else dth[j, 2]
                for a in range(3):
                    out_p[j, a] = o_p[i, a]
                    out_v[j, a] = o_v[i, a]
                for a in range(4):
                    out_q[j, a] = o_q[i, a]
        # ---- covariance propagation (mid-step attitude, start position)
        quat_to_dcm(q, C2)
        for a in range(3):
            for b in range(3):
                C[a, b] = 0.5 * (C[a, b] + C2[a, b])
        gx, gy, gz = _k.gravity_vector(p0x, p0y, p0z, iprm[I_GK], gprm)
        gmag = math.sqrt(gx * gx + gy * gy + gz * gz) if iprm[I_GRAD] != 0 else 0.0
        pbuf[0], pbuf[1], pbuf[2] = p0x, p0y, p0z
        # at a standstill the true rate and specific force are constant: their best value in
        # F is the standstill mean (noisy step means would make heading spuriously observable)
        # and, as in a first-estimates Jacobian, the attitude in F is held while the nominal
        # stays within F_FEJ_ANGLE of it: the nominal heading jittering under the filter's
        # corrections would otherwise act as a physical rotation and (spuriously) separate
        # heading from gyro bias; a larger, real change of the estimate re-linearizes
        if seg_t > hstep + tol and iprm[I_FEJ] != 0:
            for a in range(3):
                w_F[a] = (seg_th[a] / seg_t - bg[a]) / (1.0 + sg[a])
                f_F[a] = (seg_dv[a] / seg_t - ba[a]) / (1.0 + sa[a])
            tr = 0.0
            for a in range(3):
                for b in range(3):
                    tr += C_seg[a, b] * C[a, b]
            # re-linearize only when the nominal has moved further from C_seg than
            # max(F_FEJ_ANGLE, F_FEJ_SIGMAS x the heading sigma): a real move of the estimate
            # (heading variance about the geocentric down, enough for a threshold)
            rn = math.sqrt(p0x * p0x + p0y * p0y + p0z * p0z)
            ux, uy, uz = p0x / rn, p0y / rn, p0z / rn
            vpsi = (ux * (ux * P[IA, IA] + uy * P[IA, IA + 1] + uz * P[IA, IA + 2])
                    + uy * (ux * P[IA + 1, IA] + uy * P[IA + 1, IA + 1] + uz * P[IA + 1, IA + 2])
                    + uz * (ux * P[IA + 2, IA] + uy * P[IA + 2, IA + 1] + uz * P[IA + 2, IA + 2]))
            thr = max(fprm[F_FEJ_ANGLE], fprm[F_FEJ_SIGMAS] * math.sqrt(max(vpsi, 0.0)))
            if not seg_frozen or tr < 1.0 + 2.0 * math.cos(min(thr, math.pi)):
                C_seg[:, :] = C
                seg_frozen = True
            C[:, :] = C_seg
        else:
            seg_frozen = False
            for a in range(3):
                w_F[a] = w_b[a]
                f_F[a] = f_b[a]
        build_F(F, C, f_F, w_F, pbuf, gmag, omega, taus[0], taus[1], taus[2], taus[3])
        build_Qc(Qc, C, arw2, vrw2, qgm, qlev)
        nnz = transition(F, hstep, Phi, rows, cols, vals)
        propagate_cov(P, Qc, hstep, rows, cols, vals, nnz, M1, M2)
        if store_nodes:
            accumulate_phi(Pacc, rows, cols, vals, nnz, M1)
        # ---- measurement updates at the end of the step
        Pm[:, :] = P
        corrected = False
        for a in range(nx):
            dx_tot[a] = 0.0
        lat, lon, hh = _k.geodetic_from_ecef(p[0], p[1], p[2])
        while end_epoch and ie < M and abs(te[ie] - t_cur) <= tol:
            # -- GNSS position (antenna, lever arm)
            if not math.isnan(ep_pos[ie, 0]):
                quat_to_dcm(q, C)
                rot_ne(lat, lon, Rne)
                lx = C[0, 0] * lever[0] + C[0, 1] * lever[1] + C[0, 2] * lever[2]
                ly = C[1, 0] * lever[0] + C[1, 1] * lever[1] + C[1, 2] * lever[2]
                lz = C[2, 0] * lever[0] + C[2, 1] * lever[1] + C[2, 2] * lever[2]
                ze0 = p[0] + lx - ep_pos[ie, 0]
                ze1 = p[1] + ly - ep_pos[ie, 1]
                ze2 = p[2] + lz - ep_pos[ie, 2]
                H[:, :] = 0.0
                for r in range(3):
                    z[r] = Rne[r, 0] * ze0 + Rne[r, 1] * ze1 + Rne[r, 2] * ze2
                    # H_n = R_ne [I, 0, [(C l) x]]
                    for c in range(3):
                        H[r, IP + c] = Rne[r, c]
                    H[r, IA + 0] = Rne[r, 1] * lz - Rne[r, 2] * ly
                    H[r, IA + 1] = Rne[r, 2] * lx - Rne[r, 0] * lz
                    H[r, IA + 2] = Rne[r, 0] * ly - Rne[r, 1] * lx
                    if nx > NX:
                        # lever-arm states: d z / d l = R_ne R_eb
                        for c in range(3):
                            H[r, IL + c] = Rne[r, 0] * C[0, c] + Rne[r, 1] * C[1, c] + Rne[r, 2] * C[2, c]
                    Rm[r, 0] = 0.0
                    Rm[r, 1] = 0.0
                    Rm[r, 2] = 0.0
                    Rm[r, r] = ep_pos_std[ie, r] ** 2
                d2 = kalman_update(P, H, z, Rm, 3, _gate(fprm, 3, consec[K_POS], iprm[I_MAXREJ]), dx, work)
                if _book(d2, K_POS, counts, consec, dx, dx_tot, p, v, q, bg, ba, sg, sa, lever):
                    corrected = True
                    lat, lon, hh = _k.geodetic_from_ecef(p[0], p[1], p[2])
            # -- GNSS velocity (antenna, lever arm with w_eb x l)
            if not math.isnan(ep_vel[ie, 0]):
                quat_to_dcm(q, C)
                rot_ne(lat, lon, Rne)
                # w_eb_b = w_ib_b - C^T w_ie
                web0 = w_b[0] - C[2, 0] * omega
                web1 = w_b[1] - C[2, 1] * omega
                web2 = w_b[2] - C[2, 2] * omega
                cx = web1 * lever[2] - web2 * lever[1]
                cy = web2 * lever[0] - web0 * lever[2]
                cz = web0 * lever[1] - web1 * lever[0]
                ux = C[0, 0] * cx + C[0, 1] * cy + C[0, 2] * cz
                uy = C[1, 0] * cx + C[1, 1] * cy + C[1, 2] * cz
                uz = C[2, 0] * cx + C[2, 1] * cy + C[2, 2] * cz
                ve0, ve1, ve2 = v[0] + ux, v[1] + uy, v[2] + uz
                # C [l x]
                Lx = np.zeros((3, 3))
                for r in range(3):
                    Lx[r, 0] = C[r, 1] * lever[2] - C[r, 2] * lever[1]
                    Lx[r, 1] = C[r, 2] * lever[0] - C[r, 0] * lever[2]
                    Lx[r, 2] = C[r, 0] * lever[1] - C[r, 1] * lever[0]
                if nx > NX:
                    # C [w_eb x]
                    for r in range(3):
                        CW[r, 0] = C[r, 1] * web2 - C[r, 2] * web1
                        CW[r, 1] = C[r, 2] * web0 - C[r, 0] * web2
                        CW[r, 2] = C[r, 0] * web1 - C[r, 1] * web0
                H[:, :] = 0.0
                for r in range(3):
                    z[r] = Rne[r, 0] * ve0 + Rne[r, 1] * ve1 + Rne[r, 2] * ve2 - ep_vel[ie, r]
                    for c in range(3):
                        H[r, IV + c] = Rne[r, c]
                    H[r, IA + 0] = Rne[r, 1] * uz - Rne[r, 2] * uy
                    H[r, IA + 1] = Rne[r, 2] * ux - Rne[r, 0] * uz
                    H[r, IA + 2] = Rne[r, 0] * uy - Rne[r, 1] * ux
                    for c in range(3):
                        s = Rne[r, 0] * Lx[0, c] + Rne[r, 1] * Lx[1, c] + Rne[r, 2] * Lx[2, c]
                        H[r, IBG + c] = s
                        H[r, ISG + c] = s * w_b[c]
                    if nx > NX:
                        # lever-arm states: d z / d l = R_ne R_eb [w_eb x]
                        for c in range(3):
                            s = Rne[r, 0] * CW[0, c] + Rne[r, 1] * CW[1, c] + Rne[r, 2] * CW[2, c]
                            H[r, IL + c] = s
                    Rm[r, 0] = 0.0
                    Rm[r, 1] = 0.0
                    Rm[r, 2] = 0.0
                    Rm[r, r] = ep_vel_std[ie, r] ** 2
                d2 = kalman_update(P, H, z, Rm, 3, _gate(fprm, 3, consec[K_VEL], iprm[I_MAXREJ]), dx, work)
                if _book(d2, K_VEL, counts, consec, dx, dx_tot, p, v, q, bg, ba, sg, sa, lever):
                    corrected = True
                    lat, lon, hh = _k.geodetic_from_ecef(p[0], p[1], p[2])
            # -- height (barometer / altimeter at the IMU)
            if not math.isnan(ep_hgt[ie]):
                rot_ne(lat, lon, Rne)
                H[:, :] = 0.0
                for c in range(3):
                    H[0, IP + c] = -Rne[2, c]
                z[0] = hh - ep_hgt[ie]
                Rm[0, 0] = ep_hgt_std[ie] ** 2
                d2 = kalman_update(P, H[:1], z[:1], Rm[:1, :1], 1,
                                   _gate(fprm, 1, consec[K_HGT], iprm[I_MAXREJ]), dx, work)
                if _book(d2, K_HGT, counts, consec, dx, dx_tot, p, v, q, bg, ba, sg, sa, lever):
                    corrected = True
                    lat, lon, hh = _k.geodetic_from_ecef(p[0], p[1], p[2])
            ie += 1
        # -- standstill: zero velocity and zero angular rate (w.r.t. the Earth)
        klast = k - 1
        if iprm[I_ZUPT] != 0 and klast >= zwin and static[klast] and t_cur - t_zupt >= fprm[F_ZUPT_DT] - tol:
            speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
            ddx = cumdv[klast, 0] - cumdv[klast - zwin, 0]
            ddy = cumdv[klast, 1] - cumdv[klast - zwin, 1]
            ddz = cumdv[klast, 2] - cumdv[klast - zwin, 2]
            dvw = math.sqrt(ddx * ddx + ddy * ddy + ddz * ddz)
            # rotation test: window-mean compensated rate against the Earth rate, in units
            # of its noise (ARW over the window) and of the gyro-bias uncertainty
            tw = t[klast] - t[klast - zwin]
            quat_to_dcm(q, C)
            rot2 = 0.0
            for a in range(3):
                wm = ((cumth[klast, a] - cumth[klast - zwin, a]) / tw - bg[a]) / (1.0 + sg[a]) - C[2, a] * omega
                rot2 += wm * wm / (fprm[F_ARW_ZARU] / tw + P[IBG + a, IBG + a] + fprm[F_ZARU_STD] ** 2)
            if speed < fprm[F_ZUPT_VMAX] and dvw < fprm[F_ZUPT_DVMAX] and rot2 < fprm[F_ROT_GATE]:
                t_zupt = t_cur
                # ZARU first: a rejected zero-rate test means the vehicle rotates, so no ZUPT
                rotating = False
                if iprm[I_ZARU] != 0:
                    quat_to_dcm(q, C)
                    H[:, :] = 0.0
                    Rm[:, :] = 0.0
                    for r in range(3):
                        wr = (s_raw[r] / hstep - bg[r]) / (1.0 + sg[r])
                        # z = w_hat - C^T w_ie ; H: phi -> C^T [w_ie x], dbg -> -I, dsg -> -diag(w)
                        z[r] = wr - C[2, r] * omega
                        H[r, IA + 0] = C[1, r] * omega
                        H[r, IA + 1] = -C[0, r] * omega
                        H[r, IBG + r] = -1.0
                        H[r, ISG + r] = -wr
                        Rm[r, r] = fprm[F_ZARU_STD] ** 2 + fprm[F_ARW_ZARU] / hstep
                    d2 = kalman_update(P, H, z, Rm, 3, _gate(fprm, 3, 0, 0), dx, work)
                    if _book(d2, K_ZARU, counts, consec, dx, dx_tot, p, v, q, bg, ba, sg, sa, lever):
                        corrected = True
                    else:
                        rotating = True
                if not rotating:
                    H[:, :] = 0.0
                    Rm[:, :] = 0.0
                    for r in range(3):
                        z[r] = v[r]
                        H[r, IV + r] = 1.0
                        Rm[r, r] = fprm[F_ZUPT_STD] ** 2
                    d2 = kalman_update(P, H, z, Rm, 3, _gate(fprm, 3, 0, 0), dx, work)
                    if _book(d2, K_ZUPT, counts, consec, dx, dx_tot, p, v, q, bg, ba, sg, sa, lever):
                        corrected = True
        if corrected and last_full:
            # the sample ending here reports the corrected state
            j = k - 1
            for a in range(3):
                out_p[j, a] = p[a]
                out_v[j, a] = v[a]
            for a in range(4):
                out_q[j, a] = q[a]
        # ---- per-step outputs
        if ncs < cov_t.shape[0]:
            lat, lon, hh = _k.geodetic_from_ecef(p[0], p[1], p[2])
            rot_ne(lat, lon, Rne)
            ned_std(P, Rne, std)
            cov_t[ncs] = t_cur
            cov_std[ncs] = std
            for a in range(12):
                cov_x[ncs, a] = xs[a]
            for a in range(nx - NX):
                cov_x[ncs, 12 + a] = lever[a]
            ncs += 1
        # ---- smoother node
        if store_nodes and nnodes >= 0 and (corrected or t_cur - t_node >= fprm[F_NODE_DT] - tol or k >= n):
            if nnodes < nmax_nodes:
                node_t[nnodes] = t_cur
                node_phi[nnodes] = Pacc
                node_pm[nnodes] = Pm
                node_pp[nnodes] = P
                node_dx[nnodes] = dx_tot
                for a in range(12):
                    node_x[nnodes, a] = xs[a]
                for a in range(nx - NX):
                    node_x[nnodes, 12 + a] = lever[a]
                nnodes += 1
                Pacc[:, :] = 0.0
                for a in range(nx):
                    Pacc[a, a] = 1.0
                t_node = t_cur
            else:
                nnodes = -1
    return ncs, nnodes
