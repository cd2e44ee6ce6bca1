#!/usr/bin/env python3
"""Free-inertial dead reckoning through each outage from several estimators' states at its start.

For one withheld-GNSS row: the largest horizontal error inside each outage of
``fusion.pipeline.estimate("navigate")`` started from the state (position, velocity,
attitude, biases, scales) that the batch smoother, the EKF forward and the causal graph
had at the outage start. Dead reckoning from the batch's state is what the IMU alone
allows from the best available start; an estimator whose own in-outage error is below its
dead reckoning gains from the in-outage measurements (baro heights). Trajectories from the
cache of ``scripts/outage_vs_batch.py`` (``--cache DIR``, ``NAME.pkl``). Usage::

    python scripts/outage_dead_reckoning.py LOG --outage T0 L P --cache DIR [--names batch ekf fixed_lag]
        [--set K=V ...]
"""
import pickle, argparse
from pathlib import Path
import numpy as np
from outage_tools import V, dead_reckoning, kv, load_case, state_at

ap = argparse.ArgumentParser(); ap.add_argument('log'); ap.add_argument('--outage', nargs=3, type=float, required=True)
ap.add_argument('--set', nargs='*', default=[]); ap.add_argument('--cache', required=True)
ap.add_argument('--names', nargs='+', default=['batch', 'ekf', 'fixed_lag'])
ap.add_argument('--swap', nargs=2, default=None, metavar=('BASE', 'OTHER'),
                help='dead reckoning from BASE\'s state with single components of OTHER\'s swapped in')
a = ap.parse_args()
case = flight, cfg, plan, fl, held = load_case(a.log, kv(a.set), a.outage)
T = {n: pickle.loads((Path(a.cache) / f'{n}.pkl').read_bytes()) for n in a.names}
S = {n: V.score(tr, fl.gnss, held, plan, cfg.antlever) for n, tr in T.items()}




print('outage | own error: ' + ' '.join(f'{n:>9s}' for n in a.names) + ' | dead reckoning from: ' + ' '.join(f'{n:>9s}' for n in a.names))
rows = []
for j, o in enumerate(S[a.names[0]]['per_outage']):
    ts = plan['t_data0'] + o['start']
    own = [max(S[n]['per_outage'][j]['d']) for n in a.names]
    d = [dead_reckoning(case, state_at(T[n], ts), o['start']) for n in a.names]
    rows.append(own + d)
    print(f'{o["start"]:6.0f} |            ' + ' '.join(f'{x:9.1f}' for x in own) + ' |                      ' + ' '.join(f'{x:9.1f}' for x in d), flush=True)
r = np.array(rows)
print('mean   |            ' + ' '.join(f'{x:9.2f}' for x in r.mean(0)[:len(a.names)]) + ' |                      ' + ' '.join(f'{x:9.2f}' for x in r.mean(0)[len(a.names):]))
print('max    |            ' + ' '.join(f'{x:9.2f}' for x in r.max(0)[:len(a.names)]) + ' |                      ' + ' '.join(f'{x:9.2f}' for x in r.max(0)[len(a.names):]))

if a.swap:
    B, O = a.swap
    comps = dict(none=[], roll_pitch=['rp'], yaw=['yaw'], v_n=['v_n'], v_h=['vh'], v_d=['vd'], accel_bias=['accel_bias'],
                 gyro_bias=['gyro_bias'], all_but_pos=['euler', 'v_n', 'gyro_bias', 'accel_bias', 'gyro_scale', 'accel_scale'])
    print(f'dead reckoning from {B} with {O}\'s ... swapped in')
    print('outage ' + ' '.join(f'{k:>11s}' for k in comps))
    R = []
    for o in S[B]['per_outage']:
        ts = plan['t_data0'] + o['start']
        sb, so = state_at(T[B], ts), state_at(T[O], ts)
        row = []
        for k, cs in comps.items():
            st = dict(sb)
            for c in cs:
                if c == 'rp': st['euler'] = np.r_[so['euler'][:2], sb['euler'][2]]
                elif c == 'yaw': st['euler'] = np.r_[sb['euler'][:2], so['euler'][2]]
                elif c == 'vh': st['v_n'] = np.r_[so['v_n'][:2], sb['v_n'][2]]
                elif c == 'vd': st['v_n'] = np.r_[sb['v_n'][:2], so['v_n'][2]]
                else: st[c] = so[c]
            row.append(dead_reckoning(case, st, o['start']))
        R.append(row)
        print(f'{o["start"]:6.0f} ' + ' '.join(f'{x:11.1f}' for x in row), flush=True)
    R = np.array(R)
    print('mean   ' + ' '.join(f'{x:11.2f}' for x in R.mean(0)))
    print('max    ' + ' '.join(f'{x:11.2f}' for x in R.max(0)))
