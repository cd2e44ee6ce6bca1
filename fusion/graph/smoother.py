"""One graph builder, three estimators: batch Levenberg-Marquardt, iSAM2 and an
incremental fixed-lag smoother, navigating in ECEF on the rotating Earth.

:class:`GraphProblem` turns a :class:`~fusion.types.Flight` and a
:class:`~fusion.config.Config` (any object with its attribute names) into keyframes
(every ``keyframe_dt`` plus every GNSS epoch), rotating-Earth preintegrated IMU factors
(:mod:`fusion.graph.preintegration`) and the factors of :mod:`fusion.graph.factors`.
:func:`smooth` runs one estimator and returns a full-rate
:class:`~fusion.types.Trajectory`: every IMU epoch is predicted from its keyframe's
optimized state and bias through the same model as the IMU factor (numba,
:func:`fusion.graph._kernels.full_rate_output`).

Estimators
----------
``batch``      all factors, Levenberg-Marquardt from a dead-reckoning guess reset to the
               GNSS fixes; then gravity is re-centred on the solved midpoints and LM resumed.
``isam2``      one ``ISAM2.update`` per keyframe (QR factorization); the causal estimate
               of each new keyframe is recorded (``meta["causal"]``); output from the
               final (smoothed) estimate unless ``options.output == "causal"``.
``fixed_lag``  ``IncrementalFixedLagSmoother`` (lag ``options.lag`` s, QR); each keyframe's
               last estimate inside the window is its fixed-lag smoothed value.

Scale factors
-------------
With ``options.scale_states`` the accelerometer and gyro scale-factor errors (the 21
states of the EKF, :mod:`fusion.ekf.model`) are variables ``S(m)``, one per
``options.scale_block`` seconds (piecewise constant, a random walk or, with ``options.scale_model="gauss_markov"``, the
EKF's first-order Gauss-Markov step between blocks;
:meth:`GraphProblem.scale_key`), and the IMU factor's bias ``B(k)`` is the *effective*
bias ``E_k = b_k + D_k S`` of segment ``k`` (``D_k`` = diag of its mean measured specific
force and angular rate; :func:`fusion.graph.factors.effective_bias_between`). ``KeyframeStates.bias`` holds ``E``,
``KeyframeStates.scale`` the scales; the full-rate output compensates every sample with the
bias proper ``b_k = E_k - D_k S_k`` and its own rate times ``S_k``.

An ``IndeterminantLinearSystemException`` (a ``RuntimeError`` naming the variable) is
caught: a weak prior is put on that variable, the system relinearized, the event logged
in ``meta["recoveries"]``, and the run goes on.
"""
from __future__ import annotations

import logging
import time
from types import SimpleNamespace
from dataclasses import dataclass

import gtsam
import numpy as np

from fusion import earth
from fusion.attitude import euler_to_dcm
from fusion.errors import OptionError
from fusion.graph import _kernels
from fusion.graph import factors as F
from fusion.graph.factors import B, S, V, X
from fusion.graph.growth import extend_problem
from fusion.graph.isam import is_indeterminant, offending_key
from fusion.graph.marginals import batch_std
from fusion.graph.odometry import add_vehicle_velocity_factors
from fusion.graph.preintegration import (ImuModel, Preintegrator, bias_of, build_stream, gm_random_walk_psd,
                                         keyframe_times, scale_blocks, segment_mean_rates)
from fusion.standstill import flags_from_intervals, imu_still_intervals
from fusion.types import Trajectory

log = logging.getLogger(__name__)

ESTIMATORS = ("batch", "isam2", "fixed_lag")
#: floor on the scale-factor random-walk density [1/s] (a Gauss-Markov time of infinity
#: would make the scale chain rigid: 1e-18 is 1e-9 per sqrt(s), 0.06 ppm per hour)
SCALE_RW_FLOOR = 1e-18
#: floor on the initial scale-factor sigma [-] (a zero sigma would be a hard constraint)
SCALE_STD_FLOOR = 1e-9
#: the scale-factor processes of ``GraphOptions.scale_model``
SCALE_MODELS = ("random_walk", "gauss_markov")


