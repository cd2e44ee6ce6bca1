"""Navigation errors against a reference: per-epoch errors, RMS / max summaries, GNSS-outage
statistics (the OB_GINS outage convention) and filter consistency (NEES).

Error conventions (estimate minus reference):

* position -- the ECEF difference ``p_e(est) - p_e(ref)`` rotated into the reference's
  NED frame, metres north, east, down;
* velocity -- ``v_n(est) - v_n(ref)``, each in its own NED frame (the two frames differ by
  position error / Earth radius, ~1e-6 rad for a kilometre-level error);
* attitude -- ``att``: wrapped Euler differences (roll, pitch, yaw) [rad], what the
  ``.nav`` tools compare; ``rot_n``: the rotation vector ``phi`` of
  ``R_nb(est) = exp([phi x]) R_nb(ref)``, the small-angle misorientation in NED (the
  error-state filter's psi angle, memo appendix A); ``rot_b`` the same rotation in body
  axes, ``R_nb(est) = R_nb(ref) exp([phi_b x])``. A yaw-only error shows up the same in
  all three.
"""
from __future__ import annotations

import numpy as np

from fusion.attitude import dcm_to_euler, dcm_to_rotvec, euler_to_dcm, rotvec_to_dcm, wrap_angle
from fusion.earth import geodetic_to_ecef, rot_ne
from fusion.gnssprep import outage_mask, outage_windows  # noqa: F401 (their home: GNSS preparation)
from fusion.types import Trajectory

_AXES = ("north", "east", "down", "vn", "ve", "vd", "roll", "pitch", "yaw")


def interpolate_trajectory(traj: Trajectory, t) -> dict:
    """Trajectory states at times ``t`` (inside ``traj.t``'s span).

    Latitude, height and velocity linear in time; longitude linear on the unwrapped
    angle, then wrapped to (-pi, pi]; attitude by constant-rate rotation between samples
    (``R_i exp(f log(R_i^T R_{i+1}))``).

    Returns
    -------
    dict ``t``, ``lat``, ``lon``, ``h`` (M,), ``vel_n`` (M, 3), ``R_nb`` (M, 3, 3).
    """
    t = np.asarray(t, float)
    tr = np.asarray(traj.t, float)
    if len(tr) < 2:
        raise ValueError("need at least two trajectory epochs to interpolate")
    lon_u = np.unwrap(np.asarray(traj.lon, float))
    out = dict(t=t, lat=np.interp(t, tr, traj.lat), lon=wrap_angle(np.interp(t, tr, lon_u)),
               h=np.interp(t, tr, traj.h),
               vel_n=np.stack([np.interp(t, tr, np.asarray(traj.vel_n)[:, k]) for k in range(3)], -1))
    e = np.asarray(traj.euler, float)
    R = euler_to_dcm(e[:, 0], e[:, 1], e[:, 2])
    i = np.clip(np.searchsorted(tr, t, side="right") - 1, 0, len(tr) - 2)
    f = (t - tr[i]) / (tr[i + 1] - tr[i])
    step = dcm_to_rotvec(np.swapaxes(R[i], -1, -2) @ R[i + 1])
    out["R_nb"] = R[i] @ rotvec_to_dcm(f[:, None] * step)
    return out


def _states(traj: Trajectory, t, exact: bool):
    if exact:
        e = np.asarray(traj.euler, float)
        return dict(t=np.asarray(traj.t, float), lat=np.asarray(traj.lat, float), lon=np.asarray(traj.lon, float),
                    h=np.asarray(traj.h, float), vel_n=np.asarray(traj.vel_n, float),
                    R_nb=euler_to_dcm(e[:, 0], e[:, 1], e[:, 2]))
    return interpolate_trajectory(traj, t)


