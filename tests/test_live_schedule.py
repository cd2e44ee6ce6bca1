"""Which keyframes the live estimator may step (``fusion.graph.growth.certain_keyframes``):
with the GNSS epochs known up to ``t_known``, the keyframes it calls final must be those of
the whole run's schedule (``keyframe_times`` over all the data), whatever comes later; a
fix's own keyframe is final as soon as the fix is in, a grid point a quarter spacing later.
"""
from __future__ import annotations

import numpy as np

from fusion.graph.growth import certain_keyframes
from fusion.graph.preintegration import keyframe_times


def test_certain_keyframes_are_a_prefix_of_the_whole_schedule():
    rng = np.random.default_rng(7)
    dt = 1.0
    for trial in range(10):
        # fixes at an irregular rate (0.2-3 s apart, some a few ms apart: the merge rule),
        # with gaps; the whole schedule over 60 s
        gaps = rng.choice([0.0005, 0.2, 0.5, 1.0, 1.3, 3.0], size=80)
        g = 100.0 + np.cumsum(gaps)
        g = g[g < 160.0]
        whole = keyframe_times(100.0, 160.0, g, dt)
        for t_known in np.arange(100.05, 159.0, 0.1):
            kf = certain_keyframes(100.0, t_known, g[g <= t_known], dt)
            n = len(kf)
            assert np.array_equal(kf, whole[1:n + 1]), (trial, t_known)
            # nothing final is missing: the next keyframe of the whole schedule is not yet
            # final by the rule (a fix: 1 ms after it; a grid point: a quarter spacing)
            if n + 1 < len(whole) - 1:
                nxt = whole[n + 1]
                is_fix = np.any(np.abs(g - nxt) < 1e-12)
                assert t_known < nxt + (1e-3 if is_fix else dt / 4 + 1e-3) + 1e-9, (trial, t_known, nxt)


def test_a_fix_keyframe_is_final_when_the_fix_is_in():
    g = np.array([100.6, 101.6])
    # at 100.6015 the fix at 100.6 is in (and no epoch within 1 ms after it can come):
    # keyframes 100.6; the grid point 101.0 is not final until 101.251
    assert np.allclose(certain_keyframes(100.0, 100.6015, g[:1], 1.0), [100.6])
    assert np.allclose(certain_keyframes(100.0, 101.2, g[:1], 1.0), [100.6])
    assert np.allclose(certain_keyframes(100.0, 101.2515, g[:1], 1.0), [100.6, 101.0])
