"""Keyframe marginal covariances of the batch smoother in one pass over the time chain.

The batch graph is a chain in time: every factor ties the variables of one keyframe ``k``
(``X(k)``, ``V(k)``, ``B(k)``, and the per-epoch variables whose factors touch only them, such
as a Doppler fix's clock drift) to themselves or to keyframe ``k + 1``. Ordered by keyframe,
the whitened Jacobian ``A`` of the graph linearized at the solution is block bidiagonal, and a
QR factorization eliminated in that order (a square-root information smoother) gives the
chain Bayes net ``R_kk x_k + R_k,k+1 x_k+1 = d_k``, i.e. ``x_k = -G_k x_k+1 + e_k`` with
``G_k = R_kk^-1 R_k,k+1`` and ``cov(e_k) = R_kk^-1 R_kk^-T``, ``e_k`` independent of
``x_k+1``. Hence the backward recursion (the RTS covariance recursion in square-root form)

    Sigma_KK = R_KK^-1 R_KK^-T,    Sigma_kk = R_kk^-1 R_kk^-T + G_k Sigma_k+1,k+1 G_k^T,

which is exact: the same marginals as :class:`gtsam.Marginals` (the same linear system
eliminated in another order), at ``O(K n^3)`` for ``n`` ~ 16 variables per keyframe, with
one dense ``(m_k, 2n)`` QR per keyframe instead of a Bayes-tree query per key. QR (not a
Cholesky of ``A^T A``) keeps the conditioning of ``A``: the tight standstill and weakly
observed clock-drift directions that make GTSAM's Cholesky throw on the real logs.

Graphs that are not such a chain (scale-factor states spanning a block of keyframes,
variables no keyframe factor touches) or whose chain elimination meets a rank-deficient
block fall back to :class:`gtsam.Marginals`, then to QR through a one-shot iSAM2
(:func:`gtsam_std`).
"""
from __future__ import annotations

import contextlib
import logging
import time

import gtsam
import numpy as np
from scipy.linalg.lapack import dgeqrf

from fusion import earth
from fusion.graph.factors import V, X
from fusion.graph.isam import is_indeterminant, isam2_params, std_from_marginals

log = logging.getLogger(__name__)

#: the keyframe variables by GTSAM symbol character (``fusion.graph.factors``: X, V, B)
KEYFRAME_CHARS = (ord("x"), ord("v"), ord("b"))
#: a diagonal element of ``R_kk`` below this times the block's largest is a rank deficiency
RANK_TOL = 1e-12


class NotAChain(ValueError):
    """The graph is not a keyframe chain, or a keyframe block is rank deficient."""


def _chain_layout(graph_keys, dims, rows, cols):
    """Keyframe group of every key and of every row, checked: each row spans one group or two
    consecutive ones. A non-keyframe variable joins the earliest keyframe it is coupled to
    (through a nonzero Jacobian entry, possibly via other such variables); one coupled to no
    keyframe at all (a decoupled clock variable: its own prior only) is independent of the
    keyframes' marginals and gets group -1. Returns (group per key, group per row)."""
    syms = [gtsam.Symbol(k) for k in graph_keys]
    grp = np.array([s.index() if s.chr() in KEYFRAME_CHARS else -1 for s in syms], np.int64)
    colkey = np.repeat(np.arange(len(graph_keys)), dims)
    rk = colkey[cols]
    big = np.iinfo(np.int64).max
    nrow = int(rows.max()) + 1 if len(rows) else 0
    fixed = grp >= 0
    g = np.where(fixed, grp, big)
    for _ in range(len(graph_keys) + 1):            # propagate until nothing changes
        rowmin = np.full(nrow, big)
        np.minimum.at(rowmin, rows, g[rk])
        new = g.copy()
        np.minimum.at(new, rk, rowmin[rows])
        new = np.where(fixed, grp, new)
        if np.array_equal(new, g):
            break
        g = new
    grp = np.where(g == big, -1, g)
    rmin = np.full(nrow, big)
    rmax = np.full(nrow, -1)
    np.minimum.at(rmin, rows, np.where(grp[rk] < 0, big, grp[rk]))
    np.maximum.at(rmax, rows, grp[rk])
    used = rmax >= 0
    if np.any(rmax[used] - rmin[used] > 1):
        raise NotAChain("a factor spans more than two consecutive keyframes")
    return grp, np.where(used, rmin, -1)


