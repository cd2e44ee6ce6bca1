"""iSAM2 and marginals plumbing shared by the batch, incremental and fixed-lag smoothers and
the keyframe covariances: GTSAM's ISAM2Params from :class:`~fusion.graph.smoother.GraphOptions`
(QR factorization, the relinearization threshold per quantity), the indeterminant-system
error and the variable it names, and the NED sigmas of each keyframe from its marginal
covariances (pose ``X``: rotation then position in the body / ECEF frames; velocity ``V``
ECEF)."""
from __future__ import annotations

import re

import gtsam
import numpy as np

from fusion import earth
from fusion.graph.factors import V, X

NEAR = re.compile(r"near variable\s+(\d+)")


def offending_key(err: Exception):
    """The variable a GTSAM linear-system error names ("near variable N"), or None."""
    m = NEAR.search(str(err))
    return int(m.group(1)) if m else None


def is_indeterminant(err: Exception) -> bool:
    """Whether ``err`` is GTSAM's IndeterminantLinearSystemException (as RuntimeError)."""
    return isinstance(err, RuntimeError) and "ndetermina" in str(err)


def std_from_marginals(problem, est, cov_of):
    """Fill ``est``'s NED position / velocity / attitude sigmas (and scale sigmas) of every
    keyframe from ``cov_of(key)``, its marginal covariance: ``sqrt(diag(R P R^T))`` with the
    body-to-NED (attitude, position) and ECEF-to-NED (velocity) rotations."""
    K = problem.K
    est.pos_std = np.zeros((K, 3))
    est.vel_std = np.zeros((K, 3))
    est.att_std = np.zeros((K, 3))
    for k in range(K):
        lat, lon = earth.ecef_to_geodetic(est.p_e[k])[:2]
        R_ne = earth.rot_ne(lat, lon)
        R_nb = R_ne @ est.R_eb[k]
        Px = cov_of(X(k))
        Pv = cov_of(V(k))
        est.att_std[k] = np.sqrt(np.diag(R_nb @ Px[:3, :3] @ R_nb.T))
        est.pos_std[k] = np.sqrt(np.diag(R_nb @ Px[3:, 3:] @ R_nb.T))
        est.vel_std[k] = np.sqrt(np.diag(R_ne @ Pv @ R_ne.T))
    if problem.scale_states:
        blk = {}
        for k in range(K):
            key = problem.scale_key(k)
            if key not in blk:
                blk[key] = np.sqrt(np.diag(cov_of(key)))
        est.scale_std = np.array([blk[problem.scale_key(k)] for k in range(K)])


THRESHOLD_KEYS = ("rotation", "position", "velocity", "accel_bias", "gyro_bias", "scale")


def relinearize_thresholds(th):
    """iSAM2's relinearization threshold: a float as it is, a per-quantity dict (see
    :attr:`GraphOptions.relinearize_threshold`) as GTSAM's per-symbol map (X: rotation then
    position, V, B: accelerometer then gyro, S: scales, C: clock)."""
    if isinstance(th, str):
        raise ValueError(f"relinearize_threshold {th!r}: resolve 'auto' with GraphProblem.relinearize_threshold()")
    if not isinstance(th, dict):
        return float(th)
    bad = set(th) - set(THRESHOLD_KEYS)
    if bad:
        raise ValueError(f"unknown relinearize_threshold keys {sorted(bad)}; use {list(THRESHOLD_KEYS)}")
    g = {k: float(th.get(k, 0.01)) for k in THRESHOLD_KEYS}
    m = gtsam.ISAM2ThresholdMap()
    m.insert(("x", np.r_[np.full(3, g["rotation"]), np.full(3, g["position"])]))
    m.insert(("v", np.full(3, g["velocity"])))
    m.insert(("b", np.r_[np.full(3, g["accel_bias"]), np.full(3, g["gyro_bias"])]))
    m.insert(("s", np.full(6, g["scale"])))
    m.insert(("c", np.full(1, 0.01)))     # the Doppler factors' (fixed) clock-drift scalars
    return m


def isam2_params(opt, fixed_lag: bool = False, threshold=None) -> gtsam.ISAM2Params:
    """GTSAM's ISAM2Params for :class:`~fusion.graph.smoother.GraphOptions` ``opt``: QR, the
    threshold of :func:`relinearize_thresholds`, the partial relinearization check off for a
    fixed lag unless set."""
    p = gtsam.ISAM2Params()
    p.setFactorization("QR")
    p.setRelinearizeThreshold(relinearize_thresholds(opt.relinearize_threshold if threshold is None else threshold))
    p.relinearizeSkip = opt.relinearize_skip
    partial = opt.partial_relinearization_check
    p.enablePartialRelinearizationCheck = (not fixed_lag) if partial is None else bool(partial)
    return p
