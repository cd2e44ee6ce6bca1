"""The compiled forward pass of the error-state Kalman filter: for every covariance step,
gather the IMU samples, compensate and mechanize them, propagate the covariance, apply the
measurements due at the step's end through one Kalman update, feed the correction back
and store the outputs.

The mechanization is :func:`fusion.strapdown._kernels.mechanize` (coning/sculling, ECEF),
called on each covariance step's compensated increments; the filter never integrates the
navigation equations itself. The error-state model (``F``, ``Q``, the update, the feedback)
is :mod:`fusion.ekf.model`; each aiding source's ``(z, H, R)`` is one function of
:mod:`fusion.ekf.measurements`.

Step structure. A *covariance step* is up to ``ncov`` IMU samples; a measurement epoch
that falls inside an IMU interval ends the step there: that sample's increments are split
in proportion to time (as KF-GINS does), the state is propagated exactly to the epoch,
updated, and the rest of the sample follows in the next step. Each step's covariance is
propagated with the mean compensated rate and specific force of the step (at a
standstill: the standstill mean, with the attitude of ``F`` held; see
:func:`_standstill_linearization` and docs/ekf_notes.md).

Measurements due at a step's end, in this order: per epoch GNSS position, GNSS velocity,
height; then, at a detected standstill, zero angular rate and (unless that was rejected:
the vehicle rotates) zero velocity; then, every ``odo_dt``, the odometer speed of the sample
the step ends in and / or the non-holonomic constraints (:mod:`fusion.odometer`).

Smoother nodes (for :mod:`fusion.ekf.rts`) are stored at the start, at every step that
applied a correction, at least every ``node_dt`` seconds and at the end: the composite
transition ``Phi`` since the previous node, ``P-`` before and ``P+`` after the updates, and
the total correction ``dx`` fed back there.

The parameters and arrays travel as named tuples (:class:`Params`, :class:`Samples`,
:class:`Epochs`, :class:`Nominal`, :class:`Outputs`, :class:`Nodes`): numba types a
namedtuple by its field types, compiles field access to a struct load, and caches
functions taking them (``cache=True``), unlike jitclasses; one field type each (floats,
ints, bools and C-contiguous float arrays, fixed by :func:`fusion.ekf.filter.run_ekf`)
keeps one compiled specialization. Reading an array field of a named tuple inside a kernel
is a pair of atomic reference-count updates, so :func:`filter_loop` takes the tuples apart
once and its per-step helpers take arrays (docs/ekf_notes.md).
"""
from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from fusion.jitcache import njit

from fusion.ekf import measurements as _m
from fusion.ekf.model import (IA, IBG, NX, accumulate_phi, apply_correction, build_F, build_Qc, kalman_update,
                              ned_std, propagate_cov, quat_to_dcm, rot_ne, transition)
from fusion.strapdown import _kernels as _k

_JIT = dict(cache=True, nogil=True, error_model="numpy")
# the per-step helpers: inlined into filter_loop by numba (no call with ~100 flattened
# arguments per helper and step; docs/ekf_notes.md)
_INLINE = dict(_JIT, inline="always")

# measurement kinds (rows of the counters; fusion.ekf.filter.KINDS)
K_POS, K_VEL, K_HGT, K_ZUPT, K_ZARU = range(5)
K_ODO = 5                 # odometer speed / non-holonomic constraints (fusion.odometer)
NK = 6