def chain_covariances(graph, values, K: int):
    """Marginal covariance of every keyframe's variables (module docstring).

    Returns ``(covs, where)``: ``covs[k]`` the joint covariance of keyframe ``k``'s group
    (``covs`` (K, n, n), padded to the largest group), and
    ``where[key] = (k, offset, dim)`` locating each variable in it (GTSAM's tangent
    coordinates: a Pose3 rotation then translation). Raises :class:`NotAChain`.
    """
    lin = graph.linearize(values)
    dims = values.dims()
    keys = sorted(dims)                             # sparseJacobian_'s column order (a KeySet)
    d = np.array([dims[k] for k in keys], np.int64)
    n = int(d.sum())
    ij = lin.sparseJacobian_()
    rows, cols, vals = ij[0].astype(np.int64) - 1, ij[1].astype(np.int64) - 1, ij[2]
    body = cols < n                                 # column n holds the right-hand side
    rows, cols, vals = rows[body], cols[body], vals[body]
    if not np.all(np.isfinite(vals)):
        raise NotAChain("a constrained (zero-sigma) noise model")
    grp, rgrp = _chain_layout(keys, d, rows, cols)
    inside = rgrp[rows] >= 0                        # drop the rows of variables no keyframe is coupled to
    rows, cols, vals = rows[inside], cols[inside], vals[inside]
    if grp.max() != K - 1 or len(np.unique(grp[grp >= 0])) != K:
        raise NotAChain("keyframe variables missing")
    # columns in keyframe order; each group's variables contiguous
    kidx = np.flatnonzero(grp >= 0)
    korder = kidx[np.lexsort((kidx, grp[kidx]))]
    newoff = np.full(len(keys), -1, np.int64)
    newoff[korder] = np.concatenate([[0], np.cumsum(d[korder])[:-1]])
    size = np.bincount(grp[kidx], weights=d[kidx], minlength=K).astype(np.int64)
    g0 = np.concatenate([[0], np.cumsum(size)])
    colkey = np.repeat(np.arange(len(keys)), d)
    colin = cols - np.concatenate([[0], np.cumsum(d)[:-1]])[colkey[cols]]
    newcol = newoff[colkey[cols]] + colin
    # rows grouped by their first keyframe: a dense (rows, n_k + n_k+1) block per keyframe
    rg = rgrp[rows]
    used = np.unique(rows)
    order = used[np.argsort(rgrp[used], kind="stable")]
    pos = np.empty(int(rows.max()) + 1, np.int64)
    pos[order] = np.arange(len(order))
    bounds = np.searchsorted(rgrp[order], np.arange(K + 1))
    width = int(max(size[k] + (size[k + 1] if k + 1 < K else 0) for k in range(K)))
    D = np.zeros((len(order), width))
    D[pos[rows], newcol - g0[rg]] = vals
    # forward: QR per keyframe (square-root information smoother); LAPACK's dgeqrf directly,
    # the per-call cost of numpy's wrapper is most of the time for these small blocks. The
    # blocks are stored padded to the largest group (an identity on the padding)
    n = int(size.max())
    Rkk, Rkn = np.zeros((K, n, n)), np.zeros((K, n, n))
    masks = {}                                      # upper-trapezoid masks by shape (np.triu is slow)
    carry = np.zeros((0, size[0]))
    for k in range(K):
        nk, nn = size[k], (size[k + 1] if k + 1 < K else 0)
        nc, r0, r1 = len(carry), bounds[k], bounds[k + 1]
        if nc + r1 - r0 < nk:
            raise NotAChain(f"keyframe {k}: fewer equations than unknowns")
        M = np.zeros((nc + r1 - r0, nk + nn), order="F")
        M[:nc, :nk] = carry
        M[nc:] = D[r0:r1, :nk + nn]
        qr, _, _, info = dgeqrf(M, overwrite_a=True)
        if info != 0:
            raise NotAChain(f"keyframe {k}: QR failed (LAPACK info {info})")
        m = min(qr.shape)
        Rkk[k, :nk, :nk] = qr[:nk, :nk]
        Rkn[k, :nk, :nn] = qr[:nk, nk:]
        if m > nk:                                  # the rows left on keyframe k + 1
            shape = (m - nk, nn)
            if shape not in masks:
                masks[shape] = (np.arange(nn)[None, :] >= np.arange(m - nk)[:, None]).astype(float)
            carry = qr[nk:m, nk:] * masks[shape]
        else:
            carry = np.zeros((0, nn))
    upper = np.triu(np.ones((n, n)))
    Rkk *= upper                                    # dgeqrf leaves its reflectors below the diagonal
    pad = np.arange(n)[None, :] >= size[:, None]
    ar = np.arange(n)
    Rkk[:, ar, ar] += pad
    diag = np.abs(Rkk[:, ar, ar])
    dmax = np.where(pad, 0.0, diag).max(1)
    bad = np.flatnonzero(np.where(pad, np.inf, diag).min(1) <= RANK_TOL * np.maximum(dmax, 1e-300))
    if len(bad):
        raise NotAChain(f"keyframe {bad[0]}: rank-deficient block")
    # backward: Sigma_kk = R^-1 R^-T + G Sigma_k+1 G^T (the inverses and products batched)
    Ri = np.linalg.inv(Rkk) * upper
    G = Ri @ Rkn
    covs = Ri @ np.swapaxes(Ri, 1, 2)
    for k in range(K - 2, -1, -1):
        covs[k] += G[k] @ covs[k + 1] @ G[k].T
    where = {keys[i]: (int(grp[i]), int(newoff[i] - g0[grp[i]]), int(d[i])) for i in kidx}
    return covs, where