def nav_errors(est: Trajectory, ref: Trajectory, t=None) -> dict:
    """Errors of ``est`` against ``ref`` (module docstring for the conventions).

    Parameters
    ----------
    est, ref : estimate and reference trajectories.
    t : common times; default the estimate's own epochs inside the reference's span,
        with the reference interpolated to them. Given ``t`` (clipped to both spans),
        both are interpolated.

    Returns
    -------
    dict of ``t`` (M,), ``pos`` (M, 3) NED [m], ``vel`` (M, 3) NED [m/s], ``att``
    (M, 3) roll/pitch/yaw differences [rad], ``rot_n`` / ``rot_b`` (M, 3) rotation
    vectors [rad], ``horizontal`` (M,) [m].
    """
    rt = np.asarray(ref.t, float)
    et = np.asarray(est.t, float)
    if t is None:
        keep = (et >= rt[0]) & (et <= rt[-1])
        if not keep.any():
            raise ValueError("estimate and reference do not overlap in time")
        t = et[keep]
        idx = np.flatnonzero(keep)
        ex = _states(est, None, True)
        ex = {k: v[idx] for k, v in ex.items()}
    else:
        t = np.asarray(t, float)
        t = t[(t >= max(rt[0], et[0])) & (t <= min(rt[-1], et[-1]))]
        if len(t) == 0:
            raise ValueError("no common times inside both trajectories")
        ex = interpolate_trajectory(est, t)
    rf = interpolate_trajectory(ref, t)
    dp_e = geodetic_to_ecef(ex["lat"], ex["lon"], ex["h"]) - geodetic_to_ecef(rf["lat"], rf["lon"], rf["h"])
    pos = np.einsum("nij,nj->ni", rot_ne(rf["lat"], rf["lon"]), dp_e)
    vel = ex["vel_n"] - rf["vel_n"]
    Re, Rr = ex["R_nb"], rf["R_nb"]
    ee = np.stack(dcm_to_euler(Re), -1)
    er = np.stack(dcm_to_euler(Rr), -1)
    att = wrap_angle(ee - er)
    rot_n = dcm_to_rotvec(Re @ np.swapaxes(Rr, -1, -2))
    rot_b = dcm_to_rotvec(np.swapaxes(Rr, -1, -2) @ Re)
    return dict(t=t, pos=pos, vel=vel, att=att, rot_n=rot_n, rot_b=rot_b,
                horizontal=np.hypot(pos[:, 0], pos[:, 1]))


def _columns(errors):
    return dict(zip(_AXES, np.concatenate([errors["pos"], errors["vel"], errors["att"]], 1).T))


def summary(errors: dict, skip: float = 0.0) -> dict:
    """RMS and maximum absolute error per axis after skipping the first ``skip`` seconds.

    Returns
    -------
    dict ``rms`` and ``max``, each keyed ``north east down horizontal vn ve vd roll pitch
    yaw`` (m, m/s, rad), plus ``n`` epochs and the ``span`` (first, last time) used.
    """
    t = np.asarray(errors["t"], float)
    sel = t >= t[0] + skip
    if not sel.any():
        raise ValueError(f"nothing left after skipping {skip} s of a {t[-1] - t[0]} s record")
    cols = {k: v[sel] for k, v in _columns(errors).items()}
    cols["horizontal"] = np.asarray(errors["horizontal"])[sel]
    rms = {k: float(np.sqrt(np.mean(v ** 2))) for k, v in cols.items()}
    mx = {k: float(np.max(np.abs(v))) for k, v in cols.items()}
    return dict(rms=rms, max=mx, n=int(sel.sum()), span=(float(t[sel][0]), float(t[sel][-1])))


def format_summary(s: dict) -> str:
    """A text table of :func:`summary` (attitude shown in degrees)."""
    rows = [("north", "m", 1), ("east", "m", 1), ("down", "m", 1), ("horizontal", "m", 1),
            ("vn", "m/s", 1), ("ve", "m/s", 1), ("vd", "m/s", 1),
            ("roll", "deg", np.degrees(1)), ("pitch", "deg", np.degrees(1)), ("yaw", "deg", np.degrees(1))]
    lines = [f"{'':12s}{'RMS':>12s}{'max':>12s}"]
    for k, unit, f in rows:
        lines.append(f"{k + ' [' + unit + ']':12s}{s['rms'][k] * f:12.4f}{s['max'][k] * f:12.4f}")
    return "\n".join(lines)


# --- GNSS outages ---------------------------------------------------------------------------
def outage_errors(errors: dict, windows) -> dict:
    """Error growth during GNSS outages.

    For each window (start, end) the epochs ``start < t < end`` are the outage; reported:
    the horizontal error at the last epoch before GNSS returns (``final_horizontal``), the
    largest horizontal error inside (``max_horizontal``), and the largest ``|down|`` and
    ``|yaw|`` error inside (``max_down`` [m], ``max_yaw`` [rad]). Windows with no epoch
    are dropped.

    Returns
    -------
    dict of ``windows`` (K, 2) and the four (K,) arrays, plus ``mean`` and ``max`` dicts of
    the four over the outages.
    """
    t = np.asarray(errors["t"], float)
    hz = np.asarray(errors["horizontal"], float)
    dn = np.abs(errors["pos"][:, 2])
    yaw = np.abs(errors["att"][:, 2])
    keys = ("final_horizontal", "max_horizontal", "max_down", "max_yaw")
    rows, kept = [], []
    for s, e in windows:                          # one slice per outage
        i0, i1 = np.searchsorted(t, s, side="right"), np.searchsorted(t, e, side="left")
        if i1 <= i0:
            continue
        kept.append((s, e))
        rows.append((hz[i1 - 1], hz[i0:i1].max(), dn[i0:i1].max(), yaw[i0:i1].max()))
    vals = np.array(rows, float).reshape(-1, 4)
    out = {k: vals[:, j] for j, k in enumerate(keys)}
    out["windows"] = np.array(kept, float).reshape(-1, 2)
    out["mean"] = {k: float(vals[:, j].mean()) if len(vals) else np.nan for j, k in enumerate(keys)}
    out["max"] = {k: float(vals[:, j].max()) if len(vals) else np.nan for j, k in enumerate(keys)}
    return out