#: Filter settings. Mechanization: ``omega`` Earth rate [rad/s] (0: non-rotating), ``gk``,
#: ``gprm``, ``hk``, ``hprm``, ``level`` the strapdown kernel's gravity model, height hold and
#: algorithm level (:meth:`fusion.strapdown.Mechanization.kernel_args`), ``gravity_gradient``
#: whether ``F`` has the gravity gradient (not on the flat Earth). Covariance: ``ncov`` IMU
#: samples per step, ``arw2``, ``vrw2`` (3,) white-noise PSDs, ``qgm`` (12,) Gauss-Markov
#: PSDs and ``taus`` (4,) correlation times of the sensor errors, ``qlev`` the lever arm's
#: random-walk PSD [m^2/s]. Updates: ``gates`` (3,) chi-square gates for 1, 2, 3 rows (0: no
#: gating), ``max_reject`` consecutive GNSS rejections after which one is accepted (0:
#: never). Standstill: ``zupt``, ``zaru`` switches, ``zupt_window`` detector window
#: [samples], ``zupt_vmax`` [m/s], ``zupt_dvmax`` [m/s], ``rot_gate`` (chi-square, 3 dof)
#: the tests of :func:`_at_standstill`, ``zupt_dt`` [s] the update interval, ``zupt_std``
#: [m/s], ``zaru_std`` [rad/s] the noise, ``arw_mean`` [rad^2/s] the mean gyro white-noise
#: PSD; ``fej``, ``fej_angle`` [rad], ``fej_sigmas`` the standstill linearization hold.
#: Output: ``store_nodes``, ``node_dt`` [s]. ``tol`` [s]: time tolerance. Odometer
#: (:mod:`fusion.odometer`): ``odo_use``, ``nhc`` switches, ``odo_std`` [m/s], ``nhc_std``
#: (2,) [m/s], ``odo_scale_std`` [-], ``odo_dt`` [s], ``odo_lever`` (3,) [m], ``odo_Rvb``
#: (3, 3) the body-to-vehicle rotation.
Params = namedtuple("Params", [
    "omega", "gk", "gprm", "hk", "hprm", "level", "gravity_gradient",
    "ncov", "arw2", "vrw2", "qgm", "taus", "qlev",
    "gates", "max_reject",
    "zupt", "zaru", "zupt_window", "zupt_vmax", "zupt_dvmax", "rot_gate", "zupt_dt", "zupt_std", "zaru_std",
    "arw_mean", "fej", "fej_angle", "fej_sigmas",
    "store_nodes", "node_dt", "tol",
    "odo_use", "nhc", "odo_std", "nhc_std", "odo_scale_std", "odo_dt", "odo_lever", "odo_Rvb"])
#: IMU samples: end times ``t`` (N,), intervals ``dt``, raw increments ``dth``, ``dvl``
#: (N, 3) [rad, m/s], standstill flags ``static`` (N,), odometer speed ``odo`` (N,) [m/s]
#: (NaN: none).
Samples = namedtuple("Samples", "t dt dth dvl static odo")
#: Measurement epochs ``t`` (M,) sorted; antenna ECEF position ``pos_e`` (NaN row: none)
#: with NED std, antenna NED velocity ``vel_n`` (NaN: none) with std, IMU ellipsoidal
#: height ``hgt`` (NaN: none) with std.
Epochs = namedtuple("Epochs", "t pos_e pos_std vel_n vel_std hgt hgt_std")
#: The nominal state, updated in place: ECEF ``p``, ``v`` (3,), ``q`` (4,) ``q_eb``, ``xs``
#: (12,) gyro bias, accel bias, gyro scale, accel scale, body-frame antenna ``lever`` (3,)
#: (estimated when ``P`` has the lever-arm states), covariance ``P`` (n, n), n = 21 or 24.
Nominal = namedtuple("Nominal", "p v q xs lever P")
#: IMU-rate ``p``, ``v``, ``q`` (rows of samples before the start are left untouched); per
#: covariance step ``cov_t``, ``cov_std`` (NED std of p, v, phi, the sensor errors' std and
#: the lever arm's when n = 24), ``cov_x`` (the 12 sensor errors, then the lever arm when
#: n = 24); ``counts`` (2, NK) accepted and rejected measurements per kind.
Outputs = namedtuple("Outputs", "p v q cov_t cov_std cov_x counts")
#: Smoother nodes: ``t``, composite transition ``phi``, ``pm`` (P-), ``pp`` (P+), ``dx``
#: (the correction fed back), ``x`` (like ``cov_x``); length 0 when not stored.
Nodes = namedtuple("Nodes", "t phi pm pp dx x")

# work arrays
_Step = namedtuple("_Step", "dt th dv idx src p v q raw w f dthp dvlp v0 cdv cumdv cumth")
_Cov = namedtuple("_Cov", "C C2 C_seg w f p0 seg_th seg_dv F Qc Phi M1 M2 rows cols vals Pacc")
_Upd = namedtuple("_Upd", "z H R dx dx_tot work C Rne w Pm std consec")


