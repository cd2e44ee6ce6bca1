"""Shared pieces of the outage diagnostics (``outage_state_swap.py``, ``outage_vs_batch.py``,
``outage_dead_reckoning.py``, ``ekf_graph_compare.py``; docs/online_real.md): ``KEY=VALUE``
lists, one withheld-GNSS case, an estimator's state at a time, and free-inertial dead
reckoning through one outage from such a state."""
import copy
import dataclasses
import json
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
warnings.simplefilter('ignore')
from fusion import validate as V  # noqa: E402
from fusion.pipeline import estimate  # noqa: E402


def kv(items):
    """``["k=v", ...]`` as a dict, each value JSON if it parses, else the string."""
    out = {}
    for s in items:
        k, _, v = s.partition('=')
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    return out


def load_case(log, overrides, outage):
    """``(flight, cfg, plan, fl, held)``: the log as ``fusion validate`` loads it (consumer
    grade, ``overrides``, outages ``(T0, L, P)``), ``fl`` its flight with GNSS withheld and
    ``held`` the withheld fixes."""
    flight, cfg, plan = V.load(log, 'consumer', overrides, tuple(outage), quiet=True)
    fl, held, _ = V.prepare_gnss(flight, cfg, plan)
    return flight, cfg, plan, fl, held


def state(tr, i):
    """Row ``i`` of trajectory ``tr`` as :class:`~fusion.types.InitialState` fields (missing
    sensor-error series as zeros)."""
    z = np.zeros(3)

    def g(x):
        return z if x is None else np.asarray(x[i], float)
    return dict(t=float(tr.t[i]), lat=float(tr.lat[i]), lon=float(tr.lon[i]), h=float(tr.h[i]),
                v_n=np.asarray(tr.vel_n[i], float), euler=np.asarray(tr.euler[i], float),
                gyro_bias=g(tr.gyro_bias), accel_bias=g(tr.accel_bias),
                gyro_scale=g(tr.gyro_scale), accel_scale=g(tr.accel_scale))


def state_at(tr, t):
    """:func:`state` at the last row of ``tr`` before time ``t``."""
    return state(tr, max(int(np.searchsorted(tr.t, t)) - 1, 0))


def dead_reckoning(case, st, start):
    """Largest horizontal error [m] inside the outage starting at ``start`` [s after the
    data start] of free-inertial navigation from state ``st`` (``case`` from
    :func:`load_case`)."""
    _, cfg, plan, fl, held = case
    ini = dataclasses.replace(plan['init'], **st)
    c2 = copy.copy(cfg)
    c2.end_time = st['t'] + plan['length'] + 1.0
    s = V.score(estimate('navigate', fl, ini, c2), fl.gnss, held, plan, cfg.antlever)
    m = [max(o['d']) for o in s['per_outage'] if abs(o['start'] - start) < 0.5]
    return m[0] if m else float('nan')
