"""Iterated extended Kalman smoother (IEKS, Bell 1994) over the reference filter's model.

The RTS pass of :mod:`fusion.ekf.rts` inherits the forward filter's linearization: in a
long GNSS outage the forward nominal drifts by tens of metres and degrees, and the
smoothed correction is mapped back through transitions taken along that drifted nominal.
The IEKS re-linearizes: it is Gauss-Newton on the maximum a-posteriori trajectory of the
filter's own model (Bell 1994, "The iterated Kalman smoother as a Gauss-Newton method").

Model (the filter's, :mod:`fusion.ekf.model`): nodes ``t_0 < ... < t_M`` (the forward
pass's smoother nodes and every measurement epoch); the state ``x_i = (p, v, q_eb, s)``
(ECEF position, velocity, attitude, the 12 sensor errors) at each node. Given a reference
``xbar_i``, the errors ``e_i = xbar_i - x_i`` (the filter's convention: ``p_true = p - dp``,
``R_true = exp([phi x]) R``) obey::

    e_0 ~ N(xbar_0 - x_init, P0)
    e_{i+1} = Phi_i e_i + d_i + w_i,     w_i ~ N(0, Q_i)
    z_k = h_k(xbar_i) - y_k = H_k e_i + v_k,  v_k ~ N(0, R_k)

with ``Phi_i``, ``Q_i`` the composite transition and process noise of the filter's
covariance steps mechanized from ``xbar_i`` (``F`` at the reference), and the defect
``d_i = xbar_{i+1} - f(xbar_i)`` (``f``: the strapdown over the interval with the sensor
errors of ``xbar_i``; attitude part ``log(R_f R_xbar^T)``; sensor part ``s_{i+1} - s_i``:
as in the filter, the nominal sensor errors are held between updates and only their error
decays, by the Gauss-Markov factor in ``Phi_i``). A linear Kalman filter and RTS smoother on this linear
model (:func:`linear_smoother`) give the smoothed errors ``m_i``; the new reference is
``xbar_i`` with ``m_i`` removed (the filter's feedback, ``model.apply_correction``), and
the step repeats until the correction is below ``tol`` or after ``iterations`` passes. The
first reference is the EKF + RTS estimate; at convergence the estimate is a stationary
point of the MAP cost of the model above (the batch solution of the EKF's model).

Measurements: every GNSS position / velocity / height epoch, and the zero-rate /
zero-velocity updates at the forward pass's nodes that lie off the epochs on flagged
standstill samples and carry a correction there (only a standstill update corrects off an
epoch; a rejected zero rate drops the zero velocity, as in the filter). GNSS position and
velocity are weighted by Huber's loss on the current reference's residuals (iteratively
reweighted, :func:`huber_weights`; ``robust_k`` None: the filter's chi-square gate and
``max_reject`` rule on the linear filter's innovations instead); heights and standstill
updates keep the filter's gate. Not modelled: the odometer / NHC and the lever-arm states
(:func:`ieks_smooth` raises :class:`~fusion.errors.OptionError` for them), and the
standstill first-estimates Jacobian (the reference is the linearization point).

Between nodes the IMU-rate output is the strapdown from the node's reference with the
defect spread linearly in time (as :func:`fusion.ekf.rts.apply_smoothing`).
"""
from __future__ import annotations

import math
import time

import numpy as np

from fusion.earth_kernels import geodetic_from_ecef, quat_to_dcm, rot_ne
from fusion.errors import OptionError
from fusion.ekf import measurements as _m
from fusion.ekf.filter import EkfOptions, _noise_vectors, chi2_quantile, initial_covariance, standstill_flags
from fusion.ekf.loop import _compensate
from fusion.ekf.rts import SmoothedResult, _node_std
from fusion.ekf.model import (IA, IBG, IP, IV, NX, accumulate_phi, apply_correction, build_F, build_Qc,
                              correct_attitude, propagate_cov, transition)
from fusion.jitcache import njit
from fusion.strapdown import CORRECTIONS, StrapdownState
from fusion.strapdown import _kernels as _k

_JIT = dict(cache=True, nogil=True, error_model="numpy")
K_POS, K_VEL, K_HGT, K_ZARU, K_ZUPT = 0, 1, 2, 3, 4