@dataclass
class GraphOptions:
    """Knobs of the graph estimators (SI units)."""
    keyframe_dt: float = 1.0              #: keyframe spacing without GNSS [s]
    earth_rotation: bool | None = None    #: None: from ``config.earth_model`` ("rotating" -> True)
    use_gnss_velocity: bool = True        #: GNSS velocity factors when the data has velocity
    robust: str | None = "huber"          #: M-estimator on GNSS factors (huber, cauchy, tukey, None)
    robust_k: float = 1.345               #: its threshold, in sigmas
    gnss_pos_std_min: float = 1e-3        #: floor on the GNSS position sigmas [m]
    gnss_vel_std_min: float = 1e-3        #: floor on the GNSS velocity sigmas [m/s]
    zupt_sigma: float = 0.01              #: zero-velocity sigma [m/s]
    zaru_sigma: float | None = None       #: zero-rate factor sigma [rad/s] (None: ARW / sqrt(T))
    #: zero angular rate at rest: "pose" (default) the standstill pose factor's rotation sigma
    #: becomes ``zero_rate_pose_sigma * T``, so the IMU factor itself states "gyro - bias =
    #: Earth rate in body" with the attitude a variable (gyrocompassing, built-in C++ factors,
    #: gyro noise counted once); "factor" an extra zero-rate factor on pose and bias
    #: (:func:`~fusion.graph.factors.zero_rate_attitude_factor`, Python, slow); "bias" a prior
    #: on the gyro bias with the Earth rate projected by the attitude at build time (freezes
    #: that heading: wrong when the guess is off)
    zero_rate: str = "pose"
    zero_rate_pose_sigma: float = 1e-6    #: [rad/s] attitude wobble allowed at rest (the EKF's zaru_std)
    standstill_sigmas: tuple = (1e-5, 1e-3)  #: pose-between sigmas at rest (rad, m); None: off
    lm_max_iterations: int = 100
    batch_method: str = "lm"              #: batch optimizer: Levenberg-Marquardt ("lm") or Gauss-Newton ("gn")
    #: batch linear solver: "MULTIFRONTAL_QR", "MULTIFRONTAL_CHOLESKY" or "auto" (QR when the
    #: graph has standstill pose factors, whose small heading curvature Cholesky squares;
    #: else Cholesky; docs/graph_options.md)
    linear_solver: str = "auto"
    lm_relative_tol: float = 1e-4         #: stop when the cost falls by less, relatively ...
    #: ... or absolutely (GTSAM's cost is chi2 / 2: 0.5 is a chi2 change of 1)
    lm_absolute_tol: float = 0.5
    refine_gravity: bool = True           #: batch: re-centre gravity on the solution, resume LM ...
    refine_gravity_tol: float = 1e-6      #: ... when it moved by more than this [m/s^2] (1e-6: 5e-7 m in 1 s)
    refine_method: str = "gn"             #: ... with Gauss-Newton ("gn") or LM ("lm") ...
    refine_iterations: int | None = 1     #: ... for at most this many iterations (None: to convergence)
    #: iSAM2 / fixed lag: relinearize a variable when its update exceeds this, one number for
    #: every component, or per quantity ``{"rotation": rad, "position": m, "velocity": m/s,
    #: "accel_bias": m/s^2, "gyro_bias": rad/s, "scale": -}`` (missing ones: 0.01), or "auto":
    #: positions from a tenth of the median GNSS position sigma (at least 0.1 mm), the rest
    #: 0.01 — a linearization point within a fraction of the measurement noise
    relinearize_threshold: float | dict | str = "auto"
    relinearize_skip: int = 1
    #: iSAM2: look for variables to relinearize only in the cliques an update touches, not in
    #: the whole tree (the full check grows with the graph). None: on for iSAM2, off for the
    #: fixed lag (its window is small: no gain)
    partial_relinearization_check: bool | None = None
    lag: float = 10.0                     #: fixed-lag window [s]
    output: str = "final"                 #: online estimators: "final" or "causal" trajectory
    #: keyframe standard deviations (fusion.graph.marginals); None: on for the batch (one pass
    #: over the keyframe chain, a failure there only logged), off for the online estimators
    marginals: bool | None = None
    preint_method: str = "auto"           #: "loop", "numba" (no Earth rotation only) or "auto"
    #: IMU samples merged into one GTSAM integration step (exact rotation and velocity
    #: composition; :func:`~fusion.graph._kernels.combine_pieces`): the per-call pybind cost
    #: (~1 us) is what the preintegration spends. 1: every sample; None: as many as fit in
    #: ``preint_step`` (200 Hz: 4; below 75 Hz: 1)
    preint_combine: int | None = None
    preint_step: float = 0.02             #: [s] longest merged step of ``preint_combine=None``
    compensate: bool = True               #: coning / sculling compensation of the increments
    #: without scale-factor states (``scale_states`` off): count the config's scale sigmas
    #: (``noise.gs_std``, ``noise.as_std``) as extra white noise per segment
    #: (:func:`~fusion.graph.preintegration.scale_noise_mats`); the default for logs, a
    #: trade-off on the simulated drives (docs/graph_options.md)
    scale_noise: bool = False
    #: accelerometer and gyro scale-factor states ``S(k)`` (see the module docstring): prior
    #: from the config's ``init_accel_scale``/``init_gyro_scale`` and their std, random walk
    #: ``2 sigma^2 / tau`` from ``noise.as_std``/``noise.gs_std`` and ``noise.corr_time`` (the
    #: EKF's Gauss-Markov model). None: on for the online estimators (isam2, fixed_lag) when
    #: the config has nonzero scale sigmas, off for the batch. Independent of ``scale_noise``
    #: (both on: the white noise also covers what the scale states do not model, e.g.
    #: misalignment). Measured effects: docs/graph_options.md, docs/benchmarks.md
    scale_states: bool | None = None
    #: one scale variable per block of this length [s] (piecewise constant, the random walk
    #: between blocks: the scales move over hours). <= 0: one per keyframe
    scale_block: float = 60.0
    #: the scales' process between blocks: "random_walk" (density ``2 sigma^2 / tau``, the
    #: short-interval limit; the variance grows without bound) or "gauss_markov" (the EKF's
    #: first-order Gauss-Markov step ``S_j = exp(-dt / tau) S_i + w``,
    #: ``var(w) = sigma^2 (1 - exp(-2 dt / tau))``: with the prior at ``sigma`` every block's
    #: scale stays inside its sigma; :func:`~fusion.graph.factors.scale_gauss_markov`)
    scale_model: str = "random_walk"
    #: barometric heights of the set-up (``flight.heights``) as height factors, one per
    #: keyframe, and the GNSS vertical sigma widened as the EKF's
    #: (:meth:`GraphProblem._height_tables`)
    use_heights: bool = True
    height_max_gap: float = 1.0           #: [s] longest baro gap interpolated across
    #: online estimators: zero-velocity factors on standstills that no GNSS can confirm (in
    #: outages), as the EKF's ZUPT: IMU moving-variance detector (the EKF's thresholds), and,
    #: since a vibration-free vehicle cruising straight is as quiet, only while the keyframe's
    #: own prediction is slow (< ``causal_zupt_vmax``) and steady (velocity change since the
    #: previous keyframe's estimate < ``causal_zupt_dvmax``): the EKF's zupt_vmax / zupt_dvmax
    causal_zupt: bool = True
    causal_zupt_vmax: float = 0.5         #: [m/s]
    causal_zupt_dvmax: float = 0.02       #: [m/s]
    max_recoveries: int = 20
    #: fixed lag: nothing is marginalized until the newest keyframe's yaw sigma is below this
    #: [rad] (None: off) or ``hold_max`` [s] have passed (:class:`_MarginalizationHold`)
    hold_yaw_std: float | None = np.radians(2.0)
    hold_max: float = 120.0
    #: online estimators: a chi-square test of each GNSS position fix against the prediction
    #: (:class:`_ConsistencyMonitor`); after ``reset_count`` consecutive fixes beyond the
    #: ``1 - reset_prob`` quantile of chi2(3) the estimator restarts from the fix
    #: (re-anchoring; None: no test)
    reset_prob: float | None = 1e-4
    reset_count: int = 5


