"""Rauch-Tung-Striebel smoother over the stored forward pass of the closed-loop filter.

In a feedback filter the forward error estimate is reset to zero after every update: the
filter's information lives in the corrected *nominal* trajectory and in ``P``. The
smoother therefore estimates the remaining error of that nominal,
``s_i = E[x_nominal(t_i) - x_true(t_i) | all data]``, at the smoother nodes ``i`` (start,
every correction, at least every ``node_dt``, end; see :mod:`fusion.ekf.loop`).

Between nodes ``i`` and ``i+1`` the nominal is free-inertial (no correction), so its
error obeys ``e_{i+1}^- = Phi_{i+1} e_i + w`` with the composite transition ``Phi_{i+1}``
and predicted covariance ``P_{i+1}^-``; the correction ``dx_{i+1}`` fed back at node
``i+1`` changes the reference, ``e_{i+1}^- = e_{i+1} + dx_{i+1}``. Since the forward
filter's mean error is zero relative to its own nominal, the RTS recursion becomes::

    C_i  = P_i^+ Phi_{i+1}^T (P_{i+1}^-)^-1
    s_i  = C_i (s_{i+1} + dx_{i+1}),                    s_last = 0
    Ps_i = P_i^+ + C_i (Ps_{i+1} - P_{i+1}^-) C_i^T

(exact over several covariance steps because no measurement falls between nodes). At IMU
rate the smoothed error of the free-inertial nominal between two nodes is interpolated
linearly in time between ``s_i`` (relative to the corrected nominal at ``i``) and
``s_{i+1} + dx_{i+1}`` (relative to the uncorrected nominal arriving at ``i+1``), then
removed from the stored forward trajectory like a filter correction.

The state size is that of the stored nodes (21, or 24 with the lever-arm states of
``EkfOptions.estimate_lever``; the smoothed lever arm is then in ``node_x[:, 12:15]``).
"""
from __future__ import annotations

import math

import numpy as np
from fusion.jitcache import njit

from fusion.earth_kernels import geodetic_from_ecef, rot_ne
from fusion.ekf.model import IA, IL, IP, IV, NL, NX, correct_attitude, ned_std
from fusion.strapdown import StrapdownOutputs
from fusion.types import Trajectory


@njit(cache=True, nogil=True)
def rts_backward(phi, pm, pp, dx, s, ps):
    """Backward pass; fills ``s`` (N, n) and ``ps`` (N, n, n), n = 21 or 24."""
    n = phi.shape[0]
    nx = pm.shape[1]
    s[n - 1, :] = 0.0
    ps[n - 1] = pp[n - 1]
    d = np.empty(nx)
    for i in range(n - 2, -1, -1):
        A = phi[i + 1]
        Pm = pm[i + 1]
        # C^T = Pm^-1 (A Pp_i), solved on the diagonally scaled Pm for conditioning
        for a in range(nx):
            d[a] = 1.0 / math.sqrt(max(Pm[a, a], 1e-300))
        Pms = np.empty((nx, nx))
        for a in range(nx):
            for b in range(nx):
                Pms[a, b] = Pm[a, b] * d[a] * d[b]
        APp = A @ pp[i]
        for a in range(nx):
            for b in range(nx):
                APp[a, b] *= d[a]
        Ct = np.linalg.solve(Pms, APp)
        for a in range(nx):
            for b in range(nx):
                Ct[a, b] *= d[a]
        Cg = Ct.T.copy()
        r = s[i + 1] + dx[i + 1]
        s[i] = Cg @ r
        D = ps[i + 1] - Pm
        P = pp[i] + Cg @ D @ Ct
        ps[i] = 0.5 * (P + P.T)


@njit(cache=True, nogil=True)
def apply_smoothing(t, p, v, q, node_t, s, dx, tol, out_p, out_v, out_q):
    """IMU-rate smoothed states: remove the interpolated smoothed error from the forward
    nominal (p, v, q) at times ``t``."""
    n = t.shape[0]
    nn = node_t.shape[0]
    b = 0
    nx = s.shape[1]
    e = np.zeros(nx)
    for j in range(n):
        tj = t[j]
        while b < nn - 1 and node_t[b] < tj - tol:
            b += 1
        if abs(node_t[b] - tj) <= tol or b == 0 or node_t[b] < tj:
            for a in range(nx):
                e[a] = s[b, a]
        else:
            ta = node_t[b - 1]
            w = (tj - ta) / (node_t[b] - ta)
            for a in range(nx):
                e[a] = (1.0 - w) * s[b - 1, a] + w * (s[b, a] + dx[b, a])
        for a in range(3):
            out_p[j, a] = p[j, a] - e[IP + a]
            out_v[j, a] = v[j, a] - e[IV + a]
        correct_attitude(q[j], e[IA], e[IA + 1], e[IA + 2], out_q[j])


