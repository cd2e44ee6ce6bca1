"""``fusion validate CONFIG_OR_LOG --out DIR``: score estimators on the GNSS they never saw.

On a real flight there is no truth; the onboard solution of a log is another estimator's
output. What scores an estimator honestly is the GNSS it was not given: fixes (position
and velocity) are withheld in outages and the estimate is compared with them afterwards.

Protocol
--------
1. Set-up: :func:`fusion.pipeline.load` (a log: alignment, GNSS delays the log states,
   noise from ``grade``; a KF-GINS YAML config: its initial state, its outage keys taken
   over as the default outages). The set-up's automatic GNSS latency estimate is switched
   off here (it looks at every fix) and redone in step 4 on the seen fixes only.
2. Outages, one rule: :func:`fusion.gnssprep.outage_mask` (OB_GINS semantics: the fixes at
   ``T0 + kP <= t < T0 + kP + L`` are withheld), with ``T0`` counted from the start of the
   data -- the first IMU epoch of a log, the ``starttime`` of a config. An outage starting
   before the alignment has finished with the GNSS (the end of the set-up's heading fit
   over GNSS velocity) is not withheld and is listed as skipped: the initial heading of
   every estimator would otherwise come from fixes inside it. When the default heading fit
   (30 s of motion) runs into the first outage it is shortened to end at that outage's
   start, if that leaves at least :data:`MIN_HEADING_FIT` seconds of motion; otherwise
   that outage is skipped and the next one tried.
3. Withholding: the fixes are removed from ``flight.gnss`` after the set-up; standstill
   intervals the set-up confirmed with GNSS speed are cut out of the outages (the
   estimators' own IMU-only detectors still act there).
4. Latency, calibrated once on the seen fixes: the changes of the receiver velocity (or,
   without one, of differenced positions) over 1 s between seen fixes are matched with
   the IMU's velocity increments over the same span moved by ``tau`` (attitude from the
   EKF + RTS on the seen positions; the IMU clock says when the vehicle accelerated,
   whatever the fixes' time tags say), an accelerometer bias and a tilt fitted away: the
   least mean squared mismatch over a 0.02 s grid in [-0.1, 0.6] s, refined by a parabola
   through the minimum, and once more with the RTS rerun on the fixes so moved. Fixes
   without velocity are not calibrated (differenced positions are far too noisy). Every fix, seen and withheld, is then moved to
   ``t - tau`` before any estimator runs, and scoring uses the same times. A delay the
   log states (InertialNav ``timing.txt``) or a ``gnss_latency`` override is used as
   given instead.
5. Estimators (:data:`ESTIMATORS`), each through :func:`fusion.pipeline.estimate`.
6. Score at the antenna: the estimate (IMU position) interpolated at each fix time plus
   ``R_nb l_b`` (the lever arm), the horizontal distance to the fix in its local NED
   frame. Per outage: the largest distance over the withheld fixes and the distance at
   the outage's last withheld fix; mean and max over the outages. Only complete outages
   count (GNSS back before the estimate ends). On the seen fixes: the RMS horizontal
   residual, and the residual at the first seen fix 10 s after each outage (max over
   outages: how far the estimate still is from the fixes once they are back -- a
   diverging run stays far).

Outputs in ``DIR``: ``validate.md``, ``validate.json`` (one row per estimator) and
``validate.png`` (horizontal error against the time since the outage started, one line
per estimator: the mean over the outages, the single outages thin).
"""
from __future__ import annotations

import copy
import dataclasses
import json
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from fusion.earth import earth_rate_n, normal_gravity
from fusion.ekf.run import rts_config
from fusion.errors import InputError, OptionError
from fusion.gnssprep import outage_mask
from fusion.io.detect import read_log
from fusion.io.kfgins_yaml import load_config
from fusion.metrics import antenna_distance, interpolate_trajectory  # noqa: F401 (antenna_distance re-exported; its home is metrics)
from fusion.pipeline import _grades, estimate, load as load_flight, setup_log
from fusion.report import jsonable, write_text

#: estimator name -> label
ESTIMATORS = {
    "batch": "batch smoother",
    "rts": "EKF + RTS",
    "ekf": "EKF forward",
    "fixed_lag": "fixed lag (causal)",
    "fixed_lag_smoothed": "fixed lag (smoothed)",
    "isam2": "iSAM2 (causal)",
    "navigate": "free inertial",
}
DEFAULT_ESTIMATORS = ("batch", "rts", "ekf", "fixed_lag")
#: default outages per grade: (T0 after the start of the data [s], length L [s], period P [s]).
#: Consumer MEMS (PX4 / ArduPilot boards) drift tens of metres in 20 s; the industrial and
#: tactical figures are the OB_GINS benchmark setting of the i2Nav drives (60 s every 150 s);
#: navigation grade drifts decimetres in a minute, so its outages are 120 s every 300 s. The
#: higher grades start later: their static alignment (gyrocompassing) takes longer.
DEFAULT_OUTAGES = {
    "consumer": (30.0, 20.0, 60.0),
    "industrial": (120.0, 60.0, 150.0),
    "tactical": (120.0, 60.0, 150.0),
    "navigation": (120.0, 120.0, 300.0),
}
#: least motion [s] a heading fit shortened to end at the first outage may keep
MIN_HEADING_FIT = 10.0
#: the residual "after GNSS returns" is taken at the first seen fix this long after it [s]
RECOVERY_DELAY = 10.0
LATENCY_GRID = np.arange(-0.1, 0.6001, 0.02)
_EPS = 1e-3