@dataclass
class KeyframeStates:
    """Estimates at the keyframes: ``t`` (K,), ``R_eb`` (K,3,3), ``p_e``, ``v_e`` (K,3),
    ``bias`` (K,6) accelerometer then gyro (with scale states the effective bias of the
    keyframe's segment, the one its IMU factor uses); optional ``scale`` (K,6) scale-factor
    errors [-] (accelerometer, gyro), NED std ``pos_std``, ``vel_std``, ``att_std`` (K,3)
    and ``scale_std`` (K,6) (``options.marginals``)."""
    t: np.ndarray
    R_eb: np.ndarray
    p_e: np.ndarray
    v_e: np.ndarray
    bias: np.ndarray
    pos_std: np.ndarray | None = None
    vel_std: np.ndarray | None = None
    att_std: np.ndarray | None = None
    scale: np.ndarray | None = None
    scale_std: np.ndarray | None = None

    @classmethod
    def empty(cls, t, scale: bool = False):
        K = len(t)
        return cls(np.asarray(t, float), np.tile(np.eye(3), (K, 1, 1)), np.zeros((K, 3)), np.zeros((K, 3)),
                   np.zeros((K, 6)), scale=np.zeros((K, 6)) if scale else None)

    def set_from(self, k: int, pose: gtsam.Pose3, vel, bias: gtsam.imuBias.ConstantBias, scale=None):
        self.R_eb[k] = pose.rotation().matrix()
        self.p_e[k] = pose.translation()
        self.v_e[k] = vel
        self.bias[k] = bias.vector()
        if scale is not None:
            self.scale[k] = scale

    def copy_from(self, other: "KeyframeStates", k: int):
        """Keyframe ``k``'s pose, velocity, bias (and scale) from ``other``."""
        self.R_eb[k], self.p_e[k], self.v_e[k], self.bias[k] = other.R_eb[k], other.p_e[k], other.v_e[k], other.bias[k]
        if self.scale is not None:
            self.scale[k] = other.scale[k]

    def pose(self, k):
        return gtsam.Pose3(gtsam.Rot3(self.R_eb[k]), self.p_e[k])


def _cfg(config, name, default=None):
    return getattr(config, name, default) if config is not None else default


