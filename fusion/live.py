"""The live estimator: IMU and GNSS records as they arrive in, one causal estimate per keyframe
out (``fusion online --source URL``).

:class:`LiveEstimator` takes the time-ordered records a :class:`~fusion.io.mavlink.MavlinkDecoder`
releases (or the lines of an i2Nav stream, :mod:`fusion.live_sources`) and runs the online
graph (:class:`fusion.graph.online.OnlineEstimator`, iSAM2 or the fixed lag) on them:

1. **Set-up** on the data received in the first ``setup_seconds`` (longer for a vehicle at
   rest: until the fixes have shown motion, :meth:`LiveEstimator._setup_ready`): the log set-up stages of
   :func:`fusion.pipeline.setup_log` (standstills, alignment, GNSS velocity noise and latency
   estimated on that window and then frozen, the grade's noise, ``relinearize_threshold:
   auto`` from those fixes). Estimation starts at the set-up's ``t_init`` and catches up
   over the buffer.
2. **Growth**: every record moves the time up to which the data is complete; the keyframes
   that no later record can change (:func:`fusion.graph.growth.certain_keyframes`) are
   appended to the :class:`~fusion.graph.smoother.GraphProblem`
   (:meth:`~fusion.graph.smoother.GraphProblem.extend`) with their stream pieces and GNSS
   rows, and stepped. With scale-factor states a keyframe waits for its successor (its
   segment's mean rates are part of its bias factor).
3. **Output**: each stepped keyframe's causal estimate as a dict (:meth:`LiveEstimator.record`:
   time, geodetic position, NED velocity, roll / pitch / yaw, their sigmas from the
   smoother's marginals at that moment, the update time and the latency from the arrival of
   the packet that completed it) to ``emit``; with the fixed lag, each keyframe's smoothed
   estimate as it leaves the window to ``emit_smoothed`` and its segment to the
   ``smoothed_nav`` file (written as it goes); :meth:`~LiveEstimator.close` steps what is
   left and returns the full-rate causal :class:`~fusion.types.Trajectory`.

No garbage collection runs between a packet and its line (the set-up's objects are frozen
out of the collector; a full collection once took 118 ms mid-keyframe); on a shared machine
run it under the real-time policy (:func:`fusion.live_sources.realtime_priority`,
``--rt-priority``).

Zero-velocity candidates in outages are causal here (the trailing-window IMU detector at the
keyframe, and no GNSS fix in the last second); standstill intervals (still IMU and slow
GNSS) come from the set-up window only. So the same records give the same estimates
however they are chunked: a stream and its ``.tlog`` agree (tests/test_live.py).
"""
from __future__ import annotations

import collections
import copy
import gc
import logging
import sys
import time

import numpy as np

from fusion import earth, gnssprep
from fusion.attitude import dcm_to_euler
from fusion.ekf.run import rts_config
from fusion.errors import InputError
from fusion.graph.growth import append_rows, certain_keyframes
from fusion.graph.online import OnlineEstimator
from fusion.graph.run import latency_stats, std_table
from fusion.graph.smoother import GraphProblem
from fusion.io import _logutil as U
from fusion.io.mavlink import UNIX_2001, UNKNOWN_VD_STD, flight_from_arrays
from fusion.io.navfile import nav_text
from fusion.pipeline import estimate, setup_log
from fusion.standstill import StandstillOptions, _moving_variance_flags, thresholds
from fusion.types import Flight, GnssData, ImuData

log = logging.getLogger("fusion")

#: seconds of data the set-up runs on before the estimator starts
SETUP_SECONDS = 30.0
#: ... and, if the vehicle starts at rest, until the fixes have shown this speed [m/s] ...
SETUP_MOTION_SPEED = 2.0
#: ... over this many seconds (the heading fit needs motion; a consumer gyro cannot
#: gyrocompass), or SETUP_MAX seconds have passed
SETUP_MOTION_SECONDS = 10.0
SETUP_MAX = 120.0
#: a keyframe is a zero-velocity candidate only with no GNSS fix in the last ... [s]
ZUPT_SLACK = 1.0
#: the GNSS latency is estimated again (the set-up's estimator on all the data received) when
#: the data spans these many seconds ...
LATENCY_REFIT_SPANS = tuple(float(x) for x in range(60, 600, 30)) + (720.0, 960.0, 1440.0)
#: ... in a worker thread; the new value applies to the fixes that arrive once this many more
#: seconds of data are in (a fixed point in the data, so a stream and its .tlog agree)
LATENCY_REFIT_APPLY = 10.0