def _work(n, nx, ncov):
    """The work arrays of :func:`_filter_loop`, allocated here in Python (allocating them
    inside the kernel compiled ``np.empty`` / ``np.zeros`` / ``np.eye`` and the named
    tuples' construction into it: ~3 s of the first run)."""
    m = ncov + 1
    st = _Step(np.empty(m), np.empty((m, 3)), np.empty((m, 3)), np.empty(m, np.int64), np.empty(m, np.int64),
               np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 4)), np.zeros(3), np.zeros(3), np.zeros(3),
               np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros((n, 3)), np.zeros((n, 3)))
    cv = _Cov(np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3), np.zeros(3), np.zeros(3),
              np.zeros(3), np.zeros(3), np.zeros((nx, nx)), np.zeros((nx, nx)), np.zeros((nx, nx)),
              np.zeros((nx, nx)), np.zeros((nx, nx)), np.empty(nx * nx, np.int64), np.empty(nx * nx, np.int64),
              np.empty(nx * nx), np.eye(nx))
    up = _Upd(np.zeros(3), np.zeros((3, nx)), np.zeros((3, 3)), np.zeros(nx), np.zeros(nx), np.zeros((3, nx, nx)),
              np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3), np.zeros((nx, nx)), np.zeros(nx),
              np.zeros(NK, np.int64))
    return st, cv, up


def filter_loop(smp, ep, t_start, x, prm, out, nodes):
    """Run the filter over all samples ending after ``t_start`` (:func:`_filter_loop`, with
    its work arrays); returns ``(number of covariance steps, number of nodes)``."""
    odo = smp.odo if (prm.odo_use or prm.nhc) else None
    return _filter_loop(smp, ep, t_start, x, prm, out, nodes, _work(smp.t.shape[0], x.P.shape[0], prm.ncov), odo)


