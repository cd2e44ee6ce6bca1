"""Classic sculling motion against the strapdown velocity algorithm (Savage 1998 part 2).

Motion (non-rotating flat frame, no gravity): the body rolls ``phi(t) = theta0 sin(w t)``
about its x axis while accelerating along the navigation y axis, ``a_n = (0, A sin(w t), 0)``
in phase. The accelerometers then read ``f_b = (0, A sin wt cos phi, -A sin wt sin phi)``:
a body-z specific force rectified to the mean ``-A J1(theta0) ~ -A theta0 / 2``, i.e. the
increments carry the rectified velocity ``1/2 A theta0 T`` over a time T, which the true
navigation velocity (``v_y = A/w (1 - cos wt)``, zero in z) does not have. Mapping each
increment with the rotation inside its interval is what removes it:

* first-order rotation term only (``corrections="none"``): the classic sculling error rate
  ``1/2 A theta0 (1 - sin(w dt) / (w dt))`` (the analogue of the coning drift);
* with the two-sample sculling term: ``A theta0 (w dt)^4 / 60`` (as the coning residual
  ``alpha^2 w (w dt)^4 / 60``).

Increments are exact to rounding: 8-point Gauss-Legendre quadrature of the smooth
integrand over each interval; the angle increments are exact (one axis, no coning).
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.special import j1

from fusion import strapdown as sd
from fusion.attitude import dcm_to_quat
from fusion.types import ImuData


def sculling_imu(theta0, A, w, dt, n):
    """Increments of the sculling motion over n intervals of dt: (t, ImuData)."""
    t = dt * np.arange(n + 1)
    xg, wg = np.polynomial.legendre.leggauss(8)
    a, b = t[:-1, None], t[1:, None]
    tt = 0.5 * (b - a) * xg + 0.5 * (a + b)
    wq = 0.5 * (b - a) * wg
    phi, acc = theta0 * np.sin(w * tt), A * np.sin(w * tt)
    dv = np.stack([np.zeros(n), (np.cos(phi) * acc * wq).sum(1), (-np.sin(phi) * acc * wq).sum(1)], -1)
    dth = np.stack([np.diff(theta0 * np.sin(w * t)), np.zeros(n), np.zeros(n)], -1)
    return t, ImuData(t[1:], dth, dv, None, 0.0)


@pytest.mark.parametrize("freq, dt", [(5.0, 0.005), (10.0, 0.005)])
def test_sculling_rectification_and_its_correction(freq, dt):
    theta0, A, T = np.deg2rad(1.0), 1.0, 60.0
    w = 2 * np.pi * freq
    t, imu = sculling_imu(theta0, A, w, dt, int(round(T / dt)))
    # the rectified velocity in the increments: A J1(theta0) T = 1/2 A theta0 T to 1e-4
    assert imu.dvel[:, 2].sum() == pytest.approx(-A * j1(theta0) * T, rel=1e-9)
    assert A * j1(theta0) * T == pytest.approx(0.5 * A * theta0 * T, rel=1e-4)
    v_true = np.array([0.0, A / w * (1 - np.cos(w * T)), 0.0])
    rate = {}
    for corr in ("none", "two-sample", "savage"):
        st = sd.StrapdownState(0.0, np.array([1e7, 0.0, 0.0]), np.zeros(3), dcm_to_quat(np.eye(3)),
                               mech=sd.Mechanization(earth_model="flat", g=0.0, corrections=corr))
        end, _ = sd.propagate(st, imu, store=False)
        err = end.v_e - v_true
        assert abs(err[0]) < 1e-12 and abs(err[1]) < 1e-9        # the error is the rectified z term
        rate[corr] = -err[2] / T
    x = w * dt
    assert rate["none"] == pytest.approx(0.5 * A * theta0 * (1 - np.sin(x) / x), rel=1e-3)
    assert rate["two-sample"] == pytest.approx(A * theta0 * x ** 4 / 60.0, rel=0.05)
    assert rate["savage"] == pytest.approx(rate["two-sample"], rel=1e-3)
    assert rate["none"] / rate["two-sample"] > 50.0
