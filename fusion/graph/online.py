"""The online estimators (iSAM2 and the incremental fixed-lag smoother) as a stepping object.

:class:`OnlineEstimator` holds one run's smoother, its divergence monitor
(:class:`ConsistencyMonitor`, re-anchoring) and the fixed lag's marginalization hold
(:class:`MarginalizationHold`): :meth:`~OnlineEstimator.step` solves the next keyframe of
its :class:`~fusion.graph.smoother.GraphProblem` (prediction, the keyframe's factors, one
smoother update, the causal read-back), :meth:`~OnlineEstimator.finish` closes the run
(iSAM2's final smoothed estimate, the statistics). A recorded flight is a loop of steps
(:meth:`~OnlineEstimator.run`, what ``fusion online FILE`` does); a live stream
(:mod:`fusion.live`) extends the problem as records arrive
(:meth:`GraphProblem.extend <fusion.graph.smoother.GraphProblem.extend>`), grows the
estimator (:meth:`~OnlineEstimator.grow`) and steps every keyframe whose data is complete.

Each keyframe ``k`` is stepped once, in order; the estimate it has right after its own
update is its causal estimate (``causal``), the one written as ``fusion online``'s output.
"""
from __future__ import annotations

import logging
import time

import gtsam
import numpy as np

from fusion import earth
from fusion.graph import factors as F
from fusion.graph.factors import B, V, X
from fusion.graph.growth import append_rows
from fusion.graph.preintegration import bias_of
from fusion.graph.isam import is_indeterminant, isam2_params, offending_key, std_from_marginals
from fusion.graph.smoother import GraphProblem, KeyframeStates, _read_states
from fusion.types import Trajectory

log = logging.getLogger("fusion.graph.smoother")