@njit(**_JIT)
def _filter_loop(smp, ep, t_start, x, prm, out, nodes, wk, odo):
    """Run the filter over all samples ending after ``t_start``; see the module docstring.

    ``smp`` :class:`Samples`, ``ep`` :class:`Epochs`, ``x`` :class:`Nominal` (updated in
    place), ``prm`` :class:`Params`, ``out`` :class:`Outputs`, ``nodes`` :class:`Nodes`.
    Returns ``(number of covariance steps, number of nodes)``; a node count of -1 flags a
    node-array overflow (the smoother is then unavailable).

    The arrays the per-step helpers use are taken out of the named tuples once, here: each
    read of an array field of a named tuple is a pair of atomic reference-count updates, and
    reading them in every step made the loop ~20 % slower (docs/ekf_notes.md).
    """
    n, M, tol = smp.t.shape[0], ep.t.shape[0], prm.tol
    t, dt, dth, dvl, static, te = smp.t, smp.dt, smp.dth, smp.dvl, smp.static, ep.t
    p, v, q, xs, lever, P = x.p, x.v, x.q, x.xs, x.lever, x.P
    st, cv, up = wk
    s_dt, s_th, s_dv, s_idx, s_src, s_p, s_v, s_q, raw, w_step, f_step, dthp, dvlp, v0, cdv, cumdv, cumth = st
    C, C2, C_seg, w_lin, f_lin, p0, seg_th, seg_dv, F, Qc, Phi, M1, M2, rows, cols, vals, Pacc = cv
    Pm, dx_tot, Rne, std = up.Pm, up.dx_tot, up.Rne, up.std
    gprm, hprm, gates, taus, arw2, vrw2, qgm = prm.gprm, prm.hprm, prm.gates, prm.taus, prm.arw2, prm.vrw2, prm.qgm
    out_p, out_v, out_q, cov_t, cov_std, cov_x = out.p, out.v, out.q, out.cov_t, out.cov_std, out.cov_x
    k, ie, rem = _start(smp, te, t_start, tol)
    t_cur, t_node, t_zupt, seg_t = t_start, t_start, -1e300, 0.0
    t_odo = -1e300
    # typed, not literal, initial values: helpers called with them compile once
    has_prev, seg_frozen = np.bool_(False), np.bool_(False)
    ncs, nnodes = np.int64(0), np.int64(0)
    if prm.store_nodes:
        _copy2(P, Pm)
        nnodes = _store_node(nnodes, t_start, x, Pm, Pacc, dx_tot, nodes)
    while k < n:
        # ---- gather the pieces of this covariance step, compensate, mechanize
        while ie < M and te[ie] < t_cur - tol:
            ie += 1           # stale epoch (duplicate time): skipped
        nb, k, t_cur, rem, end_epoch, last_full = _gather(t, dt, dth, dvl, te, ie, k, t_cur, rem, prm.ncov, tol,
                                                          s_dt, s_th, s_dv, s_idx, s_src)
        seg_t = _standstill_sums(static, s_src, s_dt, s_th, s_dv, nb, seg_th, seg_dv, seg_t)
        hstep = _compensate(s_dt, s_th, s_dv, nb, xs, raw, w_step, f_step)
        quat_to_dcm(q, C)
        _copy1(p, p0)
        _copy1(v, v0)
        _k.mechanize(s_dt[:nb], s_th[:nb], s_dv[:nb], p, v, q, dthp, dvlp, has_prev,
                     prm.omega, prm.gk, gprm, prm.hk, hprm, prm.level, s_p[:nb], s_v[:nb], s_q[:nb])
        has_prev = True
        _store_samples(nb, s_idx, s_p, s_v, s_q, v, v0, dth, cdv, cumdv, cumth, out_p, out_v, out_q)
        # ---- covariance propagation (mid-step attitude, start position)
        if seg_t > hstep + tol and prm.fej:
            seg_frozen = _standstill_linearization(q, xs, P, p0, seg_th, seg_dv, seg_t, seg_frozen, prm.fej_angle,
                                                   prm.fej_sigmas, C, C2, C_seg, w_lin, f_lin)
        else:
            seg_frozen = _step_linearization(q, w_step, f_step, C, C2, w_lin, f_lin)
        gx, gy, gz = _k.gravity_vector(p0[0], p0[1], p0[2], prm.gk, gprm)
        gmag = math.sqrt(gx * gx + gy * gy + gz * gz) if prm.gravity_gradient else 0.0
        build_F(F, C, f_lin, w_lin, p0, gmag, prm.omega, taus[0], taus[1], taus[2], taus[3])
        build_Qc(Qc, C, arw2, vrw2, qgm, prm.qlev)
        nnz = transition(F, hstep, Phi, rows, cols, vals)
        propagate_cov(P, Qc, hstep, rows, cols, vals, nnz, M1, M2)
        if prm.store_nodes:
            accumulate_phi(Pacc, rows, cols, vals, nnz, M1)
        # ---- the measurements due at the end of the step, through one Kalman update
        _copy2(P, Pm)
        _zero1(dx_tot)
        corrected = False
        ie_end = ie
        while end_epoch and ie_end < M and abs(te[ie_end] - t_cur) <= tol:
            ie_end += 1
        lat, lon, hh = _k.geodetic_from_ecef(p[0], p[1], p[2])
        still = False
        for s in range(3 * (ie_end - ie) + 3):
            kind, e = _due(s, ie, ie_end)
            if kind == K_ODO:
                if odo is None:          # no odometer / NHC: pruned when compiled, its models never compile
                    continue
                if t_cur - t_odo < prm.odo_dt - tol:
                    continue
                t_odo = t_cur
                m = _odometer(x, w_step, odo[s_src[nb - 1]], prm, up)   # the sample the step ends in
            else:
                if kind == K_ZARU:
                    # the standstill test sees the state the GNSS updates left
                    still = prm.zupt and static[k - 1] and _at_standstill(k - 1, t_cur, t_zupt, smp, st, x, prm,
                                                                          up.C)
                    if still:
                        t_zupt = t_cur
                if (kind == K_ZUPT or kind == K_ZARU) and not still:
                    continue
                m = _measurement(kind, e, ep, x, lat, lon, hh, st, hstep, prm, up)
            if m == 0:
                continue
            d2 = kalman_update(P, up.H, up.z, up.R, m, _gate(kind, m, up.consec, gates, prm.max_reject),
                               up.dx, up.work)
            if _book(d2, kind, out.counts, up.consec, up.dx, dx_tot, x):
                corrected = True
                lat, lon, hh = _k.geodetic_from_ecef(p[0], p[1], p[2])
            elif kind == K_ZARU:
                still = False  # a rejected zero rate: the vehicle rotates, no zero velocity
        ie = ie_end
        # ---- outputs
        if corrected and last_full:
            _store_sample(k - 1, x, out)   # the sample ending here reports the corrected state
        if ncs < cov_t.shape[0]:
            _store_step(ncs, t_cur, p, P, xs, lever, Rne, std, cov_t, cov_std, cov_x)
            ncs += 1
        if (prm.store_nodes and nnodes >= 0
                and (corrected or t_cur - t_node >= prm.node_dt - tol or k >= n)):
            nnodes = _store_node(nnodes, t_cur, x, Pm, Pacc, dx_tot, nodes)
            t_node = t_cur
    return ncs, nnodes


