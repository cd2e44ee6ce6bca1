"""Cost and accuracy of the batch smoother's keyframe marginals (fusion.graph.marginals).

Per log: ``rounds`` alternating runs of :func:`fusion.pipeline.estimate` ("smooth") without
marginals and with the default (the chain recursion); medians of the batch time
(``stats["t_total"]``) and of ``stats["t_marginals"]``, the extra time in percent. Then,
on the graph rebuilt at the solution, the chain against GTSAM's own marginals
(:func:`fusion.graph.marginals.gtsam_std`: Cholesky ``gtsam.Marginals``, or QR through a
one-shot iSAM2 where Cholesky throws, the method used before): its time and the largest
relative difference of the NED position / velocity / attitude sigmas over all keyframes.

    OPENBLAS_NUM_THREADS=1 python scripts/bench_marginals.py [--rounds 3] [LOG ...]
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")      # as fusion.cli: idle BLAS threads stall
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from fusion.graph import marginals as M  # noqa: E402
from fusion.graph import smoother as S  # noqa: E402
from fusion.pipeline import estimate, load  # noqa: E402

SHARED = next((p for p in (ROOT.parent / "shared" / "data", ROOT.parents[1] / "shared" / "data") if p.is_dir()), None)


def default_logs() -> list[Path]:
    logs = [ROOT / "data" / "sample_flight" / "config.yaml", ROOT / "data" / "px4_fixedwing" / "InputFilesPX4_flow.zip"]
    if SHARED is not None:
        logs += [SHARED / "inertialnav" / n for n in ("TestLog2.mat", "quad106.zip", "f450_glitch_log.zip")]
        logs += [SHARED / "comma2k19_example1", SHARED / "px4_ulog" / "sample_log_small.ulg"]
    return [p for p in logs if p.exists()]


def timings(path: Path, rounds: int) -> dict:
    flight, init, cfg = load(path)
    off = dataclasses.replace(cfg.graph or S.GraphOptions(), marginals=False)
    t_off, t_on, t_m, method = [], [], [], None
    for _ in range(rounds):
        t_off.append(estimate("smooth", flight, init, cfg, graph_options=off).meta["stats"]["t_total"])
        st = estimate("smooth", flight, init, cfg).meta["stats"]
        t_on.append(st["t_total"])
        t_m.append(st.get("t_marginals", float("nan")))
        method = st.get("marginals_method"), st.get("marginals_failed")
    return dict(off=statistics.median(t_off), on=statistics.median(t_on), marg=statistics.median(t_m), method=method)


def accuracy(path: Path) -> dict:
    flight, init, cfg = load(path)
    go = dataclasses.replace(cfg.graph or S.GraphOptions(), marginals=False)
    problem = S.GraphProblem(flight, cfg, go, estimator="batch", init=init)
    stats = {}
    est = S.solve_batch(problem, stats)
    from fusion.graph.marginals import graph_at_solution
    graph, values = graph_at_solution(problem, est)

    def fresh():
        e = S.KeyframeStates.empty(problem.kf_t)
        e.R_eb[:], e.p_e[:] = est.R_eb, est.p_e
        return e
    a, b = fresh(), fresh()
    t = time.perf_counter()
    M.chain_std(problem, graph, values, a)
    t_chain = time.perf_counter() - t
    st = {"linear_solver": stats.get("linear_solver")}
    t = time.perf_counter()
    M.gtsam_std(problem, graph, values, b, st)
    t_gtsam = time.perf_counter() - t
    diff = max(float(np.max(np.abs(getattr(a, n) / getattr(b, n) - 1))) for n in ("pos_std", "vel_std", "att_std"))
    return dict(K=problem.K, t_chain=t_chain, t_gtsam=t_gtsam, gtsam="QR (iSAM2)" if st.get("marginals_qr") else
                "Cholesky", diff=diff, pos_med=np.median(a.pos_std, 0))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="*", type=Path)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    print(f"load avg {' '.join(f'{x:.1f}' for x in os.getloadavg())}; OPENBLAS_NUM_THREADS="
          f"{os.environ.get('OPENBLAS_NUM_THREADS')}", flush=True)
    for p in a.logs or default_logs():
        tm = timings(p, a.rounds)
        ac = accuracy(p)
        print(f"{p.name}: K {ac['K']}; batch {tm['off']:.3f} s without marginals, {tm['on']:.3f} s with "
              f"({100 * (tm['on'] / tm['off'] - 1):+.1f} %; t_marginals {tm['marg']:.3f} s = "
              f"{100 * tm['marg'] / tm['off']:.1f} % of the batch; method {tm['method'][0]}"
              f"{', failed: ' + tm['method'][1] if tm['method'][1] else ''}); same graph: chain {ac['t_chain']:.3f} s, "
              f"GTSAM {ac['gtsam']} {ac['t_gtsam']:.3f} s, max relative difference of the sigmas {ac['diff']:.1e}; "
              f"median NED position sigma {np.array2string(ac['pos_med'], precision=3)} m", flush=True)


if __name__ == "__main__":
    main()
