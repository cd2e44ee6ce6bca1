"""Rotating-Earth IMU preintegration for GTSAM, navigating in ECEF (memo fig. 9).

GTSAM's "navigation frame" is ECEF here. Each keyframe interval gets a fresh
``gtsam.PreintegrationParams`` with

* ``omegaCoriolis = w_ie`` (``earth.W_IE_E``): GTSAM 4.3 then predicts exactly in the
  inertial frame that coincides with ECEF at the keyframe (Coriolis and centrifugal
  terms included), memo fig. 9 / eq. (4);
* ``n_gravity`` = the *gravitation* (mass attraction, ``earth.gravitation_ecef``) at the
  predicted midpoint ``p_i + v_i T / 2``: normal gravity would count the centrifugal term
  twice. Gravitation varies along the path while ``n_gravity`` is constant per factor;
  the midpoint halves that error (~1.4e-5 m per 1 s at 100 m/s);
* noise densities ``ARW^2``, ``VRW^2`` (continuous time; GTSAM divides by ``dt``) and a
  small integration covariance.

The params object is never shared between segments: a PIM keeps a pointer to its params
(and the IMU factor a copy of the PIM). :meth:`Preintegrator.set_gravity` rewrites a
segment's ``n_gravity`` on purpose, to re-centre gravity on a solved trajectory.

``earth_rotation=False`` gives the "rough" model for comparison: no Earth rate, and one
constant normal-gravity vector (the local down at the start point) for the whole run.

Bias model. The Gauss-Markov bias of ``ImuNoise`` (sigma ``s``, correlation time ``tau``)
is modelled between keyframes as a random walk of density ``q = 2 s^2 / tau``: the
short-interval increment variance of the GM process (``q T`` for ``T << tau``), whose
steady state is ``s^2``. The mean reversion ``exp(-T/tau)`` is dropped (``T = 1 s`` and
``tau`` of 100 s or more: a factor within 1 %).

Speed. The IMU gives increments; GTSAM wants rates: ``integrateMeasurement(dvel/dt,
dtheta/dt, dt)`` (accelerometer first), once per sample: ~1.05 us per call, nearly all
of it the pybind11 call itself (a trivial wrapped method costs the same). The 4.3 wheel
wraps no constructor that takes a preintegrated state (only
``PreintegratedAhrsMeasurements`` has one) and no batch ``integrateMeasurements``; the
ways in that remain were measured (``scripts/bench_graph_preint.py``): GTSAM's own C++
loop ``ScenarioRunner.integrate`` over a ``DiscreteScenario`` is slower (its dict
arguments cost more than the calls they save), and deserialization rebuilds the params
*without* ``omegaCoriolis`` and costs ~150 us per PIM. So the rotating model calls GTSAM
once per step with everything else hoisted out of the loop, and a step holds up to 20 ms of
samples (``combine``; :func:`_kernels.combine_pieces` composes their compensated rotation
and velocity increments exactly: a quarter of the calls at 200 Hz, errors < 1e-5 m on the
i2Nav drives); the non-rotating ("rough") model may use a numba replica of GTSAM's
preintegration handed over through the archive (:func:`pim_from_arrays`), equal to
GTSAM's own integration to ~1e-16 (tests). Increments are coning/sculling compensated
first (:func:`compensate_increments`), which GTSAM's constant-rate update needs.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np

from fusion import earth
from fusion.graph import _kernels

#: noise floors keeping GTSAM's covariances positive definite for perfect sensors
ARW_FLOOR = 3e-7        # rad/sqrt(s)
VRW_FLOOR = 1e-5        # m/s/sqrt(s)
#: floors on the bias random-walk densities, per sensor: (m/s^2)^2/s and (rad/s)^2/s. They
#: must stay far below real sensors': a navigation-grade gyro (A15: 0.027 deg/h, tau 4 h)
#: has 2.4e-18 (rad/s)^2/s; the former shared floor of 1e-14 let its bias wander 65 times
#: faster than the model (0.16 instead of 0.0025 deg/h over 60 s): the causal gyro-bias
#: errors reached 0.1-0.3 deg/h and the A15 outage end errors 0.40 / 0.80 m (0.29 / 0.77 now).
BIAS_RW_FLOOR_ACC = 1e-16    # 1e-8 m/s^2 per sqrt(s) (1e-3 mGal)
BIAS_RW_FLOOR_GYRO = 1e-22   # 1e-11 rad/s per sqrt(s) (2e-6 deg/h)
BIAS_RW_FLOOR = BIAS_RW_FLOOR_ACC  # (back-compatible name)
INTEGRATION_PSD = 1e-12  # m^2/s, GTSAM integrationCovariance


def gm_random_walk_psd(sigma, tau):
    """Random-walk density ``2 sigma^2 / tau`` equivalent to a first-order Gauss-Markov
    process over intervals short against ``tau``; ``0`` for ``tau`` <= 0 or infinite."""
    sigma = np.asarray(sigma, float)
    if not np.isfinite(tau) or tau <= 0:
        return np.zeros_like(sigma)
    return 2.0 * sigma ** 2 / tau


@dataclass
class ImuModel:
    """Continuous-time IMU noise for the factor graph (SI).

    acc_psd [(m/s^2)^2 s], gyro_psd [rad^2/s]: white-noise densities (VRW^2, ARW^2);
    acc_bias_psd [(m/s^2)^2/s], gyro_bias_psd [(rad/s)^2/s]: bias random-walk densities;
    integration_psd [m^2/s]: GTSAM's integration covariance.
    """
    acc_psd: np.ndarray
    gyro_psd: np.ndarray
    acc_bias_psd: np.ndarray
    gyro_bias_psd: np.ndarray
    integration_psd: float = INTEGRATION_PSD
    #: scale-factor sigmas [-] (3,) the graph has no states for, counted as noise per segment
    #: (:func:`scale_noise_mats`); None: none
    acc_scale_std: np.ndarray | None = None
    gyro_scale_std: np.ndarray | None = None

    @classmethod
    def from_noise(cls, noise) -> "ImuModel":
        """From :class:`fusion.config.ImuNoise` (ARW, VRW, Gauss-Markov bias sigma and tau)."""
        arw = np.maximum(np.broadcast_to(np.asarray(noise.arw, float), (3,)), ARW_FLOOR)
        vrw = np.maximum(np.broadcast_to(np.asarray(noise.vrw, float), (3,)), VRW_FLOOR)
        qa = np.maximum(gm_random_walk_psd(np.broadcast_to(noise.ab_std, (3,)), noise.corr_time), BIAS_RW_FLOOR_ACC)
        qg = np.maximum(gm_random_walk_psd(np.broadcast_to(noise.gb_std, (3,)), noise.corr_time), BIAS_RW_FLOOR_GYRO)
        return cls(vrw ** 2, arw ** 2, qa, qg)

    def with_scale_noise(self, noise) -> "ImuModel":
        """This model with the scale-factor sigmas of ``noise`` (``as_std``, ``gs_std``)."""
        import dataclasses
        return dataclasses.replace(self, acc_scale_std=np.broadcast_to(np.asarray(noise.as_std, float), (3,)).copy(),
                                   gyro_scale_std=np.broadcast_to(np.asarray(noise.gs_std, float), (3,)).copy())

    def bias_sigmas(self, T: float) -> np.ndarray:
        """(6,) sigmas of the bias change over ``T`` seconds: accelerometer, then gyro."""
        return np.sqrt(np.concatenate([self.acc_bias_psd, self.gyro_bias_psd]) * T)


@dataclass
class ImuStream:
    """IMU samples as rates, cut at the keyframe times.

    ``t`` end time, ``dt`` length, ``acc = dvel/dt``, ``gyr = dtheta/dt`` of each piece;
    ``src`` the original sample index; ``is_end`` true where the piece ends where its
    original sample ends (the full-rate output epochs).
    """
    t: np.ndarray
    dt: np.ndarray
    acc: np.ndarray
    gyr: np.ndarray
    src: np.ndarray
    is_end: np.ndarray
    _rows: tuple = field(default=None, repr=False)

    def __len__(self):
        return len(self.t)

    def rows(self):
        """Row views and Python floats for the per-sample GTSAM call (built once)."""
        if self._rows is None:
            self._rows = (list(self.acc), list(self.gyr), self.dt.tolist())
        return self._rows


def keyframe_times(t_start: float, t_end: float, gnss_t=None, keyframe_dt: float = 1.0,
                   min_gap: float | None = None) -> np.ndarray:
    """Keyframe times: the GNSS epochs in ``(t_start, t_end]`` plus a grid on whole
    multiples of ``keyframe_dt`` (absolute time), without grid points closer than
    ``min_gap`` (default ``keyframe_dt / 4``) to a GNSS epoch; always ``t_start`` and ``t_end``."""
    min_gap = keyframe_dt / 4 if min_gap is None else min_gap
    grid = np.arange(np.floor(t_start / keyframe_dt) + 1, np.ceil(t_end / keyframe_dt)) * keyframe_dt
    grid = grid[(grid > t_start + min_gap) & (grid < t_end - min_gap)]
    g = np.zeros(0) if gnss_t is None else np.asarray(gnss_t, float)
    g = g[(g > t_start) & (g <= t_end)]
    if len(g):
        k = np.searchsorted(g, grid)
        near = np.minimum(np.abs(grid - g[np.clip(k, 0, len(g) - 1)]), np.abs(grid - g[np.clip(k - 1, 0, len(g) - 1)]))
        grid = grid[near >= min_gap]
    kf = np.unique(np.concatenate([[t_start], grid, g, [t_end]]))
    # drop GNSS epochs closer than 1 ms to a neighbour (keep the earlier)
    keep = np.concatenate([[True], np.diff(kf) > 1e-3])
    keep[-1] = True
    if len(kf) > 2 and kf[-1] - kf[-2] <= 1e-3:
        keep[-2] = False
    return kf[keep]


def compensate_increments(dtheta, dvel):
    """Two-sample coning and sculling compensation of IMU increments (Savage; as in
    KF-GINS): ``dv + dth x dv / 2 + (dth_prev x dv + dv_prev x dth) / 12`` and
    ``dth + dth_prev x dth / 12``.

    GTSAM integrates each sample with constant rates and rotates the velocity increment
    with the attitude at the sample start; an increment ``dvel`` however is the integral
    over a rotating body. Fed the compensated increments, GTSAM's per-sample update is
    the second-order strapdown algorithm: on the simulated drives the 1 s prediction
    error falls from 1e-3 m/s to 1e-6 m/s. (Reference version; :func:`build_stream` uses
    the numba kernel ``_kernels.stream_rates``.)
    """
    dth = np.asarray(dtheta, float)
    dv = np.asarray(dvel, float)
    dth_p = np.vstack([np.zeros((1, 3)), dth[:-1]])
    dv_p = np.vstack([np.zeros((1, 3)), dv[:-1]])
    dv_c = dv + 0.5 * np.cross(dth, dv) + (np.cross(dth_p, dv) + np.cross(dv_p, dth)) / 12.0
    dth_c = dth + np.cross(dth_p, dth) / 12.0
    return dth_c, dv_c


def build_stream(imu, kf_times, snap_tol: float | None = None, compensate: bool = True):
    """Cut the IMU samples at the keyframe times.

    Samples ending within ``snap_tol`` (default 1e-4 of the median interval) of a keyframe
    time are not cut, the keyframe moves to the sample end; a sample straddling a
    keyframe is split in two with its rates kept (GTSAM's constant-rate assumption).
    Samples before ``kf_times[0]`` or after ``kf_times[-1]`` are dropped. ``compensate``:
    apply :func:`compensate_increments` first (the rates are then those of the
    compensated increments).

    Returns
    -------
    stream : :class:`ImuStream`; kf_index : (K,) stream index where each keyframe starts
    its segment (segment ``s`` is ``kf_index[s]:kf_index[s+1]``); kf_t : (K,) keyframe
    times after snapping.
    """
    t_end = np.asarray(imu.t, float)
    dt0 = imu.dt
    if np.any(dt0 <= 0):
        raise ValueError("IMU sample times must increase")
    tol = 1e-4 * float(np.median(dt0)) if snap_tol is None else snap_tol
    edges = np.concatenate([[t_end[0] - dt0[0]], t_end])
    kf = np.asarray(kf_times, float)
    j = np.clip(np.searchsorted(edges, kf), 1, len(edges) - 1)
    left, right = edges[j - 1], edges[j]
    kf = np.where(np.abs(kf - left) <= tol, left, np.where(np.abs(kf - right) <= tol, right, kf))
    kf = np.unique(kf)
    if kf[0] < edges[0] or kf[-1] > edges[-1]:
        raise ValueError(f"keyframes [{kf[0]}, {kf[-1]}] outside the IMU data [{edges[0]}, {edges[-1]}]")
    bounds = np.union1d(edges, kf)
    bounds = bounds[(bounds >= kf[0]) & (bounds <= kf[-1])]
    piece_end = bounds[1:]
    src = np.searchsorted(t_end, piece_end, side="left")
    dt = np.diff(bounds)
    _, _, acc, gyr = _kernels.stream_rates(np.ascontiguousarray(imu.dtheta, float),
                                           np.ascontiguousarray(imu.dvel, float), dt0, src, bool(compensate))
    stream = ImuStream(piece_end, dt, acc, gyr, src, piece_end == t_end[src])
    kf_index = np.searchsorted(bounds, kf)
    return stream, kf_index, kf


def make_params(model: ImuModel, n_gravity, earth_rotation: bool = True, _mats=None) -> gtsam.PreintegrationParams:
    """A fresh GTSAM params object for one segment."""
    acov, wcov, icov = _mats if _mats is not None else _noise_mats(model)
    p = gtsam.PreintegrationParams(np.asarray(n_gravity, float))
    p.setAccelerometerCovariance(acov)
    p.setGyroscopeCovariance(wcov)
    p.setIntegrationCovariance(icov)
    if earth_rotation:
        p.setOmegaCoriolis(earth.W_IE_E)
    return p


def _noise_mats(model: ImuModel):
    return np.diag(model.acc_psd), np.diag(model.gyro_psd), np.eye(3) * model.integration_psd


def scale_noise_mats(model: ImuModel, acc, gyr, dt):
    """Noise matrices of one segment with the unmodelled scale factors counted as noise.

    A scale error ``s`` (sigma ``gs`` per body axis) turns the segment's rotation into
    ``(1 + s) dtheta``: an error up to ``gs * sum |dtheta|`` per axis over the segment,
    which becomes white noise of density ``(gs * sum |dtheta|)^2 / T`` added to ``ARW^2``
    (the same for the accelerometer with ``sum |dv|``, gravity included). At rest it adds
    little (gyros) or the scale error of the 1 g the accelerometers read. The errors are
    correlated from segment to segment (a constant scale), which white noise does not
    capture: it keeps the IMU factors from being stiffer than the sensor model warrants.
    """
    acov, wcov, icov = _noise_mats(model)
    T = float(np.sum(dt))
    if T <= 0:
        return acov, wcov, icov
    if model.gyro_scale_std is not None:
        dth = np.abs(np.asarray(gyr) * np.asarray(dt)[:, None]).sum(0)
        wcov = wcov + np.diag((model.gyro_scale_std * dth) ** 2 / T)
    if model.acc_scale_std is not None:
        dv = np.abs(np.asarray(acc) * np.asarray(dt)[:, None]).sum(0)
        acov = acov + np.diag((model.acc_scale_std * dv) ** 2 / T)
    return acov, wcov, icov


def bias_of(b) -> gtsam.imuBias.ConstantBias:
    """``ConstantBias`` from a (6,) array (accelerometer, gyro) or a ``ConstantBias``."""
    if isinstance(b, gtsam.imuBias.ConstantBias):
        return b
    b = np.asarray(b, float)
    return gtsam.imuBias.ConstantBias(b[:3], b[3:])


# --- the serialized way in (non-rotating params only) ---------------------------------
_TAIL = 6 + 1 + 2 + 9 + 4 + 27 + 2 + 27 + 4 + 81   # tokens from the bias to the end of a PIM archive


def pim_from_arrays(params: gtsam.PreintegrationParams, bias, deltaTij, preintegrated, H_biasAcc,
                    H_biasOmega, cov) -> gtsam.PreintegratedImuMeasurements:
    """A GTSAM PIM holding a given preintegrated state, through GTSAM's own archive.

    The archive of an empty PIM with these params is filled with the values (17
    significant digits, exact round trip) and deserialized. Deserialization rebuilds the
    params, and GTSAM 4.3 drops ``omegaCoriolis`` on the way: refused for rotating params.
    """
    if params.getOmegaCoriolis() is not None:
        raise ValueError("GTSAM deserialization drops omegaCoriolis: use integrateMeasurement for rotating params")
    tok = gtsam.PreintegratedImuMeasurements(params, bias_of(bias)).serialize().split()
    head = tok[:-_TAIL]
    b = bias_of(bias).vector()
    vals = [repr(float(x)) for x in b]
    vals += [repr(float(deltaTij)), "0", "0"]
    vals += [repr(float(x)) for x in np.asarray(preintegrated).ravel()]
    vals += ["0", "0", "9", "3"] + [repr(float(x)) for x in np.asarray(H_biasAcc).ravel(order="F")]
    vals += ["9", "3"] + [repr(float(x)) for x in np.asarray(H_biasOmega).ravel(order="F")]
    vals += ["0", "0", "9", "9"] + [repr(float(x)) for x in np.asarray(cov).ravel(order="F")]
    pim = gtsam.PreintegratedImuMeasurements(params)
    pim.deserialize(" ".join(head + vals))
    return pim


class Preintegrator:
    """Per-segment GTSAM preintegration over an :class:`ImuStream`.

    Parameters
    ----------
    stream, kf_index : from :func:`build_stream`.
    model : :class:`ImuModel`.
    earth_rotation : rotating-Earth model (default) or the rough one.
    gravity_model : ``earth`` gravity model name for the gravitation.
    p_start : ECEF start point, whose normal gravity the rough model uses throughout.
    rough_gravity : the rough model's gravity: "frozen" (the start point's, default) or
        "local" (normal gravity at each segment's midpoint: the rough model then misses only
        the Coriolis term).
    method : "loop" (GTSAM ``integrateMeasurement`` per step) or "numba" (replica +
        archive; only without Earth rotation).
    combine : stream pieces merged into one GTSAM step (:func:`_kernels.combine_pieces`:
        exact rotation and velocity, position to ``~h^2 da / 4``); 1 feeds every sample.
    """

    def __init__(self, stream: ImuStream, kf_index, model: ImuModel, earth_rotation: bool = True,
                 gravity_model: str = "wgs84", p_start=None, method: str = "loop", combine: int = 1,
                 rough_gravity: str = "frozen"):
        self.stream = stream
        self.kf_index = np.asarray(kf_index, np.int64)
        self.model = model
        self.earth_rotation = bool(earth_rotation)
        self.gravity_model = gravity_model
        self._gcode = _kernels.GRAVITY_CODES[gravity_model]
        self._mats = _noise_mats(model)
        if method not in ("loop", "numba"):
            raise ValueError(f"unknown preintegration method {method!r}")
        if method == "numba" and self.earth_rotation:
            raise ValueError("method='numba' needs earth_rotation=False (GTSAM drops omegaCoriolis on deserialization)")
        self.method = method
        if rough_gravity not in ("frozen", "local"):
            raise ValueError(f"rough_gravity must be 'frozen' or 'local', got {rough_gravity!r}")
        self.rough_gravity = rough_gravity
        self.g_rough = None
        if not self.earth_rotation:
            if p_start is None:
                raise ValueError("the rough model needs p_start")
            self.g_rough = earth.gravity_ecef(np.asarray(p_start, float), gravity_model)
        c = np.concatenate([[0.0], np.cumsum(stream.dt)])
        self.T = c[self.kf_index[1:]] - c[self.kf_index[:-1]]   # segment lengths [s]
        self.params: list = [None] * self.n_segments
        if int(combine) < 1:
            raise ValueError(f"combine must be >= 1, got {combine}")
        self.combine = int(combine)
        if self.combine == 1:
            self._steps = (stream.acc, stream.gyr, stream.dt, self.kf_index)
        else:
            self._steps = _kernels.combine_pieces(stream.acc, stream.gyr, stream.dt, self.kf_index, self.combine)

    def release_steps(self):
        """Free merged steps (batch, once every PIM is made); later calls preintegrate
        from the stream again."""
        if self.combine > 1:
            self._steps = None

    @property
    def n_segments(self) -> int:
        return len(self.kf_index) - 1

    def gravity(self, p_i, v_i, T) -> np.ndarray:
        """``n_gravity`` for segments starting at ``p_i, v_i`` of length ``T`` (broadcasts):
        the gravitation at the midpoint ``p_i + v_i T/2`` (rotating), else the start point's
        normal gravity."""
        p_i = np.asarray(p_i, float)
        if not self.earth_rotation and self.rough_gravity == "frozen":
            return np.broadcast_to(self.g_rough, p_i.shape).copy()
        mid = p_i + 0.5 * np.asarray(T, float)[..., None] * np.asarray(v_i, float)
        if not self.earth_rotation:                 # "local": normal gravity (centrifugal included)
            return earth.gravity_ecef(mid, self.gravity_model)
        if mid.ndim == 1:
            return _kernels.gravitation(mid, self._gcode)
        return _kernels.gravitation_many(np.ascontiguousarray(mid), self._gcode)

    def preintegrate(self, s: int, bias_hat, n_gravity):
        """The PIM of segment ``s`` with a fresh params object (kept in ``self.params[s]``)."""
        i0, i1 = self.kf_index[s], self.kf_index[s + 1]
        mats = self._mats
        if self.model.gyro_scale_std is not None or self.model.acc_scale_std is not None:
            st = self.stream
            mats = scale_noise_mats(self.model, st.acc[i0:i1], st.gyr[i0:i1], st.dt[i0:i1])
        params = make_params(self.model, n_gravity, self.earth_rotation, mats)
        self.params[s] = params
        b = bias_of(bias_hat)
        if self._steps is None:
            self._steps = _kernels.combine_pieces(self.stream.acc, self.stream.gyr, self.stream.dt, self.kf_index,
                                                  self.combine)
        acc, gyr, dt, ki = self._steps
        j0, j1 = ki[s], ki[s + 1]
        if self.method == "numba":
            T, z, Ha, Hw, P = _kernels.tangent_preintegrate(
                acc[j0:j1], gyr[j0:j1], dt[j0:j1], b.accelerometer(), b.gyroscope(), *mats)
            return pim_from_arrays(params, b, T, z, Ha, Hw, P)
        pim = gtsam.PreintegratedImuMeasurements(params, b)
        f = pim.integrateMeasurement
        # row views made per segment (a list of all rows held ~170 MB on a 1 h 200 Hz run)
        for a, w, h in zip(acc[j0:j1], gyr[j0:j1], dt[j0:j1].tolist()):
            f(a, w, h)
        return pim

    def segment(self, s: int, p_i, v_i, bias_hat):
        """PIM and ``n_gravity`` of segment ``s`` seen from the state ``p_i, v_i``."""
        g = self.gravity(p_i, v_i, self.T[s])
        return self.preintegrate(s, bias_hat, g), g

    def all_segments(self, P, V, bias_hat):
        """PIMs of all segments, gravity from the keyframe guesses ``P, V`` (K, 3)."""
        G = self.gravity(np.asarray(P)[:-1], np.asarray(V)[:-1], self.T)
        b = bias_of(bias_hat)
        return [self.preintegrate(s, b, G[s]) for s in range(self.n_segments)]

    def set_gravity(self, s: int, n_gravity):
        """Re-centre gravity of segment ``s`` (the PIM and its factor follow the params)."""
        self.params[s].n_gravity = np.asarray(n_gravity, float)


def segment_mean_rates(st, kf_index, T) -> np.ndarray:
    """Mean measured specific force and angular rate (dt-weighted) of each segment between
    the keyframes at stream indices ``kf_index`` (n + 1,), of durations ``T`` (n,): (n, 6)."""
    i0 = np.asarray(kf_index[:-1], np.int64)
    a, n = int(i0[0]), int(kf_index[-1])     # the samples of the segments (reduceat sums to the end)
    T = np.maximum(np.asarray(T, float), 1e-12)[:, None]
    out = np.empty((len(i0), 6))
    for j, rate in ((0, st.acc), (3, st.gyr)):
        out[:, j:j + 3] = np.add.reduceat(rate[a:n] * st.dt[a:n, None], i0 - a, axis=0) / T
    return out


def scale_blocks(kf_t, block: float):
    """The scale-factor block of each keyframe (one block per ``block`` seconds; 0: one per
    keyframe) and whether a keyframe is the first of its block."""
    kf_t = np.asarray(kf_t, float)
    if float(block) > 0:
        of = np.floor((kf_t - kf_t[0]) / float(block) + 1e-9).astype(np.int64)
    else:
        of = np.arange(len(kf_t), dtype=np.int64)
    return of, (np.r_[True, np.diff(of) > 0] if len(of) else np.zeros(0, bool))