class OnlineEstimator:
    """iSAM2 (``fixed_lag=False``) or the fixed-lag smoother over a :class:`GraphProblem`,
    one keyframe per :meth:`step`.

    Parameters
    ----------
    problem : the graph builder (keyframes, preintegration, factors); it may grow between
        steps (:meth:`grow` after :meth:`GraphProblem.extend`).
    fixed_lag : the incremental fixed-lag smoother (window ``options.lag``) instead of iSAM2.
    stats : dict the run's statistics go to (timings, resets, recoveries, update times).
    record_covariance : keep each keyframe's marginal covariance right after its own update
        (:meth:`covariance`, from the marginal cache the monitor and the hold share) in
        ``causal_cov``; off by default (one Bayes-tree query per keyframe otherwise skipped
        by iSAM2 and, once the hold is released, by the fixed lag).

    Attributes
    ----------
    k : the next keyframe to step; est : the current keyframe estimates
        (:class:`~fusion.graph.smoother.KeyframeStates`); causal : each keyframe's estimate
        right after its own update; t_update : per-update wall times [s];
    causal_cov : with ``record_covariance``, ``(P_pose, P_vel)`` of the causal estimate:
        (K, 6, 6) in GTSAM's ``Pose3`` tangent (rotation, then position, body axes) and
        (K, 3, 3) ECEF velocity, NaN where GTSAM gave none; else None.
    """

    def __init__(self, problem: GraphProblem, fixed_lag: bool, stats: dict | None = None,
                 record_covariance: bool = False):
        self.problem, self.fixed_lag = problem, bool(fixed_lag)
        self.stats = {} if stats is None else stats
        opt = problem.options
        sc = problem.scale_states
        est = KeyframeStates.empty(problem.kf_t, scale=sc)
        est.R_eb[0], est.p_e[0], est.v_e[0], est.bias[0] = problem.R0, problem.p0, problem.v0, problem.bias0
        if sc:
            est.scale[0] = problem.scale0
            est.bias[0] = problem.effective_bias(0, problem.bias0, problem.scale0)
        self.est = est
        self.causal = KeyframeStates.empty(problem.kf_t, scale=sc)
        self.causal_cov = (np.full((problem.K, 6, 6), np.nan), np.full((problem.K, 3, 3), np.nan)) \
            if record_covariance else None
        self.params = isam2_params(opt, self.fixed_lag, problem.relinearize_threshold())
        self.smoother, self.hold = new_smoother(problem, self.params, self.fixed_lag)
        #: the smoother's marginals since its last update (the monitor, the hold and the live
        #: output ask for the same keyframe's: computed once)
        self.marginals = MarginalCache(self)
        self.monitor = ConsistencyMonitor(problem)
        self.window: list = []     # keyframes possibly still in the fixed-lag window
        #: fixed lag: keyframes that left the window (their smoothed estimate in ``est`` is
        #: final) and that :meth:`pop_left` has not handed out yet
        self.left: list = []
        self.t_update: list = []
        self.t_pre = 0.0
        self.n_zupt = 0
        self.k = 0
        self._unsettled = None          # keyframe solved, not settled yet (settle)
        self._leaving = None            # {keyframe: its values} read ahead by _preread ...
        self._leaving_of = None         # ... from this smoother (none since a re-anchoring)
        self.n_preread = 0              #: keyframes read back from _preread's values

    @property
    def done(self) -> bool:
        """Every keyframe of the problem stepped."""
        return self.k >= self.problem.K

    def grow(self):
        """Make room for the keyframes the problem gained (after ``problem.extend``)."""
        K = self.problem.K
        if self.causal_cov is not None and K > len(self.causal_cov[0]):
            n = K - len(self.causal_cov[0])
            self.causal_cov = tuple(np.concatenate([c, np.full((n,) + c.shape[1:], np.nan)])
                                    for c in self.causal_cov)
        for st in (self.est, self.causal):
            n = len(st.t)
            if K > n:
                more = KeyframeStates.empty(self.problem.kf_t[n:K], scale=st.scale is not None)
                for name in ("t", "R_eb", "p_e", "v_e", "bias", "scale"):
                    if getattr(st, name) is not None:
                        append_rows(st, name, getattr(more, name))

    def step(self) -> int:
        """Solve keyframe ``self.k`` (:meth:`solve`) and settle it (:meth:`settle`).
        Returns the keyframe index stepped."""
        k = self.solve()
        self.settle()
        return k

    def solve(self) -> int:
        """Keyframe ``self.k`` up to its causal estimate: predict it from ``k-1``, add its
        factors (IMU factor of segment ``k-1``, GNSS, priors, gated zero velocity), update
        the smoother, read the causal estimate back (and, for the fixed lag, first the
        keyframes leaving the window). The rest of the step (:meth:`settle`) can wait until
        the estimate is out; it runs before the next :meth:`solve` at the latest. Returns
        the keyframe index solved."""
        self.settle()
        problem, opt, k = self.problem, self.problem.options, self.k
        K, sc, est, causal, monitor = problem.K, problem.scale_states, self.est, self.causal, self.monitor
        if k >= K:
            raise IndexError(f"keyframe {k}: the problem has {K}")
        if self.fixed_lag and k > 0:
            self.left.extend(self.read_leaving(problem.kf_t[k] - opt.lag + 1e-6))
        if k > 0:
            t = time.perf_counter()
            predict_next(problem, est, k)
            self.t_pre += time.perf_counter() - t
        # the sample ending at keyframe k (lever-arm rate of GNSS velocity) is segment k-1's
        fs, extra = problem.factors_at(k, est.R_eb[k], est.bias[max(k - 1, 0)])
        if monitor.diverged(self.marginals, k, est):
            if self.fixed_lag:      # the window leaves with the old smoother: its smoothed estimates
                self.left.extend(self.read_leaving())
            self.smoother, self.hold = new_smoother(problem, self.params, self.fixed_lag, k)
            self.marginals.clear()
            fs = monitor.reanchor(k, est, fs)
        if problem.zupt_candidate[k] and np.linalg.norm(est.v_e[k]) < opt.causal_zupt_vmax \
                and np.linalg.norm(est.v_e[k] - causal.v_e[k - 1]) < opt.causal_zupt_dvmax:
            fs.append(F.zero_velocity_factor(V(k), opt.zupt_sigma))
            self.n_zupt += 1
        graph = gtsam.NonlinearFactorGraph()
        for f in fs:
            graph.add(f)
        values = problem.values_at(k, est, extra)
        if monitor.first == k and k > 0 and sc and not problem.scale_first[k]:
            values.insert(problem.scale_key(k), np.asarray(est.scale[k], float))    # re-anchored mid-block
        t = time.perf_counter()
        self.marginals.clear()
        if self.fixed_lag:
            stamps = self.hold.stamps(k, values, problem)
            update_fixed_lag(self.smoother, graph, values, stamps, problem, self.stats)
        else:
            update_isam2(self.smoother, graph, values, problem, self.stats)
        self.t_update.append(time.perf_counter() - t)
        # read back the newest keyframe (causal); for the fixed lag it stays in the window
        # list until it leaves (read_leaving)
        if self.fixed_lag:
            self.window.append(k)
        self._read([k])
        causal.copy_from(est, k)
        self.k = k + 1
        self._unsettled = k
        return k

    def settle(self):
        """What the last :meth:`solve` left for after its estimate is out: the recorded
        marginal (``record_covariance``), the fixed lag's hold test (its yaw sigma decides
        the next update's time stamps) and the read-back of the window's keyframes that the
        next update may marginalize (:meth:`_preread`). Nothing here changes an estimate;
        a no-op when there is nothing to settle."""
        k = self._unsettled
        if k is None:
            return
        self._unsettled = None
        if self.causal_cov is not None:
            cov = self.covariance(k)
            if cov is not None:
                self.causal_cov[0][k], self.causal_cov[1][k] = cov
        if self.fixed_lag:
            self.hold.observe(self.marginals, k, self.est)
            self._preread(k)

    def _preread(self, k: int):
        """Fixed lag, after keyframe ``k``'s update: read the window's keyframes that the next
        update can marginalize (time at most ``kf_t[k] + 2 keyframe_dt - lag``: the next
        keyframe is at most a grid spacing and a quarter later) into ``_leaving`` (the
        smoother does not change before that update, so :meth:`read_leaving` takes them from
        there: the same values, read off the critical path)."""
        sm, problem = self.smoother, self.problem
        opt = problem.options
        t_max = problem.kf_t[k] + 2.0 * opt.keyframe_dt - opt.lag + 1e-6
        sc = problem.scale_states
        self._leaving = {j: (sm.calculateEstimatePose3(X(j)), sm.calculateEstimateVector(V(j)),
                             sm.calculateEstimateConstantBias(B(j)),
                             sm.calculateEstimateVector(problem.scale_key(j)) if sc else None)
                         for j in self.window if problem.kf_t[j] <= t_max and j >= self.monitor.first}
        self._leaving_of = sm

    def _read(self, ks, pre: dict | None = None):
        """Keyframes ``ks`` from the smoother into ``est`` (those before a reset keep their
        last estimate); ``pre``: values already read from this smoother since its last update
        (:meth:`_preread`)."""
        sm, est, problem = self.smoother, self.est, self.problem
        sc = problem.scale_states
        for j in ks:
            if j < self.monitor.first:
                continue
            got = None if pre is None else pre.get(j)
            if got is not None:
                self.n_preread += 1
            else:
                got = (sm.calculateEstimatePose3(X(j)), sm.calculateEstimateVector(V(j)),
                       sm.calculateEstimateConstantBias(B(j)),
                       sm.calculateEstimateVector(problem.scale_key(j)) if sc else None)
            est.set_from(j, *got)

    def read_leaving(self, t_cut: float = np.inf):
        """Fixed lag: read the window's keyframes at or before ``t_cut`` (those the next
        update marginalizes: their fixed-lag smoothed estimate) and drop them from the list.

        Called at the start of the next step (the smoother has not changed since the last
        update, so this is the estimate they had when they left) and by :meth:`finish`
        (``t_cut`` infinite); the next keyframe's time is then known without waiting for it.
        Returns the keyframes read.
        """
        kf_t = self.problem.kf_t
        out = [j for j in self.window if kf_t[j] <= t_cut]
        pre, self._leaving = self._leaving, None
        self._read(out, pre if self._leaving_of is self.smoother else None)
        self._leaving_of = None
        self.window = [j for j in self.window if kf_t[j] > t_cut]
        return out

    def pop_left(self) -> list:
        """The keyframes that left the fixed-lag window since the last call, in order (their
        smoothed estimates ``est`` will not change again)."""
        out, self.left = self.left, []
        return out

    def covariance(self, k: int):
        """Marginal covariances of keyframe ``k`` in the smoother now: ``(P_pose, P_vel)``,
        (6, 6) in GTSAM's ``Pose3`` tangent (body-frame rotation, then position in body
        axes) and (3, 3) ECEF velocity; None when GTSAM cannot give them."""
        try:
            return self.marginals.marginalCovariance(X(k)), self.marginals.marginalCovariance(V(k))
        except RuntimeError:
            return None

    def run(self) -> KeyframeStates:
        """Step every keyframe, then :meth:`finish`."""
        while self.k < self.problem.K:
            self.step()
        return self.finish()

    def finish(self) -> KeyframeStates:
        """Close the run: iSAM2's final (smoothed) estimate of every keyframe since the last
        re-anchoring (marginals with ``options.marginals``), the statistics into
        ``self.stats`` (``causal`` the causal estimates). Returns the final estimates."""
        self.settle()
        problem, stats, est, monitor = self.problem, self.stats, self.est, self.monitor
        K = self.k
        if self.fixed_lag:
            self.left.extend(self.read_leaving())
        else:
            final = self.smoother.calculateEstimate()
            est = _read_states(problem, final, est, range(monitor.first, K))
            if problem.options.marginals and not monitor.resets:
                std_from_marginals(problem, est, self.smoother.marginalCovariance)
        t_update = self.t_update
        stats["t_preintegrate"] = self.t_pre
        stats["causal_zupts"] = self.n_zupt
        if self.fixed_lag:
            stats["hold_release"] = self.hold.released_at
        stats["resets"] = monitor.resets
        stats["update_ms_mean"] = 1e3 * float(np.mean(t_update)) if t_update else 0.0
        stats["update_ms_max"] = 1e3 * float(np.max(t_update)) if t_update else 0.0
        stats["update_ms"] = 1e3 * np.asarray(t_update, float)     #: per-keyframe update times [ms]
        for q in (50, 99):
            stats[f"update_ms_p{q}"] = float(np.percentile(stats["update_ms"], q)) if t_update else 0.0
        stats["causal"] = self.causal
        return est


