"""IMU error models (memo appendix B) and sensor-grade presets.

The error terms of appendix B, for a gyro triad and an accelerometer triad alike:

* **bias** -- a random constant, drawn once per turn-on;
* **scale factor** -- a random constant per axis [-] (data sheets: ppm);
* **misalignment** -- six small angles per triad: the x sensor's tilt toward the y and
  z platform axes, the y sensor's toward x and z, the z sensor's toward x and y
  (data sheets: urad). They fill the off-diagonal of ``M`` in ``I + M``;
* **white noise** -- angle random walk ARW [rad/sqrt(s)] (data sheets deg/sqrt(h)) and
  velocity random walk VRW [m/s/sqrt(s)] (data sheets m/s/sqrt(h)): the integral of a
  white rate noise of PSD ``N^2``, so an increment over ``dt`` carries noise of
  standard deviation ``N sqrt(dt)`` (memo: ``E[x^2] = N t``);
* **bias instability** as a first-order Gauss-Markov process ``x' + x/tau = eta``
  (memo appendix B), discretized exactly;
* **second-order Gauss-Markov** ``x'' + 2 a b x' + b^2 x = eta`` (memo appendix B),
  discretized exactly;
* **rate random walk** -- a random-walk bias, Allan slope +1/2 (IEEE Std 952 annex C);
* **flicker bias** -- the IEEE "bias instability" coefficient ``B`` of a flat Allan
  floor ``0.664 B``, made as a sum of first-order Gauss-Markov processes spread over
  decades (see :func:`flicker_components`);
* **quantization** -- the sensor outputs the quantized *running sum* of its increments,
  so quantization error does not accumulate (appendix B: "a white noise on the output
  proportional to the magnitude of the quantization").

The measured increment over an interval is (:func:`corrupt`)::

    y = quantize[ (I + S)(I + M) x + int b(t) dt + N sqrt(dt) w ]

with ``S = diag(s)`` the scale-factor errors: each sensor reads ``1 + s_i`` times the
projection of the input on its own sensitive axis. ``b(t)`` is the sum of the bias
terms. This is the model KF-GINS / OB_GINS compensate as ``(y - b dt) / (1 + s)``.

Data-sheet units appear only in :meth:`ImuErrorModel.from_datasheet` and the preset
tables; everything else is SI.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field, fields

import numpy as np
from fusion.jitcache import njit

from fusion.config import ImuNoise

# --- data-sheet unit conversions (multiply a data-sheet value to get SI) -----------------
G0 = 9.80665                            #: standard gravity [m/s^2], for mg and ug
DEG = np.pi / 180.0
DEG_PER_H = DEG / 3600.0                #: deg/h -> rad/s
DEG_PER_SQRT_H = DEG / 60.0             #: deg/sqrt(h) -> rad/sqrt(s)
DEG_PER_H_SQRT_H = DEG / 3600.0 / 60.0  #: deg/h/sqrt(h) -> rad/s/sqrt(s) (rate random walk)
MPS_PER_SQRT_H = 1.0 / 60.0             #: m/s/sqrt(h) -> m/s/sqrt(s)
MG = 1e-3 * G0                          #: mg -> m/s^2
UG = 1e-6 * G0                          #: ug -> m/s^2
MG_PER_SQRT_H = MG / 60.0               #: mg/sqrt(h) -> m/s^2/sqrt(s) (accel rate random walk)
PPM = 1e-6                              #: ppm -> [-]
URAD = 1e-6                             #: urad -> rad

#: order of the six misalignment angles: sensor axis i toward platform axis j
MISALIGNMENT_ORDER = ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))


def _vec(x, n=3):
    a = np.asarray(x, float)
    return np.broadcast_to(a, (n,)).copy() if a.ndim == 0 or a.shape != (n,) else a.copy()


@dataclass
class TriadErrors:
    """Error model of one sensor triad (gyros or accelerometers), SI units.

    "unit" is rad/s for gyros and m/s^2 for accelerometers; every field is per axis
    (3,) except ``misalignment`` (6,) in :data:`MISALIGNMENT_ORDER` and ``flicker_band``.
    Random-constant fields (``bias``, ``scale``, ``misalignment``) are standard
    deviations of the turn-on draw.

    Attributes
    ----------
    noise : white-noise density [unit sqrt(s)]: ARW [rad/sqrt(s)] or VRW [m/s/sqrt(s)].
    bias : turn-on bias sigma [unit].
    bias_instability : first-order Gauss-Markov sigma [unit]; ``corr_time`` [s] its tau.
    rate_random_walk : bias random-walk density K [unit/sqrt(s)], Allan ``K sqrt(T/3)``.
    flicker : IEEE bias-instability coefficient B [unit], Allan floor ``0.664 B`` over
        ``flicker_band`` = (shortest, longest) correlation time [s].
    gm2_sigma, gm2_freq, gm2_damping : second-order Gauss-Markov ``x'' + 2 a b x' +
        b^2 x = eta``: stationary sigma [unit], ``b`` [rad/s], ``a`` [-].
    scale : scale-factor sigma [-].
    misalignment : sigma of each of the six small angles [rad].
    quantization : increment LSB [rad or m/s]; 0 for none.
    """
    noise: np.ndarray = field(default_factory=lambda: np.zeros(3))
    bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    bias_instability: np.ndarray = field(default_factory=lambda: np.zeros(3))
    corr_time: np.ndarray = field(default_factory=lambda: np.full(3, 3600.0))
    rate_random_walk: np.ndarray = field(default_factory=lambda: np.zeros(3))
    flicker: np.ndarray = field(default_factory=lambda: np.zeros(3))
    flicker_band: tuple = (1.0, 1.0e5)
    gm2_sigma: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gm2_freq: np.ndarray = field(default_factory=lambda: np.ones(3))
    gm2_damping: np.ndarray = field(default_factory=lambda: np.full(3, 0.5))
    scale: np.ndarray = field(default_factory=lambda: np.zeros(3))
    misalignment: np.ndarray = field(default_factory=lambda: np.zeros(6))
    quantization: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        for f in fields(self):
            if f.name == "flicker_band":
                self.flicker_band = tuple(float(v) for v in self.flicker_band)
            else:
                setattr(self, f.name, _vec(getattr(self, f.name), 6 if f.name == "misalignment" else 3))

    def drift_variance(self) -> np.ndarray:
        """Stationary variance of the in-run bias terms (Gauss-Markov 1 and 2, flicker) [unit^2]."""
        taus, w2 = flicker_components(self.flicker_band)
        return self.bias_instability ** 2 + self.gm2_sigma ** 2 + len(taus) * w2 * self.flicker ** 2


@dataclass
class ImuErrorModel:
    """An IMU's error model (memo appendix B): a gyro and an accelerometer triad, SI units."""
    gyro: TriadErrors = field(default_factory=TriadErrors)
    accel: TriadErrors = field(default_factory=TriadErrors)
    name: str = "custom"

    @classmethod
    def from_datasheet(cls, *, name: str = "custom",
                       arw=0.0, gyro_bias=0.0, gyro_bias_instability=0.0, gyro_corr_time=3600.0,
                       gyro_rrw=0.0, gyro_flicker=0.0, gyro_scale=0.0, gyro_misalignment=0.0,
                       gyro_quantization=0.0, gyro_gm2=None,
                       vrw=0.0, accel_bias=0.0, accel_bias_instability=0.0, accel_corr_time=3600.0,
                       accel_rrw=0.0, accel_flicker=0.0, accel_scale=0.0, accel_misalignment=0.0,
                       accel_quantization=0.0, accel_gm2=None,
                       flicker_band=(1.0, 1.0e5)) -> "ImuErrorModel":
        """Build a model from data-sheet units (scalars or per-axis 3-vectors).

        Parameters
        ----------
        arw : angle random walk [deg/sqrt(h)].
        gyro_bias, gyro_bias_instability, gyro_flicker : [deg/h] (turn-on sigma, GM1 sigma,
            IEEE flicker coefficient B); gyro_corr_time : GM1 correlation time [s].
        gyro_rrw : rate random walk [deg/h/sqrt(h)].
        gyro_scale : [ppm]; gyro_misalignment : [urad] (scalar or the six angles);
        gyro_quantization : angle-increment LSB [urad].
        gyro_gm2 : ``(sigma [deg/h], b [rad/s], a [-])`` of a second-order Gauss-Markov bias.
        vrw : velocity random walk [m/s/sqrt(h)].
        accel_bias, accel_bias_instability, accel_flicker : [mg]; accel_corr_time [s].
        accel_rrw : [mg/sqrt(h)]; accel_scale : [ppm]; accel_misalignment : [urad];
        accel_quantization : velocity-increment LSB [m/s].
        accel_gm2 : ``(sigma [mg], b [rad/s], a [-])``.
        flicker_band : shortest and longest correlation time of the flicker sum [s].
        """
        def gm2(spec, unit):
            if spec is None:
                return {}
            s, b, a = spec
            return dict(gm2_sigma=np.asarray(s, float) * unit, gm2_freq=b, gm2_damping=a)

        g = TriadErrors(
            noise=np.asarray(arw, float) * DEG_PER_SQRT_H,
            bias=np.asarray(gyro_bias, float) * DEG_PER_H,
            bias_instability=np.asarray(gyro_bias_instability, float) * DEG_PER_H,
            corr_time=gyro_corr_time,
            rate_random_walk=np.asarray(gyro_rrw, float) * DEG_PER_H_SQRT_H,
            flicker=np.asarray(gyro_flicker, float) * DEG_PER_H, flicker_band=flicker_band,
            scale=np.asarray(gyro_scale, float) * PPM,
            misalignment=np.asarray(gyro_misalignment, float) * URAD,
            quantization=np.asarray(gyro_quantization, float) * URAD,
            **gm2(gyro_gm2, DEG_PER_H))
        a = TriadErrors(
            noise=np.asarray(vrw, float) * MPS_PER_SQRT_H,
            bias=np.asarray(accel_bias, float) * MG,
            bias_instability=np.asarray(accel_bias_instability, float) * MG,
            corr_time=accel_corr_time,
            rate_random_walk=np.asarray(accel_rrw, float) * MG_PER_SQRT_H,
            flicker=np.asarray(accel_flicker, float) * MG, flicker_band=flicker_band,
            scale=np.asarray(accel_scale, float) * PPM,
            misalignment=np.asarray(accel_misalignment, float) * URAD,
            quantization=accel_quantization,
            **gm2(accel_gm2, MG))
        return cls(gyro=g, accel=a, name=name)

    @property
    def arw(self) -> np.ndarray:
        """Angle random walk [rad/sqrt(s)]."""
        return self.gyro.noise

    @property
    def vrw(self) -> np.ndarray:
        """Velocity random walk [m/s/sqrt(s)]."""
        return self.accel.noise

    def to_noise(self) -> ImuNoise:
        """The estimator's stochastic model (:class:`fusion.config.ImuNoise`) of this IMU.

        White noise -> ``arw``/``vrw``; first-order Gauss-Markov bias -> ``gb_std``/``ab_std``
        with the gyro's correlation time; scale-factor sigma -> ``gs_std``/``as_std``.
        Turn-on biases belong in the initial uncertainty (:meth:`init_std`); flicker,
        second-order Gauss-Markov and rate random walk have no slot in ``ImuNoise``.
        """
        return ImuNoise(arw=self.gyro.noise.copy(), vrw=self.accel.noise.copy(),
                        gb_std=self.gyro.bias_instability.copy(), ab_std=self.accel.bias_instability.copy(),
                        gs_std=self.gyro.scale.copy(), as_std=self.accel.scale.copy(),
                        corr_time=float(self.gyro.corr_time[0]))

    def init_std(self) -> dict:
        """Initial-uncertainty sigmas of the sensor-error states at turn-on, SI.

        Bias: turn-on sigma and stationary in-run drift combined in quadrature.
        Keys ``gyro_bias`` [rad/s], ``accel_bias`` [m/s^2], ``gyro_scale``, ``accel_scale`` [-].
        """
        return dict(gyro_bias=np.sqrt(self.gyro.bias ** 2 + self.gyro.drift_variance()),
                    accel_bias=np.sqrt(self.accel.bias ** 2 + self.accel.drift_variance()),
                    gyro_scale=self.gyro.scale.copy(), accel_scale=self.accel.scale.copy())


