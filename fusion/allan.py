"""Allan deviation and the identification of IMU noise terms (IEEE Std 952-1997 annex C,
IEEE Std 1293-1998 annex J), the stochastic models of memo appendix B.

The overlapping Allan variance of a rate stream ``y_k`` sampled every ``dt``, with the
integrated signal ``theta_k = dt sum_{j<=k} y_j`` (``theta_0 = 0``) and cluster time
``T = m dt``, is::

    sigma^2(T) = 1 / (2 T^2 (N + 1 - 2m)) sum_k (theta_{k+2m} - 2 theta_{k+m} + theta_k)^2

Each noise term has its signature (IEEE Std 952 table C.1)::

    quantization       Q      sigma^2 = 3 Q^2 / T^2        slope -1
    white rate (ARW)   N      sigma^2 = N^2 / T            slope -1/2, read at T = 1 s
    flicker (BI)       B      sigma^2 = (2 ln 2 / pi) B^2  flat, floor 0.664 B
    rate random walk   K      sigma^2 = K^2 T / 3          slope +1/2, read at T = 3 s
    rate ramp          R      sigma^2 = R^2 T^2 / 2        slope +1

and a first-order Gauss-Markov process of sigma ``s`` and correlation time ``tau``
(memo appendix B) has the closed form::

    sigma^2(T) = s^2 (tau / T)^2 (2 T / tau - 3 + 4 e^{-T/tau} - e^{-2T/tau})

rising like ``s sqrt(2T / 3tau)``, peaking at ``T = 1.893 tau`` with ``0.6174 s``, then
falling like ``s sqrt(2 tau / T)``.

Units follow the input: rad/s in, rad/s out. Convert to deg/h only at the edges.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares, nnls

#: floor-to-coefficient factor of flicker noise: sigma_floor = FLICKER_FLOOR * B
FLICKER_FLOOR = np.sqrt(2.0 * np.log(2.0) / np.pi)     # 0.6643
#: first-order Gauss-Markov Allan peak: at T = GM1_PEAK_T * tau, sigma = GM1_PEAK * s
GM1_PEAK_T = 1.8926
GM1_PEAK = 0.61736


def allan_deviation(samples, dt: float, taus=None, kind: str = "rate", points_per_decade: int = 10):
    """Overlapping Allan deviation (IEEE Std 952 eq. C.2 with overlapping clusters).

    Parameters
    ----------
    samples : (N,) or (N, k) rate samples (``kind="rate"``, e.g. rad/s) or increments
        (``kind="increment"``, e.g. rad over each ``dt``), uniformly spaced.
    dt : sample interval [s].
    taus : cluster times [s] (rounded to multiples of ``dt``); default log-spaced,
        ``points_per_decade`` a decade, from ``dt`` to half the record.
    kind : "rate" or "increment".

    Returns
    -------
    taus : (M,) cluster times [s]; adev : (M,) or (M, k) Allan deviation in rate units
        (increments are divided by ``dt``).
    """
    x = np.asarray(samples, float)
    squeeze = x.ndim == 1
    if squeeze:
        x = x[:, None]
    n = x.shape[0]
    if n < 3:
        raise ValueError("Allan deviation needs at least 3 samples")
    if kind == "rate":
        inc = (x - x.mean(0)) * dt
    elif kind == "increment":
        inc = x - x.mean(0)
    else:
        raise ValueError(f"kind must be 'rate' or 'increment', not {kind!r}")
    # the mean rate drops out of the second difference; removing it keeps theta small
    theta = np.vstack([np.zeros((1, x.shape[1])), np.cumsum(inc, axis=0)])
    m_max = n // 2
    if taus is None:
        ms = np.unique(np.floor(np.logspace(0, np.log10(m_max), max(int(np.log10(m_max) * points_per_decade), 1) + 1)))
    else:
        ms = np.unique(np.clip(np.round(np.asarray(taus, float) / dt), 1, m_max))
    ms = ms.astype(int)
    avar = np.empty((len(ms), x.shape[1]))
    for i, m in enumerate(ms):            # one vectorized pass per cluster size
        d = theta[2 * m:] - 2.0 * theta[m:n + 1 - m] + theta[:n + 1 - 2 * m]
        avar[i] = np.einsum("ij,ij->j", d, d) / (2.0 * (m * dt) ** 2 * (n + 1 - 2 * m))
    adev = np.sqrt(avar)
    return ms * dt, (adev[:, 0] if squeeze else adev)


def allan_error(taus, duration: float):
    """Approximate relative 1-sigma error of an Allan deviation estimate,
    ``1 / sqrt(2 (K - 1))`` for ``K = duration / T`` clusters (IEEE Std 952 eq. C.3)."""
    K = np.maximum(duration / np.asarray(taus, float), 2.0)
    return 1.0 / np.sqrt(2.0 * (K - 1.0))


def allan_model(taus, quantization=0.0, white=0.0, flicker=0.0, rrw=0.0, ramp=0.0):
    """Allan deviation of the IEEE Std 952 noise terms ``Q, N, B, K, R`` (module table)."""
    T = np.asarray(taus, float)
    return np.sqrt(3 * quantization ** 2 / T ** 2 + white ** 2 / T + FLICKER_FLOOR ** 2 * flicker ** 2
                   + rrw ** 2 * T / 3 + ramp ** 2 * T ** 2 / 2)


def allan_gm1(taus, sigma, tau_c):
    """Exact Allan deviation of a first-order Gauss-Markov process (module docstring)."""
    x = np.asarray(taus, float) / tau_c
    small = x < 1e-2
    xs = np.where(small, 1.0, x)
    series = x * (2 / 3 + x * (-1 / 2 + x * (7 / 30 + x * (-1 / 12 + x * 31 / 1260))))
    f = np.where(small, series, (2 * xs - 3 + 4 * np.exp(-xs) - np.exp(-2 * xs)) / xs ** 2)
    return sigma * np.sqrt(f)


def _local_slopes(lt, la, k: int = 2):
    """Log-log slope at each point over a baseline of +-k points (one-sided at the ends)."""
    n = len(lt)
    i0 = np.clip(np.arange(n) - k, 0, n - 1)
    i1 = np.clip(np.arange(n) + k, 0, n - 1)
    i1 = np.where(i1 == i0, np.minimum(i0 + 1, n - 1), i1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (la[i1] - la[i0]) / (lt[i1] - lt[i0])


def _slope_line(taus, adev, slope, tau_range, tol, prefer):
    """Coefficient ``C`` of ``sigma = C T^slope`` fitted over the region of that slope."""
    t = np.asarray(taus, float)
    a = np.asarray(adev, float)
    lt, la = np.log(t), np.log(a)
    if tau_range is not None:
        sel = (t >= tau_range[0]) & (t <= tau_range[1])
        if not sel.any():
            raise ValueError(f"no cluster times in {tau_range}")
    else:
        g = _local_slopes(lt, la)
        ok = np.abs(g - slope) < tol
        # contiguous runs of the right slope: the shortest-T run, or the one with most clusters
        edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(int), [0]])))
        runs = [(s, e) for s, e in zip(edges[::2], edges[1::2]) if e - s >= 2]
        sel = np.zeros_like(ok)
        if runs:
            if prefer == "short":
                s, e = runs[0]
            else:
                s, e = max(runs, key=lambda r: np.sum(1.0 / t[r[0]:r[1]]))
            sel[s:e] = True
        else:
            sel[np.nanargmin(np.abs(g - slope))] = True
    w = 1.0 / t[sel]                     # cluster count ~ 1/T: shorter T, better estimate
    return float(np.exp(np.sum(w * (la[sel] - slope * lt[sel])) / np.sum(w)))


def fit_arw(taus, adev, tau_range=None, tol: float = 0.1) -> float:
    """White-noise coefficient N (ARW or VRW): the -1/2 slope line read at T = 1 s.

    ``N = sigma(T) sqrt(T)`` averaged (weights 1/T) over the white-noise region: the
    shortest-T run of points whose log-log slope (over +-2 points) is within ``tol`` of -1/2, or
    ``tau_range`` when given. IEEE Std 952 annex C.
    """
    return _slope_line(taus, adev, -0.5, tau_range, tol, "short")


def fit_rrw(taus, adev, tau_range=None, tol: float = 0.1) -> float:
    """Rate-random-walk coefficient K: the +1/2 slope line read at T = 3 s.

    ``K = sigma(T) sqrt(3 / T)`` averaged (weights 1/T) over the run of +1/2 slope that
    holds the most clusters, or ``tau_range`` when given. IEEE Std 952 annex C;
    :func:`fit_noise_terms` is the steadier estimator when the curve is long and noisy.
    """
    return _slope_line(taus, adev, 0.5, tau_range, tol, "long") * np.sqrt(3.0)


def fit_bias_instability(taus, adev, tau_range=None) -> float:
    """Bias-instability coefficient B = min sigma / sqrt(2 ln 2 / pi) = min sigma / 0.664.

    The IEEE Std 952 convention for the flat (flicker) floor; ``tau_range`` restricts
    the search for the minimum. For a Gauss-Markov bias use :func:`fit_gauss_markov`.
    """
    t = np.asarray(taus, float)
    a = np.asarray(adev, float)
    if tau_range is not None:
        sel = (t >= tau_range[0]) & (t <= tau_range[1])
        t, a = t[sel], a[sel]
    return float(np.min(a) / FLICKER_FLOOR)


def fit_noise_terms(taus, adev, duration=None) -> dict:
    """Least-squares fit ``sigma^2 = sum_{n=-2}^{2} C_n T^n`` (IEEE Std 952 annex C.2),
    non-negative coefficients, residuals relative to each point's own value (and its
    confidence when ``duration`` [s] of the record is given).

    Returns
    -------
    dict of ``quantization`` Q, ``white`` N, ``flicker`` B, ``rrw`` K, ``ramp`` R.
    """
    t = np.asarray(taus, float)
    a2 = np.asarray(adev, float) ** 2
    w = 1.0 / a2
    if duration is not None:
        w = w / (2.0 * allan_error(t, duration))
    A = np.stack([t ** n for n in (-2, -1, 0, 1, 2)], -1) * w[:, None]
    scale = np.linalg.norm(A, axis=0)
    C, _ = nnls(A / scale, a2 * w)
    C = C / scale
    return dict(quantization=float(np.sqrt(C[0] / 3)), white=float(np.sqrt(C[1])),
                flicker=float(np.sqrt(C[2]) / FLICKER_FLOOR), rrw=float(np.sqrt(3 * C[3])),
                ramp=float(np.sqrt(2 * C[4])))


def fit_gauss_markov(taus, adev, duration=None, tau_range=None, white: bool = True) -> dict:
    """Fit white noise plus a first-order Gauss-Markov bias to an Allan curve.

    Least squares of ``log sigma`` against ``log sqrt(N^2 / T + sigma_GM^2(T))`` with the
    exact Gauss-Markov Allan variance (:func:`allan_gm1`); residuals weighted by the
    estimate's confidence (:func:`allan_error`) when ``duration`` [s] is given.

    Returns
    -------
    dict ``sigma`` (stationary sigma), ``tau_c`` (correlation time [s]) and ``white`` (N).
    """
    t = np.asarray(taus, float)
    a = np.asarray(adev, float)
    if tau_range is not None:
        sel = (t >= tau_range[0]) & (t <= tau_range[1])
        t, a = t[sel], a[sel]
    err = allan_error(t, duration) if duration is not None else np.ones_like(t)
    N0 = fit_arw(t, a) if white else 0.0
    excess = a ** 2 - N0 ** 2 / t
    k = int(np.argmax(excess))
    if excess[k] > 0:
        tau0, s0 = t[k] / GM1_PEAK_T, np.sqrt(excess[k]) / GM1_PEAK
    else:
        tau0, s0 = float(np.median(t)), float(np.median(a))

    def resid(p):
        N2 = np.exp(2 * p[2]) if white else 0.0
        m = 0.5 * np.log(N2 / t + allan_gm1(t, np.exp(p[0]), np.exp(p[1])) ** 2)
        return (m - np.log(a)) / err

    p0 = [np.log(s0), np.log(tau0)] + ([np.log(N0)] if white else [])
    p = least_squares(resid, p0).x
    return dict(sigma=float(np.exp(p[0])), tau_c=float(np.exp(p[1])),
                white=float(np.exp(p[2])) if white else 0.0)