# --- the pieces of the IMU record between nodes ---------------------------------------------
def pieces(t, dt, dth, dvl, t_start, node_t, tol=1e-7):
    """Cut the IMU samples at the node times: per piece its length, raw increments (the
    sample's in proportion to time), the sample it ends (-1: none) and its node interval.

    Returns ``(p_dt, p_th, p_dv, p_end, offsets)``: pieces of interval ``i`` (node ``i`` to
    ``i + 1``) are ``offsets[i]:offsets[i + 1]``."""
    t0 = t - dt
    b = np.unique(np.concatenate([t[t > t_start + tol], node_t]))
    b = b[(b >= t_start - tol) & (b <= t[-1] + tol)]
    keep = np.concatenate([[True], np.diff(b) > tol])
    b = b[keep]
    a, e = b[:-1], b[1:]
    k = np.clip(np.searchsorted(t, e - tol), 0, len(t) - 1)       # the sample a piece lies in
    share = (e - np.maximum(a, t0[k])) / dt[k]
    p_dt = e - a
    p_th = dth[k] * share[:, None]
    p_dv = dvl[k] * share[:, None]
    p_end = np.where(np.abs(t[k] - e) <= tol, k, -1)
    seg = np.searchsorted(node_t, e - tol) - 1
    offsets = np.searchsorted(seg, np.arange(len(node_t)), side="left")
    return (np.ascontiguousarray(p_dt), np.ascontiguousarray(p_th), np.ascontiguousarray(p_dv),
            p_end.astype(np.int64), offsets.astype(np.int64))


@njit(**_JIT)
def _rotvec(M, out):
    """Rotation vector of the rotation matrix ``M`` (log map)."""
    c = max(-1.0, min(1.0, 0.5 * (M[0, 0] + M[1, 1] + M[2, 2] - 1.0)))
    a = math.acos(c)
    s = 0.5 / (math.sin(a) / a if a > 1e-8 else 1.0 - a * a / 6.0)
    out[0] = (M[2, 1] - M[1, 2]) * s
    out[1] = (M[0, 2] - M[2, 0]) * s
    out[2] = (M[1, 0] - M[0, 1]) * s


@njit(**_JIT)
def ominus(pa, va, qa, sa, pb, vb, qb, sb, decay, out):
    """The error of state ``a`` relative to ``b`` in the filter's convention (``a = b`` with
    the error ``out`` added): ``pa - pb``, ``va - vb``, ``log(R_b R_a^T)``, ``sa - decay sb``."""
    Ra = np.empty((3, 3))
    Rb = np.empty((3, 3))
    quat_to_dcm(qa, Ra)
    quat_to_dcm(qb, Rb)
    M = Rb @ Ra.T
    for j in range(3):
        out[IP + j] = pa[j] - pb[j]
        out[IV + j] = va[j] - vb[j]
    att = np.empty(3)
    _rotvec(M, att)
    for j in range(3):
        out[IA + j] = att[j]
    for j in range(12):
        out[IBG + j] = sa[j] - decay[j] * sb[j]


