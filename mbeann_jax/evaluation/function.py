"""The ``"function"`` backend: a :class:`~mbeann_jax.problems.FitnessProblem` evaluated on JAX.

One "episode" per network is one call of the problem's fitness function, mapped over the batch
with ``jax.vmap`` and compiled with ``jax.jit`` (one program per capacity and padded batch).
The result follows the evaluator contract (``evaluation.types.Evaluator``): ``returns`` is the
fitness, ``lengths`` is 1, ``diverged`` marks a non-finite fitness (whose return is then 0),
and no observations are recorded (``obs_count`` 0, so a run's input normalizer stays the
identity). The per-network key is ``PRNGKey(reset_seed)``, and the batch is padded to a
multiple of ``rollout.LANE_MULTIPLE`` like the MJX batch, so a network's fitness does not
depend on what else shares its batch.
"""

from __future__ import annotations

import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mbeann_jax.bridge.phenotype import Population, forward
from mbeann_jax.evaluation.rollout import LANE_MULTIPLE, pad_batch
from mbeann_jax.evaluation.spec import EvalSpec
from mbeann_jax.evaluation.types import EvalBatch, EvalResult
from mbeann_jax.problems import FitnessProblem, load

__all__ = ["FunctionEvaluator", "network_forward"]


def network_forward(params: Population, x: jax.Array) -> jax.Array:
    """One network's outputs for inputs ``x`` (``(..., I)``): a two-phase update from zero.

    Args:
        params: one network (no batch dimension).
        x: inputs, any leading dimensions.

    Returns:
        ``(..., O)`` outputs in [0, 1].
    """
    x = jnp.asarray(x, jnp.float32)
    if x.shape[-1:] != (params.n_inputs,):
        raise ValueError(f"forward: inputs must end in {params.n_inputs} values, got {x.shape}")
    state = jnp.zeros((params.capacity,), jnp.float32)
    flat = x.reshape(-1, params.n_inputs)
    y = jax.vmap(lambda row: forward(params, state, row)[1])(flat)
    return y.reshape(*x.shape[:-1], params.n_outputs)


class FunctionEvaluator:
    """Evaluates networks on a :class:`~mbeann_jax.problems.FitnessProblem` (see the module).

    Args:
        spec: the spec; its ``task`` names a ``FitnessProblem`` (``"module:attr"``). Its
            episode length, clip, chunking, devices, threads, physics and slots do not apply.

    Attributes:
        problem: the problem.
        n_compiles: programs compiled so far.
    """

    backend = "function"

    def __init__(self, spec: EvalSpec) -> None:
        if not isinstance(spec, EvalSpec):
            raise ValueError(f"FunctionEvaluator takes an EvalSpec, got {type(spec).__name__}")
        problem = load(spec.task)
        if not isinstance(problem, FitnessProblem):
            raise ValueError(f"{spec.task} is not a FitnessProblem ({type(problem).__name__})")
        self.spec = spec
        self.task = spec.task
        self.problem = problem
        self.observation_size = problem.n_inputs
        self.action_size = problem.n_outputs
        self.obs_clip = spec.obs_clip
        self.n_compiles = 0
        self._compiled: dict[tuple[int, int], Any] = {}

        def one(net: Population, seed: jax.Array) -> jax.Array:
            value = problem.fitness(network_forward, net, jax.random.PRNGKey(seed))
            value = jnp.asarray(value)
            if value.shape != ():
                raise ValueError(
                    f"{spec.task}: the fitness function must return a scalar, got shape "
                    f"{value.shape}"
                )
            return value.astype(jnp.float32)

        self._batched = jax.vmap(one)

    def _program(self, population: Population, padded: int) -> tuple[Any, float]:
        key = (int(population.capacity), int(padded))
        if key in self._compiled:
            return self._compiled[key], 0.0
        n = key[0]
        t0 = time.perf_counter()
        args = (
            Population(
                jax.ShapeDtypeStruct((padded, n, n), jnp.float32),
                jax.ShapeDtypeStruct((padded, n), jnp.float32),
                jax.ShapeDtypeStruct((padded, n), jnp.bool_),
                n_inputs=population.n_inputs,
                n_outputs=population.n_outputs,
                capacity=n,
            ),
            jax.ShapeDtypeStruct((padded,), jnp.uint32),
        )
        program = jax.jit(self._batched).lower(*args).compile()
        self._compiled[key] = program
        self.n_compiles += 1
        return program, time.perf_counter() - t0

    def evaluate(self, batch: EvalBatch, max_steps: int) -> EvalResult:
        """One fitness evaluation per network (the evaluator contract).

        Args:
            batch: the networks and their keys ``PRNGKey(reset_seed)``; the normalizer,
                record mask and input clip are checked, not applied (nothing is recorded).
            max_steps: checked to be >= 1 (one evaluation is one step).

        Returns:
            The :class:`~mbeann_jax.evaluation.types.EvalResult`.
        """
        weights, _ = batch.validate(self, max_steps)
        population = batch.population
        b = weights.shape[0]
        padded = -(-b // LANE_MULTIPLE) * LANE_MULTIPLE
        program, compile_seconds = self._program(population, padded)
        t0 = time.perf_counter()
        w, bias, mask, seeds = pad_batch(
            (
                weights,
                np.asarray(population.bias, np.float32),
                np.asarray(population.hidden_mask, bool),
                np.asarray(batch.reset_seeds, np.uint32),
            ),
            padded,
            record_index=-1,
        )
        net = Population(
            jnp.asarray(w),
            jnp.asarray(bias),
            jnp.asarray(mask),
            n_inputs=population.n_inputs,
            n_outputs=population.n_outputs,
            capacity=int(population.capacity),
        )
        seeds_d = jnp.asarray(seeds)
        t1 = time.perf_counter()
        values = np.asarray(jax.block_until_ready(program(net, seeds_d)), np.float64)[:b]
        t2 = time.perf_counter()
        diverged = ~np.isfinite(values)
        d = self.observation_size
        return EvalResult(
            returns=np.where(diverged, 0.0, values),
            lengths=np.ones(b, np.int64),
            diverged=diverged,
            obs_sum=np.zeros((b, d)),
            obs_sumsq=np.zeros((b, d)),
            obs_count=np.zeros(b),
            compile_seconds=compile_seconds,
            eval_seconds=t2 - t1,
            transfer_seconds=t1 - t0,
            compiled=compile_seconds > 0,
            steps_run=1,
        )