#: a re-estimated latency (:func:`latency_fit`) is applied when its sigma is below this [s] ...
LATENCY_MAX_STD = 0.03
#: ... and it agrees with the previous re-estimate within this many of their combined sigmas
#: (an early fit on a reference that has not converged jumps: TestLog2 0.21 +- 0.02 s at
#: 270 s of data, 0.07 +- 0.015 at 300 s, then 0.24-0.26 +- 0.008 from 330 s; docs/online_real.md)
LATENCY_AGREE = 3.0
#: seconds kept off the ends of the reference smoother in the latency fit (its last seconds
#: are its filter's, whose velocity lags)
LATENCY_FIT_MARGIN = 10.0
#: the latency fit's residual and acceleration detrended (degree 1) over windows of this many
#: seconds: the reference, smoothed from fixes that carry the latency themselves, errs slowly
#: where the vehicle turns (simulated car, true 0.2 s: 0.12 s over the whole run, 0.19 s so)
LATENCY_FIT_WINDOW = 5.0
#: the GNSS velocity-noise floor in motion: over the fixes above this speed [m/s]
FLOOR_MIN_SPEED = 3.0
#: position sigma [m] that makes the reference of the position-latency fit a velocity-only one
VELOCITY_ONLY_POS_STD = 1e3

_REFIT_THREAD = "fusion-latency-refit"


def latency_fit(flight: Flight, source, grade: str, overrides: dict | None, latency0=(0.0, 0.0)):
    """The GNSS position and velocity latencies with their sigmas and the velocity-noise floor
    in motion, from the records received so far (``flight``, raw fix times): the log set-up on
    them without a latency (:func:`fusion.pipeline.setup_log`, ``gnss_latency: 0``); the
    velocity's latency regressed on an EKF + RTS on the GNSS positions only
    (:func:`fusion.gnssprep.latency_regression`), the positions' on an EKF + RTS on the GNSS
    velocities only (:func:`fusion.gnssprep.position_latency_regression`): each reference's
    high frequencies follow the IMU's timing, not the other GNSS quantity's (simulated car:
    either latency recovered to 0.01 s whatever the other; TestLog2: positions 0.198, velocity
    0.246 s); Gauss-Newton from ``latency0`` = (position, velocity); the floor
    :func:`fusion.gnssprep.velocity_noise` over the fixes above :data:`FLOOR_MIN_SPEED`.
    Returns ``(position LatencyFit or None, velocity LatencyFit or None, floor (3,) [m/s] or None)``."""
    import dataclasses
    f2, init, cfg = setup_log(flight, source, grade, {**(overrides or {}), "gnss_latency": 0.0})
    g = f2.gnss
    if g is None or g.vel_n is None or len(g) < 20:
        return None, None, None
    floor = gnssprep.velocity_noise(g, f2.meta, min_speed=FLOOR_MIN_SPEED)[1]
    kw = dict(margin=LATENCY_FIT_MARGIN, window=LATENCY_FIT_WINDOW, degree=1)
    fits = []
    for quantity, gref, regress, lat0 in (
            ("position", dataclasses.replace(g, pos_std=np.full_like(g.pos_std, VELOCITY_ONLY_POS_STD)),
             gnssprep.position_latency_regression, latency0[0]),
            ("velocity", dataclasses.replace(g, vel_n=None, vel_std=None), gnssprep.latency_regression, latency0[1])):
        try:
            tr = estimate("filter_rts", dataclasses.replace(f2, gnss=gref), init, rts_config(cfg))
        except Exception as err:                         # noqa: BLE001 - a refinement only
            log.debug("live: %s latency reference failed: %s", quantity, err)
            fits.append(None)
            continue
        fits.append(regress(g, tr, lat0, **kw))
    return fits[0], fits[1], floor


def _agreed(fit, prev):
    """The latency [s] of ``fit`` when it and the previous re-estimate ``prev`` both have a
    sigma below :data:`LATENCY_MAX_STD` and agree within :data:`LATENCY_AGREE` of their
    combined sigmas (at least 0: a fix is not early), else None."""
    if fit is None or prev is None or max(fit.std, prev.std) > LATENCY_MAX_STD:
        return None
    if abs(fit.latency - prev.latency) > LATENCY_AGREE * np.hypot(fit.std, prev.std):
        return None
    return max(float(fit.latency), 0.0)


class _DropThread(logging.Filter):
    def filter(self, record):
        return record.threadName != _REFIT_THREAD


class _quiet_thread:
    """The set-up's warnings are the first run's: a re-estimation in the worker thread logs
    none of them again."""

    def __enter__(self):
        self.f = _DropThread()
        for h in logging.getLogger().handlers + logging.getLogger("fusion").handlers:
            h.addFilter(self.f)
        logging.getLogger("fusion").addFilter(self.f)

    def __exit__(self, *exc):
        for h in logging.getLogger().handlers + logging.getLogger("fusion").handlers:
            h.removeFilter(self.f)
        logging.getLogger("fusion").removeFilter(self.f)


class _Grow:
    """A growable float array of rows (amortized doubling)."""

    def __init__(self, width: int):
        self.a = np.zeros((1024, width))
        self.n = 0

    def append(self, rows):
        rows = np.asarray(rows, float).reshape(-1, self.a.shape[1])
        m = len(rows)
        if self.n + m > len(self.a):
            b = np.zeros((max(2 * len(self.a), self.n + m), self.a.shape[1]))
            b[:self.n] = self.a[:self.n]
            self.a = b
        self.a[self.n:self.n + m] = rows
        self.n += m

    @property
    def rows(self) -> np.ndarray:
        return self.a[:self.n]