@njit(**_JIT)
def propagate(p_dt, p_th, p_dv, p_end, offsets, ref_p, ref_v, ref_q, ref_x, ncov, omega, gk, gprm, hk, hprm,
              level, gravity_gradient, taus, arw2, vrw2, qgm, pred_p, pred_v, pred_q, phi, Q, w_raw, h_last,
              out_p, out_v, out_q):
    """Strapdown from each node's reference to the next node, with the filter's covariance
    steps (up to ``ncov`` pieces, ``F`` at the mid-step reference attitude and the step's
    mean compensated rate and specific force): the predicted state ``pred_*`` at node
    ``i + 1``, the composite ``phi[i + 1]`` and accumulated process noise ``Q[i + 1]``,
    the last step's mean raw rate ``w_raw[i + 1]`` and length ``h_last[i + 1]``. Pieces that
    end a sample write the state there into ``out_*`` (when those have rows)."""
    M = ref_p.shape[0]
    nx = phi.shape[1]
    store = out_p.shape[0] > 0
    p = np.empty(3)
    v = np.empty(3)
    q = np.empty(4)
    xs = np.empty(12)
    dthp = np.zeros(3)
    dvlp = np.zeros(3)
    has_prev = False
    C = np.empty((3, 3))
    C2 = np.empty((3, 3))
    F = np.zeros((nx, nx))
    Qc = np.zeros((nx, nx))
    Phi = np.zeros((nx, nx))
    M1 = np.zeros((nx, nx))
    M2 = np.zeros((nx, nx))
    Pacc = np.eye(nx)
    Qacc = np.zeros((nx, nx))
    rows = np.empty(nx * nx, np.int64)
    cols = np.empty(nx * nx, np.int64)
    vals = np.empty(nx * nx)
    w = np.zeros(3)
    f = np.zeros(3)
    raw = np.zeros(3)
    for i in range(M - 1):
        for a in range(3):
            p[a] = ref_p[i, a]
            v[a] = ref_v[i, a]
        for a in range(4):
            q[a] = ref_q[i, a]
        for a in range(12):
            xs[a] = ref_x[i, a]
        Pacc[:, :] = 0.0
        for a in range(nx):
            Pacc[a, a] = 1.0
        Qacc[:, :] = 0.0
        j0, j1 = offsets[i], offsets[i + 1]
        hstep = 0.0
        while j0 < j1:
            nb = min(ncov, j1 - j0)
            sdt = p_dt[j0:j0 + nb].copy()
            sth = p_th[j0:j0 + nb].copy()
            sdv = p_dv[j0:j0 + nb].copy()
            hstep = _compensate(sdt, sth, sdv, nb, xs, raw, w, f)
            quat_to_dcm(q, C)
            p0x, p0y, p0z = p[0], p[1], p[2]
            if store:
                op = np.empty((nb, 3))
                ov = np.empty((nb, 3))
                oq = np.empty((nb, 4))
            else:
                op = np.empty((0, 3))
                ov = np.empty((0, 3))
                oq = np.empty((0, 4))
            _k.mechanize(sdt, sth, sdv, p, v, q, dthp, dvlp, has_prev, omega, gk, gprm, hk, hprm, level,
                         op, ov, oq)
            has_prev = True
            if store:
                for r in range(nb):
                    s = p_end[j0 + r]
                    if s >= 0:
                        for a in range(3):
                            out_p[s, a] = op[r, a]
                            out_v[s, a] = ov[r, a]
                        for a in range(4):
                            out_q[s, a] = oq[r, a]
            quat_to_dcm(q, C2)
            for a in range(3):
                for b in range(3):
                    C[a, b] = 0.5 * (C[a, b] + C2[a, b])
            gx, gy, gz = _k.gravity_vector(p0x, p0y, p0z, gk, gprm)
            gmag = math.sqrt(gx * gx + gy * gy + gz * gz) if gravity_gradient else 0.0
            pstart = np.array([p0x, p0y, p0z])
            build_F(F, C, f, w, pstart, gmag, omega, taus[0], taus[1], taus[2], taus[3])
            build_Qc(Qc, C, arw2, vrw2, qgm, 0.0)
            nnz = transition(F, hstep, Phi, rows, cols, vals)
            propagate_cov(Qacc, Qc, hstep, rows, cols, vals, nnz, M1, M2)
            accumulate_phi(Pacc, rows, cols, vals, nnz, M1)
            j0 += nb
        for a in range(3):
            pred_p[i + 1, a] = p[a]
            pred_v[i + 1, a] = v[a]
            w_raw[i + 1, a] = raw[a] / hstep if hstep > 0 else 0.0
        for a in range(4):
            pred_q[i + 1, a] = q[a]
        h_last[i + 1] = hstep
        phi[i + 1] = Pacc
        Q[i + 1] = Qacc