# --- the estimators ---------------------------------------------------------------------
#: validate's estimator names -> :data:`fusion.pipeline.ESTIMATORS`
PIPELINE_NAMES = dict(batch="smooth", ekf="filter", rts="filter_rts", fixed_lag="fixed_lag", isam2="isam2",
                      navigate="navigate", fixed_lag_smoothed="fixed_lag")


def _run_estimator(name: str, flight, init, cfg, lag: float = 10.0, cache: dict | None = None):
    """Run estimator ``name`` on ``flight`` (:func:`fusion.pipeline.estimate`): the estimate
    as a Trajectory. ``cache`` shares one EKF pass between ``ekf`` (its forward output) and
    ``rts`` (the smoothed one), and one fixed-lag run between ``fixed_lag`` (causal) and
    ``fixed_lag_smoothed`` (its second output, each keyframe as it left the window)."""
    if name in ("ekf", "rts"):
        key = ("ekf", id(flight.gnss))
        res = None if cache is None else cache.get(key)
        if res is None:
            res = estimate("filter_rts", flight, init, cfg).meta["ekf_result"]
            if cache is not None:
                cache[key] = res
        return res.smoothed.trajectory(with_std=False) if name == "rts" else res.trajectory(with_std=False)
    if name in ("fixed_lag", "fixed_lag_smoothed"):
        # one fixed-lag run gives both rows: the causal output and its smoothed second output
        # (each keyframe as it left the window, ``lag`` s late)
        key = ("fixed_lag", id(flight.gnss), float(lag))
        traj = None if cache is None else cache.get(key)
        if traj is None:
            traj = estimate("fixed_lag", flight, init, cfg, lag=float(lag))
            if cache is not None:
                cache[key] = traj
        return traj.meta["smoothed"] if name == "fixed_lag_smoothed" else traj
    return estimate(PIPELINE_NAMES[name], flight, init, cfg)


# --- input and set-up -------------------------------------------------------------------
def _is_config(path) -> bool:
    return Path(path).suffix.lower() in (".yaml", ".yml")


def _setup(path, grade, overrides, quiet=True, raw: dict | None = None):
    """:func:`fusion.pipeline.load` with the library's warnings kept quiet.

    ``raw`` (a log only): a dict keeping the log as read (``raw["flight"]``) between calls,
    so that a second set-up of the same log (another heading window) runs
    :func:`fusion.pipeline.setup_log` on a copy of it instead of reading the file again."""
    try:
        with warnings.catch_warnings():
            if quiet:
                warnings.simplefilter("ignore")
            if raw is None or grade not in _grades():
                flight, init, cfg = load_flight(path, grade, overrides)
            else:
                if "flight" not in raw:
                    raw["flight"] = read_log(path)
                flight, init, cfg = setup_log(copy.deepcopy(raw["flight"]), path, grade, overrides)
    except ValueError as e:
        if isinstance(e, (InputError, OptionError)):
            raise
        raise OptionError("--set", str(e)) from None
    return flight, init, cfg


def alignment_end(flight, cfg) -> float:
    """The last time whose GNSS the set-up's alignment used: the end of the heading fit
    over GNSS velocity (or of its window for the course fallback), else the start."""
    info = flight.meta.get("setup") or {}
    end = float(cfg.start_time)
    hf = info.get("heading_fit")
    if hf is not None and str(info.get("heading", "")).startswith("GNSS"):
        end = max(end, float(hf["window"][1]))
    return end


def check_outage(outage):
    """``(T0, L, P)`` as floats, or an :class:`OptionError` naming what is wrong."""
    try:
        T0, L, P = (float(x) for x in outage)
    except (TypeError, ValueError):
        raise OptionError("--outage", f"needs three numbers T0 LEN PERIOD, got {outage!r}") from None
    if not (np.isfinite(T0) and np.isfinite(L) and np.isfinite(P)) or T0 < 0 or L <= 0:
        raise OptionError("--outage", f"need T0 >= 0 and LEN > 0, got T0={T0:g} LEN={L:g}")
    if P <= L:
        raise OptionError("--outage", f"PERIOD must exceed LEN (GNSS has to come back), got LEN={L:g} PERIOD={P:g}")
    return T0, L, P


def _outage_start(t0, period, k):
    return t0 + k * period


