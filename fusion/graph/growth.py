"""Appending to a :class:`~fusion.graph.smoother.GraphProblem`: new keyframes, stream pieces,
preintegration inputs and GNSS rows, for an estimator that receives its data as it comes.

Everything a keyframe needs is causal once its own data is in (the keyframe schedule up to
it, the IMU stream cut at it, coning / sculling over the previous sample, the segment's
preintegration inputs, the GNSS table), so :func:`extend_problem` computes those tables
for the new part only and appends them; nothing already in the problem changes, except,
with scale-factor states, the mean-rate row ``D`` of the previous last keyframe (it took
its predecessor's while its own segment did not exist yet).

:func:`certain_keyframes` tells the caller which keyframe times are final given the data
received so far (a grid point can still be displaced by a GNSS epoch up to a quarter
keyframe spacing later).
"""
from __future__ import annotations

import numpy as np

from fusion import earth
from fusion.graph import _kernels
from fusion.graph.preintegration import build_stream, keyframe_times, scale_blocks, segment_mean_rates
from fusion.types import GnssData


def append_rows(obj, name: str, new) -> None:
    """``obj.name = concatenate([obj.name, new])`` in amortized O(len(new)): the attribute
    becomes a view of a backing array of doubling capacity (kept in ``obj._grow_store``), so
    a problem grown keyframe by keyframe does not copy its whole stream every time. Old
    views stay valid (rows are only written past their end)."""
    cur = getattr(obj, name)
    new = np.asarray(new, dtype=cur.dtype)
    store = obj.__dict__.setdefault("_grow_store", {})
    buf = store.get(name)
    n, m = len(cur), len(new)
    if buf is None or cur.base is not buf or n + m > len(buf):
        buf = np.empty((max(2 * (n + m), 256),) + cur.shape[1:], dtype=cur.dtype)
        buf[:n] = cur
        store[name] = buf
    buf[n:n + m] = new
    setattr(obj, name, buf[:n + m])


def certain_keyframes(t_last: float, t_known: float, gnss_t, keyframe_dt: float) -> np.ndarray:
    """Keyframe times after ``t_last`` that no later data can change: the schedule of
    :func:`~fusion.graph.preintegration.keyframe_times` over ``(t_last, t_known]`` (GNSS
    epochs ``gnss_t`` known up to ``t_known``), up to the last one that is final.

    A grid point is final a quarter keyframe spacing (the GNSS exclusion distance) plus
    1 ms (the merge distance) before ``t_known``: a later epoch could still remove it. A
    GNSS epoch is final 1 ms before ``t_known``: it is always a keyframe (an epoch within
    1 ms after it is the one merged away), and no later epoch can remove a grid point
    before it that it did not remove itself (a later epoch is farther from it). So a fix's
    keyframe is stepped as soon as the fix is in, not a quarter spacing later.
    """
    if not t_known > t_last:
        return np.zeros(0)
    kf = keyframe_times(t_last, t_known, gnss_t, keyframe_dt)[1:]
    final = kf <= t_known - keyframe_dt / 4 - 1e-3
    if gnss_t is not None and len(kf):
        g = np.asarray(gnss_t, float)
        at_fix = np.isin(kf, g) & (kf <= t_known - 1e-3)
        final |= at_fix
    if not final.any():
        return np.zeros(0)
    return kf[:int(np.flatnonzero(final)[-1]) + 1]


def concat_gnss(a: GnssData | None, b: GnssData | None) -> GnssData | None:
    """The fixes of ``a`` then ``b`` (either may be None or empty)."""
    if a is None or not len(a):
        return b if b is not None and len(b) else None
    if b is None or not len(b):
        return a
    cat = lambda x, y: None if x is None or y is None else np.concatenate([x, y])  # noqa: E731
    return GnssData(np.r_[a.t, b.t], np.r_[a.lat, b.lat], np.r_[a.lon, b.lon], np.r_[a.h, b.h],
                    np.concatenate([a.pos_std, b.pos_std]), cat(a.vel_n, b.vel_n), cat(a.vel_std, b.vel_std))


def extend_problem(pr, imu, t_end: float, gnss: GnssData | None = None, src_offset: int = 0,
                   zupt_candidate=None) -> int:
    """Append keyframes up to ``t_end`` to the problem ``pr`` (in place).

    Parameters
    ----------
    pr : the :class:`~fusion.graph.smoother.GraphProblem`.
    imu : :class:`~fusion.types.ImuData` covering ``(pr.kf_t[-1], t_end]`` and at least the
        two samples before ``pr.kf_t[-1]`` (the coning / sculling terms use the previous
        sample).
    t_end : the new last keyframe (a time :func:`certain_keyframes` gave, or the end of data).
    gnss : the prepared fixes in ``(pr.kf_t[-1], t_end]`` (antenna, on the IMU clock).
    src_offset : index of ``imu``'s first sample in the whole flight (``stream.src``).
    zupt_candidate : callable ``kf_t -> (n,) bool``, the gated-ZUPT candidates of the new
        keyframes (default: none).

    Returns the number of keyframes added.
    """
    opt = pr.options
    t_last = float(pr.kf_t[-1])
    if not t_end > t_last:
        return 0
    gt = None if gnss is None else gnss.t
    kf = keyframe_times(t_last, float(t_end), gt, opt.keyframe_dt)
    st, kfi, kft = build_stream(imu, kf, compensate=opt.compensate)
    if kfi[0] != 0 or abs(kft[0] - t_last) > 1e-9:
        raise ValueError(f"extend: the stream does not start at the last keyframe {t_last}")
    K0, n0 = pr.K, len(pr.stream)
    new = len(kft) - 1
    if new <= 0:
        return 0
    _append_stream(pr, st, kfi, kft, src_offset)
    _append_preintegration(pr, st, kfi, n0)
    pr.pims.extend([None] * new)
    _append_gnss(pr, gnss, K0)
    # no barometric heights for grown keyframes: the live sources carry none (docs/live.md)
    append_rows(pr, "h_at", np.full(new, np.nan))
    append_rows(pr, "h_std", np.full(new, np.nan))
    append_rows(pr, "static", np.zeros(new, bool))
    append_rows(pr, "seg_static", np.zeros(new, bool))
    cand = np.zeros(new, bool) if zupt_candidate is None else np.asarray(zupt_candidate(kft[1:]), bool)
    append_rows(pr, "zupt_candidate", cand)
    if pr.scale_states:
        _append_scale(pr, K0)
    return new