class GraphProblem:
    """Keyframes, preintegration and factors of one run (the shared graph builder).

    Parameters
    ----------
    flight : :class:`~fusion.types.Flight` (IMU increments, GNSS fixes, standstills).
    config : a :class:`~fusion.config.Config`-like object: ``init_pos`` (lat, lon, h of
        the IMU), ``init_vel`` (NED), ``init_att`` (roll, pitch, yaw), their ``*_std``,
        ``init_gyro_bias``, ``init_accel_bias`` and their std, ``noise``
        (:class:`~fusion.config.ImuNoise`), ``antlever``, ``start_time``, ``end_time``,
        ``gravity_model``, ``earth_model``.
    options : :class:`GraphOptions`.
    estimator : the estimator the problem is for ("batch", "isam2", "fixed_lag"): it picks
        the default of ``options.scale_states``.
    init : the :class:`~fusion.types.InitialState` to start from (default: the config's
        ``init_*``).
    """

    def __init__(self, flight, config, options: GraphOptions | None = None, estimator: str = "batch",
                 init=None):
        self.options = opt = options or GraphOptions()
        if opt.scale_model not in SCALE_MODELS:
            raise OptionError("graph.scale_model", f"{opt.scale_model!r} is not one of {', '.join(SCALE_MODELS)}")
        self.flight, self.config = flight, config
        imu = flight.imu
        t0 = max(float(_cfg(config, "start_time", imu.t0) or imu.t0), float(imu.t0))
        t1 = min(float(_cfg(config, "end_time", np.inf)), float(imu.t[-1]))
        if not t1 > t0:
            raise ValueError(f"empty processing window [{t0}, {t1}]")
        self.gravity_model = _cfg(config, "gravity_model", "wgs84") or "wgs84"
        er = opt.earth_rotation
        if er is None:
            er = (_cfg(config, "earth_model", "rotating") or "rotating") == "rotating"
        self.earth_rotation = bool(er)
        lever = _cfg(config, "antlever", None)
        if lever is None:
            lever = flight.meta.get("antlever", np.zeros(3))
        self.lever = np.asarray(lever, float)

        # GNSS in the window, ECEF
        g = flight.gnss
        if g is not None and len(g):
            sel = (g.t >= t0) & (g.t <= t1) & np.isfinite(g.lat) & np.isfinite(g.lon) & np.isfinite(g.h)
            g = g.select(sel)
        self.gnss = g if g is not None and len(g) else None
        gt = None if self.gnss is None else self.gnss.t
        kf = keyframe_times(t0, t1, gt, opt.keyframe_dt)
        self.stream, self.kf_index, self.kf_t = build_stream(imu, kf, compensate=opt.compensate)
        self.K = len(self.kf_t)
        self.model = ImuModel.from_noise(config.noise)
        self.scale_states = self._use_scale_states(config, estimator)
        if opt.scale_noise:
            self.model = self.model.with_scale_noise(config.noise)
        self._init_state(config, init)
        method = opt.preint_method
        if method == "auto":
            method = "loop" if self.earth_rotation else "numba"
        self.pre = Preintegrator(self.stream, self.kf_index, self.model, self.earth_rotation, self.gravity_model,
                                 p_start=self.p0, method=method, combine=self._combine(opt))
        self.pims: list = [None] * (self.K - 1)
        #: extra factors per keyframe index (e.g. :func:`fusion.graph.factors.height_factor`),
        #: added with the keyframe's own factors
        self.extra_factors: dict = {}
        odo = _cfg(config, "odometer", None)              # odometer / NHC (fusion.graph.odometry)
        if odo is not None and odo.active:
            add_vehicle_velocity_factors(self, odo)
        self._gnss_tables()
        self._height_tables()
        self._standstill_tables(flight.zupt)
        self.zupt_candidate = self._unconfirmed_standstills() if opt.causal_zupt else np.zeros(self.K, bool)
        if self.scale_states:
            self._scale_tables(config)

    def _use_scale_states(self, config, estimator) -> bool:
        """``options.scale_states``, or when None: an online ``estimator`` and a config with
        a nonzero scale sigma (``noise.gs_std``, ``noise.as_std`` or the initial ones)."""
        flag = self.options.scale_states
        if flag is not None:
            return bool(flag)
        if estimator == "batch":
            return False
        n = config.noise
        sig = [n.gs_std, n.as_std, _cfg(config, "init_gyro_scale_std", 0.0), _cfg(config, "init_accel_scale_std", 0.0)]
        return bool(any(np.any(np.asarray(x, float) > 0) for x in sig))

    def _scale_tables(self, c):
        """Scale-factor prior, random-walk density and the per-keyframe mean measured rates
        ``D`` (K, 6): specific force then angular rate, averaged (dt-weighted) over the
        keyframe's segment; the last keyframe takes its predecessor's."""
        n = c.noise
        self.scale0 = np.r_[np.broadcast_to(np.asarray(_cfg(c, "init_accel_scale", 0.0), float), (3,)),
                            np.broadcast_to(np.asarray(_cfg(c, "init_gyro_scale", 0.0), float), (3,))]
        std0 = np.r_[np.broadcast_to(np.asarray(_cfg(c, "init_accel_scale_std", n.as_std), float), (3,)),
                     np.broadcast_to(np.asarray(_cfg(c, "init_gyro_scale_std", n.gs_std), float), (3,))]
        self.scale_std0 = np.maximum(std0, SCALE_STD_FLOOR)
        self.scale_sigma = np.r_[np.broadcast_to(np.asarray(n.as_std, float), (3,)),
                                 np.broadcast_to(np.asarray(n.gs_std, float), (3,))]
        self.scale_tau = float(n.corr_time)
        q = gm_random_walk_psd(self.scale_sigma, self.scale_tau)
        self.scale_psd = np.maximum(q, SCALE_RW_FLOOR)
        D = np.zeros((self.K, 6))
        if self.K > 1:
            D[:-1] = segment_mean_rates(self.stream, self.kf_index, self.pre.T)
            D[-1] = D[-2]
        self.D = D
        #: the scale block of each keyframe, and the first keyframe of each block
        self.scale_of, self.scale_first = scale_blocks(self.kf_t, self.options.scale_block)

    def relinearize_threshold(self):
        """``options.relinearize_threshold`` with "auto" resolved (see :class:`GraphOptions`)."""
        th = self.options.relinearize_threshold
        if isinstance(th, str):
            if th != "auto":
                raise ValueError(f"relinearize_threshold must be a number, a mapping or 'auto', got {th!r}")
            pos = 0.01
            if self.gnss is not None and len(self.gnss):
                ps = np.asarray(self.gnss.pos_std, float)
                ps = ps[np.all(np.isfinite(ps), axis=1)]
                if len(ps):
                    pos = max(0.1 * float(np.median(np.min(ps, axis=1))), 1e-4)
            return {"position": pos}
        return th

    def scale_step_factor(self, key_i, key_j, dt: float):
        """The scales' process from ``key_i`` to ``key_j``, ``dt`` seconds later
        (``options.scale_model``): random walk or Gauss-Markov step."""
        if self.options.scale_model == "gauss_markov":
            phi, std = F.gauss_markov_step(self.scale_sigma, self.scale_tau, dt, SCALE_RW_FLOOR)
            return F.scale_gauss_markov(key_i, key_j, phi, std)
        return F.scale_between(key_i, key_j, np.sqrt(self.scale_psd * dt))

    def scale_key(self, k: int):
        """The scale variable of keyframe ``k`` (its block's)."""
        return S(int(self.scale_of[k]))

    def effective_bias(self, k: int, bias, scale) -> np.ndarray:
        """``E_k = b + D_k s``: the bias of segment ``k``'s IMU factor for the bias proper
        ``b`` and the scale errors ``s`` (both (6,), accelerometer then gyro)."""
        return np.asarray(bias, float) + self.D[k] * np.asarray(scale, float)

    # --- set-up ---------------------------------------------------------------------
    def _combine(self, opt) -> int:
        if opt.preint_combine is not None:
            return int(opt.preint_combine)
        h = float(np.median(self.stream.dt)) if len(self.stream) else 1.0
        return max(1, int(np.floor(opt.preint_step / h + 1e-6)))

    def _init_state(self, c, init=None):
        """Prior of keyframe 0: ``init`` (an :class:`~fusion.types.InitialState`), else the
        config's ``init_*`` (bias sigmas default to the noise model's)."""
        if init is None:
            p = np.asarray(c.init_pos, float)
            init = SimpleNamespace(lat=p[0], lon=p[1], h=p[2], euler=c.init_att, v_n=c.init_vel,
                                   att_std=c.init_att_std, pos_std=c.init_pos_std, vel_std=c.init_vel_std,
                                   accel_bias=c.init_accel_bias, gyro_bias=c.init_gyro_bias,
                                   ab_std=_cfg(c, "init_accel_bias_std", c.noise.ab_std),
                                   gb_std=_cfg(c, "init_gyro_bias_std", c.noise.gb_std))
        self._init_from(init)

    def _init_from(self, s):
        """Prior of keyframe 0 from an :class:`~fusion.types.InitialState`."""
        lat, lon, h = float(s.lat), float(s.lon), float(s.h)
        R_ne = earth.rot_ne(lat, lon)
        self.R0 = R_ne.T @ euler_to_dcm(*np.asarray(s.euler, float))
        self.p0 = earth.geodetic_to_ecef(lat, lon, h)
        self.v0 = R_ne.T @ np.asarray(s.v_n, float)
        self.lat0, self.lon0 = lat, lon
        self.bias0 = np.r_[np.asarray(s.accel_bias, float), np.asarray(s.gyro_bias, float)]
        self.att_std0 = np.maximum(np.asarray(s.att_std, float), 1e-6)
        self.pos_std0 = np.maximum(np.asarray(s.pos_std, float), 1e-4)
        self.vel_std0 = np.maximum(np.asarray(s.vel_std, float), 1e-5)
        bstd = np.r_[np.asarray(s.ab_std, float), np.asarray(s.gb_std, float)]
        self.bias_std0 = np.maximum(bstd, np.r_[np.full(3, 1e-6), np.full(3, 1e-9)])

    def _gnss_tables(self):
        K, opt = self.K, self.options
        self.gnss_at = np.full(K, -1)
        if self.gnss is None:
            self.p_ant = self.cov_ant = self.v_ant = None
            return
        g = self.gnss
        k = np.searchsorted(self.kf_t, g.t)
        k = np.clip(k, 0, K - 1)
        dt_med = float(np.median(self.stream.dt))
        for j in (k, np.maximum(k - 1, 0)):
            ok = np.abs(self.kf_t[j] - g.t) <= 1e-3 * dt_med + 1e-9
            self.gnss_at[j[ok]] = np.nonzero(ok)[0]
        self.p_ant = earth.geodetic_to_ecef(g.lat, g.lon, g.h)
        R_ne = earth.rot_ne(g.lat, g.lon)
        ps = np.maximum(np.asarray(g.pos_std, float), opt.gnss_pos_std_min)
        self.cov_ant = np.einsum("nji,nj,njk->nik", R_ne, ps ** 2, R_ne)
        self.v_ant = None
        if opt.use_gnss_velocity and g.vel_n is not None:
            self.v_ant = np.einsum("nji,nj->ni", R_ne, g.vel_n)
            self.vel_std = np.maximum(np.asarray(g.vel_std, float), opt.gnss_vel_std_min)

    def _height_tables(self):
        """Barometric heights (``flight.heights``: ``(t, h, std)``, the set-up's baro with its
        offset to GNSS removed) as one height per keyframe, linearly interpolated at the
        keyframe time between two baro samples at most ``height_max_gap`` apart: ``h_at``
        (K,) and ``h_std`` (K,), NaN where none. With heights the GNSS vertical sigma is
        floored at ``flight.meta["gnss_down_std_with_heights"]`` (the EKF's measurement
        model, :func:`fusion.ekf.run.ekf_measurements`): the receivers' heights wander by
        tens of metres, and one 3-D GNSS factor with a vertical residual of several sigmas
        is down-weighted whole by the robust loss, horizontal part included. The height
        factors carry the GNSS factors' M-estimator (``options.robust``): the EKF gates its
        height updates (chi-square), and a baro's slow errors (TestLog2's ArduPlane: up to
        25 m against the fixes) must not pull the attitude as a Gaussian would."""
        K, opt = self.K, self.options
        self.h_at = np.full(K, np.nan)
        self.h_std = np.full(K, np.nan)
        hs = getattr(self.flight, "heights", None)
        if hs is None or not opt.use_heights:
            return
        tb, hb, sb = (np.asarray(x, float) for x in hs)
        if len(tb) < 2:
            return
        j = np.clip(np.searchsorted(tb, self.kf_t), 1, len(tb) - 1)
        t0, t1 = tb[j - 1], tb[j]
        ok = (self.kf_t >= t0) & (self.kf_t <= t1) & (t1 - t0 <= opt.height_max_gap)
        w = np.where(t1 > t0, (self.kf_t - t0) / np.maximum(t1 - t0, 1e-12), 0.0)
        self.h_at[ok] = ((1 - w) * hb[j - 1] + w * hb[j])[ok]
        self.h_std[ok] = np.maximum(sb[j - 1], sb[j])[ok]
        # the factor's horizontal point: the fix nearest in time (curvature error d^2 / 2R:
        # 12 mm for d = 400 m, 20 s at 20 m/s), else the initial position
        self.h_lat = np.full(K, self.lat0)
        self.h_lon = np.full(K, self.lon0)
        if self.gnss is not None:
            gt = np.asarray(self.gnss.t, float)
            i = np.clip(np.searchsorted(gt, self.kf_t), 1, max(len(gt) - 1, 1)) if len(gt) > 1 else np.zeros(K, int)
            if len(gt) > 1:
                i = np.where(np.abs(gt[i - 1] - self.kf_t) < np.abs(gt[i] - self.kf_t), i - 1, i)
            self.h_lat, self.h_lon = np.asarray(self.gnss.lat, float)[i], np.asarray(self.gnss.lon, float)[i]
        down = self.flight.meta.get("gnss_down_std_with_heights")
        if down and self.gnss is not None and ok.any():
            g = self.gnss
            ps = np.maximum(np.asarray(g.pos_std, float), opt.gnss_pos_std_min)
            ps[:, 2] = np.maximum(ps[:, 2], float(down))
            R_ne = earth.rot_ne(g.lat, g.lon)
            self.cov_ant = np.einsum("nji,nj,njk->nik", R_ne, ps ** 2, R_ne)

    def _standstill_tables(self, zupt):
        K = self.K
        self.static = np.zeros(K, bool)
        self.seg_static = np.zeros(max(K - 1, 0), bool)
        if zupt is None or len(zupt) == 0:
            return
        z = np.asarray(zupt, float).reshape(-1, 2)
        for a, b in z:
            inside = (self.kf_t >= a) & (self.kf_t <= b)
            self.static |= inside
            self.seg_static |= inside[:-1] & inside[1:]

    def _unconfirmed_standstills(self, slack: float = 1.0):
        """(K,) keyframes that the IMU moving-variance detector (the EKF's thresholds) flags
        as at rest, that are not already standstills, and that have no GNSS epoch within
        ``slack`` [s] (outages): candidates of the online estimators' gated ZUPT."""
        imu = self.flight.imu
        if len(imu.t) < 2:
            return np.zeros(self.K, bool)
        # the IMU-only rest intervals of the standstill stage (fusion.pipeline.load), or found here
        still = self.flight.still
        if still is None:
            still = imu_still_intervals(imu, self.config.noise)
        t = np.asarray(imu.t, float)
        i = np.clip(np.searchsorted(t, self.kf_t - 1e-9), 0, len(t) - 1)
        cand = flags_from_intervals(t[i], still) & ~self.static
        if self.gnss is not None:
            g = np.asarray(self.gnss.t, float)
            j = np.clip(np.searchsorted(g, self.kf_t), 1, len(g) - 1) if len(g) > 1 else np.zeros(self.K, int)
            near = np.minimum(np.abs(g[j] - self.kf_t), np.abs(g[j - 1] - self.kf_t)) if len(g) > 1 \
                else np.abs(g[0] - self.kf_t)
            cand &= near > slack
        cand[0] = False
        return cand

    def extend(self, imu, t_end: float, gnss=None, src_offset: int = 0, zupt_candidate=None) -> int:
        """Append keyframes up to ``t_end`` (stream pieces, preintegration inputs, GNSS rows):
        :func:`fusion.graph.growth.extend_problem`. Returns the number of keyframes added."""
        return extend_problem(self, imu, t_end, gnss, src_offset, zupt_candidate)

    # --- pieces ------------------------------------------------------------------
    def make_pim(self, s: int, p_i, v_i, bias_hat):
        """Preintegrate segment ``s`` seen from ``p_i, v_i`` (gravity midpoint)."""
        pim, _ = self.pre.segment(s, p_i, v_i, bias_hat)
        self.pims[s] = pim
        return pim

    def gravity_of(self, s: int) -> np.ndarray:
        return np.asarray(self.pre.params[s].n_gravity, float).ravel()

    def w_eb_b(self, k: int, R_eb, bias):
        """Body rate over the Earth at keyframe ``k``: gyro of the sample ending there,
        minus the gyro bias, minus the Earth rate in body axes."""
        i = max(int(self.kf_index[k]) - 1, 0)
        return self.stream.gyr[i] - np.asarray(bias, float)[3:] - np.asarray(R_eb).T @ earth.W_IE_E

    def factors_at(self, k: int, R_eb, bias):
        """Factors that complete keyframe ``k`` (IMU factor of segment ``k-1`` included).

        ``R_eb``, ``bias``: current estimates at ``k`` (lever-arm velocity, zero rate).
        Returns (list of factors, {clock key: 0.0}).
        """
        opt = self.options
        out, extra = [], {}
        if k == 0:
            pose0 = gtsam.Pose3(gtsam.Rot3(self.R0), self.p0)
            out.append(F.pose_prior(X(0), pose0, self.lat0, self.lon0, self.att_std0, self.pos_std0))
            out.append(F.velocity_prior(V(0), self.v0, self.lat0, self.lon0, self.vel_std0))
            if self.scale_states:
                out.append(F.effective_bias_prior(B(0), self.scale_key(0), self.D[0], self.bias0, self.bias_std0))
                out.append(F.scale_prior(self.scale_key(0), self.scale0, self.scale_std0))
            else:
                out.append(F.bias_prior(B(0), self.bias0, self.bias_std0))
        else:
            s = k - 1
            T = self.pre.T[s]
            out.append(F.imu_factor(s, k, self.pims[s]))
            if self.scale_states:
                ss, sk = self.scale_key(s), self.scale_key(k)
                out.append(F.effective_bias_between(B(s), B(k), ss, sk, self.D[s], self.D[k],
                                                    self.model.bias_sigmas(T)))
                if ss != sk:
                    # random walk from this block's first keyframe to the next one's
                    j0 = int(np.searchsorted(self.scale_of, self.scale_of[s]))
                    dt_blk = max(float(self.kf_t[k] - self.kf_t[j0]), T)
                    out.append(self.scale_step_factor(ss, sk, dt_blk))
            else:
                out.append(F.bias_between(B(s), B(k), self.model.bias_sigmas(T)))
            if self.seg_static[s]:
                i0, i1 = self.kf_index[s], self.kf_index[k]
                mode = opt.zero_rate
                if opt.standstill_sigmas is not None:
                    s_rot, s_pos = opt.standstill_sigmas
                    if mode == "pose":
                        s_rot = min(s_rot, opt.zero_rate_pose_sigma * T)
                    out.append(F.standstill_pose_factor(X(s), X(k), s_rot, s_pos))
                if mode in ("factor", "bias") or (mode == "pose" and opt.standstill_sigmas is None):
                    sig = opt.zaru_sigma
                    if sig is None:
                        sig = float(np.sqrt(np.max(self.model.gyro_psd) / max(T, 1e-3)))
                    mean_gyro = np.average(self.stream.gyr[i0:i1], axis=0, weights=self.stream.dt[i0:i1])
                    if mode == "bias":
                        out.append(F.zero_rate_factor(B(s), mean_gyro, R_eb, sig))
                    else:
                        out.append(F.zero_rate_attitude_factor(X(s), B(s), mean_gyro, sig))
        if self.static[k]:
            out.append(F.zero_velocity_factor(V(k), opt.zupt_sigma))
        j = self.gnss_at[k]
        if j >= 0:
            out.append(F.gnss_position_factor(X(k), self.p_ant[j], self.cov_ant[j], self.lever, opt.robust,
                                              opt.robust_k))
            if self.v_ant is not None and np.all(np.isfinite(self.v_ant[j])):
                g = self.gnss
                fs, ck = F.gnss_velocity_factors(X(k), V(k), int(j), self.v_ant[j], self.p_ant[j], g.lat[j],
                                                 g.lon[j], self.vel_std[j], self.lever, self.w_eb_b(k, R_eb, bias),
                                                 opt.robust, opt.robust_k)
                out.extend(fs)
                extra.update({c: 0.0 for c in ck})
        if np.isfinite(self.h_at[k]):
            out.append(F.height_factor(X(k), self.h_lat[k], self.h_lon[k], self.h_at[k], self.h_std[k],
                                       robust_kind=opt.robust, k=opt.robust_k))
        out.extend(self.extra_factors.get(k, ()))
        return out, extra

    def dead_reckoning(self):
        """Initial keyframe states: the IMU from the initial state, position (and velocity)
        reset to the GNSS fixes; velocity from GNSS velocity or from position differences."""
        K = self.K
        reset_p = np.full((K, 3), np.nan)
        reset_v = np.full((K, 3), np.nan)
        ks = np.nonzero(self.gnss_at >= 0)[0]
        if len(ks):
            j = self.gnss_at[ks]
            reset_p[ks] = self.p_ant[j]
            if self.v_ant is not None:
                reset_v[ks] = self.v_ant[j]
            elif len(ks) > 2:
                t = self.kf_t[ks]
                p = self.p_ant[j]
                vd = np.gradient(p, t, axis=0)
                gap = np.minimum(np.diff(t, prepend=-np.inf), np.diff(t, append=np.inf))
                ok = gap <= 2.5 * self.options.keyframe_dt
                reset_v[ks[ok]] = vd[ok]
        reset_p[0] = np.nan
        reset_v[0] = np.nan
        g0 = self.pre.g_rough if self.pre.g_rough is not None else np.zeros(3)
        st = self.stream
        Rs, ps, vs, gs = _kernels.dead_reckon(self.R0, self.p0, self.v0, self.bias0, self.kf_index, st.acc, st.gyr,
                                              st.dt, earth.W_IE_E, self.earth_rotation, g0, reset_p, reset_v,
                                              self.lever, _kernels.GRAVITY_CODES[self.gravity_model])
        est = KeyframeStates(self.kf_t.copy(), Rs, ps, vs, np.tile(self.bias0, (K, 1)))
        if self.scale_states:
            est.scale = np.tile(self.scale0, (K, 1))
            est.bias = est.bias + self.D * est.scale
        return est

    def values_at(self, k: int, est: KeyframeStates, extra=None, into: gtsam.Values | None = None) -> gtsam.Values:
        """Initial values of keyframe ``k`` (and the ``extra`` scalars), into ``into`` if given."""
        vals = gtsam.Values() if into is None else into
        vals.insert(X(k), est.pose(k))
        vals.insert(V(k), est.v_e[k])
        vals.insert(B(k), bias_of(est.bias[k]))
        if self.scale_states and self.scale_first[k]:
            vals.insert(self.scale_key(k), np.asarray(est.scale[k], float))
        for key, val in (extra or {}).items():
            vals.insert(key, val)
        return vals

    # --- output -----------------------------------------------------------------
    def trajectory(self, est: KeyframeStates, meta=None, segments=None) -> Trajectory:
        """Full-rate trajectory predicted from the keyframe estimates (one fused numba pass:
        prediction, geodetic position, NED velocity, Euler angles); ``segments=(j0, j1)``:
        only the epochs of segments ``j0 .. j1-1`` (each predicted from its first keyframe,
        so the parts of consecutive ranges concatenate to the whole: the fixed lag's
        smoothed output written as its keyframes leave the window)."""
        st = self.stream
        j0, j1 = (0, self.K - 1) if segments is None else (int(segments[0]), int(segments[1]))
        ks = slice(j0, j1 + 1)
        grav = np.array([self.gravity_of(s) for s in range(j0, j1)]) if j1 > j0 else np.zeros((0, 3))
        if self.scale_states and est.scale is not None:
            # each sample compensated with the bias proper and its own rate times the scale
            scale = np.ascontiguousarray(est.scale[ks], float)
            bias = est.bias[ks] - self.D[ks] * scale
        else:
            scale, bias = np.zeros_like(est.bias[ks]), est.bias[ks]
        lat, lon, h, v_n, eul, seg = _kernels.full_rate_output(
            est.R_eb[ks], est.p_e[ks], est.v_e[ks], np.ascontiguousarray(bias), scale, self.kf_index[ks], grav,
            st.acc, st.gyr, st.dt, st.is_end, earth.W_IE_E, self.earth_rotation)
        b = bias[seg]
        seg = seg + j0
        if segments is None:
            t = st.t[st.is_end]
        else:
            a, z = int(self.kf_index[j0]), int(self.kf_index[j1])
            t = st.t[a:z][st.is_end[a:z]]
        traj = Trajectory(t, lat, lon, h, v_n, eul, week=int(self.flight.meta.get("gps_week", self.flight.meta.get("week", 0)) or 0),
                          gyro_bias=b[:, 3:], accel_bias=b[:, :3], meta=dict(meta or {}))
        if self.scale_states and est.scale is not None:
            traj.gyro_scale, traj.accel_scale = est.scale[seg, 3:], est.scale[seg, :3]
        if est.pos_std is not None:
            traj.pos_std, traj.vel_std, traj.att_std = est.pos_std[seg], est.vel_std[seg], est.att_std[seg]
        traj.meta["keyframes"] = est
        return traj