@njit(**_JIT)
def _start(smp, te, t_start, tol):
    """First sample and epoch after ``t_start`` and the share of that sample not yet
    integrated (its interval may start before ``t_start``)."""
    n, M = smp.t.shape[0], te.shape[0]
    k = 0
    while k < n and smp.t[k] <= t_start + tol:
        k += 1
    ie = 0
    while ie < M and te[ie] <= t_start + tol:
        ie += 1
    rem = 1.0
    if k < n and smp.t[k] - t_start < smp.dt[k]:
        rem = (smp.t[k] - t_start) / smp.dt[k]
    return k, ie, rem


@njit(**_INLINE)
def _gather(t, dt, dth, dvl, te, ie, k, t_cur, rem, ncov, tol, s_dt, s_th, s_dv, s_idx, s_src):
    """The pieces of the next covariance step: up to ``ncov`` samples from sample ``k`` (of
    which ``rem`` is left), ending early at epoch ``ie`` (a sample it falls inside is split
    in proportion to time): lengths ``s_dt``, raw increments ``s_th``, ``s_dv``, the sample
    a piece ends ``s_idx`` (-1: none) and the one it comes from ``s_src``. Returns
    ``(pieces, k, t_cur, rem, the step ends at an epoch, its last piece ends a sample)``."""
    n, M = t.shape[0], te.shape[0]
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
        s_src[nb] = kk
        for a in range(3):
            s_th[nb, a] = dth[kk, a] * share
            s_dv[nb, a] = dvl[kk, a] * share
        nb += 1
        if end_epoch:
            break
        if ie < M and abs(te[ie] - t_cur) <= tol:
            end_epoch = True
            break
    return nb, k, t_cur, rem, end_epoch, last_full


@njit(**_INLINE)
def _standstill_sums(static, s_src, s_dt, s_th, s_dv, nb, seg_th, seg_dv, seg_t):
    """Raw increments and time summed over the current standstill (reset by a moving
    sample); returns the standstill's duration so far."""
    for i in range(nb):
        if static[s_src[i]]:
            for a in range(3):
                seg_th[a] += s_th[i, a]
                seg_dv[a] += s_dv[i, a]
            seg_t += s_dt[i]
        else:
            for a in range(3):
                seg_th[a] = 0.0
                seg_dv[a] = 0.0
            seg_t = 0.0
    return seg_t


@njit(**_INLINE)
def _compensate(s_dt, s_th, s_dv, nb, xs, raw, w, f):
    """Remove the bias and scale estimates ``xs`` from the step's increments (in place; memo
    appendix B: ``(y - b dt) / (1 + s)``); ``raw`` the raw angle summed, ``w``, ``f`` the
    mean compensated rate and specific force. Returns the step length [s]."""
    hstep = 0.0
    for a in range(3):
        raw[a] = 0.0
        w[a] = 0.0
        f[a] = 0.0
    for i in range(nb):
        h = s_dt[i]
        hstep += h
        for a in range(3):
            raw[a] += s_th[i, a]
            s_th[i, a] = (s_th[i, a] - xs[a] * h) / (1.0 + xs[6 + a])
            s_dv[i, a] = (s_dv[i, a] - xs[3 + a] * h) / (1.0 + xs[9 + a])
            w[a] += s_th[i, a]
            f[a] += s_dv[i, a]
    for a in range(3):
        w[a] /= hstep
        f[a] /= hstep
    return hstep


