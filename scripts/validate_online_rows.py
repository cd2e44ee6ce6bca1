#!/usr/bin/env python3
"""validate_all.py's rows for the causal graphs only (fixed lag 10 s and iSAM2), with extra
``--set`` overrides: a quick check of a graph option on the shared logs (docs/online_real.md).

Usage::

    python scripts/validate_online_rows.py TAG LOG[,LOG...] LENGTH[,LENGTH...] [KEY=VALUE ...]

e.g. ``python scripts/validate_online_rows.py kf02 f450,px4,quad106 20,30 operating_noise=true
graph.keyframe_dt=0.2``; writes ``out/gap/rows_TAG/<log>_<L>s/validate.{md,json}`` and prints
mean / max of the largest in-outage horizontal error per row.
"""
import json
import sys
import warnings
from pathlib import Path
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT)); sys.path.insert(0, str(ROOT / 'scripts')); warnings.simplefilter('ignore')
import validate_all as VA
from fusion.validate import validate
tag = sys.argv[1]; keys = sys.argv[2].split(','); lengths = [float(x) for x in sys.argv[3].split(',')]
extra = {}
for kv in sys.argv[4:]:
    k, _, v = kv.partition('=')
    try: extra[k] = json.loads(v)
    except ValueError: extra[k] = v
for key in keys:
    d = VA.LOGS[key]
    for T0, L, P in VA.settings(key, lengths):
        s = validate(d['path'], str(ROOT) + f'/out/gap/rows_{tag}/{key}_{L:g}s', outage=(T0, L, P), estimators=['fixed_lag', 'isam2'],
                     overrides={**d.get('set', {}), **extra}, quiet=True, figure=False)
        R = {r['name']: r['max_horizontal'] for r in s['results']}
        print(f"{tag} {key} {L:g}s: " + '  '.join(f"{n} {R[n]['mean']:.2f}/{R[n]['max']:.2f}" for n in R), flush=True)