# --- the linear smoother ---------------------------------------------------------------------
@njit(**_JIT)
def linear_smoother(phi, Q, d, m0, P0, row_node, row_kind, row_m, row_z, row_H, row_R, row_gated, gates,
                    max_reject, ms, Ps, accepted):
    """Kalman filter and RTS smoother of the linear-Gaussian model
    ``e_0 ~ N(m0, P0)``, ``e_{i+1} = phi[i+1] e_i + d[i+1] + w``, ``w ~ N(0, Q[i+1])``,
    ``z_k = H_k e_{node_k} + v_k``, ``v_k ~ N(0, R_k)`` (rows sorted by node); on the rows
    with ``row_gated`` the filter's chi-square gate ``gates[m - 1]`` (0: none), ``max_reject``
    and the zero-rate-then-zero-velocity rule. Fills the smoothed means ``ms``, covariances ``Ps`` and ``accepted``
    (per row). Rauch, Tung and Striebel (1965): ``G_i = P_i phi^T (P_{i+1}^-)^-1``,
    ``ms_i = m_i + G_i (ms_{i+1} - m_{i+1}^-)``, ``Ps_i = P_i + G_i (Ps_{i+1} - P_{i+1}^-) G_i^T``."""
    M, nx = ms.shape
    mf = np.zeros((M, nx))
    Pf = np.zeros((M, nx, nx))
    mp = np.zeros((M, nx))
    Pp = np.zeros((M, nx, nx))
    m = m0.copy()
    P = P0.copy()
    K = row_z.shape[0]
    r = 0
    consec = np.zeros(3, np.int64)
    for i in range(M):
        if i > 0:
            m = phi[i] @ m + d[i]
            P = phi[i] @ P @ phi[i].T + Q[i]
            P = 0.5 * (P + P.T)
        mp[i] = m
        Pp[i] = P
        zaru_rejected = False
        while r < K and row_node[r] == i:
            kind = row_kind[r]
            nr = row_m[r]
            if kind == K_ZUPT and zaru_rejected:
                accepted[r] = False
                r += 1
                continue
            H = np.ascontiguousarray(row_H[r, :nr])
            Rr = np.ascontiguousarray(row_R[r, :nr, :nr])
            y = row_z[r, :nr] - H @ m
            PHt = P @ H.T
            S = H @ PHt + Rr
            Si = np.linalg.inv(S)
            d2 = y @ Si @ y
            g = gates[nr - 1] if row_gated[r] else 0.0
            if kind < K_ZARU and max_reject > 0 and consec[kind] >= max_reject:
                g = 0.0
            if g > 0.0 and d2 > g:
                accepted[r] = False
                if kind < K_ZARU:
                    consec[kind] += 1
                if kind == K_ZARU:
                    zaru_rejected = True
                r += 1
                continue
            accepted[r] = True
            if kind < K_ZARU:
                consec[kind] = 0
            Kg = PHt @ Si
            m = m + Kg @ y
            A = np.eye(nx) - Kg @ H
            P = A @ P @ A.T + Kg @ Rr @ Kg.T
            r += 1
        mf[i] = m
        Pf[i] = P
    ms[M - 1] = mf[M - 1]
    Ps[M - 1] = Pf[M - 1]
    for i in range(M - 2, -1, -1):
        Pm = Pp[i + 1]
        # G^T = Pm^-1 (phi P_i), on the diagonally scaled Pm for conditioning
        dd = np.empty(nx)
        for a in range(nx):
            dd[a] = 1.0 / math.sqrt(max(Pm[a, a], 1e-300))
        Pms = Pm * np.outer(dd, dd)
        Gt = np.linalg.solve(Pms, (phi[i + 1] @ Pf[i]) * dd[:, None]) * dd[:, None]
        G = Gt.T.copy()
        ms[i] = mf[i] + G @ (ms[i + 1] - mp[i + 1])
        Pn = Pf[i] + G @ (Ps[i + 1] - Pm) @ Gt
        Ps[i] = 0.5 * (Pn + Pn.T)