# --- grade presets, in data-sheet units ---------------------------------------------------
#: The presets' figures in data-sheet units (keyword arguments of
#: :meth:`ImuErrorModel.from_datasheet`): ARW deg/sqrt(h), VRW m/s/sqrt(h), gyro biases
#: deg/h, accel biases mg, correlation times s, scale ppm, misalignment urad (each angle).
#: Bias instability is the first-order Gauss-Markov sigma. Quantization is left off (the
#: i2Nav/KF-GINS stochastic model has no such term); set it explicitly when wanted.
#:
#: ============ ======= ====== ======= ===== ===== ===== ====== ====== ======= ===== =====
#: grade         ARW     gyro   gyro    tau   gyro  gyro  VRW    accel  accel   accel accel
#:                       bias   BI            SF    mis          bias   BI      SF    mis
#: ============ ======= ====== ======= ===== ===== ===== ====== ====== ======= ===== =====
#: navigation    0.002   0.01   0.003   3600  5     10    0.01   0.025  0.010   50    20
#: tactical      0.07    1.0    0.3     3600  150   100   0.05   0.3    0.05    300   100
#: industrial    0.15    25     5       3600  1000  1000  0.1    1.0    0.1     1000  1000
#: consumer      0.5     360    20      600   10000 10000 0.15   20     0.5     10000 10000
#: perfect       0       0      0       3600  0     0     0      0      0       0     0
#: ============ ======= ====== ======= ===== ===== ===== ====== ====== ======= ===== =====
#:
#: navigation: ring-laser nav grade (HG9900 / LN-100 class, ~1 nmi/h free inertial);
#: tactical: HG1700 / KVH-1750 class; industrial: ADIS16465-class MEMS (ARW 0.15 deg/sqrt(h),
#: in-run stability a few deg/h, cross-axis ~0.05 deg); consumer: phone-grade MEMS
#: (BMI160 / ICM-20xxx class: 0.1 deg/s turn-on bias, 1 % scale, 20 mg accel bias).
GRADE_DATASHEETS = {
    "navigation": dict(arw=0.002, gyro_bias=0.01, gyro_bias_instability=0.003, gyro_corr_time=3600.0,
                       gyro_scale=5.0, gyro_misalignment=10.0,
                       vrw=0.01, accel_bias=0.025, accel_bias_instability=0.010, accel_corr_time=3600.0,
                       accel_scale=50.0, accel_misalignment=20.0),
    "tactical": dict(arw=0.07, gyro_bias=1.0, gyro_bias_instability=0.3, gyro_corr_time=3600.0,
                     gyro_scale=150.0, gyro_misalignment=100.0,
                     vrw=0.05, accel_bias=0.3, accel_bias_instability=0.05, accel_corr_time=3600.0,
                     accel_scale=300.0, accel_misalignment=100.0),
    "industrial": dict(arw=0.15, gyro_bias=25.0, gyro_bias_instability=5.0, gyro_corr_time=3600.0,
                       gyro_scale=1000.0, gyro_misalignment=1000.0,
                       vrw=0.1, accel_bias=1.0, accel_bias_instability=0.1, accel_corr_time=3600.0,
                       accel_scale=1000.0, accel_misalignment=1000.0),
    "consumer": dict(arw=0.5, gyro_bias=360.0, gyro_bias_instability=20.0, gyro_corr_time=600.0,
                     gyro_scale=10000.0, gyro_misalignment=10000.0,
                     vrw=0.15, accel_bias=20.0, accel_bias_instability=0.5, accel_corr_time=600.0,
                     accel_scale=10000.0, accel_misalignment=10000.0),
    "perfect": dict(),
}