# --- recovery from indeterminant systems ---------------------------------------------
def _read_states(problem: GraphProblem, values, est: KeyframeStates, ks=None):
    sc = problem.scale_states
    for k in (range(problem.K) if ks is None else ks):
        est.set_from(k, values.atPose3(X(k)), values.atVector(V(k)), values.atConstantBias(B(k)),
                     values.atVector(problem.scale_key(k)) if sc else None)
    return est


# --- batch -------------------------------------------------------------------------
def _lm(graph, values, problem, stats, method: str = "lm", max_iterations: int | None = None):
    """Levenberg-Marquardt (or Gauss-Newton, ``method="gn"``) with the weak-prior recovery."""
    opt = problem.options
    if method == "lm":
        params, cls = gtsam.LevenbergMarquardtParams(), gtsam.LevenbergMarquardtOptimizer
    else:
        params, cls = gtsam.GaussNewtonParams(), gtsam.GaussNewtonOptimizer
    solver = opt.linear_solver
    if solver == "auto":
        stiff = bool(np.any(getattr(problem, "seg_static", ()))) and opt.standstill_sigmas is not None
        solver = "MULTIFRONTAL_QR" if stiff else "MULTIFRONTAL_CHOLESKY"
    if solver:
        params.setLinearSolverType(solver)
    stats["linear_solver"] = solver
    params.setMaxIterations(opt.lm_max_iterations if max_iterations is None else int(max_iterations))
    params.setRelativeErrorTol(opt.lm_relative_tol)
    params.setAbsoluteErrorTol(opt.lm_absolute_tol)
    last = None
    for attempt in range(opt.max_recoveries + 1):
        try:
            lm = cls(graph, values, params)
            result = lm.optimize()
            stats["iterations"] = stats.get("iterations", 0) + lm.iterations()
            return result
        except RuntimeError as err:
            if not is_indeterminant(err) or attempt == opt.max_recoveries:
                raise
            key = offending_key(err)
            name = gtsam.DefaultKeyFormatter(key) if key is not None else "?"
            stats.setdefault("recoveries", []).append(name)
            if method != "lm":
                # an undamped step through a poorly conditioned system: take damped ones
                log.warning("indeterminant system near %s in a Gauss-Newton step: Levenberg-Marquardt instead", name)
                return _lm(graph, values, problem, stats, "lm", max_iterations)
            if key == last and solver != "MULTIFRONTAL_QR":
                # a weak prior did not help: the normal equations are too poorly conditioned
                log.warning("indeterminant system near %s again: QR instead of %s", name, solver)
                solver = "MULTIFRONTAL_QR"
                params.setLinearSolverType(solver)
                stats["linear_solver"] = solver
                continue
            log.warning("indeterminant system near %s: weak prior added", name)
            if key is None:
                raise
            graph.add(F.weak_prior(key, values))
            last = key