def _append_stream(pr, st, kfi, kft, src_offset):
    s = pr.stream
    n0 = len(s.t)
    for name in ("t", "dt", "acc", "gyr", "is_end"):
        append_rows(s, name, getattr(st, name))
    append_rows(s, "src", st.src + src_offset)
    s._rows = None
    append_rows(pr, "kf_index", np.asarray(kfi[1:], np.int64) + n0)
    append_rows(pr, "kf_t", kft[1:])
    pr.K = len(pr.kf_t)


def _append_preintegration(pr, st, kfi, n0):
    """Segment lengths, params slots and merged GTSAM steps of the new segments."""
    pre = pr.pre
    c = np.concatenate([[0.0], np.cumsum(st.dt)])
    append_rows(pre, "T", c[kfi[1:]] - c[kfi[:-1]])
    pre.params.extend([None] * (len(kfi) - 1))
    pre.stream = pr.stream
    pre.kf_index = pr.kf_index
    if pre.combine == 1:
        pre._steps = (pr.stream.acc, pr.stream.gyr, pr.stream.dt, pre.kf_index)
        return
    a, g, d, ki = _kernels.combine_pieces(st.acc, st.gyr, st.dt, np.asarray(kfi, np.int64), pre.combine)
    if pre._steps is None:
        pre._steps = _kernels.combine_pieces(pr.stream.acc[:n0], pr.stream.gyr[:n0], pr.stream.dt[:n0],
                                             pre.kf_index[:len(pre.kf_index) - len(kfi) + 1], pre.combine)
    h = pre.__dict__.get("_steps_rows")
    if h is None or h.a is not pre._steps[0]:
        h = pre._steps_rows = _Rows(*pre._steps)
    m = len(h.d)
    for name, x in (("a", a), ("g", g), ("d", d), ("ki", ki[1:] + m)):
        append_rows(h, name, x)
    pre._steps = (h.a, h.g, h.d, h.ki)


class _Rows:
    """The merged GTSAM steps of a Preintegrator, as growable attributes."""

    def __init__(self, a, g, d, ki):
        self.a, self.g, self.d, self.ki = a, g, d, ki


def _append_gnss(pr, g, K0):
    """GNSS rows of the new keyframes (the tables of ``GraphProblem._gnss_tables``)."""
    K, opt = pr.K, pr.options
    append_rows(pr, "gnss_at", np.full(K - K0, -1))
    if g is None or not len(g):
        return
    sel = np.isfinite(g.lat) & np.isfinite(g.lon) & np.isfinite(g.h)
    g = g.select(sel)
    if not len(g):
        return
    j0 = 0 if pr.gnss is None else len(pr.gnss)
    kf_new = pr.kf_t[K0:]
    k = np.clip(np.searchsorted(kf_new, g.t), 0, len(kf_new) - 1)
    dt_med = _dt_median(pr)
    for j in (k, np.maximum(k - 1, 0)):
        ok = np.abs(kf_new[j] - g.t) <= 1e-3 * dt_med + 1e-9
        pr.gnss_at[K0 + j[ok]] = j0 + np.nonzero(ok)[0]
    p_ant = earth.geodetic_to_ecef(g.lat, g.lon, g.h)
    R_ne = earth.rot_ne(g.lat, g.lon)
    ps = np.maximum(np.asarray(g.pos_std, float), opt.gnss_pos_std_min)
    cov = np.einsum("nji,nj,njk->nik", R_ne, ps ** 2, R_ne)
    first = pr.gnss is None
    pr.gnss = concat_gnss(pr.gnss, g)
    pr.p_ant = p_ant if first else np.concatenate([pr.p_ant, p_ant])
    pr.cov_ant = cov if first else np.concatenate([pr.cov_ant, cov])
    if opt.use_gnss_velocity and g.vel_n is not None and (first or pr.v_ant is not None):
        v = np.einsum("nji,nj->ni", R_ne, g.vel_n)
        vs = np.maximum(np.asarray(g.vel_std, float), opt.gnss_vel_std_min)
        pr.v_ant = v if first else np.concatenate([pr.v_ant, v])
        pr.vel_std = vs if first else np.concatenate([pr.vel_std, vs])


def _dt_median(pr) -> float:
    """The stream's median piece length, frozen at the first extension (GNSS matching tolerance)."""
    if getattr(pr, "_dt_med_frozen", None) is None:
        pr._dt_med_frozen = float(np.median(pr.stream.dt))
    return pr._dt_med_frozen


def _append_scale(pr, K0):
    """Mean measured rates ``D`` of the new segments (and of the former last keyframe's,
    now complete) and the scale blocks of the new keyframes."""
    D = np.zeros((pr.K, 6))
    D[:K0 - 1] = pr.D[:K0 - 1]
    D[K0 - 1:-1] = segment_mean_rates(pr.stream, pr.kf_index[K0 - 1:], pr.pre.T[K0 - 1:])
    D[-1] = D[-2]
    pr.D = D
    pr.scale_of, pr.scale_first = scale_blocks(pr.kf_t, pr.options.scale_block)