@njit(**_INLINE)
def _store_samples(nb, s_idx, s_p, s_v, s_q, v, v0, dth, cdv, cumdv, cumth, out_p, out_v, out_q):
    """IMU-rate outputs of the pieces that end a sample (``s_p, s_v, s_q``: the
    mechanization's output per piece), and the running sums of the mechanization's own
    velocity change (``cumdv``, corrections excluded; ``v0`` the step's start velocity) and
    of the raw angle (``cumth``) per sample, for the standstill tests."""
    for a in range(3):
        cdv[a] += v[a] - v0[a]
    for i in range(nb):
        j = s_idx[i]
        if j >= 0:
            for a in range(3):
                cumdv[j, a] = cdv[a]
                cumth[j, a] = cumth[j - 1, a] + dth[j, a] if j > 0 else dth[j, a]
                out_p[j, a] = s_p[i, a]
                out_v[j, a] = s_v[i, a]
            for a in range(4):
                out_q[j, a] = s_q[i, a]


@njit(**_INLINE)
def _step_linearization(q, w_step, f_step, C, C2, w, f):
    """Attitude ``C`` and rate / specific force ``w``, ``f`` at which ``F`` is built while
    moving: the mid-step attitude (``C`` holds the step's start attitude, ``q`` is the end)
    and the step's mean compensated rate and specific force. Returns False (no attitude
    held; see :func:`_standstill_linearization`)."""
    _mid_attitude(q, C, C2)
    _copy1(w_step, w)
    _copy1(f_step, f)
    return False


@njit(**_JIT)
def _standstill_linearization(q, xs, P, p0, seg_th, seg_dv, seg_t, seg_frozen, fej_angle, fej_sigmas,
                              C, C2, C_seg, w, f):
    """Attitude ``C`` and rate / specific force ``w``, ``f`` at which ``F`` is built at a
    standstill (longer than the step, with ``fej``): the standstill means (``seg_th``,
    ``seg_dv`` over ``seg_t``, compensated with ``xs``), and the attitude held
    (first-estimates Jacobian, in ``C_seg``) until the mid-step nominal has moved more than
    ``max(fej_angle, fej_sigmas x the heading sigma)`` from it (docs/ekf_notes.md).
    Returns True (the attitude is held)."""
    _mid_attitude(q, C, C2)
    for a in range(3):
        w[a] = (seg_th[a] / seg_t - xs[a]) / (1.0 + xs[6 + a])
        f[a] = (seg_dv[a] / seg_t - xs[3 + a]) / (1.0 + xs[9 + a])
    tr = 0.0
    for a in range(3):
        for b in range(3):
            tr += C_seg[a, b] * C[a, b]
    # heading variance about the geocentric down (enough for a threshold)
    p0x, p0y, p0z = p0[0], p0[1], p0[2]
    rn = math.sqrt(p0x * p0x + p0y * p0y + p0z * p0z)
    ux, uy, uz = p0x / rn, p0y / rn, p0z / rn
    vpsi = (ux * (ux * P[IA, IA] + uy * P[IA, IA + 1] + uz * P[IA, IA + 2])
            + uy * (ux * P[IA + 1, IA] + uy * P[IA + 1, IA + 1] + uz * P[IA + 1, IA + 2])
            + uz * (ux * P[IA + 2, IA] + uy * P[IA + 2, IA + 1] + uz * P[IA + 2, IA + 2]))
    thr = max(fej_angle, fej_sigmas * math.sqrt(max(vpsi, 0.0)))
    if not seg_frozen or tr < 1.0 + 2.0 * math.cos(min(thr, math.pi)):
        _copy2(C, C_seg)
    _copy2(C_seg, C)
    return True


@njit(**_INLINE)
def _mid_attitude(q, C, C2):
    """``C <- (C + R(q)) / 2``: the mean of the step's start attitude and its end ``q``."""
    quat_to_dcm(q, C2)
    for a in range(3):
        for b in range(3):
            C[a, b] = 0.5 * (C[a, b] + C2[a, b])


