"""GNSS screening before a batch smoother: each fix tested against its neighbours' track.

A batch least-squares smoother has no forward prediction to gate a fix against (the EKF's
innovation test), and a robust kernel only helps from a good linearization: one fix
1000 km off pulled the batch solution by kilometres. :func:`screen_gnss` removes such fixes
first, with a test that needs no estimator.

The test (one pair of fixes j -> k, times t_j < t_k, dt = t_k - t_j)
---------------------------------------------------------------------
The displacement between two fixes is predicted from the GNSS velocities by the trapezoid
rule, ``d_pred = (v_j + v_k) dt / 2`` (without velocities: the velocity of the previous
accepted pair, ``v = (p_j - p_i) / (t_j - t_i)``). Its error is bounded by the acceleration
along the way: ``d - d_pred = integral_0^dt (dt/2 - s) a(s) ds``, so per axis

    |e| <= dt/2 * integral |a| ds,  |a| = |C_nb f_b + g - (2 w_ie + w_en) x v| <= |f_b| + g + 2.2 W |v|

where ``integral |f_b| ds`` is the sum of the IMU's |dv| over the interval (the IMU bounds
the acceleration without any attitude), or ``A_MAX dt`` without an IMU (without velocities
the velocity error adds ``dt_prev / 2 * integral |a|`` over the previous pair). What
exceeds the bound ``b`` must be noise: the statistic

    q = sum over N, E, D of (max(|d_i - d_pred_i| - b, 0) / s_i)^2,
    s_i^2 = std_j,i^2 + std_k,i^2 + (dt/2)^2 (vstd_j,i^2 + vstd_k,i^2)

is compared with the chi-square quantile of 3 degrees of freedom at ``1 - alpha`` (a
conservative test: q is below a chi-square variable whenever the bound holds).

Sweeps
------
A forward sweep tests each fix against the last accepted one; a fix that fails is marked.
When ``REANCHOR`` failing fixes in a row agree among themselves, the track really moved
(or the anchor was wrong): the sweep re-anchors on them, and rejects the old anchor if no
fix had confirmed it (so a bad first fix is caught). A backward sweep does the same in
reverse; a fix is rejected when both sweeps reject it (an isolated outlier, or a run of
fewer than ``REANCHOR`` outliers, fails both; a true jump passes one).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from fusion.earth import radii
from fusion.types import GnssData, ImuData

A_MAX = 30.0            #: acceleration bound without an IMU [m/s^2] (3 g)
G_MAX = 9.84            #: largest normal gravity plus margin [m/s^2]
W_IE = 7.292115e-5      #: Earth rate [rad/s]
ALPHA = 1e-6            #: false-rejection probability of one test when the bound holds
REANCHOR = 5            #: failing fixes in a row that agree among themselves move the anchor
LEVER = 1.0             #: default antenna lever-arm length [m]: the antenna's displacement
                        #: differs from the IMU's by at most 2 |lever| (rotation of the arm)


def chi2_quantile(prob: float, dof: int) -> float:
    """The chi-square quantile ``F^-1(prob; dof) = 2 P^-1(dof / 2, prob)`` (``P`` the
    regularized lower incomplete gamma function): the value ``scipy.stats.chi2.ppf`` computes,
    through :mod:`scipy.special` alone (``scipy.stats`` costs ~1 s of import time)."""
    from scipy.special import gammaincinv
    return float(2.0 * gammaincinv(0.5 * dof, prob))


@dataclass
class ScreenResult:
    """Outcome of :func:`screen_gnss`: ``gnss`` the kept fixes, ``rejected`` the indices of
    the removed ones in the input, ``q`` the larger of the two sweeps' statistics of each
    fix."""
    gnss: GnssData | None
    rejected: np.ndarray
    q: np.ndarray


def _accel_integral(gnss_t, imu: ImuData | None):
    """Cumulative ``integral (|f_b| + g) ds`` at the fix times, or None without IMU cover."""
    if imu is None or len(imu) < 2:
        return None
    t = np.asarray(imu.t, float)
    s = np.r_[0.0, np.cumsum(np.linalg.norm(imu.dvel, axis=1) + G_MAX * imu.dt)]
    tt = np.r_[imu.t0, t]
    out = np.interp(gnss_t, tt, s)
    out[(gnss_t < tt[0]) | (gnss_t > tt[-1])] = np.nan
    return out


class _Tester:
    def __init__(self, gnss: GnssData, imu: ImuData | None, alpha: float, lever: float):
        self.lever = lever
        self.t = np.asarray(gnss.t, float)
        self.lat, self.lon, self.h = (np.asarray(x, float) for x in (gnss.lat, gnss.lon, gnss.h))
        rm, rn = radii(self.lat)
        self.rm, self.rn = rm + self.h, (rn + self.h) * np.cos(self.lat)
        self.ps = np.asarray(gnss.pos_std, float)
        self.v = None if gnss.vel_n is None else np.asarray(gnss.vel_n, float)
        self.vs = None if gnss.vel_std is None else np.asarray(gnss.vel_std, float)
        self.S = _accel_integral(self.t, imu)
        self.gate = chi2_quantile(1.0 - alpha, 3)

    def d(self, j, k):
        """NED displacement [m] from fix j to fix k (small-offset, radii at j)."""
        return np.array([(self.lat[k] - self.lat[j]) * self.rm[j],
                         np.angle(np.exp(1j * (self.lon[k] - self.lon[j]))) * self.rn[j],
                         self.h[j] - self.h[k]])

    def _int_a(self, j, k, speed):
        dt = self.t[k] - self.t[j]
        ia = np.nan if self.S is None else self.S[k] - self.S[j]
        if not np.isfinite(ia):
            ia = A_MAX * dt
        return ia + 2.2 * W_IE * speed * dt

    def q(self, j, k, i=None):
        """Statistic of fix k against the accepted fix j (and i before it, without velocity)."""
        dt = self.t[k] - self.t[j]
        var = self.ps[j] ** 2 + self.ps[k] ** 2
        if self.v is not None and np.isfinite(self.v[j]).all() and np.isfinite(self.v[k]).all():
            pred = 0.5 * (self.v[j] + self.v[k]) * dt
            speed = max(np.linalg.norm(self.v[j]), np.linalg.norm(self.v[k]))
            b = 0.5 * dt * self._int_a(j, k, speed)
            if self.vs is not None:
                var = var + (0.5 * dt) ** 2 * (self.vs[j] ** 2 + self.vs[k] ** 2)
        elif i is not None:
            dtp = self.t[j] - self.t[i]
            vel = self.d(i, j) / dtp
            pred = vel * dt
            speed = np.linalg.norm(vel)
            b = 0.5 * dt * self._int_a(j, k, speed) + dt * 0.5 * self._int_a(i, j, speed)
            r = dt / dtp
            var = self.ps[k] ** 2 + (1 + r) ** 2 * self.ps[j] ** 2 + r ** 2 * self.ps[i] ** 2
        else:
            return 0.0          # a lone pair without velocity: nothing to predict from
        miss = np.maximum(np.abs(self.d(j, k) - pred) - b - 2.0 * self.lever, 0.0)
        return float(np.sum(miss ** 2 / var))

    def sweep(self, order):
        """Rejection flags of one sweep over the fix indices ``order``, and each fix's q."""
        n = len(order)
        rej = np.zeros(len(self.t), bool)
        qs = np.full(len(self.t), np.nan)
        anchor, before, confirmed = order[0], None, False
        fails = []
        for idx in range(1, n):
            k = order[idx]
            q = self.q(anchor, k, before)
            qs[k] = q
            if q <= self.gate:
                before, anchor, confirmed = anchor, k, True
                fails = []
                continue
            rej[k] = True
            fails.append(k)
            if len(fails) >= REANCHOR and all(self.q(b, c, a) <= self.gate
                                              for a, b, c in zip(fails, fails[1:], fails[2:])):
                if not confirmed:
                    rej[anchor] = True
                rej[fails] = False
                before, anchor, confirmed = fails[-2], fails[-1], True
                fails = []
        return rej, qs