class LiveEstimator:
    """The online graph on records as they arrive (see the module docstring).

    Parameters
    ----------
    source : name of the stream (messages, ``meta["source"]``).
    grade : IMU grade preset of the set-up (:data:`fusion.sensors.GRADE_DATASHEETS`).
    overrides : ``--set`` overrides (as for a log).
    lag : fixed-lag window [s]; None: iSAM2.
    setup_seconds : data before the set-up runs [s].
    emit : callable taking each keyframe's :meth:`record` (None: kept in ``self.records``).
    sigmas : the records carry the marginal sigmas (one marginal per keyframe).
    emit_smoothed : fixed lag: callable taking each keyframe's smoothed record
        (:meth:`smoothed_record`) as it leaves the window, ``lag`` seconds late.
    smoothed_nav : fixed lag: path of the full-rate smoothed ``.nav``, written as the
        keyframes leave the window (:class:`NavAppender`: each keyframe's segment appended
        as whole lines; complete at :meth:`close`).
    """

    def __init__(self, source: str = "stream", grade: str = "consumer", overrides: dict | None = None,
                 lag: float | None = None, setup_seconds: float = SETUP_SECONDS, emit=None, sigmas: bool = True,
                 emit_smoothed=None, smoothed_nav=None):
        self.source, self.grade, self.overrides = source, grade, overrides
        self.lag, self.setup_seconds = lag, float(setup_seconds)
        self.emit = emit
        self.sigmas = bool(sigmas)
        if (emit_smoothed is not None or smoothed_nav is not None) and lag is None:
            raise InputError("the smoothed output is the fixed lag's: it needs a lag (--lag)", source)
        self.emit_smoothed = emit_smoothed
        self.smoothed_nav = None if smoothed_nav is None else NavAppender(smoothed_nav)
        self._seg_done = 0              # smoothed segments written to smoothed_nav
        self.records: list = []
        #: what a reader knew about a recorded log (lever arm, GNSS sigma source), for the set-up
        self.meta: dict = {}
        self._imu = _Grow(7)            # t (raw), w_ib_b (3), f_b (3)
        self._gps = _Grow(13)           # decode_gps rows (raw clock)
        self._tc = _Grow(1)             # IMU times on the estimator clock
        self.t_newest = -np.inf         # newest record released (raw clock)
        self.problem = self.online = None
        self.flight = self.init = self.config = None
        self.week0 = None
        self.latencies: list = []       #: arrival-to-output times [s] of the emitted keyframes
        self._gnss_used = 0             # prepared GNSS rows handed to the problem
        self._g_prep: GnssData | None = None
        self._t_arrival = None
        self.t_first_arrival = None     #: arrival of the first record [perf_counter s]
        self.timing: list = []
        #: the order of the work per keyframe: ("line", k) when its record is out, ("settle",
        #: k) when the rest of its step ran, ("smoothed", j) when keyframe j's smoothed
        #: output went out (only the last 64)
        self.events = collections.deque(maxlen=64)
        self._t_extend = 0.0
        self._t_feed = 0.0
        #: re-estimate the GNSS latencies over the run (:meth:`_latency_refit`, :func:`latency_fit`):
        #: causal set-up on the shared logs TestLog2 86.3 -> 45.8 m, quad106 41.3 -> 39.6 m, PX4,
        #: F450, comma2k19 unchanged (docs/online_real.md, eighth session)
        self.refit_latency = True
        #: ... and with it the GNSS velocity-noise floor in motion (the set-up's, a robust spread
        #: of the fixes, is too optimistic when the set-up window is mostly at rest: PX4 0.13 /
        #: 0.09 / 0.36 m/s against 0.26 / 0.33 / 0.50 over the flight)
        self.refit_vel_floor = False
        #: [(data time, position LatencyFit or None, velocity LatencyFit or None)] of the re-estimates
        self.latency_fits: list = []
        #: the GNSS velocity's latency [s] (the fixes' times carry ``latency``, the positions'):
        #: a velocity is moved to its fix's time with the previous fix's (:meth:`_prepare_gnss`)
        self.vel_latency = 0.0
        self._v_prev = None             # (estimator time, velocity) of the last fix prepared
        self._no_velocity = False       # the fixes carry no velocity (set at the set-up)
        self.vel_floor_log: list = []
        #: the GNSS latency estimates of the run: [(data time applied from, latency [s])]
        self.latency_log: list = []
        self._refit = None              # (thread, result holder, data time to apply at)
        self._refits_done = 0

    # --- input -----------------------------------------------------------------------
    def feed(self, records, t_arrival: float | None = None) -> list:
        """Take ``[(stream, record), ...]`` in time order (``"imu"``: ``(t, w, f)`` rates;
        ``"gnss"``: a :func:`~fusion.io.mavlink.decode_gps` row) received at
        ``t_arrival`` (``time.perf_counter()``); step what they complete. Returns the
        keyframe records emitted."""
        if not records:
            return []
        self._t_feed = time.perf_counter()
        imu = [(r[0], *r[1], *r[2]) for s, r in records if s == "imu"]
        gps = [r for s, r in records if s == "gnss"]
        if imu:
            self._imu.append(imu)
            self._tc.append(self._clock(np.array([r[0] for r in imu], float)))
        t_rec = max(float(r[0]) for s, r in records)
        if self.problem is not None and self.refit_latency:
            self._latency_refit(t_rec)
        if gps:
            self._gps.append(gps)
            if self.problem is not None:
                self._prepare_gnss(np.array(gps, float))
        self.t_newest = max(self.t_newest, t_rec)
        self._t_arrival = time.perf_counter() if t_arrival is None else t_arrival
        if self.t_first_arrival is None:
            self.t_first_arrival = self._t_arrival
        if self.problem is None:
            if self._imu.n >= 2 and self._setup_ready():
                self._start()
            return self._step_ready() if self.problem is not None else []
        collect = gc.isenabled()
        gc.disable()            # no collection between the packet and the estimate's line ...
        try:
            self._grow()
            return self._step_ready()
        finally:
            if collect:         # ... it runs at a later allocation instead, after the line
                gc.enable()

    def close(self):
        """End of data: append the keyframes up to the last IMU sample, step them all, finish
        the run. Returns the full-rate causal :class:`~fusion.types.Trajectory` (None when
        the set-up never ran)."""
        if self.problem is None:
            if self._imu.n < 2:
                return None
            self._start()
        pr = self.problem
        t_end = float(self._tc.rows[-1, 0])
        if t_end > pr.kf_t[-1] + 1e-9:
            self._extend(t_end)
        self._step_ready(final=True)
        stats = self.online.stats
        self.online.finish()
        self._smoothed_out(final=True)
        if self.smoothed_nav is not None:
            self.smoothed_nav.close()
        causal = stats.pop("causal")
        traj = pr.trajectory(causal, dict(estimator="fixed_lag" if self.lag else "isam2", stats=stats,
                                          source=self.source))
        stats["latency"] = latency_stats(stats.get("update_ms", ()))
        traj.week = int(self.flight.meta.get("gps_week", 0) or 0)
        traj.meta["std_table"] = std_table(traj)
        traj.meta["live"] = dict(keyframes=pr.K, latency_ms=1e3 * np.asarray(self.latencies))
        return traj

    # --- clock -------------------------------------------------------------------------
    def _clock(self, t):
        """Record times on the estimator's clock (GPS seconds of the first record's week for
        Unix ``time_usec``, as :func:`fusion.io.mavlink.flight_from_arrays`)."""
        t = np.asarray(t, float)
        if self.week0 is None:
            self.week0 = int(U.utc_to_gps(t[:1])[0][0]) if t[0] > UNIX_2001 else 0
            self._unix = bool(t[0] > UNIX_2001)
        if not self._unix:
            return t
        week, sow = U.utc_to_gps(t)
        return sow + (week - self.week0) * U.SECONDS_PER_WEEK

    # --- set-up ------------------------------------------------------------------------
    def _setup_ready(self) -> bool:
        """``setup_seconds`` of data, and motion in them: the fixes above
        :data:`SETUP_MOTION_SPEED` over :data:`SETUP_MOTION_SECONDS` (or no motion by
        ``max(SETUP_MAX, setup_seconds)``: a vehicle that stays put, or no GNSS)."""
        span = self.t_newest - self._imu.rows[0, 0]
        if span < self.setup_seconds:
            return False
        if span >= max(SETUP_MAX, self.setup_seconds):
            return True
        g = self._gps.rows
        if len(g) < 2:
            return False
        moving = g[np.hypot(g[:, 7], g[:, 8]) > SETUP_MOTION_SPEED, 0]
        return len(moving) > 1 and moving[-1] - moving[0] >= SETUP_MOTION_SECONDS
    def _start(self):
        """The set-up on the buffer, then the problem up to its last certain keyframe."""
        import dataclasses
        rows = self._imu.rows
        fl = flight_from_arrays((rows[:, 0], rows[:, 1:4], rows[:, 4:7]), self._gps.rows.copy(), self.source)
        fl.meta.update(self.meta)
        fl.imu = ImuData(self._tc.rows[:, 0].copy(), fl.imu.dtheta, fl.imu.dvel, None, fl.imu.t0)
        self.imu_t0 = float(fl.imu.t0)
        # fixes without any velocity (a log without it, fed as records; GPS_RAW_INT without
        # vel): zero velocity with UNKNOWN_VD_STD in the records, none for the set-up and the
        # problem (the moving alignment would take the zeros for receiver velocities: comma2k19
        # causal 24.6 / 43.1 m instead of 8.5 / 12.7)
        g = fl.gnss
        self._no_velocity = bool(g is not None and g.vel_std is not None and len(g)
                                 and np.all(g.vel_std[:, :2] >= UNKNOWN_VD_STD))
        if self._no_velocity:
            fl.gnss = dataclasses.replace(g, vel_n=None, vel_std=None)
        self.flight, self.init, self.config = setup_log(fl, self.source, self.grade, self.overrides)
        fl, cfg = self.flight, self.config
        info = fl.meta.get("setup", {})
        self.latency = float((info.get("gnss_delay") or {}).get("pos", 0.0) or 0.0)
        self.vel_latency = self.latency
        self.latency_log = [(float(cfg.start_time), self.latency)]
        vstd = info.get("gnss_vel_std")
        self.vel_floor = None if vstd is None else np.asarray(vstd, float)
        self.vel_floor_log = [] if vstd is None else [(float(cfg.start_time), self.vel_floor.copy())]
        go = copy.copy(cfg.graph)
        go.output = "causal"
        if self.lag is not None:
            go.lag = float(self.lag)
        self.options = go
        self.estimator = "fixed_lag" if self.lag is not None else "isam2"
        # the trailing-window still detector of the set-up (fixed window and thresholds)
        so = StandstillOptions()
        self._still_thr = thresholds(cfg.noise, fl.imu.rate, so)
        self._still_w = max(2, int(round(so.standstill_window * fl.imu.rate)))
        self._g_prep = gnssprep.in_window(fl.gnss, cfg.start_time, np.inf)
        self._gnss_used = 0
        t_cut = self._certain(float(cfg.start_time))
        if not len(t_cut):
            raise InputError(f"the set-up window ({self.setup_seconds:g} s) ends before the first keyframe after "
                             f"t_init = {cfg.start_time:.3f}: give a longer --setup-seconds", self.source)
        c2 = copy.copy(cfg)
        c2.end_time = float(t_cut[-1])
        g = self._g_prep
        flp = Flight(fl.imu, g, zupt=fl.zupt, meta=fl.meta)
        pr = GraphProblem(flp, c2, go, estimator=self.estimator, init=self.init)
        pr.zupt_candidate = self._zupt_candidates(pr.kf_t) & ~pr.static
        pr.zupt_candidate[0] = False
        self._gnss_used = 0 if g is None else int(np.searchsorted(g.t, pr.kf_t[-1], side="right"))
        self.problem = pr
        #: newest record (estimator clock) when the set-up ran: the catch-up covers up to it
        self.t_setup = float(self._clock(np.array([self.t_newest]))[0])
        self.t_setup_span = float(self.t_newest - rows[0, 0])
        self.online = OnlineEstimator(pr, self.estimator == "fixed_lag")
        # the set-up's objects (the flight, its arrays and tables) live as long as the run:
        # out of the collector's generations, a full collection no longer walks them (one
        # took 118 ms in the middle of a keyframe)
        gc.collect()
        gc.freeze()
        log.info("live: set-up on %.1f s of data: t_init %.3f, GNSS latency %.3f s; %d keyframes ready",
                 self.t_newest - rows[0, 0], cfg.start_time, self.latency, pr.K)

    def _flight_now(self) -> Flight:
        """The records received so far as a :class:`~fusion.types.Flight` (copies), on the
        estimator's clock, as the set-up takes them."""
        rows = self._imu.rows
        fl = flight_from_arrays((rows[:, 0].copy(), rows[:, 1:4].copy(), rows[:, 4:7].copy()), self._gps.rows.copy(),
                                self.source)
        fl.meta.update(self.meta)
        fl.imu = ImuData(self._tc.rows[:, 0].copy(), fl.imu.dtheta, fl.imu.dvel, None, fl.imu.t0)
        return fl

    def _latency_refit(self, t_data: float):
        """Re-estimate the GNSS latency over the run (:func:`latency_fit` on all the data
        received: an EKF + RTS on the GNSS positions and the regression of the receiver's
        velocity on it, with its sigma) when the data span reaches each of
        :data:`LATENCY_REFIT_SPANS`: in a worker thread, applied to the fixes that arrive
        from :data:`LATENCY_REFIT_APPLY` s of data later on (joined then if not done), when
        its sigma is below :data:`LATENCY_MAX_STD` and it agrees with the previous
        re-estimate (:data:`LATENCY_AGREE`). A short set-up window often shows too little
        motion for it (PX4: none in 30 s); the fixes already used keep the latency they had.
        With :attr:`refit_vel_floor` the velocity-noise floor becomes the larger of the
        current one and the one in motion. ``t_data``: newest record (raw clock)."""
        import threading
        if self._no_velocity:           # nothing to regress: the fixes carry no velocity
            return
        span = t_data - self._imu.rows[0, 0]
        if self._refit is not None:
            th, got, t_apply = self._refit
            if t_data < t_apply:
                return
            th.join()
            sys.setswitchinterval(self._switch)
            self._refit = None
            fp, fv, vstd = got.get("fit_pos"), got.get("fit_vel"), got.get("vel_std")
            t_now = float(self._clock(np.array([t_data]))[0])
            prev = self.latency_fits[-1] if self.latency_fits else (None, None, None)
            self.latency_fits.append((t_now, fp, fv))
            new = [_agreed(fp, prev[1]), _agreed(fv, prev[2])]
            if new[0] is not None or new[1] is not None:
                if new[0] is not None:
                    self.latency = new[0]
                if new[1] is not None:
                    self.vel_latency = new[1]
                self.latency_log.append((t_now, self.latency))
                log.info("live: GNSS latency re-estimated on %.0f s of data: positions %.3f s, velocity %.3f s "
                         "(applied from here on)", got["span"], self.latency, self.vel_latency)
            if self.refit_vel_floor and vstd is not None and np.all(np.isfinite(vstd)):
                self.vel_floor = vstd if self.vel_floor is None else np.maximum(self.vel_floor, vstd)
                self.vel_floor_log.append((t_now, self.vel_floor.copy()))
            return
        spans = [x for x in LATENCY_REFIT_SPANS if x > self.t_setup_span]
        if self._refits_done >= len(spans) or span < spans[self._refits_done]:
            return
        self._refits_done += 1
        fl, got = self._flight_now(), {"span": span}

        def work():
            import os
            try:        # the ordinary policy for this thread under --rt-priority (no starving)
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            except (AttributeError, OSError):
                pass
            try:
                with _quiet_thread():
                    got["fit_pos"], got["fit_vel"], got["vel_std"] = latency_fit(
                        fl, self.source, self.grade, self.overrides, (self.latency, self.vel_latency))
            except Exception as err:                     # noqa: BLE001 - a refinement only
                log.debug("live: latency re-estimation failed: %s", err)
        th = threading.Thread(target=work, name=_REFIT_THREAD, daemon=True)
        # while it runs, the estimator thread waits at most 0.5 ms (not 5) for the GIL
        self._switch = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch, 5e-4))
        th.start()
        self._refit = (th, got, t_data + LATENCY_REFIT_APPLY)

    def _prepare_gnss(self, rows):
        """New GNSS rows as the set-up prepared the first ones: the clock, the current
        latency, the frozen velocity-noise floor. A fix that a larger new latency moves
        before a fix or keyframe already used is dropped."""
        rows = rows.copy()
        rows[:, 0] = self._clock(rows[:, 0]) - self.latency
        g0 = self._g_prep
        t_used = max(float(self.problem.kf_t[-1]), float(g0.t[-1]) if g0 is not None and len(g0) else -np.inf)
        rows = rows[rows[:, 0] > t_used]
        ok = np.all(np.isfinite(rows[:, 1:4]), axis=1)
        rows = rows[ok]
        if not len(rows):
            return
        vs = rows[:, 10:13]
        if self.vel_floor is not None:
            vs = np.maximum(vs, self.vel_floor[None, :])
        if self._no_velocity:
            vel = vs = None
        else:
            vel = self._retime_velocity(rows[:, 0], rows[:, 7:10])
        g = GnssData(rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3], rows[:, 4:7], vel, vs)
        g0 = self._g_prep
        if g0 is None or not len(g0):
            self._g_prep = g
            return
        # appended in place (doubling buffers: no copy of every fix so far per fix; the views
        # handed out before stay valid), the same rows concat_gnss gives
        for name in ("t", "lat", "lon", "h", "pos_std", "vel_n", "vel_std"):
            a, b = getattr(g0, name), getattr(g, name)
            if a is None or b is None:
                setattr(g0, name, None)
            else:
                append_rows(g0, name, b)

    def _retime_velocity(self, t, v):
        """The fixes' velocities (valid ``d = vel_latency - latency`` s before their fix times
        ``t``) at those times, extrapolated with the previous fix's: ``v_k + d (v_k - v_k-1) /
        (t_k - t_k-1)`` (causal; the difference's noise is ``d / dt`` of a fix's, 0.25 for 50 ms
        at 5 Hz). Unchanged when ``d`` is 0 or there is no previous fix within 1 s."""
        d = self.vel_latency - self.latency
        out = np.array(v, float)
        tp = np.r_[np.nan if self._v_prev is None else self._v_prev[0], t[:-1]]
        vp = np.vstack([np.full((1, 3), np.nan) if self._v_prev is None else self._v_prev[1][None], out[:-1]])
        self._v_prev = (float(t[-1]), out[-1].copy())
        if d == 0.0:
            return out
        dt = t - tp
        ok = np.isfinite(dt) & (dt > 1e-3) & (dt <= 1.0) & np.all(np.isfinite(vp), axis=1)
        out[ok] = out[ok] + d * (out[ok] - vp[ok]) / dt[ok, None]
        return out

    def _certain(self, t_last: float, t_gnss_known: float | None = None) -> np.ndarray:
        """The keyframe times after ``t_last`` that are final with the data received
        (``t_gnss_known``: the GNSS data time known, if computed already)."""
        if t_gnss_known is None:
            t_gnss_known = self._clock(np.array([self.t_newest]))[0] - self.latency
        t_imu = float(self._tc.rows[-1, 0])
        g = self._g_prep
        gt = None if g is None else g.t[int(np.searchsorted(g.t, t_last, side="right")):]   # sorted
        kf = certain_keyframes(t_last, min(t_gnss_known, t_imu + self.options.keyframe_dt), gt,
                               self.options.keyframe_dt)
        return kf[kf <= t_imu]

    # --- growth and steps --------------------------------------------------------------
    def _grow(self):
        pr, dt = self.problem, self.options.keyframe_dt
        t_last = float(pr.kf_t[-1])
        # the earliest time the next keyframe could be (a grid point or a GNSS epoch) and so
        # the data time needed to be sure of it: skip the schedule until then
        wait = (np.floor(t_last / dt) + 1.0) * dt + dt / 4           # a grid point: a quarter spacing
        g = self._g_prep
        if g is not None and len(g) > self._gnss_used:
            wait = min(wait, float(g.t[self._gnss_used]))              # a fix: final once it is in
        t_gnss_known = self._clock(np.array([self.t_newest]))[0] - self.latency
        if t_gnss_known < wait + 1e-3:
            return
        kf = self._certain(t_last, t_gnss_known)
        if len(kf):
            self._extend(float(kf[-1]))

    def _extend(self, t_end: float):
        pr = self.problem
        t_last = float(pr.kf_t[-1])
        tc = self._tc.rows[:, 0]
        i0 = max(int(np.searchsorted(tc, t_last)) - 2, 0)
        i1 = int(np.searchsorted(tc, t_end, side="left")) + 1
        imu = self._imu_slice(i0, min(i1, len(tc)))
        g = self._g_prep
        gnew = None
        if g is not None:       # the fixes in (t_last, t_end] (their times increase)
            j0, j1 = np.searchsorted(g.t, [t_last, t_end], side="right")
            gnew = g.select(slice(int(j0), int(j1))) if j1 > j0 else None
        t = time.perf_counter()
        pr.extend(imu, t_end, gnew, i0, self._zupt_candidates)
        self._t_extend = time.perf_counter() - t
        self._gnss_used = 0 if g is None else int(np.searchsorted(g.t, t_end, side="right"))
        self.online.grow()

    def _imu_slice(self, i0: int, i1: int) -> ImuData:
        """Samples ``i0:i1`` as increments (the set-up's conversion: mean rate x interval)."""
        tc = self._tc.rows[:, 0]
        r = self._imu.rows
        t_prev = tc[i0 - 1] if i0 > 0 else self.imu_t0
        t = tc[i0:i1]
        dt = np.diff(np.concatenate([[t_prev], t]))[:, None]
        return ImuData(t.copy(), np.ascontiguousarray(r[i0:i1, 1:4] * dt), np.ascontiguousarray(r[i0:i1, 4:7] * dt),
                       None, float(t_prev))

    def _zupt_candidates(self, kf_t) -> np.ndarray:
        """Causal zero-velocity candidates at keyframe times ``kf_t``: the trailing-window
        still detector at the sample ending there, and no GNSS fix in the last
        :data:`ZUPT_SLACK` seconds."""
        kf_t = np.asarray(kf_t, float)
        tc = self._tc.rows[:, 0]
        w = self._still_w
        acc, gyr = self._still_thr
        out = np.zeros(len(kf_t), bool)
        g = self._g_prep
        for n, t in enumerate(kf_t):
            i = min(int(np.searchsorted(tc, t - 1e-9)), len(tc) - 1)
            if i + 1 < w:
                continue
            if g is not None and len(g):
                j = int(np.searchsorted(g.t, t, side="right")) - 1
                if j >= 0 and t - g.t[j] <= ZUPT_SLACK:
                    continue
            sl = self._imu_slice(i - w + 1, i + 1)
            flags = np.zeros(w, np.bool_)
            _moving_variance_flags(np.diff(np.r_[sl.t0, sl.t]), sl.dtheta, sl.dvel, w, acc * acc, gyr * gyr, flags)
            out[n] = bool(flags[-1])
        return out

    def _step_ready(self, final: bool = False) -> list:
        on, pr = self.online, self.problem
        last = pr.K if (final or not pr.scale_states) else pr.K - 1
        out = []
        while on.k < last:
            t = time.perf_counter()
            k = on.solve()              # the estimate of keyframe k ...
            t1 = time.perf_counter()
            rec = self.record(k)
            t2 = time.perf_counter()
            if self.emit is not None:   # ... out first,
                self.emit(rec)
            else:
                self.records.append(rec)
            self.events.append(("line", k))
            # then what the next packet does not wait for: the step's rest (the fixed lag's
            # hold test and the read-back of the keyframes leaving the window), the smoothed
            # output of those that left, the bookkeeping
            t3 = time.perf_counter()
            on.settle()
            self.events.append(("settle", k))
            if self.lag is not None:
                self._smoothed_out()
            #: per keyframe: [extend that made it, solve, record, from the packet's arrival to
            #: its feed (reading, decoding, the jitter buffer), feed to the solve, after the
            #: line (settle, smoothed output)] [s]
            t_arr = self._t_arrival if self._t_arrival is not None else self._t_feed
            self.timing.append((self._t_extend, t1 - t, t2 - t1, self._t_feed - t_arr,
                                t - self._t_feed - self._t_extend, time.perf_counter() - t3))
            self._t_extend = 0.0
            out.append(rec)
        return out

    def _smoothed_out(self, final: bool = False):
        """The keyframes that left the fixed-lag window: their smoothed records to
        ``emit_smoothed``, their segments (up to the next keyframe; at the end, all) to
        ``smoothed_nav``. Called after the causal line is out."""
        on, pr = self.online, self.problem
        left = on.pop_left()
        self.events.extend(("smoothed", j) for j in left)
        if self.emit_smoothed is not None:
            for j in left:
                self.emit_smoothed(self.smoothed_record(j))
        if self.smoothed_nav is not None and (left or final):
            j1 = pr.K - 1 if final else min(left[-1] + 1, pr.K - 1)
            if j1 > self._seg_done:
                part = pr.trajectory(on.est, segments=(self._seg_done, j1))
                part.week = int(self.flight.meta.get("gps_week", 0) or 0)
                self.smoothed_nav.append(part)
                self._seg_done = j1

    # --- output ------------------------------------------------------------------------
    def record(self, k: int) -> dict:
        """Keyframe ``k``'s causal estimate as a plain dict (JSON-ready): ``t`` [s], ``lat``,
        ``lon`` [deg], ``h`` [m], ``vel_ned`` [m/s], ``rpy`` [deg] (roll, pitch, yaw), with
        ``sigmas``: ``pos_std_ned`` [m], ``vel_std_ned`` [m/s], ``att_std`` [deg] (NED axes,
        from the smoother's marginals right after the update); ``gnss`` (a fix at this
        keyframe), ``update_ms`` (the smoother update), ``latency_ms`` (arrival of the
        packet that completed the keyframe to this record)."""
        rec, R_ne, R_nb = self._state(self.online.causal, k)
        rec["update_ms"] = 1e3 * float(self.online.t_update[-1])
        if self.sigmas:
            cov = self.online.covariance(k)
            if cov is not None:
                Px, Pv = cov
                rec["att_std"] = np.degrees(np.sqrt(np.maximum(np.diag(R_nb @ Px[:3, :3] @ R_nb.T), 0))).tolist()
                rec["pos_std_ned"] = np.sqrt(np.maximum(np.diag(R_nb @ Px[3:, 3:] @ R_nb.T), 0)).tolist()
                rec["vel_std_ned"] = np.sqrt(np.maximum(np.diag(R_ne @ Pv @ R_ne.T), 0)).tolist()
        lat_s = time.perf_counter() - self._t_arrival if self._t_arrival is not None else 0.0
        rec["latency_ms"] = 1e3 * lat_s
        self.latencies.append(lat_s)
        return rec

    def smoothed_record(self, k: int) -> dict:
        """Keyframe ``k``'s fixed-lag smoothed estimate (as it left the window) as a dict:
        the fields of :meth:`record` without sigmas and timings, with ``smoothed: true`` and
        ``lag`` [s]."""
        rec = self._state(self.online.est, k)[0]
        rec["smoothed"] = True
        rec["lag"] = float(self.lag)
        return rec

    def _state(self, st, k: int):
        """Keyframe ``k`` of ``st`` (:class:`~fusion.graph.smoother.KeyframeStates`): the
        record's state fields, ``R_ne``, ``R_nb``."""
        pr = self.problem
        lat, lon, h = earth.ecef_to_geodetic(st.p_e[k])
        R_ne = earth.rot_ne(lat, lon)
        R_nb = R_ne @ st.R_eb[k]
        rec = dict(k=int(k), t=float(pr.kf_t[k]), lat=float(np.degrees(lat)), lon=float(np.degrees(lon)),
                   h=float(h), vel_ned=(R_ne @ st.v_e[k]).tolist(),
                   rpy=np.degrees(np.asarray(dcm_to_euler(R_nb), float)).tolist(),
                   gnss=bool(pr.gnss_at[k] >= 0))
        return rec, R_ne, R_nb


class NavAppender:
    """A ``.nav`` written part by part (the live fixed lag's smoothed output): created (or
    truncated) at the first part, each part appended as whole lines in one write and
    flushed, so a reader following the file sees complete rows; :meth:`close` at the end.
    The rows are those :func:`fusion.io.navfile.write_nav` writes for the whole."""

    def __init__(self, path):
        self.path = path
        self.fh = None
        self.rows = 0

    def append(self, traj):
        text = nav_text(traj, self.path, self.rows)
        if self.fh is None:
            from pathlib import Path
            Path(self.path).parent.mkdir(parents=True, exist_ok=True)
            self.fh = open(self.path, "wb")
        self.fh.write(text)
        self.fh.flush()
        self.rows += len(traj.t)

    def close(self):
        if self.fh is not None:
            self.fh.close()