class MarginalCache:
    """``marginalCovariance(key)`` of the estimator's current smoother, each key computed once
    between two updates (:meth:`clear` at every update and re-anchoring). A failure is
    re-raised each time, as GTSAM's own call would."""

    def __init__(self, owner: OnlineEstimator):
        self.owner = owner
        self._cov: dict = {}

    def clear(self):
        self._cov.clear()

    def marginalCovariance(self, key):
        key = int(key)
        got = self._cov.get(key)
        if got is None:
            try:
                got = self.owner.smoother.marginalCovariance(key)
            except RuntimeError as err:
                got = err
            self._cov[key] = got
        if isinstance(got, RuntimeError):
            raise got
        return got


def run_online(problem: GraphProblem, stats: dict, fixed_lag: bool) -> KeyframeStates:
    """A whole recorded problem through :class:`OnlineEstimator` (``fusion online FILE``)."""
    return OnlineEstimator(problem, fixed_lag, stats).run()


def predict_next(problem: GraphProblem, est: KeyframeStates, k: int):
    """Preintegrate segment ``k-1`` from the estimate at ``k-1`` and predict keyframe ``k``.

    The bias of the preintegration is the latest estimate of segment ``k-1``'s (effective)
    bias; with scale states keyframe ``k`` starts from the same bias proper and scales,
    ``E_k = E_{k-1} + (D_k - D_{k-1}) S_{k-1}``.
    """
    s = k - 1
    pim = problem.make_pim(s, est.p_e[s], est.v_e[s], est.bias[s])
    b = bias_of(est.bias[s])
    x = gtsam.NavState(gtsam.Rot3(est.R_eb[s]), est.p_e[s], est.v_e[s])
    y = pim.predict(x, b)
    est.R_eb[k] = y.attitude().matrix()
    est.p_e[k] = y.position()
    est.v_e[k] = y.velocity()
    if problem.scale_states:
        est.scale[k] = est.scale[s]
        est.bias[k] = est.bias[s] + (problem.D[k] - problem.D[s]) * est.scale[s]
    else:
        est.bias[k] = est.bias[s]