# --- the measurements at the reference ---------------------------------------------------------
@njit(**_JIT)
def build_rows(ref_p, ref_v, ref_q, ref_x, w_raw, h_last, ep_node, ep_pos, ep_pos_std, ep_vel, ep_vel_std, ep_hgt,
               ep_hgt_std, node_static, lever, omega, zupt, zaru, zupt_std, zaru_var,
               row_node, row_kind, row_m, row_z, row_H, row_R):
    """``(z, H, R)`` of every measurement at its node's reference (:mod:`fusion.ekf.measurements`,
    the filter's order per node: GNSS position, velocity, height of each epoch, then zero
    rate and zero velocity); returns the row count."""
    M = ref_p.shape[0]
    E = ep_node.shape[0]
    nx = row_H.shape[2]
    C = np.empty((3, 3))
    Rne = np.empty((3, 3))
    z = np.zeros(3)
    H = np.zeros((3, nx))
    R = np.zeros((3, 3))
    w = np.zeros(3)
    r = 0
    e = 0
    for i in range(M):
        p, v, q, xs = ref_p[i], ref_v[i], ref_q[i], ref_x[i]
        quat_to_dcm(q, C)
        lat, lon, hh = geodetic_from_ecef(p[0], p[1], p[2])
        rot_ne(lat, lon, Rne)
        for a in range(3):
            w[a] = (w_raw[i, a] - xs[a]) / (1.0 + xs[6 + a])
        while e < E and ep_node[e] < i:
            e += 1
        while e < E and ep_node[e] == i:
            for kind in range(3):
                m = 0
                if kind == K_POS and not math.isnan(ep_pos[e, 0]):
                    m = _m.gnss_position(p, C, Rne, lever, ep_pos[e], ep_pos_std[e], z, H, R)
                elif kind == K_VEL and not math.isnan(ep_vel[e, 0]):
                    m = _m.gnss_velocity(v, C, Rne, lever, w, omega, ep_vel[e], ep_vel_std[e], z, H, R)
                elif kind == K_HGT and not math.isnan(ep_hgt[e]):
                    m = _m.height(hh, Rne, ep_hgt[e], ep_hgt_std[e], z, H, R)
                if m > 0:
                    r = _row(r, i, kind, m, z, H, R, row_node, row_kind, row_m, row_z, row_H, row_R)
            e += 1
        if zupt and node_static[i] and i > 0:
            if zaru:
                m = _m.zero_rate(w, C, omega, zaru_var[i], z, H, R)
                r = _row(r, i, K_ZARU, m, z, H, R, row_node, row_kind, row_m, row_z, row_H, row_R)
            m = _m.zero_velocity(v, zupt_std, z, H, R)
            r = _row(r, i, K_ZUPT, m, z, H, R, row_node, row_kind, row_m, row_z, row_H, row_R)
    return r


@njit(**_JIT)
def _row(r, i, kind, m, z, H, R, row_node, row_kind, row_m, row_z, row_H, row_R):
    row_node[r] = i
    row_kind[r] = kind
    row_m[r] = m
    for a in range(m):
        row_z[r, a] = z[a]
        for b in range(H.shape[1]):
            row_H[r, a, b] = H[a, b]
        for b in range(m):
            row_R[r, a, b] = R[a, b]
    return r + 1


@njit(**_JIT)
def defects(ref_p, ref_v, ref_q, ref_x, pred_p, pred_v, pred_q, phi, d):
    """``d[i + 1] = xbar_{i+1} - f(xbar_i)`` (:func:`ominus`; sensor part ``s_{i+1} - s_i``,
    the filter's held nominal)."""
    decay = np.ones(12)
    out = np.zeros(d.shape[1])
    for i in range(ref_p.shape[0] - 1):
        ominus(ref_p[i + 1], ref_v[i + 1], ref_q[i + 1], ref_x[i + 1], pred_p[i + 1], pred_v[i + 1], pred_q[i + 1],
               ref_x[i], decay, out)
        d[i + 1] = out


@njit(**_JIT)
def correct_all(ms, ref_p, ref_v, ref_q, ref_x):
    """Remove the smoothed errors ``ms`` from the reference (``model.apply_correction``)."""
    lev = np.zeros(0)
    dx = np.empty(ms.shape[1])
    for i in range(ms.shape[0]):
        dx[:] = ms[i]
        apply_correction(dx, ref_p[i], ref_v[i], ref_q[i], ref_x[i, 0:3], ref_x[i, 3:6], ref_x[i, 6:9],
                         ref_x[i, 9:12], lev)


@njit(**_JIT)
def spread(t, node_t, d, out_p, out_v, out_q):
    """IMU-rate output: the strapdown from each node's reference with ``w`` of the next
    node's defect added (``w`` the time fraction of the interval), in place."""
    b = 0
    nn = node_t.shape[0]
    for j in range(t.shape[0]):
        while b < nn - 2 and node_t[b + 1] < t[j] - 1e-7:
            b += 1
        wgt = (t[j] - node_t[b]) / (node_t[b + 1] - node_t[b])
        for a in range(3):
            out_p[j, a] += wgt * d[b + 1, IP + a]
            out_v[j, a] += wgt * d[b + 1, IV + a]
        correct_attitude(out_q[j], -wgt * d[b + 1, IA], -wgt * d[b + 1, IA + 1], -wgt * d[b + 1, IA + 2], out_q[j])


