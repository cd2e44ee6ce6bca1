"""Measurement models of the error-state Kalman filter, one compiled function per aiding source.

Each function fills, for the nominal state, the innovation ``z = predicted - measured``
(so that ``z = H dx + noise`` with the error state ``dx = estimate - truth`` of
:mod:`fusion.ekf.model`), its Jacobian ``H`` (m x n, n = ``H.shape[1]``: 21, or 24 with the
lever-arm states) and the noise covariance ``R`` (m x m), and returns the row count ``m``.
The arrays are (3,), (3, n) and (3, 3) work arrays; rows past ``m`` are left as they are
and the filter's update uses only the first ``m`` (:func:`fusion.ekf.model.kalman_update`).
This is the shape of KF-GINS's ``gnssUpdate`` and of pyins's
``measurements.*.compute_matrices``.

Attitude errors perturb ``R_eb`` as ``R_eb_hat = (I - [phi x]) R_eb``, so a vector
``R_eb a`` of fixed body coordinates has the error ``-[phi x] R_eb a = [(R_eb a) x] phi``.

=====================  =====================================  =====================================
source                 predicted measurement                   nonzero blocks of ``H``
=====================  =====================================  =====================================
GNSS position          ``R_ne (p + R_eb l)`` (NED)             ``R_ne``; ``R_ne [(R_eb l) x]``;
                                                               ``R_ne R_eb`` on ``dl``
GNSS velocity          ``R_ne (v + R_eb (w_eb x l))``          ``R_ne``; ``R_ne [u x]``;
                       ``w_eb = w_ib - R_eb^T w_ie``            ``R_ne R_eb [l x]`` on ``dbg``, times
                                                               ``diag(w_ib)`` on ``dsg``;
                                                               ``R_ne R_eb [w_eb x]`` on ``dl``
height                 ellipsoidal height of ``p``             ``-R_ne[2]`` (minus the down row)
zero velocity          ``v = 0``                               ``I``
zero angular rate      ``w_ib - R_eb^T w_ie = 0``               ``R_eb^T [w_ie x]``; ``-I``;
                                                               ``-diag(w_ib)``
odometer / NHC         ``R_vb (R_eb^T v + w_eb x l)``           ``R_vb R_eb^T``; ``-R_vb R_eb^T [v x]``
                       (forward = speed; lateral, vertical 0)  ``- R_vb [l x] R_eb^T [w_ie x]``;
                                                               ``R_vb [l x]`` on ``dbg`` (x ``w`` on
                                                               ``dsg``)
=====================  =====================================  =====================================

(``u = R_eb (w_eb x l)``; position, velocity and attitude columns in that order.) The
rate terms hold for compensated rates ``w_hat = (w_meas - b_g_hat) / (1 + s_g_hat)`` with
``dw = -dbg - diag(w) dsg`` (first order, memo appendix B).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from fusion.ekf.model import IA, IBG, IL, IP, ISG, IV, NX

_JIT = dict(cache=True, nogil=True)


@njit(**_JIT)
def gnss_position(p_e, R_eb, R_ne, lever_b, pos_e, pos_std_n, z, H, R):
    """GNSS antenna position (ECEF fix ``pos_e``, NED std ``pos_std_n``).

    ``z = R_ne (p_e + R_eb l - pos_e)``; ``H = R_ne [I, 0, [(R_eb l) x]]`` on position,
    velocity and attitude and ``R_ne R_eb`` on the lever-arm states;
    ``R = diag(pos_std_n^2)``. Returns 3.
    """
    nx = H.shape[1]
    lx = R_eb[0, 0] * lever_b[0] + R_eb[0, 1] * lever_b[1] + R_eb[0, 2] * lever_b[2]
    ly = R_eb[1, 0] * lever_b[0] + R_eb[1, 1] * lever_b[1] + R_eb[1, 2] * lever_b[2]
    lz = R_eb[2, 0] * lever_b[0] + R_eb[2, 1] * lever_b[1] + R_eb[2, 2] * lever_b[2]
    ze0 = p_e[0] + lx - pos_e[0]
    ze1 = p_e[1] + ly - pos_e[1]
    ze2 = p_e[2] + lz - pos_e[2]
    H[:, :] = 0.0
    R[:, :] = 0.0
    for r in range(3):
        z[r] = R_ne[r, 0] * ze0 + R_ne[r, 1] * ze1 + R_ne[r, 2] * ze2
        for c in range(3):
            H[r, IP + c] = R_ne[r, c]
        H[r, IA + 0] = R_ne[r, 1] * lz - R_ne[r, 2] * ly
        H[r, IA + 1] = R_ne[r, 2] * lx - R_ne[r, 0] * lz
        H[r, IA + 2] = R_ne[r, 0] * ly - R_ne[r, 1] * lx
        if nx > NX:
            for c in range(3):
                H[r, IL + c] = R_ne[r, 0] * R_eb[0, c] + R_ne[r, 1] * R_eb[1, c] + R_ne[r, 2] * R_eb[2, c]
        R[r, r] = pos_std_n[r] ** 2
    return 3


@njit(**_JIT)
def gnss_velocity(v_e, R_eb, R_ne, lever_b, w_ib_b, omega, vel_n, vel_std_n, z, H, R):
    """GNSS antenna velocity (NED ``vel_n`` with std ``vel_std_n``).

    The antenna moves at ``v_e + R_eb (w_eb_b x l)`` with ``w_eb_b = w_ib_b - R_eb^T w_ie``
    (``w_ib_b`` the compensated body rate, ``w_ie = (0, 0, omega)``);
    ``z = R_ne (v_e + R_eb (w_eb_b x l)) - vel_n``. ``H``: ``R_ne`` on velocity,
    ``R_ne [u x]`` on attitude (``u = R_eb (w_eb_b x l)``), ``R_ne R_eb [l x]`` on the gyro
    bias, the same times ``w_ib_b`` per axis on the gyro scale factor and
    ``R_ne R_eb [w_eb_b x]`` on the lever-arm states; ``R = diag(vel_std_n^2)``. Returns 3.
    """
    nx = H.shape[1]
    web0 = w_ib_b[0] - R_eb[2, 0] * omega
    web1 = w_ib_b[1] - R_eb[2, 1] * omega
    web2 = w_ib_b[2] - R_eb[2, 2] * omega
    cx = web1 * lever_b[2] - web2 * lever_b[1]
    cy = web2 * lever_b[0] - web0 * lever_b[2]
    cz = web0 * lever_b[1] - web1 * lever_b[0]
    ux = R_eb[0, 0] * cx + R_eb[0, 1] * cy + R_eb[0, 2] * cz
    uy = R_eb[1, 0] * cx + R_eb[1, 1] * cy + R_eb[1, 2] * cz
    uz = R_eb[2, 0] * cx + R_eb[2, 1] * cy + R_eb[2, 2] * cz
    ve0, ve1, ve2 = v_e[0] + ux, v_e[1] + uy, v_e[2] + uz
    Lx = np.zeros((3, 3))             # R_eb [l x]
    CW = np.zeros((3, 3))             # R_eb [w_eb x]
    for r in range(3):
        Lx[r, 0] = R_eb[r, 1] * lever_b[2] - R_eb[r, 2] * lever_b[1]
        Lx[r, 1] = R_eb[r, 2] * lever_b[0] - R_eb[r, 0] * lever_b[2]
        Lx[r, 2] = R_eb[r, 0] * lever_b[1] - R_eb[r, 1] * lever_b[0]
        CW[r, 0] = R_eb[r, 1] * web2 - R_eb[r, 2] * web1
        CW[r, 1] = R_eb[r, 2] * web0 - R_eb[r, 0] * web2
        CW[r, 2] = R_eb[r, 0] * web1 - R_eb[r, 1] * web0
    H[:, :] = 0.0
    R[:, :] = 0.0
    for r in range(3):
        z[r] = R_ne[r, 0] * ve0 + R_ne[r, 1] * ve1 + R_ne[r, 2] * ve2 - vel_n[r]
        for c in range(3):
            H[r, IV + c] = R_ne[r, c]
        H[r, IA + 0] = R_ne[r, 1] * uz - R_ne[r, 2] * uy
        H[r, IA + 1] = R_ne[r, 2] * ux - R_ne[r, 0] * uz
        H[r, IA + 2] = R_ne[r, 0] * uy - R_ne[r, 1] * ux
        for c in range(3):
            s = R_ne[r, 0] * Lx[0, c] + R_ne[r, 1] * Lx[1, c] + R_ne[r, 2] * Lx[2, c]
            H[r, IBG + c] = s
            H[r, ISG + c] = s * w_ib_b[c]
        if nx > NX:
            for c in range(3):
                H[r, IL + c] = R_ne[r, 0] * CW[0, c] + R_ne[r, 1] * CW[1, c] + R_ne[r, 2] * CW[2, c]
        R[r, r] = vel_std_n[r] ** 2
    return 3


@njit(**_JIT)
def height(h, R_ne, h_meas, h_std, z, H, R):
    """Ellipsoidal height of the IMU (barometer / altimeter ``h_meas`` with std ``h_std``).

    ``z = h - h_meas``; a position error ``dp`` raises the height by ``-R_ne[2] dp`` (up is
    minus down), so ``H = -R_ne[2]`` on position; ``R = h_std^2``. Returns 1.
    """
    H[:, :] = 0.0
    R[:, :] = 0.0
    for c in range(3):
        H[0, IP + c] = -R_ne[2, c]
    z[0] = h - h_meas
    R[0, 0] = h_std ** 2
    return 1


@njit(**_JIT)
def zero_velocity(v_e, std, z, H, R):
    """Zero velocity at a standstill: ``z = v_e``, ``H = I`` on velocity, ``R = std^2 I``.
    Returns 3."""
    H[:, :] = 0.0
    R[:, :] = 0.0
    for r in range(3):
        z[r] = v_e[r]
        H[r, IV + r] = 1.0
        R[r, r] = std ** 2
    return 3


@njit(**_JIT)
def zero_rate(w_ib_b, R_eb, omega, var, z, H, R):
    """Zero angular rate with respect to the Earth at a standstill.

    ``z = w_ib_b - R_eb^T w_ie`` (``w_ib_b`` the compensated mean rate); ``H``:
    ``R_eb^T [w_ie x]`` on attitude, ``-I`` on the gyro bias, ``-diag(w_ib_b)`` on the gyro
    scale factor; ``R = var I`` (``var``: the rate noise variance of the mean). Returns 3.
    """
    H[:, :] = 0.0
    R[:, :] = 0.0
    for r in range(3):
        z[r] = w_ib_b[r] - R_eb[2, r] * omega
        H[r, IA + 0] = R_eb[1, r] * omega
        H[r, IA + 1] = -R_eb[0, r] * omega
        H[r, IBG + r] = -1.0
        H[r, ISG + r] = -w_ib_b[r]
        R[r, r] = var
    return 3


@njit(**_JIT)
def vehicle_velocity(v_e, R_eb, w_ib_b, omega, R_vb, lever_b, speed, use_odo, odo_var, nhc, nhc_std, z, H, R):
    """Odometer speed and non-holonomic constraints at the odometer point
    (:mod:`fusion.odometer`, eq. 1): ``v_v = R_vb (R_eb^T v_e + w_eb_b x l)``.

    Rows: with ``use_odo`` the forward one, ``z = v_v[0] - speed``, ``R = odo_var``; with
    ``nhc`` the lateral and vertical ones, ``z = v_v[1], v_v[2]``, ``R = nhc_std^2``.
    With ``A = R_vb R_eb^T`` and ``L = R_vb [l x]``: ``H`` is ``A`` on velocity,
    ``-A [v_e x] - L R_eb^T [w_ie x]`` on attitude (``R_eb_hat^T = R_eb^T (I + [phi x])``),
    ``L`` on the gyro bias and ``L diag(w_ib_b)`` on the gyro scale factor
    (``dw = -dbg - diag(w) dsg``). Returns the row count (0 to 3).
    """
    web0 = w_ib_b[0] - R_eb[2, 0] * omega
    web1 = w_ib_b[1] - R_eb[2, 1] * omega
    web2 = w_ib_b[2] - R_eb[2, 2] * omega
    vb = np.empty(3)
    for c in range(3):
        vb[c] = R_eb[0, c] * v_e[0] + R_eb[1, c] * v_e[1] + R_eb[2, c] * v_e[2]
    vb[0] += web1 * lever_b[2] - web2 * lever_b[1]
    vb[1] += web2 * lever_b[0] - web0 * lever_b[2]
    vb[2] += web0 * lever_b[1] - web1 * lever_b[0]
    # B_v = -R_eb^T [v_e x] (attitude, velocity term); B_w = R_eb^T [w_ie x] (Earth rate in w_eb)
    Bv = np.zeros((3, 3))
    Bw = np.zeros((3, 3))
    Lx = np.zeros((3, 3))
    for r in range(3):
        Bv[r, 0] = -(R_eb[1, r] * v_e[2] - R_eb[2, r] * v_e[1])
        Bv[r, 1] = -(R_eb[2, r] * v_e[0] - R_eb[0, r] * v_e[2])
        Bv[r, 2] = -(R_eb[0, r] * v_e[1] - R_eb[1, r] * v_e[0])
        Bw[r, 0] = R_eb[1, r] * omega
        Bw[r, 1] = -R_eb[0, r] * omega
    # [l x] in body axes
    Lx[0, 1], Lx[0, 2] = -lever_b[2], lever_b[1]
    Lx[1, 0], Lx[1, 2] = lever_b[2], -lever_b[0]
    Lx[2, 0], Lx[2, 1] = -lever_b[1], lever_b[0]
    H[:, :] = 0.0
    R[:, :] = 0.0
    m = 0
    for ax in range(3):
        if ax == 0 and not use_odo:
            continue
        if ax > 0 and not nhc:
            continue
        vv = R_vb[ax, 0] * vb[0] + R_vb[ax, 1] * vb[1] + R_vb[ax, 2] * vb[2]
        z[m] = vv - speed if ax == 0 else vv
        for c in range(3):
            a = R_vb[ax, 0] * R_eb[c, 0] + R_vb[ax, 1] * R_eb[c, 1] + R_vb[ax, 2] * R_eb[c, 2]   # (R_vb R_eb^T)[ax, c]
            lrow = R_vb[ax, 0] * Lx[0, c] + R_vb[ax, 1] * Lx[1, c] + R_vb[ax, 2] * Lx[2, c]     # (R_vb [l x])[ax, c]
            H[m, IV + c] = a
            H[m, IBG + c] = lrow
            H[m, ISG + c] = lrow * w_ib_b[c]
        for c in range(3):
            s = 0.0
            for j in range(3):
                lj = R_vb[ax, 0] * Lx[0, j] + R_vb[ax, 1] * Lx[1, j] + R_vb[ax, 2] * Lx[2, j]
                s += R_vb[ax, j] * Bv[j, c] - lj * Bw[j, c]
            H[m, IA + c] = s
        R[m, m] = odo_var if ax == 0 else nhc_std[ax - 1] ** 2
        m += 1
    return m
