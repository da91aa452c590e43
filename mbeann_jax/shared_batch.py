"""One device batch for evaluation loops that run in threads of their own.

An experiment's MBEANN runs advance in lockstep in one loop (:func:`mbeann_jax.evolution.
run_together`); the OpenAI-ES baseline has a loop of its own (:func:`mbeann_jax.openai_es.
run_openai_es`). Once the baseline's env-step budget is known in advance (``experiment(...,
es_env_steps=N)``), the two loops can run at the same time, each in its thread, and share the
device: each generation, every member's ``evaluate`` call waits until all members have called,
and one evaluation of all their episodes serves them all. A GPU is far from its throughput
ceiling at a few thousand episodes (``benchmarks/results/env_throughput_gpu.md``), so adding the
baseline's episodes to the MBEANN batch costs much less than evaluating them on their own.

Each member gets what the evaluator gives it alone, as :func:`~mbeann_jax.evolution.
run_together`'s runs do: networks are zero-padded to the largest capacity of the round (the
compiled network is padding-invariant), and an episode that a member sends without an input
clip gets the clip its own evaluator would have given it. That is bitwise on the native
backend and the toy task; with MJX on the MuJoCo tasks, a batch's size and an episode's place
in it change the float32 rounding (:mod:`mbeann_jax.evaluation`). A member that finishes (or
stops for its time limit) leaves, and the others go on without it; one that fails aborts the
batch, so the others stop with an error instead of waiting for it forever.
"""

from __future__ import annotations

import dataclasses
import threading
from typing import Any

import numpy as np

from mbeann_jax.phenotype import Population


class SharedBatchAborted(RuntimeError):
    """Raised in a member's ``evaluate`` once another member of the batch has failed."""


@dataclasses.dataclass
class _Call:
    member: int
    population: Population
    arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    max_steps: int
    result: Any = None


def pad_population(population: Population, capacity: int) -> Population:
    """The same networks at a larger capacity (zero weights and biases on the new slots).

    Args:
        population: compiled networks, batch shape (B,).
        capacity: the new ``N`` (>= the population's).

    Returns:
        A host (numpy) population equal to compiling the same networks at ``capacity``.
    """
    n = population.capacity
    if capacity < n:
        raise ValueError(f"cannot pad a population of capacity {n} down to {capacity}")
    w = np.asarray(population.weights, np.float32)
    bias = np.asarray(population.bias, np.float32)
    mask = np.asarray(population.hidden_mask, bool)
    if capacity == n:
        return dataclasses.replace(population, weights=w, bias=bias, hidden_mask=mask)
    b = w.shape[0]
    weights = np.zeros((b, capacity, capacity), np.float32)
    weights[:, :n, :n] = w
    padded_bias = np.zeros((b, capacity), np.float32)
    padded_bias[:, :n] = bias
    padded_mask = np.zeros((b, capacity), bool)
    padded_mask[:, :n] = mask
    return dataclasses.replace(
        population, weights=weights, bias=padded_bias, hidden_mask=padded_mask, capacity=capacity
    )


def concatenate_populations(populations: list[Population]) -> Population:
    """One population of all the given networks, in order, at the largest capacity.

    Args:
        populations: compiled populations of batch shape (B_i,) for one task (same inputs and
            outputs).

    Returns:
        The concatenated host population.
    """
    shapes = {(p.n_inputs, p.n_outputs) for p in populations}
    if len(shapes) != 1:
        raise ValueError(f"populations of one batch need one input/output size, got {shapes}")
    n = max(p.capacity for p in populations)
    padded = [pad_population(p, n) for p in populations]
    return dataclasses.replace(
        padded[0],
        weights=np.concatenate([p.weights for p in padded]),
        bias=np.concatenate([p.bias for p in padded]),
        hidden_mask=np.concatenate([p.hidden_mask for p in padded]),
    )


