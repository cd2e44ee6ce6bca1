#!/usr/bin/env python3
"""The critical path of a warm ``fusion validate`` on the bundled PX4 flight (the README's step 1).

On a shared machine the wall time of a command that forks says little (the child competes
with other programs for the second core); its critical path does: the CPU of the parent up
to the fork, then the longer of the forked fixed lag (the child's CPU) and the parent's own
estimators, then the parent after it took the child's row. On two free cores the wall time
is that. Runs ``fusion.cli.main`` in this process with marks around the fork; on a tree
without the fork (e.g. an older main) everything is serial and the critical path is the
total. Run from the tree to measure, with its cache warm (``python -m fusion.precompile``).

Usage: PYTHONPATH=. python scripts/validate_critical_path.py OUT_DIR
"""
import resource
import sys
import time

T0w, T0c = time.perf_counter(), time.process_time()
marks = []


def mark(m):
    marks.append((m, time.perf_counter() - T0w, time.process_time() - T0c))


import fusion.cli  # noqa: E402
import fusion.validate as V  # noqa: E402

mark("imports")
F = getattr(V, "_Forked", object)


class _Marked(F):
    def __init__(self, *a):
        mark("fork")
        super().__init__(*a)

    def result(self):
        mark("wait")
        r = super().result()
        mark("child done")
        return r


if F is not object:
    V._Forked = _Marked
_load = V.load


def _marked_load(*a, **k):
    r = _load(*a, **k)
    mark("load")
    return r


V.load = _marked_load
rc = fusion.cli.main(["validate", "data/px4_fixedwing/InputFilesPX4_flow.zip", "--out", sys.argv[1],
                      "--outage", "30", "20", "40", "--quiet"])
mark("end")
ru = resource.getrusage(resource.RUSAGE_CHILDREN)
d = {m: c for m, w, c in marks}
ch = ru.ru_utime + ru.ru_stime
crit = d["end"] if "fork" not in d else d["fork"] + max(ch, d["wait"] - d["fork"]) + d["end"] - d["child done"]
print("parent CPU at: " + ", ".join(f"{m} {c:.2f}" for m, w, c in marks) + f" s; child CPU {ch:.2f} s")
print(f"total CPU {d['end'] + ch:.2f} s, critical path {crit:.2f} s, wall {marks[-1][1]:.2f} s")
sys.exit(rc)