def load(source, grade: str = "consumer", overrides: dict | None = None, outage=None, quiet: bool = True):
    """Set up ``source`` (a log or a KF-GINS YAML config) for validation.

    Returns ``(flight, cfg, plan)``: ``plan`` has ``t_data0`` (start of the data), the
    outage rule in absolute time (``t0``, ``length``, ``period``), ``first_k`` (the first
    outage withheld) and ``alignment_end``, ``skipped`` outages and notes.
    """
    ov = dict(overrides or {})
    notes = []
    if outage is not None:
        check_outage(outage)
    p = Path(source)
    if not p.exists():
        raise InputError("no such file or folder", p)
    if _is_config(p):
        raw = load_config(p, unknown="warn")
        if outage is None and raw.use_outage:
            outage = (raw.outage_time - raw.start_time, raw.outage_len, raw.outage_period)
            notes.append("outages from the config's isuseoutage keys")
        flight, init, cfg = _setup(p, grade, dict(ov, use_outage=False), quiet)
        flight.meta["validate_input"] = "config"
        flight.meta.setdefault("setup", {})
        t_data0 = float(cfg.start_time)
    else:
        user_latency = "gnss_latency" in ov
        ov.setdefault("gnss_latency", 0.0)
        raw: dict = {}                     # the log as read, kept for a second set-up
        flight, init, cfg = _setup(p, grade, ov, quiet, raw)
        flight.meta["validate_input"] = "log"
        flight.meta["validate_user_latency"] = user_latency
        t_data0 = float(flight.imu.t0)
    if flight.gnss is None or len(flight.gnss) < 2:
        raise InputError("no GNSS fixes: nothing to withhold and score against", p)
    if outage is None:
        outage = DEFAULT_OUTAGES.get(grade, DEFAULT_OUTAGES["consumer"])
        notes.append(f"default outages for the {grade} grade")
    T0, L, P = check_outage(outage)
    t0 = t_data0 + T0
    t_end = min(float(cfg.end_time), float(flight.gnss.t[-1]))
    if t0 >= t_end:
        raise OptionError("--outage", f"T0={T0:g} s is after the end of the data ({t_end - t_data0:.1f} s)")

    # the first outage the alignment leaves alone
    skipped = []
    a_end = alignment_end(flight, cfg)
    info = flight.meta.get("setup") or {}
    hf = info.get("heading_fit")
    k = 0
    if a_end > t0 + _EPS and hf is not None and "heading_window" not in ov:
        t_mv = float(hf["t_move"])
        while _outage_start(t0, P, k) < t_end and _outage_start(t0, P, k) - t_mv < MIN_HEADING_FIT:
            k += 1
        s = _outage_start(t0, P, k)
        if s < t_end and s < a_end:
            hw = s - t_mv
            ov2 = dict(ov, heading_window=hw)
            flight, init, cfg = _setup(p, grade, ov2, quiet, raw)
            flight.meta["validate_input"] = "log"
            flight.meta["validate_user_latency"] = "gnss_latency" in (overrides or {})
            notes.append(f"heading fit shortened to {hw:.1f} s of motion so that it ends at the first outage "
                         f"({s - t_data0:.1f} s)")
            a_end = alignment_end(flight, cfg)
    while _outage_start(t0, P, k) < a_end - _EPS:
        k += 1
    for j in range(k):
        skipped.append(dict(start=_outage_start(t0, P, j) - t_data0,
                            reason=f"starts before the alignment ends ({a_end - t_data0:.1f} s): GNSS kept"))
    if _outage_start(t0, P, k) >= t_end:
        raise OptionError("--outage", f"no outage starts after the alignment ends ({a_end - t_data0:.1f} s after the "
                                      f"start) and before the GNSS ends ({t_end - t_data0:.1f} s); choose a later T0 "
                                      f"or shorter PERIOD")
    plan = dict(init=init, t_data0=t_data0, t0=t0, length=L, period=P, first_k=k, alignment_end=a_end,
                outage_rel=(T0, L, P), skipped=skipped, notes=notes)
    return flight, cfg, plan


def withhold_mask(t, plan) -> np.ndarray:
    """Fixes withheld by the plan: :func:`fusion.gnssprep.outage_mask`, outages from ``first_k`` on."""
    t = np.asarray(t, float)
    m = outage_mask(t, plan["t0"], plan["length"], plan["period"])
    k = np.floor((t - plan["t0"] + _EPS) / plan["period"])
    return m & (k >= plan["first_k"])


def _cut_intervals(iv, windows):
    """(K, 2) intervals with the (start, end) ``windows`` removed."""
    out = []
    for a, b in np.asarray(iv, float).reshape(-1, 2):
        segs = [(a, b)]
        for s, e in windows:
            nxt = []
            for x, y in segs:
                if y <= s or x >= e:
                    nxt.append((x, y))
                    continue
                if x < s:
                    nxt.append((x, s))
                if y > e:
                    nxt.append((e, y))
            segs = nxt
        out += [sg for sg in segs if sg[1] - sg[0] > 0]
    return np.asarray(out, float).reshape(-1, 2)