def solve_batch(problem: GraphProblem, stats: dict) -> KeyframeStates:
    """Batch LM over all keyframes; returns the keyframe estimates."""
    t = time.perf_counter()
    est = problem.dead_reckoning()
    stats["t_guess"] = time.perf_counter() - t
    t = time.perf_counter()
    problem.pims = problem.pre.all_segments(est.p_e, est.v_e, problem.bias0)
    stats["t_preintegrate"] = time.perf_counter() - t
    t = time.perf_counter()
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for k in range(problem.K):
        fs, extra = problem.factors_at(k, est.R_eb[k], est.bias[k])
        for f in fs:
            graph.add(f)
        problem.values_at(k, est, extra, into=values)
    stats["t_build"] = time.perf_counter() - t
    stats["factors"] = graph.size()
    t = time.perf_counter()
    stats["error_initial"] = graph.error(values)
    result = _lm(graph, values, problem, stats, method=problem.options.batch_method)
    est = _read_states(problem, result, est)
    opt_refine_tol = problem.options.refine_gravity_tol
    if problem.options.refine_gravity and problem.earth_rotation and problem.K > 1:
        g_new = problem.pre.gravity(est.p_e[:-1], est.v_e[:-1], problem.pre.T)
        g_old = np.array([problem.gravity_of(s) for s in range(problem.K - 1)])
        stats["gravity_change_max"] = float(np.abs(g_new - g_old).max())
        if stats["gravity_change_max"] > opt_refine_tol:
            for s in range(problem.K - 1):
                problem.pre.set_gravity(s, g_new[s])
            # the shift is small and smooth: Gauss-Newton steps from the LM solution
            result = _lm(graph, result, problem, stats, method=problem.options.refine_method,
                         max_iterations=problem.options.refine_iterations)
            est = _read_states(problem, result, est)
    stats["error_final"] = graph.error(result)
    stats["t_solve"] = time.perf_counter() - t
    problem.pre.release_steps()
    if problem.options.marginals is not False:     # None (default) or True: the keyframe sigmas
        batch_std(problem, graph, result, est, stats, required=problem.options.marginals is True)
    return est