def new_smoother(problem: GraphProblem, params, fixed_lag: bool, k0: int = 0):
    """A fresh iSAM2 or fixed-lag smoother starting at keyframe ``k0`` (and the fixed lag's
    marginalization hold)."""
    if fixed_lag:
        return gtsam.IncrementalFixedLagSmoother(problem.options.lag, params), MarginalizationHold(problem, k0)
    return gtsam.ISAM2(params), None


class ConsistencyMonitor:
    """Divergence test of the online estimators and their re-anchoring.

    Before keyframe ``k``'s update, a GNSS position fix there is compared with the
    prediction: innovation ``nu = p_fix - (p_k + R_eb,k l_b)``, covariance
    ``S = C_p(k-1) + C_fix`` (``C_p`` the last keyframe's position marginal, which holds
    the growth through an outage), normalized innovation squared ``nu' S^-1 nu`` against
    the ``1 - reset_prob`` quantile of chi2(3) (the filter's innovation gate, memo
    appendix A). A consistent estimator absorbs a surprising fix within one or two epochs;
    a diverged one (wrong heading or bias, the robust loss then down-weighting every
    returning fix) keeps failing. After ``reset_count`` consecutive failures the
    estimator restarts at keyframe ``k``: position from the fix, velocity from the GNSS
    velocity when there is one (else the prediction), attitude kept, biases back to the
    set-up's, all with the set-up's initial sigmas (velocity and attitude at least the
    prediction's error scale); the keyframes before stay as they were.
    """

    def __init__(self, problem: GraphProblem):
        opt = problem.options
        self.problem = problem
        self.on = opt.reset_prob is not None and problem.gnss is not None
        self.gate = _chi2_quantile(1.0 - opt.reset_prob, 3) if self.on else np.inf
        self.count = 0
        self.resets: list = []
        self.first = 0          # first keyframe of the current smoother

    def diverged(self, smoother, k: int, est: KeyframeStates) -> bool:
        pr = self.problem
        if not self.on or k == 0 or k - 1 < self.first:
            return False
        j = pr.gnss_at[k]
        if j < 0:
            return False
        try:
            Pt = smoother.marginalCovariance(X(k - 1))[3:, 3:]
        except RuntimeError:
            return False
        R = est.R_eb[k - 1]
        S_ = R @ Pt @ R.T + pr.cov_ant[j]
        nu = pr.p_ant[j] - (est.p_e[k] + est.R_eb[k] @ pr.lever)
        nis = float(nu @ np.linalg.solve(S_, nu))
        self.count = self.count + 1 if nis > self.gate else 0
        if self.count < pr.options.reset_count:
            return False
        self.count = 0
        self.resets.append(float(pr.kf_t[k]))
        log.warning("online: %d GNSS fixes inconsistent with the estimate (NIS %.0f > %.1f) at t=%.2f: re-anchoring",
                    pr.options.reset_count, nis, self.gate, pr.kf_t[k])
        return True

    def reanchor(self, k: int, est: KeyframeStates, fs: list) -> list:
        """Keyframe ``k``'s new start: ``est`` reset in place; ``fs`` without the factors
        that reach back to keyframe ``k-1``, plus the priors."""
        pr = self.problem
        self.first = k
        j = pr.gnss_at[k]
        est.p_e[k] = pr.p_ant[j] - est.R_eb[k] @ pr.lever
        vel_std = np.maximum(pr.vel_std0, 1.0)
        if pr.v_ant is not None and np.all(np.isfinite(pr.v_ant[j])):
            est.v_e[k] = pr.v_ant[j]
            vel_std = np.maximum(pr.vel_std0, pr.vel_std[j])
        lat, lon = earth.ecef_to_geodetic(est.p_e[k])[:2]
        pos_std = np.sqrt(np.maximum(np.diag(earth.rot_ne(lat, lon) @ pr.cov_ant[j] @ earth.rot_ne(lat, lon).T),
                                     pr.pos_std0 ** 2))
        att_std = np.maximum(pr.att_std0, np.radians([5.0, 5.0, 30.0]))
        old = {int(X(k - 1)), int(V(k - 1)), int(B(k - 1))}
        if pr.scale_states and pr.scale_key(k - 1) != pr.scale_key(k):
            old.add(int(pr.scale_key(k - 1)))
        keep = [f for f in fs if not old.intersection(int(x) for x in f.keys())]
        keep.append(F.pose_prior(X(k), est.pose(k), lat, lon, att_std, pos_std))
        keep.append(F.velocity_prior(V(k), est.v_e[k], lat, lon, vel_std))
        if pr.scale_states:
            est.scale[k] = pr.scale0
            est.bias[k] = pr.effective_bias(k, pr.bias0, pr.scale0)
            keep.append(F.effective_bias_prior(B(k), pr.scale_key(k), pr.D[k], pr.bias0, pr.bias_std0))
            keep.append(F.scale_prior(pr.scale_key(k), pr.scale0, pr.scale_std0))
        else:
            est.bias[k] = pr.bias0
            keep.append(F.bias_prior(B(k), pr.bias0, pr.bias_std0))
        return keep