def _shift(g, tau):
    return dataclasses.replace(g, t=np.asarray(g.t, float) - tau)


def imu_velocity_history(traj, imu, lever=None):
    """The IMU's cumulative NED velocity change ``(t, dv)`` at its epochs inside ``traj``,
    resolved with the estimate's attitude: ``dv_n = sum R_nb (dv_b - b_a dt) + (g_n - 2
    w_ie_n x v_n) dt`` (memo eq. 4 and appendix E; the transport rate is left out: < 1e-4 of
    the specific force here), plus the antenna's velocity relative to the IMU, ``R_nb (w_ib_b
    x l_b)``, when a ``lever`` is given. The IMU clock fixes when each increment happened,
    whatever the fixes' time tags say; differences of ``dv`` at two times are velocity
    changes."""
    k = (imu.t > traj.t[0]) & (imu.t <= traj.t[-1])
    t, dvel, dt = imu.t[k], imu.dvel[k], imu.dt[k]
    s = interpolate_trajectory(traj, t)
    ba = np.zeros((len(t), 3))
    if traj.accel_bias is not None:
        ab = np.asarray(traj.accel_bias, float)
        ba = np.stack([np.interp(t, traj.t, ab[:, i]) for i in range(3)], -1) if ab.ndim == 2 else ab + ba
    f = np.einsum("nij,nj->ni", s["R_nb"], dvel - ba * dt[:, None])
    g = np.zeros((len(t), 3))
    g[:, 2] = normal_gravity(s["lat"], s["h"])
    cor = -2.0 * np.cross(earth_rate_n(s["lat"]), s["vel_n"])
    cum = np.cumsum(f + (g + cor) * dt[:, None], 0)
    if lever is not None and np.any(lever):
        w = imu.dtheta[k] / dt[:, None]
        cum = cum + np.einsum("nij,nj->ni", s["R_nb"], np.cross(w, np.asarray(lever, float)))
    return t, cum


def latency_cost(traj, imu, tv, v, i0, i1, lever, lags):
    """Mismatch of GNSS velocity changes ``v[i1] - v[i0]`` and the IMU's
    (:func:`imu_velocity_history`) over the same windows moved by each lag: mean squared
    residual after a least-squares fit of the nuisances (a body-frame accelerometer bias
    ``R_nb b dt`` and a NED offset ``c dt``: a tilt error, ``g x dtheta``), with the windows
    beyond 3 robust sigmas dropped once."""
    th, cum = imu_velocity_history(traj, imu, lever)
    at = lambda x: np.stack([np.interp(x, th, cum[:, i]) for i in range(3)], -1)  # noqa: E731
    Rm = interpolate_trajectory(traj, 0.5 * (tv[i0] + tv[i1]))["R_nb"]
    D = (tv[i1] - tv[i0])[:, None, None]
    A = np.concatenate([Rm * D, np.broadcast_to(np.eye(3), Rm.shape) * D], 2).reshape(-1, 6)
    dvg = v[i1] - v[i0]
    cost = []
    for lag in lags:
        r = (dvg - (at(tv[i1] - lag) - at(tv[i0] - lag))).reshape(-1)
        x = np.linalg.lstsq(A, r, rcond=None)[0]
        e = (r - A @ x).reshape(-1, 3)
        en = np.sqrt(np.sum(e * e, 1))
        keep = np.repeat(en <= np.median(en) + 3 * 1.4826 * np.median(np.abs(en - np.median(en))), 3)
        x = np.linalg.lstsq(A[keep], r[keep], rcond=None)[0]
        e = r[keep] - A[keep] @ x
        cost.append(float(np.mean(e * e)))
    return np.asarray(cost)