#: name -> :class:`ImuErrorModel` (use :func:`preset` for a private copy)
GRADES = {k: ImuErrorModel.from_datasheet(name=k, **v) for k, v in GRADE_DATASHEETS.items()}
#: the grades a recorded log's noise defaults come from (``--grade``): every preset but "perfect"
LOG_GRADES = [k for k in GRADE_DATASHEETS if k != "perfect"]


def preset(name: str, **overrides) -> ImuErrorModel:
    """A copy of the named grade's model; ``overrides`` are data-sheet keywords as in
    :meth:`ImuErrorModel.from_datasheet` (e.g. ``preset("tactical", arw=0.1)``)."""
    if name not in GRADE_DATASHEETS:
        raise ValueError(f"unknown IMU grade {name!r}; choose one of {tuple(GRADE_DATASHEETS)}")
    if not overrides:
        return copy.deepcopy(GRADES[name])
    return ImuErrorModel.from_datasheet(name=name, **{**GRADE_DATASHEETS[name], **overrides})


# --- stochastic processes ------------------------------------------------------------------
@njit(cache=True)
def _gm1_kernel(phi, c, l11, l21, l22, z, x0, x_out, j_out):
    """Exact steps of one Gauss-Markov process and its interval integral, accumulated.

    ``x_k = phi x_{k-1} + l11 z0``, ``J_k = c x_{k-1} + l21 z0 + l22 z1``; the
    coefficients have length 1 (constant step) or n.
    """
    n = z.shape[0]
    nd = phi.shape[0]
    prev = x0
    for k in range(n):
        i = k if nd > 1 else 0
        J = c[i] * prev + l21[i] * z[k, 0] + l22[i] * z[k, 1]
        prev = phi[i] * prev + l11[i] * z[k, 0]
        x_out[k] += prev
        j_out[k] += J


