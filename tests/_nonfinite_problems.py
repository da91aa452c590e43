"""Fitness problems whose fitness is not finite, for the tests of the non-finite paths.

Importable as ``_nonfinite_problems`` (the tests folder is on ``sys.path``), so a run's task
can be ``"_nonfinite_problems:ALL_NAN"``.
"""

from __future__ import annotations

import jax.numpy as jnp

from mbeann_jax.problems import FitnessProblem


def _output(forward, params):
    return forward(params, jnp.array([1.0, -1.0]))[0]


def all_nan(forward, params, key):
    """NaN for every network."""
    return _output(forward, params) * jnp.nan


def nan_above_half(forward, params, key):
    """The output, or NaN where it is above 0.5 (about half of the initial networks)."""
    y = _output(forward, params)
    return jnp.where(y > 0.5, jnp.nan, y)


ALL_NAN = FitnessProblem(all_nan, n_inputs=2, n_outputs=1)
SOME_NAN = FitnessProblem(nan_above_half, n_inputs=2, n_outputs=1)
