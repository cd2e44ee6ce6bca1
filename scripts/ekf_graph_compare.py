#!/usr/bin/env python3
"""EKF forward vs a causal graph on one withheld-GNSS row: score, error inside each outage,
and the states at each outage start (attitude, biases, scales, EKF sigmas).

Diagnostic of docs/online_real.md ("Why the causal graph does not gain with the measured
noise"). Usage (``--set``: ``fusion validate --set`` overrides; ``--graph``: GraphOptions
fields for the graph run only; ``--ekfnoise`` / ``--ekfinit``: ImuNoise / InitialState
fields for the EKF only, e.g. ``gs_std=[0,0,0] as_std=[0,0,0]`` removes its scale states)::

    python scripts/ekf_graph_compare.py LOG --outage T0 L P [--set K=V ...] [--est ekf isam2]
        [--graph K=V ...] [--ekfnoise K=V ...] [--ekfinit K=V ...]
"""
import time, copy, dataclasses, numpy as np
from outage_tools import V, estimate, kv, load_case
import argparse
ap = argparse.ArgumentParser(); ap.add_argument('log'); ap.add_argument('--outage', nargs=3, type=float)
ap.add_argument('--set', nargs='*', default=[]); ap.add_argument('--est', nargs='+', default=['ekf','isam2'])
ap.add_argument('--graph', nargs='*', default=[]); ap.add_argument('--noise', nargs='*', default=[])
ap.add_argument('--ekfnoise', nargs='*', default=[]); ap.add_argument('--ekfinit', nargs='*', default=[])
a = ap.parse_args()
flight, cfg, plan, fl, held = load_case(a.log, kv(a.set), a.outage)
print('noise', cfg.noise)
print('graph', cfg.graph)
t0s = [plan['t0'] + k*plan['period'] for k in np.unique(plan['held_k'])]; t0s = [x for x in t0s if x < fl.gnss.t[-1]]
out = {}
for name in a.est:
    c = copy.copy(cfg)
    if name == 'ekf' and a.ekfnoise:
        c.noise = dataclasses.replace(cfg.noise, **kv(a.ekfnoise))
    if name != 'ekf':
        c.graph = dataclasses.replace(cfg.graph, **kv(a.graph))
        if a.noise: c.noise = dataclasses.replace(cfg.noise, **kv(a.noise))
    t = time.time()
    if name == 'ekf':
        ini = dataclasses.replace(plan['init'], **{k: np.asarray(v, float) for k, v in kv(a.ekfinit).items()}) if a.ekfinit else plan['init']
        res = estimate('filter', fl, ini, c).meta['ekf_result']
        tr = res.trajectory(with_std=True)
    else:
        tr = V._run_estimator(name, fl, plan['init'], c)
    s = V.score(tr, fl.gnss, held, plan, cfg.antlever)
    out[name] = tr
    for o in s['per_outage']:
        print('  err@t', ' '.join(f'{t:.0f}:{d:.1f}' for t, d in list(zip(o['t'], o['d']))[::3]))
    if name == 'ekf': print('  accepted', res.accepted)
    else: print('  meta', {k: v for k, v in tr.meta.items() if k in ('summary','zupt','causal_zupt','recoveries')})
    print(f'{name}: {time.time()-t:.1f}s  max_h', s['max_horizontal'], 'per-outage', [(round(o['start'],1), round(max(o['d']),2)) for o in s['per_outage']])
for ts in t0s:
    print(f'=== outage at {ts - plan["t_data0"]:.1f}')
    for n, tr in out.items():
        i = min(np.searchsorted(tr.t, ts), len(tr.t)-1)
        f = lambda x, s=1: None if x is None else np.round(np.asarray(x[i])*s, 4)
        print(f'{n:6s} eul {f(tr.euler, 57.2958)} att_sd {f(tr.att_std, 57.2958)} vel_sd {f(tr.vel_std)}')
        print(f'       bg[deg/h] {f(tr.gyro_bias, 206264.8)} ba {f(tr.accel_bias)} sg {f(tr.gyro_scale)} sa {f(tr.accel_scale)}')
