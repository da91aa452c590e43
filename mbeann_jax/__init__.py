"""mbeann_jax: batched MBEANN-family neuroevolution in JAX.

Host side (genomes, mutation, selection) is numpy; device side (compiled populations, network
step, rollouts) is pure JAX. See ``docs/architecture.md``.

Example:
    >>> from mbeann_jax import presets, run
    >>> cfg = presets.paper("HalfCheetah-v5", "split-mbeann", population=20, generations=5)
    >>> history = run(cfg, trials=2, seed=0, out="runs/quickstart")  # doctest: +SKIP

The run loop and presets are imported lazily, so ``from mbeann_jax import Genome`` does not
import JAX. The tasks are ``mbeann_jax.envs`` (the repository's ``envs/`` folder).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import os
import sys
from typing import Any

from mbeann_jax.genomes.genome import Genome


def _find_checkout_envs() -> None:
    """Make ``mbeann_jax.envs`` importable from a source checkout that is not installed.

    The tasks live in the repository's top-level ``envs/`` folder. An install (a wheel, or
    ``pip install -e``) maps that folder to ``mbeann_jax.envs`` (``package-dir`` in
    ``pyproject.toml``); a checkout put on ``PYTHONPATH`` has no such mapping, so this adds a
    finder for that one module name, consulted only after the installed ones.
    """
    here = os.path.dirname(os.path.abspath(__file__))
    folder = os.path.join(os.path.dirname(here), "envs")
    init = os.path.join(folder, "__init__.py")
    if os.path.isdir(os.path.join(here, "envs")) or not os.path.isfile(init):
        return  # an installed wheel (mbeann_jax/envs/) or no checkout around the package

    class CheckoutEnvsFinder(importlib.abc.MetaPathFinder):
        def find_spec(self, fullname, path=None, target=None):  # noqa: ANN001, ANN201
            if fullname != "mbeann_jax.envs":
                return None
            return importlib.util.spec_from_file_location(
                fullname, init, submodule_search_locations=[folder]
            )

    if not any(type(f).__name__ == "CheckoutEnvsFinder" for f in sys.meta_path):
        sys.meta_path.append(CheckoutEnvsFinder())


_find_checkout_envs()

__all__ = [
    "Config",
    "Genome",
    "History",
    "MBEANN",
    "OpenAIES",
    "OpenAIESConfig",
    "RunRequest",
    "experiment",
    "presets",
    "resume",
    "run",
    "run_together",
]
__version__ = "0.1.0"

_LAZY = {
    "Config": ("mbeann_jax.settings.config", "Config"),
    "History": ("mbeann_jax.runs.history", "History"),
    "MBEANN": ("mbeann_jax.algorithms.mbeann", "MBEANN"),
    "OpenAIES": ("mbeann_jax.algorithms.openai_es", "OpenAIES"),
    "OpenAIESConfig": ("mbeann_jax.settings.es_config", "OpenAIESConfig"),
    "resume": ("mbeann_jax.runs.evolution", "resume"),
    "run": ("mbeann_jax.runs.evolution", "run"),
    "run_together": ("mbeann_jax.runs.evolution", "run_together"),
    "RunRequest": ("mbeann_jax.runs.evolution", "RunRequest"),
    "experiment": ("mbeann_jax.runs.experiment", "experiment"),
    "presets": ("mbeann_jax.settings.presets", None),
}


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'mbeann_jax' has no attribute {name!r}")
    module, attr = _LAZY[name]
    value = importlib.import_module(module)
    return value if attr is None else getattr(value, attr)
