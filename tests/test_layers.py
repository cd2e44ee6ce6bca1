"""The layers of ARCHITECTURE.md, checked on the source: no module imports from a layer above
its own, deferred (function-level) imports included, so that a back door cannot hide in a
function body.

Layers, bottom up (a module may import its own layer and those below):

0. the data contract and the physics: ``types``, ``errors``, ``config``, ``earth``,
   ``earth_kernels``, ``attitude``, ``sensors`` (and the ``odometer``'s model), ``allan``,
   ``jitcache`` (numba's cache keyed on every kernel module)
1. ``io`` (one module per format, the ``.nav`` + ``_std.txt`` pair)
2. the set-up stages: ``standstill``, ``gnssprep``, ``gnss_screen``, ``alignment``, ``overrides``,
   ``operating_noise``
3. the mechanization: ``strapdown``
4. the estimators: ``ekf``, ``graph`` (neither imports ``io``, the pipeline, or the other)
5. ``metrics``, ``plots``, ``report``, ``report_html``, ``simulate``, ``imunoise``
6. the jobs: ``pipeline``, ``validate``, ``logsetup``, ``convert``, ``api``, ``fleet*``, ``live*``
7. ``cli`` and ``commands`` (one module per subcommand), and ``precompile`` (the install step
   that runs its commands once)

``strapdown`` sits below the estimators because the EKF propagates its nominal state with
the strapdown mechanization (memo figs 5, 7, 9); ARCHITECTURE.md draws them side by side.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "fusion"

LAYERS = {
    0: ("types", "errors", "config", "earth", "earth_kernels", "attitude", "sensors", "odometer", "allan", "jitcache"),
    1: ("io",),
    2: ("standstill", "gnssprep", "gnss_screen", "alignment", "overrides", "operating_noise"),
    3: ("strapdown",),
    4: ("ekf", "graph"),
    5: ("metrics", "plots", "report", "report_html", "simulate", "imunoise"),
    6: ("pipeline", "validate", "logsetup", "convert", "api", "fleet", "fleet_inputs", "fleet_summary", "fleet_cost",
        "live", "live_sources"),
    7: ("cli", "commands", "precompile"),
}
LAYER_OF = {name: k for k, names in LAYERS.items() for name in names}

#: imports that cross a layer upwards on purpose, each with its reason
ALLOWED = {
    # a fleet task is one ``fusion`` command run in the worker (the single-flight code path)
    ("fleet", "cli"),
}


def _top(module: str) -> str | None:
    """``fusion.graph.smoother`` -> ``graph``; None for modules outside fusion."""
    parts = module.split(".")
    if parts[0] != "fusion" or len(parts) < 2:
        return None
    return parts[1]


def _imports(path: Path, module: str):
    """Every fusion module ``path`` imports, at any depth of the file, as (line, name)."""
    tree = ast.parse(path.read_text())
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - (node.level - 1)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            if name == "fusion":                # ``from fusion import earth``: the submodules
                for a in node.names:
                    yield node.lineno, f"fusion.{a.name}"
            else:
                yield node.lineno, name


def _modules():
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT.parent).with_suffix("")
        module = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
        if module != "fusion":
            yield path, module


def test_every_module_has_a_layer():
    missing = sorted({_top(m) for _, m in _modules()} - set(LAYER_OF))
    assert not missing, f"modules without a layer in tests/test_layers.py: {missing}"


def test_no_import_from_a_layer_above():
    bad = []
    for path, module in _modules():
        me = _top(module)
        for line, name in _imports(path, module):
            other = _top(name)
            if other is None or other == me or other not in LAYER_OF or me not in LAYER_OF:
                continue                # a module without a layer: test_every_module_has_a_layer
            if LAYER_OF[other] > LAYER_OF[me] and (me, other) not in ALLOWED:
                bad.append(f"{path.relative_to(ROOT.parent)}:{line}: {me} (layer {LAYER_OF[me]}) "
                           f"imports {name} (layer {LAYER_OF[other]})")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("estimator,other", [("ekf", "graph"), ("graph", "ekf")])
def test_estimators_import_neither_each_other_nor_io(estimator, other):
    bad = []
    for path, module in _modules():
        if _top(module) != estimator:
            continue
        for line, name in _imports(path, module):
            if _top(name) in (other, "io"):
                bad.append(f"{path.relative_to(ROOT.parent)}:{line}: imports {name}")
    assert not bad, "\n".join(bad)


def test_the_check_sees_a_deferred_import(tmp_path):
    """The scanner finds an import inside a function body (the back door it is for)."""
    p = tmp_path / "m.py"
    p.write_text("def f():\n    from fusion.pipeline import run\n    return run\n")
    assert list(_imports(p, "fusion.ekf.m")) == [(2, "fusion.pipeline")]


#: modules that import fusion's own modules inside a function, at most this many, each with
#: its reason; every other module imports them at its top (issue 10)
DEFERRED = {
    # ``import fusion`` stays light (no numpy, tests/test_api.py): the API on first use (PEP 562)
    "fusion/__init__.py": 1,
    # the graph is GTSAM (~0.9 s of import): loaded when a graph estimator runs or a config has
    # a graph: section, so ``fusion filter`` never imports it
    "fusion/pipeline.py": 4,
    # the same for the API's graph options, and matplotlib's figures of the report and validation
    "fusion/api.py": 3,
    # fusion.plots is matplotlib (~0.5 s): loaded while the forked fixed lag runs, or only
    # when validate draws its figure
    "fusion/validate.py": 2,
    # the smoother's entry point runs the online estimator, which builds on its GraphProblem
    # (to break by moving solve_graph's dispatch into fusion.graph.run)
    "fusion/graph/smoother.py": 2,
    # fusion.gnss_screen loads scipy.special (~1 s): only when the online estimator gates
    "fusion/graph/online.py": 1,
    # the main job through fusion.cli in a worker process: loaded only when a share runs
    "fusion/precompile.py": 1,
}


def _deferred_imports(path: Path, module: str) -> list[tuple[int, str]]:
    """(line, fusion module) of every import inside a function body of ``path``."""
    tree = ast.parse(path.read_text())
    mine = {(line, name) for line, name in _imports(path, module) if _top(name) or name == "fusion"}
    inside = set()
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            inside |= {n.lineno for n in ast.walk(fn) if isinstance(n, (ast.Import, ast.ImportFrom))}
    return sorted((line, name) for line, name in mine if line in inside)


def test_own_modules_imported_at_the_top():
    bad = []
    for path, module in _modules():
        rel = str(path.relative_to(ROOT.parent))
        found = _deferred_imports(path, module)
        if len(found) > DEFERRED.get(rel, 0):
            bad += [f"{rel}:{line}: imports {name} inside a function" for line, name in found]
    assert not bad, "\n".join(bad)


def test_the_count_sees_only_function_level_imports(tmp_path):
    p = tmp_path / "m.py"
    p.write_text("import numpy\nfrom fusion import earth\n\n\nclass A:\n    def f(self):\n"
                 "        from fusion.io.i2nav import read_nav\n        import json\n        return read_nav\n")
    assert _deferred_imports(p, "fusion.m") == [(7, "fusion.io.i2nav")]
