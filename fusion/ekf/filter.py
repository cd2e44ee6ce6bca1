"""The reference error-state Kalman filter (memo appendix A): Python front end.

Closed-loop (feedback) EKF with 21 error states in ECEF (see :mod:`fusion.ekf.model`), 24 with
the optional GNSS lever-arm states (``EkfOptions.estimate_lever``),
driven by the numba loop of :mod:`fusion.ekf.loop`. Measurements: GNSS antenna position
and velocity (lever arm), height, zero-velocity / zero-angular-rate updates on
standstills found by :func:`fusion.standstill.detect_standstill`, and the odometer speed /
non-holonomic constraints of a car (``run_ekf(odometer=)``, :mod:`fusion.odometer`); all with
chi-square innovation gating.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional, Sequence, Union

import numpy as np

from fusion import earth
from fusion.config import ImuNoise, build_options
from fusion.gnssprep import outage_mask
from fusion.ekf import loop as _L
from fusion.ekf.model import IL, NL, NX
from fusion import strapdown as _sd
from fusion.strapdown import StrapdownOutputs, StrapdownState
from fusion.standstill import EKF_ALIASES, detect_standstill, noise_thresholds  # noqa: F401 (re-exported)
from fusion.types import GnssData, ImuData, InitialState, Trajectory  # noqa: F401 (InitialState re-exported)

KINDS = ("gnss_pos", "gnss_vel", "height", "zupt", "zaru", "odometer")


@dataclass
class EkfOptions:
    """Filter settings that are not part of the sensor model.

    cov_dt : covariance step [s] (rounded to whole IMU samples); cov_every : IMU samples per
        covariance step, overrides cov_dt. 0.1 s loses nothing against a per-sample
        covariance on the i2Nav drives (KF-GINS propagates at every sample).
    node_dt : longest time between smoother nodes [s] (nodes also at every update).
    zupt, zaru : zero-velocity / zero-angular-rate updates on detected standstills.
    standstill_window : standstill detector window [s] (also the window of the
        ``zupt_dvmax`` test); standstill_acc_std, standstill_gyro_std: thresholds on the
        window's specific-force and rate standard deviation (root of the summed per-axis
        variances) [m/s^2, rad/s]; None: ``standstill_factor`` x the white-noise level of
        the config's VRW / ARW, with floors 0.02 m/s^2 and 2e-4 rad/s
        (:func:`fusion.standstill.noise_thresholds`). The detector's names are
        :class:`fusion.standstill.StandstillOptions`'; the old ``zupt_window``,
        ``zupt_acc_std``, ``zupt_gyro_std``, ``zupt_factor`` are aliases (:attr:`ALIASES`).
    zupt_vmax : a standstill is only used while the navigation speed is below this [m/s]
        (a vibration-free vehicle at constant velocity looks static to an IMU), and
    zupt_dvmax : while the mechanization's own velocity changed by less than this over the
        detector window [m/s] (a vehicle setting off smoothly passes a variance test), and
    zupt_rot_prob : while the window-mean compensated rate is the Earth rate at this chi-square
        probability (noise: ARW over the window, gyro-bias sigma): slow rotations pass a
        variance test too (a parked vehicle pitching moves an IMU mounted off its pivot).
    zupt_std [m/s], zaru_std [rad/s] : measurement noise; zupt_dt : their interval [s].
    gate_prob : chi-square gate probability (0: no gating); max_reject : after this many
        consecutive rejections of one kind the next one is accepted (0: never).
    gravity_model, earth_model, omega_e : the mechanization (see fusion.strapdown).
    corrections : the strapdown algorithm level (fusion.strapdown.CORRECTIONS).
    standstill_fej, fej_angle, fej_sigmas : at a standstill, linearize F at the
        standstill-mean rate and specific force and hold its attitude (first-estimates
        Jacobian) until the nominal has moved more than ``max(fej_angle [rad], fej_sigmas x
        the heading sigma)`` from it: without it a static alignment learns heading from the
        jitter of its own corrections. Why 1 deg and half a sigma: docs/ekf_notes.md.
    estimate_lever : add 3 states for the GNSS antenna lever arm (body frame, a random
        constant; 24 states) starting from ``run_ekf``'s ``lever``, with initial std
        ``lever_std`` [m] (a float for every axis, or 3 values) and random-walk density
        ``lever_rw`` [m/sqrt(s)] (0: random constant). The estimate and its std are the
        extra columns 12:15 of ``cov_x`` and 21:24 of ``cov_std`` (:attr:`EkfResult.lever`).
        Off (the default), the filter has its 21 states and is unchanged.
    smoother_iterations : the smoothed output (``store_nodes``, ``fusion filter --smooth``):
        0 the RTS pass (:mod:`fusion.ekf.rts`); N > 0 then at most N re-linearizations of
        the iterated smoother (:mod:`fusion.ekf.ieks`, Gauss-Newton on the model's MAP).
        smoother_robust_k : its Huber threshold on the GNSS residuals [sigmas] (None: the
        forward pass's chi-square gate). The forward filter ignores both.
    """
    cov_dt: float = 0.1
    cov_every: Optional[int] = None
    node_dt: float = 1.0
    zupt: bool = True
    zaru: bool = True
    standstill_window: float = 1.0
    standstill_acc_std: Optional[float] = None
    standstill_gyro_std: Optional[float] = None
    standstill_factor: float = 3.0
    zupt_vmax: float = 0.5
    zupt_dvmax: float = 0.02
    zupt_rot_prob: float = 0.99999
    zupt_std: float = 0.02
    zaru_std: float = 1e-6
    zupt_dt: float = 0.1
    gate_prob: float = 0.99999
    max_reject: int = 5
    gravity_model: str = "wgs84"
    earth_model: str = "rotating"
    omega_e: float = earth.OMEGA_E
    corrections: str = "savage"
    standstill_fej: bool = True
    fej_angle: float = 0.01745
    fej_sigmas: float = 0.5
    estimate_lever: bool = False
    lever_std: Union[float, Sequence[float]] = 0.1
    lever_rw: float = 0.0
    smoother_iterations: int = 0
    smoother_robust_k: Optional[float] = 3.0

    #: old names of the detector settings -> their names (:mod:`fusion.standstill`)
    ALIASES = EKF_ALIASES

    @classmethod
    def from_dict(cls, d: Optional[dict], **over) -> "EkfOptions":
        """Options from an ``ekf:`` mapping: the one generic loader
        (:func:`fusion.config.build_options`; a bad key or value is an
        :class:`~fusion.errors.OptionError` naming it and the nearest known names)."""
        return build_options((cls,), d, "ekf", **over)[0]


@dataclass
class Measurements:
    """Merged measurement epochs for the filter loop (NaN: absent).

    ``pos_e`` antenna ECEF position with NED std ``pos_std``; ``vel_n`` antenna NED velocity
    with std; ``hgt`` IMU ellipsoidal height with std.
    """
    t: np.ndarray
    pos_e: np.ndarray
    pos_std: np.ndarray
    vel_n: np.ndarray
    vel_std: np.ndarray
    hgt: np.ndarray
    hgt_std: np.ndarray

    @classmethod
    def empty(cls) -> "Measurements":
        z3 = np.zeros((0, 3))
        return cls(np.zeros(0), z3, z3, z3, z3, np.zeros(0), np.zeros(0))

    @classmethod
    def build(cls, gnss: Optional[GnssData] = None, heights=None, velocities=None, use_gnss_vel: bool = True,
              tol: float = 1e-6) -> "Measurements":
        """Merge GNSS fixes, ``heights = (t, h, std)`` and ``velocities = (t, v_n (K,3), std (K,3))``
        (e.g. a reference navigator's velocity for transfer alignment) into one epoch list."""
        ts = []
        if gnss is not None and len(gnss):
            ts.append(np.asarray(gnss.t, float))
        if heights is not None:
            ts.append(np.asarray(heights[0], float))
        if velocities is not None:
            ts.append(np.asarray(velocities[0], float))
        if not ts:
            return cls.empty()
        allt = np.unique(np.round(np.concatenate(ts) / tol) * tol)
        m = len(allt)
        nan3 = np.full((m, 3), np.nan)
        me = cls(allt, nan3.copy(), nan3.copy(), nan3.copy(), nan3.copy(), np.full(m, np.nan), np.full(m, np.nan))

        def idx(tt):
            return np.clip(np.searchsorted(allt, np.round(np.asarray(tt, float) / tol) * tol - tol / 2), 0, m - 1)

        if gnss is not None and len(gnss):
            i = idx(gnss.t)
            me.pos_e[i] = earth.geodetic_to_ecef(gnss.lat, gnss.lon, gnss.h).reshape(-1, 3)
            me.pos_std[i] = np.asarray(gnss.pos_std, float)
            if use_gnss_vel and gnss.vel_n is not None:
                me.vel_n[i] = gnss.vel_n
                me.vel_std[i] = gnss.vel_std if gnss.vel_std is not None else 0.05
        if heights is not None:
            i = idx(heights[0])
            me.hgt[i] = heights[1]
            me.hgt_std[i] = np.broadcast_to(np.asarray(heights[2], float), np.shape(heights[1]))
        if velocities is not None:
            i = idx(velocities[0])
            me.vel_n[i] = velocities[1]
            me.vel_std[i] = np.broadcast_to(np.asarray(velocities[2], float), np.shape(velocities[1]))
        return me


def chi2_quantile(prob: float, dof: int) -> float:
    """Chi-square quantile for 1 to 3 degrees of freedom (bisection on the closed-form CDF;
    keeps scipy out of the filter's imports)."""
    if dof not in (1, 2, 3):
        raise ValueError("dof must be 1, 2 or 3")
    if dof == 2:
        return -2.0 * math.log1p(-prob)

    def cdf(x):
        c = math.erf(math.sqrt(x / 2.0))
        return c if dof == 1 else c - math.sqrt(2.0 * x / math.pi) * math.exp(-x / 2.0)

    lo, hi = 0.0, 1.0
    while cdf(hi) < prob:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if cdf(mid) < prob else (lo, mid)
    return 0.5 * (lo + hi)


def outage_keep(t, t0: float, length: float, period: float) -> np.ndarray:
    """The GNSS epochs kept under OB_GINS's outage rule (complement of
    :func:`fusion.gnssprep.outage_mask`: epochs T0+kP ... T0+kP+L-1 are dropped)."""
    return ~outage_mask(t, t0, length, period)


def _noise_vectors(noise: ImuNoise):
    tau = float(noise.corr_time)
    gm = np.isfinite(tau) and tau > 0
    q = lambda s: (2.0 * np.asarray(s, float) ** 2 / tau) if gm else np.zeros(3)  # noqa: E731
    qgm = np.concatenate([q(noise.gb_std), q(noise.ab_std), q(noise.gs_std), q(noise.as_std)])
    taus = np.full(4, tau if gm else np.inf)
    arw2 = np.broadcast_to(np.asarray(noise.arw, float) ** 2, (3,)).copy()
    vrw2 = np.broadcast_to(np.asarray(noise.vrw, float) ** 2, (3,)).copy()
    return arw2, vrw2, qgm, taus


def _odometer_params(odo) -> dict:
    """The loop's odometer fields (:class:`fusion.ekf.loop.Params`) of
    :class:`fusion.odometer.OdometerOptions` ``odo`` (None: off)."""
    on = odo is not None and odo.active
    return dict(odo_use=bool(on and odo.use_odometer), nhc=bool(on and odo.nhc),
                odo_std=float(odo.std) if on else 1.0, nhc_std=np.asarray(odo.nhc_std if on else (1.0, 1.0), float),
                odo_scale_std=float(odo.scale_std) if on else 0.0, odo_dt=float(odo.dt) if on else 1.0,
                odo_lever=np.ascontiguousarray(odo.lever if on else np.zeros(3), float),
                odo_Rvb=np.ascontiguousarray(odo.R_vb if on else np.eye(3), float))


def initial_covariance(init: InitialState) -> np.ndarray:
    """``P0``: NED position/velocity/attitude variances rotated to ECEF, sensor errors diagonal."""
    R_en = earth.rot_ne(init.lat, init.lon).T
    P = np.zeros((NX, NX))
    for o, s in ((0, init.pos_std), (3, init.vel_std), (6, init.att_std)):
        s = np.broadcast_to(np.asarray(s, float), (3,))
        P[o:o + 3, o:o + 3] = R_en @ np.diag(s ** 2) @ R_en.T
    for o, s in ((9, init.gb_std), (12, init.ab_std), (15, init.gs_std), (18, init.as_std)):
        P[o:o + 3, o:o + 3] = np.diag(np.broadcast_to(np.asarray(s, float), (3,)) ** 2)
    return P


@dataclass
class EkfResult:
    """Forward-filter output.

    IMU rate (samples after the start): ``t``, ``p_e``, ``v_e``, ``q_eb``. Covariance rate:
    ``cov_t``, ``cov_std`` (21: NED std of position, velocity, attitude; std of gyro bias,
    accel bias, gyro scale, accel scale; 24 with ``estimate_lever``: then the lever-arm std
    [m], body x y z), ``cov_x`` (12: the sensor-error estimates; 15 with ``estimate_lever``:
    then the lever-arm estimate [m]; see :attr:`lever`, :attr:`lever_std`).
    ``counts``: accepted / rejected measurements per kind. ``nodes``: smoother nodes
    (``None`` unless ``store_nodes``). ``mech``: the mechanization.
    """
    t: np.ndarray
    p_e: np.ndarray
    v_e: np.ndarray
    q_eb: np.ndarray
    cov_t: np.ndarray
    cov_std: np.ndarray
    cov_x: np.ndarray
    accepted: dict
    rejected: dict
    mech: object
    nodes: Optional[dict] = None
    week: int = 0
    smoothed: Optional[object] = None
    meta: dict = field(default_factory=dict)

    @property
    def lever(self) -> Optional[np.ndarray]:
        """Lever-arm estimate (covariance rate, (K, 3) [m], body) with ``estimate_lever``, else None."""
        return self.cov_x[:, 12:15] if self.cov_x.shape[1] > 12 else None

    @property
    def lever_std(self) -> Optional[np.ndarray]:
        """Lever-arm std (covariance rate, (K, 3) [m]) with ``estimate_lever``, else None."""
        return self.cov_std[:, IL:IL + NL] if self.cov_std.shape[1] > NX else None

    @property
    def n_rejected(self) -> int:
        return int(sum(self.rejected.values()))

    def nav(self):
        """lat, lon, h, v_n (N, 3), euler (N, 3) at IMU rate."""
        return StrapdownOutputs(self.t, self.p_e, self.v_e, self.q_eb, self.mech).nav()

    def trajectory(self, with_std: bool = True) -> Trajectory:
        """IMU-rate :class:`Trajectory`; std and sensor errors held from the covariance rate
        (left out with ``with_std=False``)."""
        lat, lon, h, v_n, eul = self.nav()
        if not with_std:
            return Trajectory(self.t, lat, lon, h, v_n, eul, week=self.week,
                              meta=dict(source="ekf", accepted=self.accepted, rejected=self.rejected))
        i = np.clip(np.searchsorted(self.cov_t, self.t - 1e-9), 0, len(self.cov_t) - 1)
        s, x = self.cov_std[i], self.cov_x[i]
        return Trajectory(self.t, lat, lon, h, v_n, eul, week=self.week, pos_std=s[:, 0:3], vel_std=s[:, 3:6],
                          att_std=s[:, 6:9], gyro_bias=x[:, 0:3], accel_bias=x[:, 3:6], gyro_scale=x[:, 6:9],
                          accel_scale=x[:, 9:12],
                          meta=dict(source="ekf", accepted=self.accepted, rejected=self.rejected, **self.meta))


def standstill_flags(imu: ImuData, imu_w: ImuData, noise: ImuNoise, o: "EkfOptions", static=None) -> np.ndarray:
    """Per-sample standstill flags of the processed window ``imu_w`` of ``imu``: ``static``
    as given (for the window, or for the whole record, then cut to the window), else the
    IMU-variance detector of :mod:`fusion.standstill` at the ``standstill_*`` options (none
    with ``zupt`` off)."""
    n = len(imu_w.t)
    if static is None:
        if not o.zupt:
            return np.zeros(n, bool)
        acc_thr, gyr_thr = noise_thresholds(noise.arw, noise.vrw, imu_w.rate, o.standstill_factor,
                                            o.standstill_acc_std, o.standstill_gyro_std)
        return detect_standstill(imu_w, o.standstill_window, acc_thr, gyr_thr)
    if len(static) == len(imu) and len(static) != n:
        k_first = int(np.searchsorted(imu.t, imu_w.t[0]))
        static = static[k_first:k_first + n]
    return np.asarray(static, bool)


def run_ekf(imu: ImuData, init: InitialState, noise: ImuNoise, meas: Optional[Measurements] = None,
            lever=(0.0, 0.0, 0.0), options: Optional[EkfOptions] = None, t_end: float = np.inf,
            store_nodes: bool = False, static: Optional[np.ndarray] = None, odometer=None) -> EkfResult:
    """Run the forward filter over the IMU samples in ``(init.t, t_end]``.

    Parameters
    ----------
    imu : IMU increments (raw: the filter compensates its bias and scale estimates).
    init : initial state and standard deviations.
    noise : IMU stochastic model (ARW, VRW, Gauss-Markov sigmas and correlation time).
    meas : merged measurement epochs (:meth:`Measurements.build`); None: none.
    lever : GNSS antenna lever arm in the body frame [m] (the initial estimate with
        ``options.estimate_lever``; the final one is ``result.meta["lever"]``).
    options : :class:`EkfOptions`.
    store_nodes : keep what the RTS smoother needs (:func:`fusion.ekf.rts.rts_smooth`).
    static : optional standstill flags per IMU sample, for the processed window or for all
        of ``imu`` (default: :func:`detect_standstill`).
    odometer : :class:`fusion.odometer.OdometerOptions`: the odometer speed of ``imu``
        (``imu.odometer``) and / or the non-holonomic constraints as measurements
        (:func:`fusion.ekf.measurements.vehicle_velocity`); None: neither.
    """
    o = options or EkfOptions()
    meas = meas or Measurements.empty()
    t_all = np.asarray(imu.t, float)
    k0 = int(np.searchsorted(t_all, init.t + 1e-9, side="left"))
    k1 = int(np.searchsorted(t_all, t_end + 1e-9, side="right"))
    if k1 <= k0:
        raise ValueError(f"no IMU samples in ({init.t}, {t_end}]")
    # samples ending after the start (the first one may start before it: partial interval)
    imu_w = imu.slice(t_all[k0] - 0.5 * (t_all[k0] - (t_all[k0 - 1] if k0 > 0 else imu.t0)), t_all[k1 - 1])
    t = np.ascontiguousarray(imu_w.t, float)
    dt = np.ascontiguousarray(imu_w.dt, float)
    dth = np.ascontiguousarray(imu_w.dtheta, float)
    dvl = np.ascontiguousarray(imu_w.dvel, float)
    n = len(t)
    cov_every = int(o.cov_every) if o.cov_every is not None else max(1, int(round(o.cov_dt * imu_w.rate)))
    if cov_every < 1:
        raise ValueError("cov_every must be >= 1")

    st = StrapdownState.from_nav(init.t, init.lat, init.lon, init.h, init.v_n, init.euler,
                                 earth_model=o.earth_model, gravity_model=o.gravity_model,
                                 omega_e=o.omega_e, corrections=o.corrections)
    omega, gk, gprm, hk, hprm = st.mech.kernel_args()
    arw2, vrw2, qgm, taus = _noise_vectors(noise)

    static = standstill_flags(imu, imu_w, noise, o, static)
    if len(static) != n:
        raise ValueError(f"static flags: need {n} (the window) or {len(imu)} (all samples), got {len(static)}")
    static = np.ascontiguousarray(static, bool)

    p = np.array(st.p_e, float)
    v = np.array(st.v_e, float)
    q = np.array(st.q_eb, float)
    xs = np.concatenate([np.broadcast_to(np.asarray(a, float), (3,)) for a in
                         (init.gyro_bias, init.accel_bias, init.gyro_scale, init.accel_scale)])
    P = initial_covariance(init)
    lev = np.array(lever, float).reshape(3)        # a copy: estimated in place with estimate_lever
    if o.estimate_lever:
        P0 = P
        P = np.zeros((NX + NL, NX + NL))
        P[:NX, :NX] = P0
        P[IL:IL + NL, IL:IL + NL] = np.diag(np.broadcast_to(np.asarray(o.lever_std, float), (NL,)) ** 2)
    nx = P.shape[0]
    nxs = 12 + nx - NX                             # sensor errors (+ lever arm) in cov_x / node_x

    gates = np.zeros(3)
    if o.gate_prob and o.gate_prob > 0:
        gates[:] = [chi2_quantile(o.gate_prob, m) for m in (1, 2, 3)]
    prm = _L.Params(
        omega=float(omega), gk=int(gk), gprm=np.ascontiguousarray(gprm, float), hk=int(hk),
        hprm=np.ascontiguousarray(hprm, float), level=int(_sd.CORRECTIONS[st.mech.corrections]),
        gravity_gradient=o.earth_model != "flat",
        ncov=cov_every, arw2=arw2, vrw2=vrw2, qgm=qgm, taus=taus, qlev=float(o.lever_rw) ** 2,
        gates=gates, max_reject=int(o.max_reject),
        zupt=bool(o.zupt), zaru=bool(o.zaru), zupt_window=max(1, int(round(o.standstill_window * imu_w.rate))),
        zupt_vmax=float(o.zupt_vmax), zupt_dvmax=float(o.zupt_dvmax), rot_gate=chi2_quantile(o.zupt_rot_prob, 3),
        zupt_dt=float(o.zupt_dt), zupt_std=float(o.zupt_std), zaru_std=float(o.zaru_std),
        arw_mean=float(np.mean(arw2)), fej=bool(o.standstill_fej), fej_angle=float(o.fej_angle),
        fej_sigmas=float(o.fej_sigmas), store_nodes=bool(store_nodes), node_dt=float(o.node_dt), tol=1e-7,
        **_odometer_params(odometer))

    out_p = np.full((n, 3), np.nan)
    out_v = np.full((n, 3), np.nan)
    out_q = np.full((n, 4), np.nan)
    m_ep = len(meas.t)
    ncs_max = n // cov_every + 2 * m_ep + 4
    cov_t = np.empty(ncs_max)
    cov_std = np.empty((ncs_max, nx))
    cov_x = np.empty((ncs_max, nxs))
    if store_nodes:
        span = float(t[-1] - init.t)
        n_static = int(np.count_nonzero(static)) / imu_w.rate if o.zupt else 0.0
        nseg = int(np.count_nonzero(np.diff(static.astype(np.int8)) == 1)) + 1
        nn_max = int(span / o.node_dt) + m_ep + int(n_static / max(o.zupt_dt, 1e-3)) + nseg + 16
        if odometer is not None and odometer.active:
            nn_max += int(span / max(odometer.dt, cov_every / imu_w.rate)) + 2
    else:
        nn_max = 0
    nodes_out = _L.Nodes(np.empty(nn_max), np.empty((nn_max, nx, nx)), np.empty((nn_max, nx, nx)),
                         np.empty((nn_max, nx, nx)), np.empty((nn_max, nx)), np.empty((nn_max, nxs)))
    out = _L.Outputs(out_p, out_v, out_q, cov_t, cov_std, cov_x, np.zeros((2, _L.NK), np.int64))
    c = np.ascontiguousarray
    odo = np.full(n, np.nan) if imu_w.odometer is None else c(imu_w.odometer, float)
    if odometer is not None and odometer.scale:
        odo = odo / (1.0 + odometer.scale)           # a calibrated scale error (fusion.odometer.calibrate)
    smp = _L.Samples(t, dt, dth, dvl, static, odo)
    ep = _L.Epochs(c(meas.t, float), c(meas.pos_e, float), c(meas.pos_std, float), c(meas.vel_n, float),
                   c(meas.vel_std, float), c(meas.hgt, float), c(meas.hgt_std, float))
    x = _L.Nominal(p, v, q, xs, lev, P)
    ncs, nnodes = _L.filter_loop(smp, ep, float(init.t), x, prm, out, nodes_out)
    counts = out.counts
    keep = t > init.t + 1e-7
    nodes = None
    if store_nodes and nnodes > 0:
        nodes = {k: a[:nnodes] for k, a in nodes_out._asdict().items()}
    res = EkfResult(t[keep], out_p[keep], out_v[keep], out_q[keep], cov_t[:ncs], cov_std[:ncs], cov_x[:ncs],
                    dict(zip(KINDS, counts[0].tolist())), dict(zip(KINDS, counts[1].tolist())), st.mech, nodes,
                    meta=dict(static_samples=int(np.count_nonzero(static)), final_P=P.copy()))
    if o.estimate_lever:
        res.meta["lever"] = lev.copy()
    if store_nodes and nnodes < 0:
        res.meta["smoother"] = "node overflow"
    return res