@njit(cache=True)
def _gm2_recursion(phi, w):
    """``s_k = Phi_k s_{k-1} + w_k`` for a 2-state process; ``phi`` (n, 2, 2), ``w`` (n, 2)."""
    n = w.shape[0]
    x = np.empty(n)
    s0, s1 = 0.0, 0.0
    for k in range(n):
        a = phi[k, 0, 0] * s0 + phi[k, 0, 1] * s1 + w[k, 0]
        b = phi[k, 1, 0] * s0 + phi[k, 1, 1] * s1 + w[k, 1]
        s0, s1 = a, b
        x[k] = s0
    return x


def _gm_g(x):
    """``2x - 3 + 4 e^-x - e^-2x`` without cancellation (series below x = 0.01)."""
    x = np.asarray(x, float)
    small = x < 1e-2
    xs = np.where(small, 0.0, x)
    series = x ** 3 * (2 / 3 + x * (-1 / 2 + x * (7 / 30 + x * (-1 / 12 + x * 31 / 1260))))
    return np.where(small, series, 2 * xs - 3 + 4 * np.exp(-xs) - np.exp(-2 * xs))


def gauss_markov1(n, dt, sigma, tau, rng, integrated: bool = False, groups=None):
    """First-order Gauss-Markov process ``x' + x/tau = eta`` (memo appendix B), exact.

    ``x_k = e^{-dt_k/tau} x_{k-1} + w_k``, ``var(w_k) = sigma^2 (1 - e^{-2 dt_k/tau})``,
    started from the stationary distribution. With ``integrated`` it also returns the
    exact integrals ``J_k`` of ``x`` over each interval, jointly Gaussian with ``x_k``
    given ``x_{k-1}`` (``phi = e^{-h/tau}``, ``h = dt_k``)::

        E[J_k] = tau (1 - phi) x_{k-1},   var(J_k) = sigma^2 tau^2 (2h/tau - 3 + 4 phi - phi^2),
        cov(x_k, J_k) = sigma^2 tau (1 - phi)^2

    so a bias drift enters an increment as its true integral, and the Allan variance of
    ``J / dt`` is the closed form of :func:`fusion.allan.allan_gm1` at every cluster time.

    Parameters
    ----------
    n : number of samples; dt : scalar or (n,) step [s].
    sigma, tau : (m,) stationary sigma and correlation time [s] (``inf``: random constant).
    rng : numpy Generator.
    groups : optional (m,) output column of each process; processes in a group are summed.

    Returns
    -------
    x : (n, g) values at the interval ends; and J : (n, g) when ``integrated``.
    """
    sigma = np.atleast_1d(np.asarray(sigma, float))
    tau = np.broadcast_to(np.atleast_1d(np.asarray(tau, float)), sigma.shape)
    groups = np.arange(sigma.size) if groups is None else np.asarray(groups, int)
    dt = np.broadcast_to(np.asarray(dt, float), (n,))
    h = dt[:1] if n and np.all(dt == dt[0]) else dt          # constant step: one coefficient set
    ng = int(groups.max()) + 1 if groups.size else 0
    x = np.zeros((ng, n))
    J = np.zeros((ng, n))
    for j in range(sigma.size):              # per process, not per sample
        s_, t_ = sigma[j], tau[j]
        if s_ == 0 or n == 0:
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            r = h / t_                                           # h / tau
            phi = np.exp(-r)
            l11 = s_ * np.sqrt(-np.expm1(-2.0 * r))
            om = -np.expm1(-r)                                   # 1 - phi
            if np.isfinite(t_) and t_ > 0:
                c = t_ * om
                cxj = s_ ** 2 * t_ * om ** 2
                vj = s_ ** 2 * t_ ** 2 * _gm_g(r)
            else:                                                # inf: constant, 0: white
                c = h.copy() if t_ > 0 else np.zeros_like(h)
                cxj = vj = np.zeros_like(h)
            l21 = np.where(l11 > 0, cxj / np.where(l11 > 0, l11, 1.0), 0.0)
            l22 = np.sqrt(np.maximum(vj - l21 ** 2, 0.0))
        z = rng.standard_normal((n, 2))
        x0 = s_ * rng.standard_normal()
        g = groups[j]
        _gm1_kernel(np.ascontiguousarray(phi), np.ascontiguousarray(c), np.ascontiguousarray(l11),
                    np.ascontiguousarray(l21), np.ascontiguousarray(l22), z, x0, x[g], J[g])
    return (x.T, J.T) if integrated else x.T