def _chi2_quantile(prob: float, dof: int) -> float:
    from fusion.gnss_screen import chi2_quantile     # scipy.special, not scipy.stats (~1 s import)
    return chi2_quantile(prob, dof)


class MarginalizationHold:
    """Fixed lag: keep every keyframe in the window until the attitude has converged.

    A marginal factor keeps the Jacobians of the linearization point at which it was taken.
    At a start with a GNSS-derived heading (30 deg sigma) the first seconds' keyframes are
    linearized at a heading that later moves by tens of degrees; marginalized then, they tie
    accelerometer bias, tilt and velocity in a frame rotated by that error for good (F450:
    accelerometer bias frozen at 0.9 m/s^2, outage errors 77/163 m against iSAM2's 13/18 m).
    So the window's time stamps are refreshed (nothing leaves it) until the newest keyframe's
    yaw sigma is below ``options.hold_yaw_std`` -- where the second-order term of a rotation
    Jacobian, ~sigma^2/2, is negligible -- or ``options.hold_max`` seconds have passed; then
    ordinary marginalization by ``options.lag`` resumes.
    """

    def __init__(self, problem: GraphProblem, k0: int = 0):
        opt = problem.options
        self.problem = problem
        self.on = opt.hold_yaw_std is not None and opt.hold_yaw_std > 0
        self.keys: dict = {}
        self.released_at = None
        self.t0 = float(problem.kf_t[k0])

    def stamps(self, k: int, values, problem: GraphProblem) -> dict:
        t = float(problem.kf_t[k])
        new = list(values.keys())
        if problem.scale_states:      # the block's scale lives as long as its newest keyframe
            new.append(problem.scale_key(k))
        if not self.on:
            return {key: t for key in new}
        self.keys.update(dict.fromkeys(new))
        return {key: t for key in self.keys}

    def observe(self, smoother, k: int, est: "KeyframeStates"):
        """After the update of keyframe ``k``: release the hold once the yaw has converged."""
        if not self.on:
            return
        opt = self.problem.options
        t = float(self.problem.kf_t[k])
        done = t - self.t0 >= opt.hold_max
        if not done:
            try:
                P = smoother.marginalCovariance(X(k))[:3, :3]
            except RuntimeError:
                return
            lat, lon = earth.ecef_to_geodetic(est.p_e[k])[:2]
            R_nb = earth.rot_ne(lat, lon) @ est.R_eb[k]
            done = float(np.sqrt(max((R_nb @ P @ R_nb.T)[2, 2], 0.0))) < opt.hold_yaw_std
        if done:
            self.on = False
            self.keys = {}
            self.released_at = t