def calibrate_latency(flight, init, cfg, lags=LATENCY_GRID, min_speed: float = 3.0, window: float = 1.0,
                      iterations: int = 3):
    """GNSS latency [s] from the seen fixes of ``flight`` (module docstring, step 4).

    The receiver velocity changes over ``window`` between seen fixes are matched with the IMU velocity increments (:func:`imu_velocity_history`,
    with the antenna lever-arm term) over the same span moved by ``tau``
    (:func:`latency_cost`); attitude and accelerometer bias from the EKF + RTS on the seen
    positions only. The minimum on the grid ``lags`` is refined by a parabola; the EKF +
    RTS is then rerun on the fixes so moved and the remaining shift added, up to
    ``iterations`` times (a smoother fitted to late fixes carries a little of their lag
    in its attitude). Returns ``(tau or None, dict)``: None when the fixes have no
    velocity, there is too little motion or the minimum lies on the grid's edge; the dict
    has the ``method``, the ``windows`` used and ``std``, the standard error from the cost's
    curvature (noise only: attitude errors of the RTS add to it).
    """
    g = flight.gnss
    info = dict(method="receiver velocity changes against the IMU velocity increments (attitude from the "
                       "EKF + RTS on the seen positions)")
    if g.vel_n is None:
        # differenced positions are no substitute: position noise sigma_p at rate r gives
        # velocity noise sqrt(2) sigma_p r (0.5 m at 10 Hz: 7 m/s), far above the a * tau signal
        return None, dict(method="not calibrated", why_none="the fixes carry no velocity")
    tv0, v = np.asarray(g.t, float), np.asarray(g.vel_n, float)
    dt_med = float(np.median(np.diff(tv0)))
    n = max(1, int(round(window / dt_med)))
    sp = np.hypot(v[:, 0], v[:, 1])
    tau, step = 0.0, float(lags[1] - lags[0])
    for it in range(iterations):
        f2 = copy.copy(flight)
        f2.gnss = dataclasses.replace(_shift(g, tau), vel_n=None, vel_std=None)
        tr = _run_estimator("rts", f2, init, rts_config(cfg))      # the RTS whatever the smoother option
        tv = tv0 - tau
        i0 = np.arange(len(tv) - n)
        i1 = i0 + n
        ok = (tv[i1] - tv[i0] < (n + 0.5) * dt_med)            # no withheld gap inside
        ok &= (np.minimum(sp[i0], sp[i1]) > min_speed) & (tv[i0] > tr.t[0] + 2.0) & (tv[i1] < tr.t[-1] - 2.0)
        i0, i1 = i0[ok], i1[ok]
        info["windows"] = int(len(i0))
        if len(i0) < 50:
            info["why_none"] = "fewer than 50 moving windows"
            return None, info
        cost = latency_cost(tr, flight.imu, tv, v, i0, i1, cfg.antlever, lags - (tau if it else 0.0))
        j = int(np.argmin(cost))
        if j == 0 or j == len(lags) - 1:
            if it == 0:
                info["why_none"] = "no minimum inside the search grid"
                return None, info
            break
        c0, c1, c2 = cost[j - 1:j + 2]
        den = c0 - 2 * c1 + c2
        off = float(np.clip(0.5 * (c0 - c2) / den * step, -step, step)) if den > 0 else 0.0
        new = float(lags[j] + off)
        # standard error from the curvature: var = 2 c_min / (3 N c''), 3 N residuals
        info["std"] = float(np.sqrt(2 * c1 / (3 * len(i0) * den / step ** 2))) if den > 0 else None
        info["iterations"] = it + 1
        done = abs(new - tau) < 0.005
        tau = new
        if done:
            break
    return tau, info


def prepare_gnss(flight, cfg, plan):
    """Withhold the outages' fixes and fix the GNSS latency (module docstring, steps 3-4).

    Returns ``(seen_flight, withheld GnssData, latency dict)``; the flight keeps its
    set-up otherwise.
    """
    g = flight.gnss
    drop = withhold_mask(g.t, plan)
    if not drop.any():
        raise OptionError("--outage", "the outages withhold no fix")
    seen, held = g.select(~drop), g.select(drop)
    # each withheld fix's outage, from its own time tag (before any latency shift)
    plan["held_k"] = np.floor((np.asarray(held.t, float) - plan["t0"] + _EPS) / plan["period"])
    fl = copy.copy(flight)
    fl.meta = dict(flight.meta)
    fl.gnss = seen
    ks = np.unique(plan["held_k"])
    wins = [(plan["t0"] + k * plan["period"], plan["t0"] + k * plan["period"] + plan["length"]) for k in ks]
    if flight.zupt is not None and len(flight.zupt):
        fl.zupt = _cut_intervals(flight.zupt, wins)
    info = flight.meta.get("setup") or {}
    stated = info.get("gnss_delay")
    if flight.meta.get("validate_user_latency"):
        lat = dict(value=float(stated["pos"]) if stated else 0.0, method="the gnss_latency override")
    elif stated:
        lat = dict(value=float(stated["pos"]), method="stated by the log (receiver delays), applied by the set-up")
    else:
        tau, how = calibrate_latency(fl, plan["init"], cfg)
        lat = dict(value=0.0 if tau is None else tau, **how)
        plan["latency"] = lat["value"]
        if tau:
            fl.gnss = _shift(seen, tau)
            held = _shift(held, tau)
    return fl, held, lat