def _expm2(A):
    """``exp(A)`` of (..., 2, 2) matrices in closed form (Cayley-Hamilton)."""
    t = 0.5 * (A[..., 0, 0] + A[..., 1, 1])
    det = A[..., 0, 0] * A[..., 1, 1] - A[..., 0, 1] * A[..., 1, 0]
    s2 = t * t - det                        # (A - t I)^2 = s2 I
    s = np.sqrt(s2.astype(complex))
    small = np.abs(s) < 1e-6
    ch = np.where(small, 1 + s2 / 2, np.cosh(s)).real
    sh = np.where(small, 1 + s2 / 6, np.sinh(s) / np.where(small, 1.0, s)).real
    B = A - t[..., None, None] * np.eye(2)
    return np.exp(t)[..., None, None] * (ch[..., None, None] * np.eye(2) + sh[..., None, None] * B)


def gm2_transition(dt, freq, damping):
    """State transition ``Phi = exp(F dt)`` of ``x'' + 2 a b x' + b^2 x = eta``, state ``(x, x')``."""
    dt = np.asarray(dt, float)
    F = np.array([[0.0, 1.0], [-freq ** 2, -2.0 * damping * freq]])
    return _expm2(dt[..., None, None] * F)


def gauss_markov2(n, dt, sigma, freq, damping, rng) -> np.ndarray:
    """Second-order Gauss-Markov samples ``x'' + 2 a b x' + b^2 x = eta`` (memo appendix B).

    Exact discretization of the state ``s = (x, x')``: ``s_k = Phi_k s_{k-1} + w_k`` with
    ``Phi = exp(F dt)`` and ``Q_k = P - Phi_k P Phi_k^T``, where the stationary covariance
    is ``P = diag(sigma^2, b^2 sigma^2)`` (the PSD of ``eta`` is ``4 a b^3 sigma^2``).
    Started stationary. ``Q`` loses relative precision like ``1e-16 / (b dt)^3``, so the
    model suits processes with ``b dt`` not far below 1e-4.

    Returns
    -------
    (n, m) samples of ``x`` for the (m,) parameter vectors.
    """
    sigma = np.atleast_1d(np.asarray(sigma, float))
    freq = np.broadcast_to(np.atleast_1d(np.asarray(freq, float)), sigma.shape)
    damping = np.broadcast_to(np.atleast_1d(np.asarray(damping, float)), sigma.shape)
    dt = np.broadcast_to(np.asarray(dt, float), (n,))
    out = np.zeros((n, sigma.size))
    for j in range(sigma.size):              # per axis, not per sample
        if sigma[j] == 0 or n == 0:
            continue
        P = np.diag([sigma[j] ** 2, (freq[j] * sigma[j]) ** 2])
        udt, inv = np.unique(dt, return_inverse=True)
        Phi = gm2_transition(udt, freq[j], damping[j])
        Q = P - Phi @ P @ np.swapaxes(Phi, -1, -2)
        l11 = np.sqrt(np.maximum(Q[:, 0, 0], 0.0))
        l21 = np.where(l11 > 0, Q[:, 1, 0] / np.where(l11 > 0, l11, 1.0), 0.0)
        l22 = np.sqrt(np.maximum(Q[:, 1, 1] - l21 ** 2, 0.0))
        z = rng.standard_normal((n, 2))
        w = np.stack([l11[inv] * z[:, 0], l21[inv] * z[:, 0] + l22[inv] * z[:, 1]], -1)
        w[0] = np.sqrt(np.diag(P)) * rng.standard_normal(2)
        out[:, j] = _gm2_recursion(np.ascontiguousarray(Phi[inv]), w)
    return out