@njit(**_INLINE)
def _due(s, ie, ie_end):
    """The ``s``-th measurement due at a step's end: ``(kind, epoch)``: GNSS position,
    velocity and height of epochs ``ie .. ie_end - 1``, then zero rate, zero velocity and
    the odometer / NHC."""
    ng = 3 * (ie_end - ie)
    if s < ng:
        return s % 3, ie + s // 3     # K_POS, K_VEL, K_HGT
    if s == ng + 2:
        return K_ODO, -1
    return (K_ZARU if s == ng else K_ZUPT), -1


@njit(**_JIT)
def _at_standstill(klast, t_cur, t_zupt, smp, st, x, prm, C):
    """Standstill updates are due: sample ``klast`` is flagged static, ``zupt_dt`` has passed
    since the last, the speed is below ``zupt_vmax``, the mechanization's own velocity
    changed by less than ``zupt_dvmax`` over the detector window (a vibration-free vehicle
    setting off looks static to a variance test), and the window-mean compensated rate is
    the Earth rate at the ``rot_gate`` chi-square level (noise: ARW over the window, the
    gyro-bias variance, the zero-rate noise)."""
    zwin = prm.zupt_window
    if klast < zwin or not smp.static[klast] or t_cur - t_zupt < prm.zupt_dt - prm.tol:
        return False
    v, cumdv, cumth, xs = x.v, st.cumdv, st.cumth, x.xs
    speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    ddx = cumdv[klast, 0] - cumdv[klast - zwin, 0]
    ddy = cumdv[klast, 1] - cumdv[klast - zwin, 1]
    ddz = cumdv[klast, 2] - cumdv[klast - zwin, 2]
    dvw = math.sqrt(ddx * ddx + ddy * ddy + ddz * ddz)
    tw = smp.t[klast] - smp.t[klast - zwin]
    quat_to_dcm(x.q, C)
    rot2 = 0.0
    for a in range(3):
        wm = ((cumth[klast, a] - cumth[klast - zwin, a]) / tw - xs[a]) / (1.0 + xs[6 + a]) - C[2, a] * prm.omega
        rot2 += wm * wm / (prm.arw_mean / tw + x.P[IBG + a, IBG + a] + prm.zaru_std ** 2)
    return speed < prm.zupt_vmax and dvw < prm.zupt_dvmax and rot2 < prm.rot_gate


@njit(**_JIT)
def _measurement(kind, e, ep, x, lat, lon, hh, st, hstep, prm, up):
    """``(z, H, R)`` of measurement ``kind`` (epoch ``e``) at the nominal ``x`` into ``up``
    (:mod:`fusion.ekf.measurements`); returns its row count, 0 when there is none."""
    C, Rne = up.C, up.Rne
    if kind == K_POS:
        if math.isnan(ep.pos_e[e, 0]):
            return 0
        quat_to_dcm(x.q, C)
        rot_ne(lat, lon, Rne)
        return _m.gnss_position(x.p, C, Rne, x.lever, ep.pos_e[e], ep.pos_std[e], up.z, up.H, up.R)
    if kind == K_VEL:
        if math.isnan(ep.vel_n[e, 0]):
            return 0
        quat_to_dcm(x.q, C)
        rot_ne(lat, lon, Rne)
        return _m.gnss_velocity(x.v, C, Rne, x.lever, st.w, prm.omega, ep.vel_n[e], ep.vel_std[e], up.z, up.H, up.R)
    if kind == K_HGT:
        if math.isnan(ep.hgt[e]):
            return 0
        rot_ne(lat, lon, Rne)
        return _m.height(hh, Rne, ep.hgt[e], ep.hgt_std[e], up.z, up.H, up.R)
    if kind == K_ZARU:
        if not prm.zaru:
            return 0
        quat_to_dcm(x.q, C)
        for r in range(3):
            up.w[r] = (st.raw[r] / hstep - x.xs[r]) / (1.0 + x.xs[6 + r])
        return _m.zero_rate(up.w, C, prm.omega, prm.zaru_std ** 2 + prm.arw_mean / hstep, up.z, up.H, up.R)
    return _m.zero_velocity(x.v, prm.zupt_std, up.z, up.H, up.R)