def screen_gnss(gnss: GnssData | None, imu: ImuData | None = None, alpha: float = ALPHA,
                lever=LEVER, quiet: bool = False) -> ScreenResult:
    """Remove the GNSS fixes that contradict their neighbours' track (module docstring).

    Parameters
    ----------
    gnss : the fixes (None or empty: returned as they are).
    imu : the IMU increments bounding the acceleration between fixes; None uses ``A_MAX``.
    alpha : false-rejection probability of one test when the acceleration bound holds.
    lever : the antenna lever arm (body, m; a vector or its length).
    quiet : no warning naming the removed fixes.

    Returns
    -------
    :class:`ScreenResult`.
    """
    if gnss is None or len(gnss) < 3:
        n = 0 if gnss is None else len(gnss)
        return ScreenResult(gnss, np.zeros(0, int), np.full(n, np.nan))
    tester = _Tester(gnss, imu, alpha, float(np.linalg.norm(lever)))
    idx = np.arange(len(gnss))
    fwd, q = tester.sweep(idx)
    bwd, qb = tester.sweep(idx[::-1])
    q = np.fmax(q, qb)
    bad = np.flatnonzero(fwd & bwd)
    if not len(bad):
        return ScreenResult(gnss, bad, q)
    if not quiet:
        k = bad[0]
        warnings.warn(f"GNSS screening: {len(bad)} of {len(gnss)} fixes rejected as inconsistent with the track "
                      f"(first at t = {gnss.t[k]:.3f} s, chi-square {q[k]:.3g} against a gate of "
                      f"{tester.gate:.3g})", UserWarning, stacklevel=2)
    keep = np.ones(len(gnss), bool)
    keep[bad] = False
    return ScreenResult(gnss.select(keep), bad, q)