@njit(cache=True, nogil=True)
def _node_std(ps, p_nodes, out):
    R = np.zeros((3, 3))
    std = np.zeros(ps.shape[1])
    for i in range(ps.shape[0]):
        lat, lon, h = geodetic_from_ecef(p_nodes[i, 0], p_nodes[i, 1], p_nodes[i, 2])
        rot_ne(lat, lon, R)
        ned_std(ps[i], R, std)
        out[i] = std


class SmoothedResult:
    """RTS output: IMU-rate ``t, p_e, v_e, q_eb``; node-rate ``node_t``, smoothed sensor
    errors ``node_x`` (12; 15 with the lever-arm states: then the lever arm [m]) and standard
    deviations ``node_std`` (21, NED as the filter's; 24: then the lever arm's)."""

    def __init__(self, t, p_e, v_e, q_eb, node_t, node_x, node_std, mech, week=0):
        self.t, self.p_e, self.v_e, self.q_eb = t, p_e, v_e, q_eb
        self.node_t, self.node_x, self.node_std, self.mech, self.week = node_t, node_x, node_std, mech, week
        self.meta = dict(smoother="RTS")

    @property
    def lever(self):
        """Smoothed lever arm (node rate, (K, 3) [m]) with the lever-arm states, else None."""
        return self.node_x[:, 12:15] if self.node_x.shape[1] > 12 else None

    @property
    def lever_std(self):
        """Its std (node rate, (K, 3) [m]), else None."""
        return self.node_std[:, IL:IL + NL] if self.node_std.shape[1] > NX else None

    def nav(self):
        return StrapdownOutputs(self.t, self.p_e, self.v_e, self.q_eb, self.mech).nav()

    def trajectory(self, with_std: bool = True) -> Trajectory:
        lat, lon, h, v_n, eul = self.nav()
        if not with_std:
            return Trajectory(self.t, lat, lon, h, v_n, eul, week=self.week, meta=dict(source="ekf-rts",
                                                                                      smoother=self.meta))
        i = np.clip(np.searchsorted(self.node_t, self.t - 1e-9), 0, len(self.node_t) - 1)
        s, x = self.node_std[i], self.node_x[i]
        return Trajectory(self.t, lat, lon, h, v_n, eul, week=self.week, pos_std=s[:, 0:3], vel_std=s[:, 3:6],
                          att_std=s[:, 6:9], gyro_bias=x[:, 0:3], accel_bias=x[:, 3:6], gyro_scale=x[:, 6:9],
                          accel_scale=x[:, 9:12], meta=dict(source="ekf-rts", smoother=self.meta))


def rts_smooth(result) -> SmoothedResult:
    """RTS-smooth a forward :class:`~fusion.ekf.filter.EkfResult` run with ``store_nodes=True``."""
    nodes = result.nodes
    if nodes is None:
        raise ValueError("the forward pass kept no smoother nodes: run it with store_nodes=True")
    nn = len(nodes["t"])
    nx = nodes["pp"].shape[1]
    s = np.zeros((nn, nx))
    ps = np.zeros((nn, nx, nx))
    if nn > 1:
        rts_backward(nodes["phi"], nodes["pm"], nodes["pp"], nodes["dx"], s, ps)
    else:
        ps[:] = nodes["pp"]
    n = len(result.t)
    out_p, out_v, out_q = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 4))
    apply_smoothing(result.t, result.p_e, result.v_e, result.q_eb, nodes["t"], s, nodes["dx"], 1e-7,
                    out_p, out_v, out_q)
    # node-rate sensor errors and std (position for the NED rotation from the nearest sample)
    k = np.clip(np.searchsorted(result.t, nodes["t"] - 1e-7), 0, n - 1)
    node_std = np.empty((nn, nx))
    _node_std(ps, np.ascontiguousarray(out_p[k]), node_std)
    node_x = nodes["x"] - s[:, 9:nx]
    return SmoothedResult(result.t, out_p, out_v, out_q, nodes["t"], node_x, node_std, result.mech, result.week)