def _recovering_update(update, retry, linearization_point, values, problem, stats, name):
    """Run ``update()``; on an IndeterminantLinearSystemException put a weak prior on the
    variable GTSAM names (at its linearization point), log it, ``retry(prior_graph)``, and
    repeat up to ``options.max_recoveries`` times (the failed update kept its factors)."""
    try:
        update()
        return
    except RuntimeError as err:
        if not is_indeterminant(err):
            raise
        err0 = err
    for attempt in range(problem.options.max_recoveries):
        key = offending_key(err0)
        lin = linearization_point()
        src = lin if (key is not None and lin.exists(key)) else values
        if key is None or not src.exists(key):
            raise err0
        log.warning("%s: indeterminant system near %s: weak prior added", name, gtsam.DefaultKeyFormatter(key))
        stats.setdefault("recoveries", []).append(gtsam.DefaultKeyFormatter(key))
        g = gtsam.NonlinearFactorGraph()
        g.add(F.weak_prior(key, src))
        try:
            retry(g)
            return
        except RuntimeError as err:
            if not is_indeterminant(err):
                raise
            err0 = err
    raise err0


def update_isam2(isam, graph, values, problem, stats):
    def retry(g):
        up = gtsam.ISAM2UpdateParams()
        up.force_relinearize = True
        isam.update(g, gtsam.Values(), up)
    _recovering_update(lambda: isam.update(graph, values), retry, isam.getLinearizationPoint, values,
                       problem, stats, "iSAM2")


def update_fixed_lag(smoother, graph, values, stamps, problem, stats):
    _recovering_update(lambda: smoother.update(graph, values, stamps),
                       lambda g: smoother.update(g, gtsam.Values(), {}), smoother.getLinearizationPoint, values,
                       problem, stats, "fixed lag")


def smoothed_output(problem: GraphProblem, est: KeyframeStates) -> Trajectory:
    """The fixed lag's second output: each keyframe as it left the window (``lag`` s after
    it was newest), predicted to full rate like the first."""
    traj = problem.trajectory(est, dict(estimator="fixed_lag", output="smoothed", lag=problem.options.lag))
    return traj