class SharedBatch:
    """The rendezvous of several loops' ``evaluate`` calls on one evaluator.

    Create it with the evaluator, take one :meth:`member` per loop before any loop starts, and
    hand each loop its member as its evaluator. Each loop must :meth:`BatchMember.leave` when
    it ends (``finally``), or :meth:`abort` when it fails.

    Args:
        evaluator: the evaluator that runs the joint batches.
    """

    def __init__(self, evaluator: Any) -> None:
        self.evaluator = evaluator
        self._lock = threading.Condition()
        self._members: set[int] = set()
        self._calls: dict[int, _Call] = {}
        self._error: BaseException | None = None
        self._next_index = 0
        self.rounds = 0  # joint evaluations run so far (for tests and logs)

    def member(self, obs_clip: float | None) -> BatchMember:
        """A new member, for one loop.

        Args:
            obs_clip: the input clip that the member's own evaluator applies when an
                ``evaluate`` call gives none (its config's ``obs_clip`` with input
                normalization, None without).

        Returns:
            The :class:`BatchMember`.
        """
        with self._lock:
            index = self._next_index
            self._next_index += 1
            self._members.add(index)
        return BatchMember(self, index, obs_clip)

    def abort(self, error: BaseException) -> None:
        """Stop the batch: every waiting and later ``evaluate`` raises SharedBatchAborted."""
        with self._lock:
            if self._error is None:
                self._error = error
            self._lock.notify_all()

    def _submit(self, call: _Call) -> Any:
        with self._lock:
            self._raise_if_aborted()
            if call.member in self._calls:
                raise RuntimeError("a member of a shared batch called evaluate twice in a round")
            self._calls[call.member] = call
            self._evaluate_if_complete()
            while call.result is None:
                self._raise_if_aborted()
                self._lock.wait()
            return call.result

    def _leave(self, member: int) -> None:
        with self._lock:
            self._members.discard(member)
            if self._error is None:
                self._evaluate_if_complete()

    def _raise_if_aborted(self) -> None:
        if self._error is not None:
            raise SharedBatchAborted(
                f"another loop of the shared device batch failed: {self._error!r}"
            ) from self._error

    def _evaluate_if_complete(self) -> None:
        """With the lock held: run the round once every remaining member has called."""
        if not self._calls or set(self._calls) != self._members:
            return
        calls = [self._calls[m] for m in sorted(self._calls)]
        self._calls = {}
        try:
            results = self._evaluate(calls)
        except BaseException as e:
            self._error = e
            self._lock.notify_all()
            raise
        for call, result in zip(calls, results, strict=True):
            call.result = result
        self.rounds += 1
        self._lock.notify_all()

    def _run(self, population: Population, arrays: tuple[np.ndarray, ...], steps: int) -> Any:
        mean, std, seeds, record, clip = arrays
        return self.evaluator.evaluate(population, mean, std, seeds, record, steps, clip)

    def _evaluate(self, calls: list[_Call]) -> list[Any]:
        steps = {c.max_steps for c in calls}
        if len(steps) != 1:
            raise ValueError(f"members of a shared batch need one max_steps, got {sorted(steps)}")
        if len(calls) == 1:
            (call,) = calls
            return [self._run(call.population, call.arrays, call.max_steps)]
        population = concatenate_populations([c.population for c in calls])
        arrays = [np.concatenate([c.arrays[i] for c in calls]) for i in range(5)]
        result = self._run(population, tuple(arrays), steps.pop())
        out, start = [], 0
        for c in calls:
            sl = slice(start, start + len(c.arrays[2]))
            start = sl.stop
            out.append(result.episodes(sl))
        return out


class BatchMember:
    """One loop's view of a :class:`SharedBatch`: an evaluator whose calls join the round.

    It has the evaluator's attributes (``observation_size``, ``action_size``, ...), and
    ``evaluate`` with the evaluator's signature; the result's timing fields are those of the
    whole joint batch.
    """

    def __init__(self, shared: SharedBatch, index: int, obs_clip: float | None) -> None:
        self._shared = shared
        self._index = index
        self._obs_clip = obs_clip

    def __getattr__(self, name: str) -> Any:
        return getattr(self._shared.evaluator, name)

    def evaluate(
        self,
        population: Population,
        norm_mean: np.ndarray,
        norm_std: np.ndarray,
        reset_seeds: np.ndarray,
        record_mask: np.ndarray,
        max_steps: int,
        input_clip: np.ndarray | None = None,
    ) -> Any:
        """Evaluate with the other members' episodes of this round (blocks until all called).

        Arguments and result as :meth:`mbeann_jax.evaluation.MJXEvaluator.evaluate`;
        ``input_clip`` None means this member's own ``obs_clip``.
        """
        from mbeann_jax.evaluation import check_input_clip

        seeds = np.asarray(reset_seeds, np.uint32)
        clip = check_input_clip(input_clip, len(seeds), self._obs_clip, np.float64)
        arrays = (
            np.asarray(norm_mean, np.float32),
            np.asarray(norm_std, np.float32),
            seeds,
            np.asarray(record_mask, bool),
            clip,
        )
        return self._shared._submit(_Call(self._index, population, arrays, int(max_steps)))

    def leave(self) -> None:
        """This loop is done (finished, stopped or failed): the others go on without it."""
        self._shared._leave(self._index)
