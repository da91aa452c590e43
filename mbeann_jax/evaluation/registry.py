"""Evaluators by spec: :func:`make_evaluator` builds a spec's backend, :func:`get_evaluator`
caches it so that runs in one process share compiled programs.

The backends (:data:`~mbeann_jax.evaluation.spec.BACKENDS`) are imported by name when first
built, so a process imports only the backend it uses.
"""

from __future__ import annotations

import importlib
import json

from mbeann_jax.evaluation.spec import BACKENDS, EvalSpec
from mbeann_jax.evaluation.types import Evaluator


def make_evaluator(spec: EvalSpec) -> Evaluator:
    """Build the evaluator of a spec.

    Args:
        spec: the evaluation spec.

    Returns:
        An evaluator (:class:`~mbeann_jax.evaluation.types.Evaluator`).

    Raises:
        NotImplementedError: if the backend's module is not available.
    """
    if not isinstance(spec, EvalSpec):
        raise ValueError(f"make_evaluator takes an EvalSpec, got {type(spec).__name__}")
    name = spec.resolved_backend
    module_name, _, attr = BACKENDS[name].partition(":")
    try:
        cls = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as e:
        raise NotImplementedError(
            f"backend {name!r} is not available in this installation ({BACKENDS[name]} could "
            f"not be loaded: {e}); use --backend mjx"
        ) from e
    return cls(spec)


_EVALUATOR_CACHE: dict[str, Evaluator] = {}


def get_evaluator(spec: EvalSpec) -> Evaluator:
    """A cached :func:`make_evaluator`: runs in one process share compiled programs.

    Args:
        spec: the evaluation spec.

    Returns:
        The evaluator (the same object for the same :meth:`EvalSpec.evaluator_key` and
        ``threads``; the episode length is the caller's ``max_steps``).
    """
    key = json.dumps([spec.evaluator_key(), spec.threads])
    if key not in _EVALUATOR_CACHE:
        _EVALUATOR_CACHE[key] = make_evaluator(spec)
    return _EVALUATOR_CACHE[key]