def ned_std(est, Px, Pv):
    """NED standard deviations of attitude, position (from the Pose3 blocks ``Px`` (K,6,6),
    body-frame tangent: ``R_nb P R_nb^T``) and velocity (``Pv`` (K,3,3), ECEF: ``R_ne P R_ne^T``)."""
    lat, lon = earth.ecef_to_geodetic(est.p_e)[:2]
    R_ne = earth.rot_ne(lat, lon)
    R_nb = R_ne @ est.R_eb
    rot = lambda R, P: np.sqrt(np.einsum("kij,kjl,kil->ki", R, P, R))    # noqa: E731 -- diag(R P R^T)
    est.att_std = rot(R_nb, Px[:, :3, :3])
    est.pos_std = rot(R_nb, Px[:, 3:, 3:])
    est.vel_std = rot(R_ne, Pv)
    return est


def chain_blocks(graph, values, K: int):
    """The pose (K,6,6) and velocity (K,3,3) marginal covariances of :func:`chain_covariances`."""
    covs, where = chain_covariances(graph, values, K)
    Px = np.empty((K, 6, 6))
    Pv = np.empty((K, 3, 3))
    for k in range(K):
        _, ox, _ = where[X(k)]
        _, ov, _ = where[V(k)]
        Px[k] = covs[k][ox:ox + 6, ox:ox + 6]
        Pv[k] = covs[k][ov:ov + 3, ov:ov + 3]
    return Px, Pv


def keyframe_blocks(problem, graph, values):
    """Pose and velocity marginal covariances of every keyframe: :func:`chain_blocks`, or
    GTSAM's (Cholesky, else QR through a one-shot iSAM2) when the graph is not a chain."""
    if not problem.scale_states:
        with contextlib.suppress(NotAChain):
            return chain_blocks(graph, values, problem.K)
    def blocks(cov):
        return np.array([cov(X(k)) for k in range(problem.K)]), np.array([cov(V(k)) for k in range(problem.K)])
    try:                            # GTSAM eliminates lazily: any covariance can throw
        return blocks(gtsam.Marginals(graph, values).marginalCovariance)
    except RuntimeError as err:
        if not is_indeterminant(err):
            raise
    isam = gtsam.ISAM2(isam2_params(problem.options, threshold=problem.relinearize_threshold()))
    isam.update(graph, values)
    return blocks(isam.marginalCovariance)


def chain_std(problem, graph, values, est):
    """:func:`chain_blocks` to NED sigmas on ``est`` (``pos_std``, ``vel_std``, ``att_std``)."""
    return ned_std(est, *chain_blocks(graph, values, problem.K))


def gtsam_std(problem, graph, values, est, stats):
    """GTSAM's marginals: Cholesky (:class:`gtsam.Marginals`; it eliminates lazily, so the
    first covariance can throw too), else QR through a one-shot iSAM2."""
    if stats.get("linear_solver") != "MULTIFRONTAL_QR":     # the solve needed QR: Cholesky fails here too
        try:
            return std_from_marginals(problem, est, gtsam.Marginals(graph, values).marginalCovariance)
        except RuntimeError as err:
            if not is_indeterminant(err):
                raise
    # tight standstill sigmas or a weakly observed heading defeat Cholesky: QR
    isam = gtsam.ISAM2(isam2_params(problem.options, threshold=problem.relinearize_threshold()))
    isam.update(graph, values)
    std_from_marginals(problem, est, isam.marginalCovariance)
    stats["marginals_qr"] = True
    return est


def graph_at_solution(problem, est):
    """The batch graph rebuilt at the keyframe estimates ``est`` (each keyframe's factors with
    its attitude and the bias of the segment before it) and its Values: the graph whose
    marginals describe a solved problem (benchmarks and tests compare methods on it)."""
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for k in range(problem.K):
        fs, extra = problem.factors_at(k, est.R_eb[k], est.bias[max(k - 1, 0)])
        for f in fs:
            graph.add(f)
        problem.values_at(k, est, extra, into=values)
    return graph, values


def batch_std(problem, graph, values, est, stats, required: bool = False):
    """Keyframe NED sigmas of the batch solution ``values`` on ``est``: :func:`chain_std`, or
    :func:`gtsam_std` when the graph is not a chain (``stats["marginals_method"]`` says which,
    ``stats["t_marginals"]`` the time). When even that fails on an indeterminate system:
    raised if ``required`` (``graph.marginals: true``), else logged, ``est`` left without sigmas
    and the reason in ``stats["marginals_failed"]``."""
    t = time.perf_counter()
    try:
        if problem.scale_states:
            raise NotAChain("scale-factor states span blocks of keyframes")
        chain_std(problem, graph, values, est)
        stats["marginals_method"] = "chain"
    except NotAChain as why:
        stats["marginals_method"] = f"gtsam ({why})"
        try:
            gtsam_std(problem, graph, values, est, stats)
        except RuntimeError as err:
            if required or not is_indeterminant(err):
                raise
            est.pos_std = est.vel_std = est.att_std = None
            stats["marginals_failed"] = str(err).strip().splitlines()[0]
            log.warning("keyframe marginals failed (%s): no standard deviations", stats["marginals_failed"])
    stats["t_marginals"] = time.perf_counter() - t
    return est
