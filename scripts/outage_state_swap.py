#!/usr/bin/env python3
"""Which state component at an outage start carries the EKF / graph gap.

For every outage of one withheld-GNSS row: the EKF forward's and the graph's largest
horizontal error, then free-inertial dead reckoning (``fusion.pipeline.estimate("navigate")``)
through the outage from the EKF's state at its start, as is ("none") and with single
components replaced by the graph's (attitude, roll/pitch, yaw, velocity, biases, scales, all
but the position). Diagnostic of docs/online_real.md. Usage::

    python scripts/outage_state_swap.py LOG --outage T0 L P [--set K=V ...] [--graph K=V ...]
        [--est isam2|fixed_lag]
"""
import sys, json, copy, dataclasses, numpy as np, warnings, argparse
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parents[1])); warnings.simplefilter('ignore')
from fusion import validate as V
from fusion.pipeline import estimate
ap = argparse.ArgumentParser(); ap.add_argument('log'); ap.add_argument('--outage', nargs=3, type=float)
ap.add_argument('--set', nargs='*', default=[]); ap.add_argument('--graph', nargs='*', default=[])
ap.add_argument('--est', default='isam2')
a = ap.parse_args()
def kv(lst):
    ov = {}
    for s in lst:
        k, _, v = s.partition('=')
        try: ov[k] = json.loads(v)
        except ValueError: ov[k] = v
    return ov
flight, cfg, plan = V.load(a.log, 'consumer', kv(a.set), tuple(a.outage), quiet=True)
fl, held, lat = V.prepare_gnss(flight, cfg, plan)
res = estimate('filter', fl, plan['init'], cfg).meta['ekf_result']
E = res.trajectory(with_std=True)
c = copy.copy(cfg); c.graph = dataclasses.replace(cfg.graph, **kv(a.graph))
G = V._run_estimator(a.est, fl, plan['init'], c)
sE = V.score(E, fl.gnss, held, plan, cfg.antlever); sG = V.score(G, fl.gnss, held, plan, cfg.antlever)
outs = {round(o['start'], 1): (max(o['d']), oG) for o, oG in zip(sE['per_outage'], sG['per_outage'])}
def state(tr, i):
    z = np.zeros(3)
    g = lambda x: z if x is None else np.asarray(x[i], float)
    return dict(t=float(tr.t[i]), lat=float(tr.lat[i]), lon=float(tr.lon[i]), h=float(tr.h[i]), v_n=np.asarray(tr.vel_n[i], float),
                euler=np.asarray(tr.euler[i], float), gyro_bias=g(tr.gyro_bias), accel_bias=g(tr.accel_bias),
                gyro_scale=g(tr.gyro_scale), accel_scale=g(tr.accel_scale))
def dr(st, start):
    ini = dataclasses.replace(plan['init'], **st)
    c2 = copy.copy(cfg); c2.end_time = st['t'] + plan['length'] + 1.0
    tr = estimate('navigate', fl, ini, c2)
    # score this outage only: the withheld fixes inside it
    s = V.score(tr, fl.gnss, held, plan, cfg.antlever)
    m = [max(o['d']) for o in s['per_outage'] if abs(o['start'] - start) < 0.5]
    return m[0] if m else float('nan')
swaps = dict(none=[], euler=['euler'], roll_pitch=['rp'], yaw=['yaw'], v_n=['v_n'], gyro_bias=['gyro_bias'],
             accel_bias=['accel_bias'], gyro_scale=['gyro_scale'], accel_scale=['accel_scale'],
             accel_bias_scale=['accel_bias', 'accel_scale'], gyro_bias_scale=['gyro_bias', 'gyro_scale'],
             all_but_pos=['euler', 'v_n', 'gyro_bias', 'accel_bias', 'gyro_scale', 'accel_scale'])
print(f'{"outage":>7s} {"EKF":>6s} {"graph":>6s} | dead reckoning from the EKF state with the graph\'s ... swapped in')
print(' ' * 23 + ' '.join(f'{k:>10s}' for k in swaps))
for o in sE['per_outage']:
    start = o['start']; ts = plan['t_data0'] + start
    iE = max(np.searchsorted(E.t, ts) - 1, 0); iG = max(np.searchsorted(G.t, ts) - 1, 0)
    sE0, sG0 = state(E, iE), state(G, iG)
    row = []
    for k, comps in swaps.items():
        st = dict(sE0)
        for cpt in comps:
            if cpt == 'rp': st['euler'] = np.r_[sG0['euler'][:2], sE0['euler'][2]]
            elif cpt == 'yaw': st['euler'] = np.r_[sE0['euler'][:2], sG0['euler'][2]]
            else: st[cpt] = sG0[cpt]
        row.append(dr(st, start))
    oG = [x for x in sG['per_outage'] if abs(x['start'] - start) < 0.5]
    print(f'{start:7.1f} {max(o["d"]):6.2f} {max(oG[0]["d"]) if oG else float("nan"):6.2f} | ' + ' '.join(f'{x:10.2f}' for x in row), flush=True)