def huber_weights(kind, z, R, k):
    """Iteratively reweighted least squares for Huber's loss (Huber 1964; GTSAM's
    ``mEstimator.Huber``): a GNSS position row (3-vector ``z`` = the reference's residual)
    with whitened norm ``u = |R^-1/2 z| > k`` gets ``R / w``, ``w = k / u``; GNSS velocity
    per axis (the graph's per-axis factors). Returns the reweighted ``R`` and the rows that
    keep the filter's chi-square gate (all but the reweighted kinds; with ``k`` None: all)."""
    Rw = R.copy()
    if k is None:
        return Rw, np.ones(len(kind), np.bool_)
    var = np.maximum(np.einsum("kii->ki", R), 1e-300)
    pos = kind == K_POS
    u = np.sqrt(np.sum(z[pos] ** 2 / var[pos], axis=1))
    w = np.where(u > k, k / np.maximum(u, 1e-300), 1.0)
    Rw[pos] /= w[:, None, None]
    vel = kind == K_VEL
    uv = np.abs(z[vel]) / np.sqrt(var[vel])
    wv = np.where(uv > k, k / np.maximum(uv, 1e-300), 1.0)
    s = 1.0 / np.sqrt(wv)
    Rw[vel] *= s[:, :, None] * s[:, None, :]
    return Rw, ~(pos | vel)


# --- the driver ----------------------------------------------------------------------------------
def _window(imu, init, t_end):
    """The IMU samples :func:`fusion.ekf.filter.run_ekf` processes (the same slice)."""
    t_all = np.asarray(imu.t, float)
    k0 = int(np.searchsorted(t_all, init.t + 1e-9, side="left"))
    k1 = int(np.searchsorted(t_all, t_end + 1e-9, side="right"))
    return imu.slice(t_all[k0] - 0.5 * (t_all[k0] - (t_all[k0 - 1] if k0 > 0 else imu.t0)), t_all[k1 - 1])


def _interp_reference(sm, node_t):
    """The EKF + RTS estimate at the node times (linear in time; quaternion nlerp)."""
    t = sm.t
    j = np.clip(np.searchsorted(t, node_t), 1, len(t) - 1)
    w = np.clip((node_t - t[j - 1]) / (t[j] - t[j - 1]), 0.0, 1.0)[:, None]
    p = (1 - w) * sm.p_e[j - 1] + w * sm.p_e[j]
    v = (1 - w) * sm.v_e[j - 1] + w * sm.v_e[j]
    q1 = sm.q_eb[j].copy()
    q1[np.sum(q1 * sm.q_eb[j - 1], 1) < 0] *= -1
    q = (1 - w) * sm.q_eb[j - 1] + w * q1
    q /= np.linalg.norm(q, axis=1)[:, None]
    x = np.column_stack([np.interp(node_t, sm.node_t, sm.node_x[:, c]) for c in range(12)])
    return [np.ascontiguousarray(a) for a in (p, v, q, x)]