def flicker_components(band, per_decade: int = 2):
    """Correlation times and unit weight of the Gauss-Markov sum that imitates flicker bias.

    First-order Gauss-Markov processes with log-spaced correlation times ``tau_j`` (ratio
    ``r = 10^(1/per_decade)``) and equal variances ``w2 B^2``, ``w2 = ln(r) / pi``, sum to
    a PSD ``B^2 / (2 pi f)`` -- the IEEE Std 952 flicker (bias-instability) noise -- for
    ``1 / tau_max << 2 pi f << 1 / tau_min``. The Allan deviation of the sum is then
    ``B sqrt(2 ln 2 / pi) = 0.664 B`` (using ``int_0^inf f_GM(x) dx / x = 2 ln 2``),
    flat within 1 % for ``50 tau_min < T < tau_max / 50``.

    Returns
    -------
    taus : (J,) correlation times [s]; w2 : variance of each component per ``B^2``.
    """
    lo, hi = band
    ndec = np.log10(hi / lo)
    J = max(int(round(ndec * per_decade)), 0) + 1
    taus = lo * 10.0 ** (np.arange(J) / per_decade)
    return taus, np.log(10.0 ** (1.0 / per_decade)) / np.pi


def flicker_bias(n, dt, B, band, rng, per_decade: int = 2):
    """Flicker-like bias with IEEE coefficient ``B`` [unit] per axis (:func:`flicker_components`).

    Returns
    -------
    x : (n, m) values at the interval ends; J : (n, m) exact integrals over each interval.
    """
    B = np.atleast_1d(np.asarray(B, float))
    taus, w2 = flicker_components(band, per_decade)
    sig = (np.sqrt(w2) * B[:, None] * np.ones(len(taus))).ravel()       # (m * J,)
    tau = np.tile(taus, B.size)
    groups = np.repeat(np.arange(B.size), len(taus))
    return gauss_markov1(n, dt, sig, tau, rng, integrated=True, groups=groups)


