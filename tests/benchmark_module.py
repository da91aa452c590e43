"""Import a script of ``benchmarks/`` by name, for the tests that run one at tiny size.

``benchmarks/`` is a folder of scripts, not a package; each one puts its own folder on
``sys.path`` for its siblings (``machine_info``, ``reference_way``), so importing it by file
path is enough.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def load_benchmark(name: str) -> ModuleType:
    """The module ``benchmarks/<name>.py``, imported once (later calls return the same one)."""
    key = f"benchmarks_{name}"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, BENCHMARKS / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module
        spec.loader.exec_module(module)
    return sys.modules[key]