# --- scoring ----------------------------------------------------------------------------
def score(traj, seen, held, plan, lever) -> dict:
    """The withheld-GNSS figures of one estimate (module docstring, step 6)."""
    P = plan["period"]
    ins_h, dh = antenna_distance(traj, held, lever)
    ins_s, ds = antenna_distance(traj, seen, lever)
    ts = np.asarray(seen.t, float)
    k_of = plan["held_k"]          # the outage of each withheld fix (from its time tag)
    outs = []
    for k in np.unique(k_of):
        sel = (k_of == k) & ins_h
        if not sel.any():
            continue
        th = held.t[sel]
        back = ts[ins_s & (ts > th[-1])]
        if not len(back):                       # GNSS never returns inside the estimate
            continue
        start = plan["t0"] + k * P                              # nominal, on the fixes' time tags
        moved = start - plan.get("latency", 0.0)                # on the estimate's (IMU) clock
        after = ins_s & (ts >= back[0] + RECOVERY_DELAY)
        rec = float(ds[after][0]) if after.any() else None
        outs.append(dict(start=float(start - plan["t_data0"]), start_imu_clock=float(moved), n=int(sel.sum()),
                         max_horizontal=float(np.max(dh[sel])), final_horizontal=float(dh[sel][-1]),
                         after_return=rec, t=(th - moved).tolist(), d=dh[sel].tolist()))
    mx = np.array([o["max_horizontal"] for o in outs])
    fn = np.array([o["final_horizontal"] for o in outs])
    rec = np.array([o["after_return"] for o in outs if o["after_return"] is not None])
    stat = lambda a: dict(mean=float(a.mean()), max=float(a.max())) if len(a) else dict(mean=None, max=None)  # noqa
    return dict(outages=len(outs), max_horizontal=stat(mx), final_horizontal=stat(fn),
                seen_rms=float(np.sqrt(np.mean(ds[ins_s] ** 2))) if ins_s.any() else None,
                seen_n=int(ins_s.sum()),
                after_return_max=float(rec.max()) if len(rec) else None, per_outage=outs)


def residual_shift(traj, seen, lever, shifts=np.arange(-0.3, 0.3001, 0.01)) -> float:
    """Diagnostic: the extra fix time shift [s] minimising the RMS horizontal residual of
    ``traj`` on the seen fixes (after the calibration it should be near 0)."""
    best, arg = np.inf, 0.0
    for s in shifts:
        _, d = antenna_distance(traj, _shift(seen, s), lever)
        r = float(np.sqrt(np.nanmean(d ** 2)))
        if r < best:
            best, arg = r, float(s)
    return arg


# --- the job ----------------------------------------------------------------------------
#: estimators worth a process of their own: each a long sequential pass (the fixed lag's GTSAM
#: updates are half of the README's main job), while the others share the parent
FORKED = ("fixed_lag", "isam2")


def _estimate_row(name, job, shift, cache=None):
    """Run and score one estimator: ``(row, residual shift or None, estimate or None)``."""
    fl, plan, cfg, lag = job["fl"], job["plan"], job["cfg"], job["lag"]
    t = time.perf_counter()
    run = "ekf" if name in ("ekf", "rts") else name.replace("_smoothed", "")     # the run it shares
    shared = cache is not None and name in ("ekf", "rts", "fixed_lag_smoothed") and any(k[0] == run for k in cache)
    traj = _run_estimator(name, fl, plan["init"], cfg, lag=lag, cache=cache)
    wall = None if shared else time.perf_counter() - t
    s = score(traj, fl.gnss, job["held"], plan, cfg.antlever)
    label = ESTIMATORS[name]
    if name.startswith("fixed_lag"):
        label = f"fixed lag {lag:g} s ({'causal' if name == 'fixed_lag' else 'smoothed'})"
    sm_meta = traj.meta.get("smoother") if name == "rts" else None
    if sm_meta and sm_meta.get("iterations"):
        label = f"EKF + iterated smoother ({sm_meta['iterations']} it.)"
    row = dict(name=name, label=label, wall_s=wall, **s)
    if sm_meta:
        row["smoother"] = {k: v for k, v in sm_meta.items() if k != "history"}
    rs = residual_shift(traj, fl.gnss, cfg.antlever) if shift else None
    return row, rs, (traj if job["keep"] else None)


def _single_threaded() -> bool:
    import threading
    return threading.active_count() == 1


def _forked_names(estimators, workers):
    """The estimators of :data:`FORKED` to run in child processes: none on one core, off
    Linux (``fork`` is the only start method that inherits the prepared flight, and only
    Linux has it safely), in a process with other threads (a fork copies only the calling
    one: a Dask worker running ``fusion fleet``) or in a daemonic one; never all of them
    (this process runs one estimator itself)."""
    import multiprocessing
    if workers is None:
        try:
            workers = min(2, len(os.sched_getaffinity(0)))
        except AttributeError:                       # pragma: no cover - not Linux
            workers = min(2, os.cpu_count() or 1)
    if (workers < 2 or not sys.platform.startswith("linux") or not _single_threaded()
            or multiprocessing.current_process().daemon):
        return []
    # the fixed lag's smoothed row is the same run's second output: that run stays here then
    names = [e for e in estimators if e in FORKED and not (e == "fixed_lag" and "fixed_lag_smoothed" in estimators)]
    return names[:max(0, min(workers - 1, len(estimators) - 1))]