def random_walk(n, dt, K, rng) -> np.ndarray:
    """Random walk ``x' = K eta`` (memo appendix B, ``E[x^2] = K^2 t``), (n, m), ``x_0 = K sqrt(dt_0) w``."""
    K = np.atleast_1d(np.asarray(K, float))
    dt = np.broadcast_to(np.asarray(dt, float), (n,))
    return np.cumsum(rng.standard_normal((n, K.size)) * np.sqrt(dt)[:, None] * K, axis=0)


def quantize_increments(inc, lsb, rng):
    """Quantize increments the way an IMU does: output differences of the quantized running sum.

    ``y_k = Q(S_k + c) - Q(S_{k-1} + c)``, ``S_k`` the running sum of the ideal
    increments, ``Q(x) = lsb round(x / lsb)``, ``c`` a random residual carried from before
    the record. Every output is a multiple of ``lsb`` and the running sum of the outputs
    stays within one LSB of the ideal one: the error does not accumulate.

    Returns
    -------
    y : quantized increments; err : ``y - inc``.
    """
    lsb = np.broadcast_to(np.asarray(lsb, float), (inc.shape[-1],))
    if not np.any(lsb > 0):
        return inc, np.zeros_like(inc)
    q = np.where(lsb > 0, lsb, 1.0)
    c = rng.uniform(0.0, 1.0, inc.shape[-1]) * q
    S = np.cumsum(inc, axis=0) + c
    Qs = q * np.round(S / q)
    Q0 = q * np.round(c / q)
    y = np.diff(np.vstack([Q0[None, :], Qs]), axis=0)
    y = np.where(lsb > 0, y, inc)
    return y, y - inc


def misalignment_matrix(angles) -> np.ndarray:
    """``M`` of ``I + M``: the six small angles (:data:`MISALIGNMENT_ORDER`) off the diagonal."""
    angles = np.asarray(angles, float)
    M = np.zeros((3, 3))
    for a, (i, j) in zip(angles, MISALIGNMENT_ORDER):
        M[i, j] = a
    return M


def draw_constants(model: ImuErrorModel, rng=None) -> dict:
    """Turn-on draws of the random constants: ``{gyro,accel}_{bias_const,scale,misalignment}``.

    Pass (part of) the result to :func:`corrupt` as ``constants`` to fix them across runs.
    """
    rng = np.random.default_rng(rng)
    out = {}
    for name, te in (("gyro", model.gyro), ("accel", model.accel)):
        r = rng.spawn(3)
        out[f"{name}_bias_const"] = te.bias * r[0].standard_normal(3)
        out[f"{name}_scale"] = te.scale * r[1].standard_normal(3)
        out[f"{name}_misalignment"] = misalignment_matrix(te.misalignment * r[2].standard_normal(6))
    return out


