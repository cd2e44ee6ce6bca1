#!/usr/bin/env python3
"""The causal set-up's options on the shared real logs (the live estimator fed each log record by
record, the outage fixes already missing; scored as ``scripts/live_real.py`` does, whose
``lag`` rows are the whole-log reference): the latency re-estimated over the run with its sigma
(``--refit latency``: :func:`fusion.live.latency_fit`, applied under
:data:`fusion.live.LATENCY_MAX_STD` / :data:`fusion.live.LATENCY_AGREE`), with it the
velocity-noise floor in motion (``--refit all``; ``--refit floor``: the floor only).

Per log: mean and max over the outages of the largest horizontal error at the withheld fixes
[m], RMS on the fixes seen, the positions' latency applied over the run, the velocity's at the
end, the latency fits (data time: position / velocity latency +- sigma), floors.

Usage::

    python scripts/causal_setup_real.py [--logs px4,f450,quad106,testlog2,comma] [--refit none|latency|all|floor]
        [--lag 10] [--setup 30]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

import numpy as np  # noqa: E402


def main(argv=None):
    import online_real as R
    from live_real import _floors, live_run
    from fusion import pipeline
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--logs", default="px4,f450,quad106,testlog2,comma")
    ap.add_argument("--lag", type=float, default=10.0)
    ap.add_argument("--setup", type=float, default=30.0, help="live set-up window [s]")
    ap.add_argument("--refit", choices=["none", "latency", "all", "floor"], default="latency",
                    help="default latency (the live estimator's); floor: the velocity-noise floor in motion "
                         "re-estimated, the latency fits not applied")
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    if a.refit == "floor":
        import fusion.live
        fusion.live.LATENCY_MAX_STD = -1.0
    print(f"lag {a.lag:g} s, live set-up {a.setup:g} s, refit {a.refit}")
    print(f"{'log':9s} {'n':>3s} {'mean':>8s} {'max':>8s} {'rms_seen':>9s} {'wall':>6s}  notes")
    for name in a.logs.split(","):
        path, ov, tref, pats = R.LOGS[name]
        flight, init, cfg = pipeline.load(path, "consumer", dict(ov))
        t_ref = float(flight.imu.t0) if tref == "start" else float(tref)
        t0, L, P = pats["issue"]
        fl, out, wins, k = R.withhold(flight, cfg, (t_ref + t0, L, P))
        seen = fl.gnss.select((fl.gnss.t > cfg.start_time) & (fl.gnss.t <= cfg.end_time))
        lever = np.asarray(cfg.antlever, float)
        t = time.perf_counter()
        traj, live = live_run(path, ov, t_ref, (t0, L, P), a.lag, a.setup, a.refit)
        s = R.score(traj, lever, seen, out, k)
        def _f(f):
            return "none" if f is None else f"{f.latency:.3f}+-{f.std:.3f}"
        fits = ", ".join(f"{t - live.imu_t0:.0f}: {_f(fp)} / {_f(fv)}" for t, fp, fv in live.latency_fits)
        lat = ", ".join(f"{x:.3f} from {t - live.imu_t0:.0f} s" for t, x in live.latency_log)
        print(f"{name:9s} {len(s['per']):3d} {s['mean']:8.2f} {s['max']:8.2f} {s['rms_seen']:9.2f} "
              f"{time.perf_counter() - t:6.1f}  positions' latency {lat}, velocity's {live.vel_latency:.3f} at the end; "
              f"fits (pos / vel) {fits or '-'}; "
              f"vel floor {_floors(live)}; resets {len(traj.meta['stats'].get('resets', []))}", flush=True)


if __name__ == "__main__":
    main()