class _Forked:
    """``fn(*args)`` started in a forked child process (it inherits the prepared flight: nothing
    is copied to it). :meth:`result` waits for its pickled result; ``None`` if the child
    failed in any way (the caller then runs ``fn`` itself, so that an error is raised where
    it happens, with its own type and traceback)."""

    def __init__(self, fn, *args):
        import multiprocessing as mp
        ctx = mp.get_context("fork")
        self._recv, send = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=self._child, args=(send, fn, args), daemon=True)
        self._proc.start()
        send.close()

    @staticmethod
    def _child(send, fn, args):
        try:
            send.send(fn(*args))
        except BaseException:                        # noqa: BLE001 - the parent reruns it
            pass
        send.close()

    def result(self):
        """The child's result, or ``None`` if it failed."""
        try:
            return self._recv.recv()
        except EOFError:
            return None
        finally:
            self._recv.close()
            self._proc.join()

    def cancel(self):
        """Stop the child (the parent failed first)."""
        if self._proc.is_alive():
            self._proc.terminate()
        self._proc.join()
        self._recv.close()


def _estimate_all(items, forked, job, shift_of, cache, figure, rows, kept, say):
    """Run (or collect from :class:`_Forked`) and score each estimator in order, printing
    its line; fills ``rows``, ``kept`` and the plan's residual shift."""
    n = len(items)
    for i, name in enumerate(items):
        out = None
        if name in forked:
            if figure:                           # matplotlib loads while the child works
                from fusion import plots  # noqa: F401
            out = forked.pop(name).result()
        if out is None:
            out = _estimate_row(name, job, name == shift_of, cache)
        row, rs, traj = out
        if rs is not None:
            job["plan"]["residual_shift"] = dict(estimator=name, value=rs)
        rows.append(row)
        if job["keep"]:
            kept[name] = traj
        wall = row["wall_s"]
        say(f"  [{i + 1}/{n}] {row['label']:26s} in-outage max {_f(row['max_horizontal']['mean'])} / "
            f"{_f(row['max_horizontal']['max'])} m, end {_f(row['final_horizontal']['mean'])} / "
            f"{_f(row['final_horizontal']['max'])} m, seen RMS {_f(row['seen_rms'])} m ("
            + ("one run with the other" if wall is None else f"{wall:.1f} s") + ")")
        del traj


def _progress(items, quiet):
    if quiet or not sys.stderr.isatty():
        return items
    try:
        from tqdm import tqdm
    except ImportError:                           # pragma: no cover - tqdm is a dependency
        return items
    return tqdm(items, desc="validate", unit="estimator", leave=False, file=sys.stderr)


