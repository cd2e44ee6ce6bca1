"""``scripts/mc_nees.py`` (the Monte-Carlo consistency study) loaded as a module, once, for
the NEES tests of the EKF and the graph."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

_PATH = Path(__file__).resolve().parents[1] / "scripts" / "mc_nees.py"


def load_mc_nees():
    """The ``mc_nees`` module (registered in ``sys.modules``, as its dataclasses need)."""
    mod = sys.modules.get("mc_nees")
    if mod is None:
        spec = importlib.util.spec_from_file_location("mc_nees", _PATH)
        mod = importlib.util.module_from_spec(spec)
        sys.modules["mc_nees"] = mod
        spec.loader.exec_module(mod)
    return mod
