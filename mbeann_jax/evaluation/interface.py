"""The public import path of the evaluator interface (``docs/architecture.md``).

The names live in :mod:`~mbeann_jax.evaluation.spec` (what an evaluator is built from),
:mod:`~mbeann_jax.evaluation.types` (what it takes and returns) and
:mod:`~mbeann_jax.evaluation.registry` (building and caching evaluators).
"""

from mbeann_jax.evaluation.registry import get_evaluator, make_evaluator
from mbeann_jax.evaluation.spec import (
    BACKEND_NAMES,
    BACKENDS,
    PHYSICS,
    EvalSpec,
    resolve_backend,
    resolve_physics,
)
from mbeann_jax.evaluation.types import EvalBatch, EvalResult, Evaluator, evaluate_batch

__all__ = [
    "BACKENDS",
    "BACKEND_NAMES",
    "PHYSICS",
    "EvalBatch",
    "EvalResult",
    "EvalSpec",
    "Evaluator",
    "evaluate_batch",
    "get_evaluator",
    "make_evaluator",
    "resolve_backend",
    "resolve_physics",
]