def _corrupt_triad(x, dt, te: TriadErrors, rng, const):
    n = x.shape[0]
    r = rng.spawn(9)
    b0 = np.asarray(const.get("bias_const", te.bias * r[0].standard_normal(3)), float)
    s = np.asarray(const.get("scale", te.scale * r[1].standard_normal(3)), float)
    M = const.get("misalignment", None)
    M = misalignment_matrix(te.misalignment * r[2].standard_normal(6)) if M is None else np.asarray(M, float)
    if M.shape == (6,):
        M = misalignment_matrix(M)
    T = (np.eye(3) + np.diag(s)) @ (np.eye(3) + M)

    # bias: values at the interval ends (the truth) and its integral over each interval
    bias = np.broadcast_to(b0, (n, 3)).copy()
    bias_inc = bias * dt[:, None]
    if np.any(te.bias_instability > 0):
        xg, Jg = gauss_markov1(n, dt, te.bias_instability, te.corr_time, r[3], integrated=True)
        bias += xg
        bias_inc += Jg
    if np.any(te.flicker > 0):
        xf, Jf = flicker_bias(n, dt, te.flicker, te.flicker_band, r[6])
        bias += xf
        bias_inc += Jf
    point = np.zeros((n, 3))                 # point-sampled terms, held over the interval
    if np.any(te.gm2_sigma > 0):
        point += gauss_markov2(n, dt, te.gm2_sigma, te.gm2_freq, te.gm2_damping, r[4])
    if np.any(te.rate_random_walk > 0):
        point += random_walk(n, dt, te.rate_random_walk, r[5])
    bias += point
    bias_inc += point * dt[:, None]
    white = r[7].standard_normal((n, 3)) * np.sqrt(dt)[:, None] * te.noise
    ideal = x @ T.T + bias_inc + white
    y, qerr = quantize_increments(ideal, te.quantization, r[8])
    return y, dict(bias=bias, bias_increment=bias_inc, bias_const=b0, scale=s, misalignment=M, matrix=T, white=white,
                   quantization=qerr)


def corrupt(dtheta, dvel, dt, model: ImuErrorModel, rng=None, constants: dict | None = None):
    """Apply an IMU error model to exact increments (memo appendix B).

    ``y = quantize[(I + S)(I + M) x + int b dt + N sqrt(dt) w]`` for each triad, the bias
    ``b(t)`` being the turn-on constant plus the first-order Gauss-Markov, flicker,
    second-order Gauss-Markov and rate-random-walk terms. The first two enter as their
    exact integral over the interval (:func:`gauss_markov1`); the last two are sampled at
    the interval end and held (they are slow next to ``dt`` by construction).

    Parameters
    ----------
    dtheta, dvel : (N, 3) exact angle [rad] and velocity [m/s] increments, body frame.
    dt : scalar or (N,) interval lengths [s].
    model : the error model.
    rng : numpy Generator or seed. Each term draws from its own spawned stream, so
        switching one term on or off leaves the others' realizations unchanged.
    constants : optional fixed random constants, keys as returned by :func:`draw_constants`
        (misalignment as the 3x3 ``M`` or its six angles).

    Returns
    -------
    dtheta_m, dvel_m : (N, 3) measured increments.
    errors : the true realizations: ``gyro_bias`` (N, 3) [rad/s], ``accel_bias`` (N, 3)
        [m/s^2] (all bias terms together, at each interval's end),
        ``{gyro,accel}_bias_increment`` (N, 3) (their integral over each interval [rad,
        m/s]), ``{gyro,accel}_bias_const`` (3,),
        ``_scale`` (3,), ``_misalignment`` (3, 3) ``M``, ``_matrix`` (3, 3)
        ``(I + S)(I + M)``, ``_white`` (N, 3) and ``_quantization`` (N, 3) increment errors.
    """
    dtheta = np.asarray(dtheta, float)
    dvel = np.asarray(dvel, float)
    if dtheta.shape != dvel.shape or dtheta.ndim != 2 or dtheta.shape[1] != 3:
        raise ValueError(f"dtheta and dvel must both be (N, 3); got {dtheta.shape} and {dvel.shape}")
    n = dtheta.shape[0]
    dt = np.broadcast_to(np.asarray(dt, float), (n,))
    rng = np.random.default_rng(rng)
    constants = constants or {}
    rg, ra = rng.spawn(2)
    errors = {}
    out = []
    for name, x, te, r in (("gyro", dtheta, model.gyro, rg), ("accel", dvel, model.accel, ra)):
        const = {k[len(name) + 1:]: v for k, v in constants.items() if k.startswith(name + "_")}
        y, parts = _corrupt_triad(x, dt, te, r, const)
        out.append(y)
        errors.update({f"{name}_{k}": v for k, v in parts.items()})
    return out[0], out[1], errors
