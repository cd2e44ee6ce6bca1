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
import copy, dataclasses, numpy as np, argparse
from outage_tools import V, dead_reckoning, estimate, kv, load_case, state
ap = argparse.ArgumentParser(); ap.add_argument('log'); ap.add_argument('--outage', nargs=3, type=float)
ap.add_argument('--set', nargs='*', default=[]); ap.add_argument('--graph', nargs='*', default=[])
ap.add_argument('--est', default='isam2')
a = ap.parse_args()
case = flight, cfg, plan, fl, held = load_case(a.log, kv(a.set), a.outage)
res = estimate('filter', fl, plan['init'], cfg).meta['ekf_result']
E = res.trajectory(with_std=True)
c = copy.copy(cfg); c.graph = dataclasses.replace(cfg.graph, **kv(a.graph))
G = V._run_estimator(a.est, fl, plan['init'], c)
sE = V.score(E, fl.gnss, held, plan, cfg.antlever); sG = V.score(G, fl.gnss, held, plan, cfg.antlever)
outs = {round(o['start'], 1): (max(o['d']), oG) for o, oG in zip(sE['per_outage'], sG['per_outage'])}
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
        row.append(dead_reckoning(case, st, start))
    oG = [x for x in sG['per_outage'] if abs(x['start'] - start) < 0.5]
    print(f'{start:7.1f} {max(o["d"]):6.2f} {max(oG[0]["d"]) if oG else float("nan"):6.2f} | ' + ' '.join(f'{x:10.2f}' for x in row), flush=True)