def ieks_smooth(result, imu, init, noise, meas, lever=(0.0, 0.0, 0.0), options=None, static=None,
                t_end=np.inf, iterations: int = 5, odometer=None, robust_k: float | None = 3.0,
                tol_pos: float = 1e-3, tol_att: float = 1e-6, start: str = "rts"):
    """Iterate the smoother (module docstring) from the EKF + RTS of ``result`` (a forward
    :class:`~fusion.ekf.filter.EkfResult` run with ``store_nodes=True`` and ``.smoothed``
    set) on the inputs of that run (``imu, init, noise, meas, lever, options, static,
    t_end`` as given to :func:`~fusion.ekf.filter.run_ekf`).

    ``iterations``: at most this many re-linearizations (each a strapdown pass, a linear
    Kalman filter and RTS pass), fewer when the largest correction falls below ``tol_pos``
    [m] and ``tol_att`` [rad]. ``robust_k``: GNSS position and velocity weighted by
    Huber's loss with this threshold [sigmas] on the current reference's residuals
    (:func:`huber_weights`; the batch graph's loss) in place of the filter's hard gate;
    None: the gate. ``start``: the first reference, ``"rts"`` (the EKF + RTS) or
    ``"forward"`` (the forward filter's corrected nominal). Returns a :class:`~fusion.ekf.rts.SmoothedResult` with
    ``meta`` (iterations run, the last correction, CPU seconds)."""

    c0 = time.process_time()
    o = options or EkfOptions()
    if o.estimate_lever:
        raise OptionError("ekf: smoother_iterations", "the iterated smoother has no lever-arm states "
                          "(estimate_lever: true): use smoother_iterations: 0")
    if odometer is not None and odometer.active:
        raise OptionError("ekf: smoother_iterations", "the iterated smoother models no odometer / NHC: "
                          "use smoother_iterations: 0")
    sm = result.smoothed
    if sm is None or result.nodes is None:
        raise ValueError("ieks_smooth needs a forward pass with store_nodes=True and its RTS (result.smoothed)")
    imu_w = _window(imu, init, t_end)
    t = np.ascontiguousarray(imu_w.t, float)
    dt = np.ascontiguousarray(imu_w.dt, float)
    n = len(t)
    static = standstill_flags(imu, imu_w, noise, o, static)
    # nodes: the forward pass's and every measurement epoch in the window
    t0, tl = float(init.t), float(t[-1])
    et = np.asarray(meas.t, float)
    in_w = (et > t0 + 1e-7) & (et <= tl + 1e-7)
    node_t = np.unique(np.concatenate([result.nodes["t"], et[in_w], [t0, tl]]))
    node_t = node_t[np.concatenate([[True], np.diff(node_t) > 1e-7])]
    M = len(node_t)
    ep_node = np.where(in_w, np.searchsorted(node_t, et - 1e-7), -1).astype(np.int64)
    ep_sel = ep_node >= 0
    # standstill updates where the forward pass applied them: its nodes off the epochs
    # with a correction there (only a zero rate / zero velocity corrects off an epoch)
    fn = result.nodes
    f_t = np.asarray(fn["t"], float)
    f_corr = np.any(fn["dx"] != 0.0, axis=1)
    j = np.searchsorted(et, f_t - 1e-7)
    on_epoch = (j < len(et)) & (np.abs(et[np.minimum(j, len(et) - 1)] - f_t) <= 1e-7) if len(et) else np.zeros(len(f_t), bool)
    ks = np.clip(np.searchsorted(t, f_t - 1e-7), 0, n - 1)
    zt = f_t[f_corr & ~on_epoch & static[ks]]
    node_static = np.zeros(M, np.bool_)
    node_static[np.searchsorted(node_t, zt - 1e-7)] = True
    p_dt, p_th, p_dv, p_end, offsets = pieces(t, dt, np.ascontiguousarray(imu_w.dtheta, float),
                                             np.ascontiguousarray(imu_w.dvel, float), t0, node_t)
    st = StrapdownState.from_nav(init.t, init.lat, init.lon, init.h, init.v_n, init.euler,
                                 earth_model=o.earth_model, gravity_model=o.gravity_model, omega_e=o.omega_e,
                                 corrections=o.corrections)
    omega, gk, gprm, hk, hprm = st.mech.kernel_args()
    gprm, hprm = np.ascontiguousarray(gprm, float), np.ascontiguousarray(hprm, float)
    level = int(CORRECTIONS[st.mech.corrections])
    arw2, vrw2, qgm, taus = _noise_vectors(noise)
    ncov = int(o.cov_every) if o.cov_every is not None else max(1, int(round(o.cov_dt * imu_w.rate)))
    P0 = initial_covariance(init)
    x_init = np.concatenate([np.broadcast_to(np.asarray(a, float), (3,)) for a in
                             (init.gyro_bias, init.accel_bias, init.gyro_scale, init.accel_scale)])
    gates = np.zeros(3)
    if o.gate_prob and o.gate_prob > 0:
        gates[:] = [chi2_quantile(o.gate_prob, m) for m in (1, 2, 3)]
    lev = np.ascontiguousarray(np.asarray(lever, float).reshape(3))
    ep = [np.ascontiguousarray(np.asarray(a, float)[ep_sel]) for a in
          (meas.pos_e, meas.pos_std, meas.vel_n, meas.vel_std, meas.hgt, meas.hgt_std)]
    ep_n = np.ascontiguousarray(ep_node[ep_sel])

    if start == "forward":
        from types import SimpleNamespace
        sm = SimpleNamespace(t=result.t, p_e=result.p_e, v_e=result.v_e, q_eb=result.q_eb, node_t=result.nodes["t"],
                             node_x=result.nodes["x"])
    elif start != "rts":
        raise ValueError(f"start: 'rts' or 'forward', got {start!r}")
    ref_p, ref_v, ref_q, ref_x = _interp_reference(sm, node_t)
    nx = NX
    pred_p, pred_v, pred_q = np.zeros((M, 3)), np.zeros((M, 3)), np.zeros((M, 4))
    phi, Q = np.zeros((M, nx, nx)), np.zeros((M, nx, nx))
    w_raw, h_last = np.zeros((M, 3)), np.ones(M)
    d = np.zeros((M, nx))
    kmax = 3 * int(ep_sel.sum()) + 2 * M + 2
    row_node, row_kind, row_m = np.zeros(kmax, np.int64), np.zeros(kmax, np.int64), np.zeros(kmax, np.int64)
    row_z, row_H, row_R = np.zeros((kmax, 3)), np.zeros((kmax, 3, nx)), np.zeros((kmax, 3, 3))
    ms, Ps = np.zeros((M, nx)), np.zeros((M, nx, nx))
    e0 = np.empty(0)
    mech_args = (ncov, float(omega), int(gk), gprm, int(hk), hprm, level, o.earth_model != "flat", taus, arw2,
                 vrw2, qgm)
    history = []
    arw_mean = float(np.mean(arw2))
    it = 0
    for it in range(1, int(iterations) + 1):
        propagate(p_dt, p_th, p_dv, p_end, offsets, ref_p, ref_v, ref_q, ref_x, *mech_args, pred_p, pred_v, pred_q,
                  phi, Q, w_raw, h_last, e0.reshape(0, 3), e0.reshape(0, 3), e0.reshape(0, 4))
        defects(ref_p, ref_v, ref_q, ref_x, pred_p, pred_v, pred_q, phi, d)
        m0 = np.zeros(nx)
        ominus(ref_p[0], ref_v[0], ref_q[0], ref_x[0], np.asarray(st.p_e, float), np.asarray(st.v_e, float),
               np.asarray(st.q_eb, float), x_init, np.ones(12), m0)
        zaru_var = o.zaru_std ** 2 + arw_mean / np.maximum(h_last, 1e-9)
        K = build_rows(ref_p, ref_v, ref_q, ref_x, w_raw, h_last, ep_n, *ep, node_static, lev, float(omega),
                       bool(o.zupt), bool(o.zaru), float(o.zupt_std), zaru_var,
                       row_node, row_kind, row_m, row_z, row_H, row_R)
        accepted = np.zeros(K, np.bool_)
        Rw, gated = huber_weights(row_kind[:K], row_z[:K], row_R[:K], robust_k)
        linear_smoother(phi, Q, d, m0, P0, row_node[:K], row_kind[:K], row_m[:K], row_z[:K], row_H[:K], Rw, gated,
                        gates, int(o.max_reject), ms, Ps, accepted)
        correct_all(ms, ref_p, ref_v, ref_q, ref_x)
        dp = float(np.max(np.abs(ms[:, IP:IP + 3])))
        da = float(np.max(np.abs(ms[:, IA:IA + 3])))
        history.append(dict(max_dp=dp, max_dphi=da, rejected=int(K - accepted.sum())))
        if dp < tol_pos and da < tol_att:
            break
    # IMU-rate output from the final reference
    keep = t > t0 + 1e-7
    out_p, out_v, out_q = np.full((n, 3), np.nan), np.full((n, 3), np.nan), np.full((n, 4), np.nan)
    propagate(p_dt, p_th, p_dv, p_end, offsets, ref_p, ref_v, ref_q, ref_x, *mech_args, pred_p, pred_v, pred_q,
              phi, Q, w_raw, h_last, out_p, out_v, out_q)
    defects(ref_p, ref_v, ref_q, ref_x, pred_p, pred_v, pred_q, phi, d)
    tt = np.ascontiguousarray(t[keep])
    op, ov, oq = (np.ascontiguousarray(a[keep]) for a in (out_p, out_v, out_q))
    spread(tt, node_t, d, op, ov, oq)
    node_std = np.empty((M, nx))
    _node_std(Ps, ref_p, node_std)
    out = SmoothedResult(tt, op, ov, oq, node_t, ref_x.copy(), node_std, result.mech, result.week)
    out.meta = dict(smoother="iterated (IEKS)", iterations=it, history=history, cpu_s=time.process_time() - c0,
                    nodes=M)
    return out