@njit(**_JIT)
def _odometer(x, w, speed, prm, up):
    """``(z, H, R)`` of the odometer speed ``speed`` (NaN: none, NHC rows only) and the
    non-holonomic constraints at the nominal ``x`` (``w``: the step's mean compensated
    rate); the scale-factor uncertainty widens the forward noise by ``scale_std * speed``."""
    use_odo = prm.odo_use and not math.isnan(speed)
    if not (use_odo or prm.nhc):
        return 0
    s = speed if use_odo else 0.0
    var = prm.odo_std ** 2 + (prm.odo_scale_std * s) ** 2
    quat_to_dcm(x.q, up.C)
    return _m.vehicle_velocity(x.v, up.C, w, prm.omega, prm.odo_Rvb, prm.odo_lever, s, use_odo, var, prm.nhc,
                               prm.nhc_std, up.z, up.H, up.R)


@njit(**_JIT)
def _gate(kind, m, consec, gates, max_reject):
    """Chi-square gate of an ``m``-row update (``gates``: for 1, 2, 3 rows; 0: accept); a
    GNSS kind rejected ``max_reject`` times in a row is accepted once."""
    if kind < K_ZUPT and max_reject > 0 and consec[kind] >= max_reject:
        return 0.0
    return gates[min(m, 3) - 1]


@njit(**_JIT)
def _book(d2, kind, counts, consec, dx, dx_tot, x):
    """Count an update of ``kind`` (accepted when ``d2 >= 0``) and feed its correction back
    (model.apply_correction); returns whether it was accepted."""
    if d2 < 0.0:
        counts[1, kind] += 1
        consec[kind] += 1
        return False
    counts[0, kind] += 1
    consec[kind] = 0
    for a in range(dx.shape[0]):
        dx_tot[a] += dx[a]
    xs = x.xs
    apply_correction(dx, x.p, x.v, x.q, xs[0:3], xs[3:6], xs[6:9], xs[9:12], x.lever)
    return True


@njit(**_JIT)
def _store_sample(j, x, out):
    for a in range(3):
        out.p[j, a] = x.p[a]
        out.v[j, a] = x.v[a]
    for a in range(4):
        out.q[j, a] = x.q[a]


@njit(**_INLINE)
def _store_step(i, t_cur, p, P, xs, lever, Rne, std, cov_t, cov_std, cov_x):
    """Covariance-step output ``i``: time, NED std, the sensor errors (and lever arm)."""
    lat, lon, _ = _k.geodetic_from_ecef(p[0], p[1], p[2])
    rot_ne(lat, lon, Rne)
    ned_std(P, Rne, std)
    cov_t[i] = t_cur
    _copy1(std, cov_std[i])
    _sensor_errors(xs, lever, P.shape[0], cov_x[i])


@njit(**_INLINE)
def _sensor_errors(xs, lever, nx, row):
    for a in range(12):
        row[a] = xs[a]
    for a in range(nx - NX):
        row[12 + a] = lever[a]


@njit(**_JIT)
def _store_node(i, t_cur, x, Pm, Pacc, dx_tot, nodes):
    """Smoother node ``i`` (then ``Pacc`` restarts from I); returns the node count, -1 when
    the node arrays are full."""
    if i >= nodes.t.shape[0]:
        return -1
    nodes.t[i] = t_cur
    _copy2(Pacc, nodes.phi[i])
    _copy2(Pm, nodes.pm[i])
    _copy2(x.P, nodes.pp[i])
    _copy1(dx_tot, nodes.dx[i])
    _sensor_errors(x.xs, x.lever, x.P.shape[0], nodes.x[i])
    for a in range(Pacc.shape[0]):
        for b in range(Pacc.shape[1]):
            Pacc[a, b] = 1.0 if a == b else 0.0
    return i + 1


@njit(**_INLINE)
def _copy1(src, dst):
    """``dst[:] = src`` as a plain loop (a slice assignment compiles numba's shape-mismatch
    error formatting into every caller; docs/first_run.md)."""
    for a in range(src.shape[0]):
        dst[a] = src[a]


@njit(**_INLINE)
def _copy2(src, dst):
    """``dst[:, :] = src`` as a plain loop (see :func:`_copy1`)."""
    for a in range(src.shape[0]):
        for b in range(src.shape[1]):
            dst[a, b] = src[a, b]


@njit(**_INLINE)
def _zero1(a):
    for i in range(a.shape[0]):
        a[i] = 0.0
