#!/usr/bin/env python3
"""Causal estimators against the batch smoother at each outage start, and the error growth inside.

For one withheld-GNSS row (``fusion.validate.load`` + ``prepare_gnss``, as ``validate_all.py``):
runs the batch smoother (the best estimate available: not truth) and the causal estimators,
then per outage prints each causal state at the outage start minus the batch's (roll, pitch,
yaw [deg], velocity NED [m/s], accel bias [m/s^2], gyro bias [deg/h]), the largest in-outage
horizontal error, and a first-order split of the horizontal position error growth inside the
outage into the parts the start errors predict: velocity ``dv * T``, tilt ``g * dtilt * T^2/2``
and accel bias ``dba * T^2/2`` (navigation frame, horizontal, at the end of the outage).
Trajectories are cached (``--cache DIR``) so later calls only print. Usage::

    python scripts/outage_vs_batch.py LOG --outage T0 L P [--set K=V ...] [--est ekf fixed_lag isam2]
        [--graph K=V ...] [--cache DIR] [--tag NAME] [--ekf-no-scale]

A graph run is cached as ``NAME<tag>.pkl``; the EKF without scale states as ``ekf_noscale.pkl``.
"""
import copy, dataclasses, pickle, argparse
from pathlib import Path
import numpy as np
from outage_tools import V, estimate, kv, load_case

ap = argparse.ArgumentParser(); ap.add_argument('log'); ap.add_argument('--outage', nargs=3, type=float, required=True)
ap.add_argument('--set', nargs='*', default=[]); ap.add_argument('--graph', nargs='*', default=[])
ap.add_argument('--est', nargs='+', default=['ekf', 'fixed_lag', 'isam2'])
ap.add_argument('--cache', default=None); ap.add_argument('--tag', default='')
ap.add_argument('--ekf-no-scale', action='store_true', help='the EKF without its 6 scale states (cached as ekf_noscale)')
a = ap.parse_args()


flight, cfg, plan, fl, held = load_case(a.log, kv(a.set), a.outage)
cache = Path(a.cache) if a.cache else None
if cache: cache.mkdir(parents=True, exist_ok=True)
T = {}
for name in ['batch'] + a.est:
    tag = a.tag if name not in ('batch', 'ekf') else ('_noscale' if name == 'ekf' and a.ekf_no_scale else '')
    f = cache / f'{name}{tag}.pkl' if cache else None
    if f and f.exists():
        T[name] = pickle.loads(f.read_bytes()); continue
    c = copy.copy(cfg)
    if name not in ('ekf', 'batch'): c.graph = dataclasses.replace(cfg.graph, **kv(a.graph))
    if name == 'ekf':  # with its bias and scale states (the validate path drops them)
        ini = plan['init']
        if a.ekf_no_scale:
            z = np.zeros(3)
            c.noise = dataclasses.replace(cfg.noise, gs_std=z, as_std=z); ini = dataclasses.replace(ini, gs_std=z, as_std=z)
        tr = estimate('filter', fl, ini, c).meta['ekf_result'].trajectory(with_std=True)
    else:
        tr = V._run_estimator(name, fl, plan['init'], c)
    T[name] = tr
    if f: f.write_bytes(pickle.dumps(tr))
S = {n: V.score(tr, fl.gnss, held, plan, cfg.antlever) for n, tr in T.items()}
L = plan['length']; g = 9.81; D = 180 / np.pi


def at(tr, ts):
    i = min(max(np.searchsorted(tr.t, ts) - 1, 0), len(tr.t) - 1)
    z = np.zeros(3)
    G = lambda x: z if x is None else np.asarray(x[i], float)
    return dict(eul=np.asarray(tr.euler[i], float), v=np.asarray(tr.vel_n[i], float), ba=G(tr.accel_bias),
                bg=G(tr.gyro_bias), sa=G(tr.accel_scale), sg=G(tr.gyro_scale))


for n, s in S.items():
    print(f'{n:9s} mean/max {s["max_horizontal"]["mean"]:.2f} / {s["max_horizontal"]["max"]:.2f}  per-outage',
          [round(max(o['d']), 1) for o in s['per_outage']])
for j, o in enumerate(S['batch']['per_outage']):
    ts = plan['t_data0'] + o['start']; B = at(T['batch'], ts)
    print(f'=== outage {j} at {o["start"]:.0f} s: batch eul {np.round(B["eul"] * D, 2)} v {np.round(B["v"], 2)} '
          f'ba {np.round(B["ba"], 3)} bg {np.round(B["bg"] * D * 3600, 0)}')
    for n in a.est:
        X = at(T[n], ts)
        de = (X['eul'] - B['eul']) * D; de[2] = (de[2] + 180) % 360 - 180
        dv = X['v'] - B['v']; dba = X['ba'] - B['ba']; dbg = (X['bg'] - B['bg']) * D * 3600
        yaw = B['eul'][2]; c, s_ = np.cos(yaw), np.sin(yaw)
        # tilt about body x (roll) and y (pitch) mapped to nav-frame N/E accel error: R_z(yaw) [dpitch; -droll] g
        tb = np.array([de[1], -de[0]]) / D * g
        tilt_n = np.array([c * tb[0] - s_ * tb[1], s_ * tb[0] + c * tb[1]])
        ba_n = np.array([c * dba[0] - s_ * dba[1], s_ * dba[0] + c * dba[1]])
        pv, pt, pb = np.hypot(*dv[:2]) * L, np.hypot(*tilt_n) * L * L / 2, np.hypot(*ba_n) * L * L / 2
        ptb = np.hypot(*(tilt_n + ba_n)) * L * L / 2
        pall = np.hypot(*(dv[:2] * L + (tilt_n + ba_n) * L * L / 2))
        err = max(S[n]['per_outage'][j]['d']) if j < len(S[n]['per_outage']) else float('nan')
        print(f'  {n:9s} err {err:6.1f} | d_eul {np.round(de, 2)} dv {np.round(dv, 2)} dba {np.round(dba, 3)} '
              f'dbg {np.round(dbg, 0)} sa {np.round(X["sa"], 4)} sg {np.round(X["sg"], 4)}')
        print(f'  {"":9s} predicted horiz. drift at T: vel {pv:5.1f}  tilt {pt:5.1f}  accel bias {pb:5.1f}  '
              f'tilt+bias {ptb:5.1f}  all {pall:5.1f} m')