# --- online: iSAM2 and fixed lag ---------------------------------------------------------
# --- entry point -----------------------------------------------------------------------
def release_heap():
    """Hand freed C++ heap back to the OS (glibc ``malloc_trim``; no-op elsewhere).

    GTSAM's factors, PIMs and eliminations are many small allocations: freed, they stay in
    the process (~80 MB on a 1 h 200 Hz run) while the full-rate output then maps fresh
    pages for its arrays.
    """
    try:
        import ctypes
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def solve_graph(flight, config, options: GraphOptions | None = None, estimator: str = "batch",
           problem: GraphProblem | None = None, consume: bool = False) -> Trajectory:
    """Estimate the trajectory of ``flight`` with a GTSAM factor graph.

    Parameters
    ----------
    flight : :class:`~fusion.types.Flight`; config : :class:`~fusion.config.Config`-like
        (initial state, IMU noise, lever arm, window); options : :class:`GraphOptions`;
    estimator : "batch", "isam2" or "fixed_lag"; problem : a prepared
        :class:`GraphProblem` (e.g. with ``extra_factors``) instead of building one (its
        ``scale_states`` as resolved for the estimator it was built for);
    consume : drop ``flight.imu`` once the problem holds its own copy of the samples (the
        IMU stream): lower peak memory, and the caller's ``flight`` loses its IMU.

    Returns
    -------
    Trajectory at every IMU epoch of the window (IMU position, NED velocity, Euler
    angles, biases; scale factors with scale states). ``meta``: ``estimator``, ``keyframes``
    (:class:`KeyframeStates`), ``stats`` (timings [s], iterations, factor count, recoveries), and for the online
    estimators ``causal`` (the estimate each keyframe had when it was newest).
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r}; choose one of {ESTIMATORS}")
    t_all = time.perf_counter()
    stats: dict = {}
    t = time.perf_counter()
    if problem is None:
        problem = GraphProblem(flight, config, options, estimator=estimator)
    if consume:
        flight.imu = None
    stats["t_setup"] = time.perf_counter() - t
    stats["keyframes"] = problem.K
    stats["imu_samples"] = len(problem.stream)
    if estimator == "batch":
        est = solve_batch(problem, stats)
    else:
        from fusion.graph.online import run_online
        est = run_online(problem, stats, fixed_lag=(estimator == "fixed_lag"))
    release_heap()
    causal = stats.pop("causal", None)
    if causal is not None and problem.options.output == "causal":
        est, causal = causal, est
    t = time.perf_counter()
    traj = problem.trajectory(est, dict(estimator=estimator, stats=stats))
    stats["t_output"] = time.perf_counter() - t
    if causal is not None:
        traj.meta["causal" if problem.options.output != "causal" else "final"] = causal
    if estimator == "fixed_lag":
        from fusion.graph.online import smoothed_output
        traj.meta["smoothed"] = smoothed_output(problem, est if problem.options.output != "causal" else causal)
    stats["t_total"] = time.perf_counter() - t_all
    return traj