def validate(source, out_dir, outage=None, estimators=DEFAULT_ESTIMATORS, grade: str = "consumer",
             overrides: dict | None = None, lag: float = 10.0, quiet: bool = False, figure: bool = True,
             keep_estimates: bool = False, workers: int | None = None) -> dict:
    """Withhold GNSS in outages, run ``estimators`` and score them on the withheld fixes.

    Parameters
    ----------
    source : a log (anything :func:`fusion.io.detect.read_log` reads) or a KF-GINS YAML config.
    out_dir : output folder: ``validate.md``, ``validate.json``, ``validate.png``.
    outage : ``(T0, L, P)``, T0 from the start of the data [s]; default :data:`DEFAULT_OUTAGES`.
    estimators : names of :data:`ESTIMATORS`. grade : IMU grade of a log (noise presets).
    overrides : ``--set`` values (:mod:`fusion.overrides` names).
    lag : the fixed-lag window [s]. figure : write ``validate.png``.
    keep_estimates : also return the estimates (``summary["estimates"]``: name ->
        Trajectory) and the withheld fixes (``summary["withheld"]``, GnssData, latency applied);
        not written to the JSON.
    workers : processes the estimators share (default: the cores this process may use, at
        most 2); with 2 or more, the online graphs (:data:`FORKED`) each run in a forked child
        beside the others (same inputs, same code: the same numbers); 1 runs everything here.

    Returns the summary dict written to ``validate.json``.
    """
    t_all = time.perf_counter()
    estimators = list(estimators)
    bad = [e for e in estimators if e not in ESTIMATORS]
    if bad or not estimators:
        raise OptionError("--estimators", f"unknown {bad}; choose from {list(ESTIMATORS)}" if bad else "none given")
    if not (lag > 0):
        raise OptionError("--lag", f"must be positive, got {lag}")
    say = (lambda *a: None) if quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    flight, cfg, plan = load(source, grade, overrides, outage, quiet=True)
    fl, held, lat = prepare_gnss(flight, cfg, plan)
    T0, L, P = plan["outage_rel"]
    say(f"validate {Path(source).name}: outages {L:g} s every {P:g} s from {T0:g} s after the start; "
        f"{len(held)} of {len(held) + len(fl.gnss)} fixes withheld; latency {lat['value']:.3f} s ({lat['method']}"
        + (f"; none found: {lat['why_none']}" if lat.get("why_none") else "") + ")")
    rows, cache, kept = [], {}, {}
    shift_of = "batch" if "batch" in estimators else estimators[0]
    job = dict(fl=fl, held=held, plan=plan, cfg=cfg, lag=lag, keep=keep_estimates)
    forked = {name: _Forked(_estimate_row, name, job, name == shift_of)
              for name in _forked_names(estimators, workers)}
    items = _progress(estimators, quiet)
    if items is not estimators and not quiet:          # a tqdm bar: print above it
        from tqdm import tqdm
        say = lambda m: tqdm.write(m, file=sys.stderr)  # noqa: E731
    try:
        _estimate_all(items, forked, job, shift_of, cache, figure, rows, kept, say)
    finally:
        for f in forked.values():
            f.cancel()
    cache.clear()
    summary = dict(
        input=str(source), kind=flight.meta.get("validate_input"), grade=grade if flight.meta.get(
            "validate_input") == "log" else None,
        outages=dict(t0=T0, length=L, period=P, rule="OB_GINS: fixes at T0 + kP <= t < T0 + kP + L withheld, "
                     "T0 from the start of the data", t_data0=plan["t_data0"], skipped=plan["skipped"]),
        alignment=dict(end=plan["alignment_end"] - plan["t_data0"],
                       heading=(flight.meta.get("setup") or {}).get("heading")),
        latency=lat, residual_shift=plan.get("residual_shift"),
        fixes=dict(seen=int(len(fl.gnss)), withheld=int(len(held))), notes=plan["notes"],
        results=rows, wall_s=None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if figure:
        from fusion import plots                    # matplotlib: only when a figure is drawn
        fig = plots.outage_growth_figure(rows, title=f"{Path(source).name}: horizontal error inside the GNSS outages "
                                                     f"({L:g} s every {P:g} s)")
        plots.save(fig, out / "validate.png")
        summary["figure"] = str(out / "validate.png")
    summary["wall_s"] = time.perf_counter() - t_all
    write_text(out / "validate.json", json.dumps(jsonable(summary), indent=1) + "\n")
    write_text(out / "validate.md", markdown(summary))
    if keep_estimates:
        summary["estimates"], summary["withheld"] = kept, held
    say(f"  -> {out / 'validate.md'}, {out / 'validate.json'}" + (", validate.png" if figure else "")
        + f" ({summary['wall_s']:.0f} s)")
    return summary


def _f(x, nd=2):
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def markdown(s: dict) -> str:
    """``validate.md``: the table (one row per estimator) and how it was made."""
    o = s["outages"]
    n = max((r["outages"] for r in s["results"]), default=0)
    L = [f"# Withheld-GNSS validation: `{s['input']}`", "",
         f"GNSS (position and velocity) withheld {o['length']:g} s every {o['period']:g} s from {o['t0']:g} s after "
         f"the start of the data ({n} complete outages, {s['fixes']['withheld']} fixes withheld, "
         f"{s['fixes']['seen']} seen). Scores: horizontal distance [m] between the withheld fixes and the "
         "estimate at the antenna (lever arm applied), per outage the largest and the one at its last fix, mean / "
         "max over the outages; seen RMS: the fixes the estimator was given.", "",
         "| estimator | outages | largest in outage, mean / max [m] | at outage end, mean / max [m] "
         f"| {RECOVERY_DELAY:g} s after GNSS returns, max [m] | seen fixes RMS [m] | run [s] |",
         "|---|---|---|---|---|---|---|"]
    for r in s["results"]:
        L.append(f"| {r['label']} | {r['outages']} | {_f(r['max_horizontal']['mean'])} / "
                 f"{_f(r['max_horizontal']['max'])} | {_f(r['final_horizontal']['mean'])} / "
                 f"{_f(r['final_horizontal']['max'])} | {_f(r['after_return_max'])} | {_f(r['seen_rms'])} | "
                 + (f"{r['wall_s']:.1f}" if r["wall_s"] is not None else
                    "same fixed-lag run" if r["name"] == "fixed_lag_smoothed" else "same EKF pass") + " |")
    lat = s["latency"]
    why = f"; none found: {lat['why_none']}, so 0" if lat.get("why_none") else ""
    pm = f" +- {lat['std']:.3f}" if lat.get("std") else ""
    L += ["", f"- GNSS latency: {lat['value']:.3f}{pm} s ({lat['method']}{why}), applied to every fix, seen and withheld, "
              "before the estimators ran."]
    if s.get("residual_shift"):
        L.append(f"- Check: the further shift minimising the {s['residual_shift']['estimator']} residuals on the seen "
                 f"fixes is {s['residual_shift']['value']:+.2f} s.")
    L.append(f"- Alignment: heading {s['alignment']['heading'] or 'from the config'}; it used GNSS until "
             f"{s['alignment']['end']:.1f} s after the start.")
    for sk in o["skipped"]:
        L.append(f"- Outage at {sk['start']:.1f} s skipped: {sk['reason']}.")
    for nt in s["notes"]:
        L.append(f"- {nt}.")
    if s.get("figure"):
        L += ["", f"![error growth inside the outages]({Path(s['figure']).name})"]
    return "\n".join(L) + "\n"