# --- consistency ------------------------------------------------------------------------------
def nees_band(dim: int, n_epochs: int = 1, n_runs: int = 1, confidence: float = 0.95):
    """Two-sided chi-square band for the average NEES over ``n_epochs`` x ``n_runs`` samples.

    ``sum`` of the NEES values is chi-square with ``dim * n_epochs * n_runs`` degrees of
    freedom for a consistent filter (errors independent across the samples), so the
    average lies in ``chi2.ppf([a/2, 1 - a/2], dof) / (n_epochs n_runs)`` with
    probability ``confidence`` (Bar-Shalom, Li & Kirubarajan 2001, sec. 5.4).
    """
    k = n_epochs * n_runs
    a = 1.0 - confidence
    from scipy import stats   # lazy: scipy.stats costs ~1 s of import time
    lo, hi = stats.chi2.ppf([a / 2, 1 - a / 2], dim * k) / k
    return float(lo), float(hi)


def nees(err, cov=None, std=None, confidence: float = 0.95) -> dict:
    """Normalized estimation error squared ``e^T P^-1 e`` of a state block.

    Parameters
    ----------
    err : (N, n) errors over N epochs, or (M, N, n) for M Monte-Carlo runs.
    cov : (..., n, n) covariances broadcastable to ``err``; or ``std`` (..., n) for a
        diagonal covariance.
    confidence : of the chi-square bands.

    Returns
    -------
    dict ``nees`` (N,) or (M, N) per epoch; ``epoch_mean`` (N,) the average over runs with
    its band ``epoch_band`` (chi-square ``n M`` dof); ``mean`` the average over everything
    with its ``band`` (``n N M`` dof); ``consistent`` whether ``mean`` lies in ``band``.
    """
    e = np.asarray(err, float)
    if e.ndim == 2:
        e = e[None]
    M, N, n = e.shape
    if std is not None:
        eps = np.sum((e / np.asarray(std, float)) ** 2, -1)
    elif cov is not None:
        P = np.broadcast_to(np.asarray(cov, float), (M, N, n, n))
        eps = np.einsum("mni,mni->mn", e, np.linalg.solve(P, e[..., None])[..., 0])
    else:
        raise ValueError("give cov or std")
    band = nees_band(n, N, M, confidence)
    mean = float(eps.mean())
    return dict(nees=eps[0] if np.ndim(err) == 2 else eps, epoch_mean=eps.mean(0),
                epoch_band=nees_band(n, 1, M, confidence), mean=mean, band=band,
                consistent=bool(band[0] <= mean <= band[1]))


def antenna_distance(traj, gnss, lever) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal distance [m] between the fixes and the estimate's antenna position.

    The estimate is interpolated at the fix times (:func:`interpolate_trajectory`)
    and moved to the antenna, ``p_ant = p_e + R_en R_nb l_b``; the difference is resolved in
    the fix's NED frame. Returns ``(mask of the fixes inside the estimate's span, distances)``.
    """
    t = np.asarray(gnss.t, float)
    inside = (t >= traj.t[0]) & (t <= traj.t[-1])
    d = np.full(len(t), np.nan)
    if inside.sum() == 0:
        return inside, d
    lever = np.asarray(lever, float)
    if np.any(lever):
        s = interpolate_trajectory(traj, t[inside])
        R_ne = rot_ne(s["lat"], s["lon"])
        lever_n = np.einsum("nij,j->ni", s["R_nb"], lever)
        p_ant = geodetic_to_ecef(s["lat"], s["lon"], s["h"]) + np.einsum("nji,nj->ni", R_ne, lever_n)
    else:                                   # no lever arm: the attitude plays no part
        ti, tr = t[inside], np.asarray(traj.t, float)
        p_ant = geodetic_to_ecef(np.interp(ti, tr, traj.lat), wrap_angle(np.interp(ti, tr, np.unwrap(traj.lon))),
                                 np.interp(ti, tr, traj.h))
    p_fix = geodetic_to_ecef(gnss.lat[inside], gnss.lon[inside], gnss.h[inside])
    dn = np.einsum("nij,nj->ni", rot_ne(gnss.lat[inside], gnss.lon[inside]), p_fix - p_ant)
    d[inside] = np.hypot(dn[:, 0], dn[:, 1])
    return inside, d
