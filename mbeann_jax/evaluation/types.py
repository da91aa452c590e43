"""The evaluator's data types: :class:`EvalBatch` in, :class:`EvalResult` out, :class:`Evaluator`.

An algorithm asks for an :class:`EvalBatch` (one episode per network), any evaluator answers
``evaluate(batch, max_steps)`` with an :class:`EvalResult`; the episode semantics every backend
follows are :class:`Evaluator`'s. Both types hold host numpy arrays.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from mbeann_jax.bridge.phenotype import concatenate_populations
from mbeann_jax.evaluation.spec import EvalSpec


@dataclasses.dataclass
class EvalBatch:
    """What to evaluate: one episode per network (host arrays; B episodes).

    The network input of episode b is ``clip((obs - norm_mean[b]) / norm_std[b], -c_b, c_b)``
    (``phenotype.network_inputs``), ``c_b = input_clip[b]``.

    Attributes:
        population: a ``phenotype.Population`` with batch shape (B,) (numpy arrays, as
            ``phenotype.transform`` returns them; B = trials x individuals, trial-major).
        norm_mean: (B, D) normalizer means (0 without normalization; MJX computes in
            float32, native MuJoCo in float64).
        norm_std: (B, D) normalizer standard deviations (1 without), > 0.
        reset_seeds: (B,) uint32; episode b starts from ``env.reset(PRNGKey(seed_b))`` (a
            native backend uses the seed for its own reset generator).
        record_mask: (B,) bool, the episodes whose observations are summed.
        input_clip: (B,) input clip bounds (inf: none), or None for the evaluator's
            ``spec.obs_clip`` on every episode. Per-episode bounds let runs with and without
            input normalization share one batch.
    """

    population: Any
    norm_mean: np.ndarray
    norm_std: np.ndarray
    reset_seeds: np.ndarray
    record_mask: np.ndarray
    input_clip: np.ndarray | None = None

    def __len__(self) -> int:
        return int(np.shape(self.reset_seeds)[0])

    @property
    def capacity(self) -> int:
        """The networks' capacity N."""
        return int(self.population.capacity)

    @classmethod
    def of(
        cls,
        population: Any,
        reset_seeds: Any,
        normalizer: Any = None,
        record_mask: Any = None,
        input_clip: Any = None,
    ) -> EvalBatch:
        """A batch with defaults: one normalizer for every episode, nothing recorded.

        Args:
            population: the networks, batch shape (B,).
            reset_seeds: (B,) reset seeds.
            normalizer: ``(mean, std)`` of shape (D,) or (B, D), or None: the raw observations,
                unclipped unless ``input_clip`` says otherwise.
            record_mask: (B,) bool (None: nothing recorded).
            input_clip: (B,) bounds, or None (the spec's ``obs_clip`` with a normalizer).

        Returns:
            The batch.
        """
        seeds = np.asarray(reset_seeds, np.uint32)
        b, d = seeds.shape[0], int(population.n_inputs)
        if normalizer is None:
            mean, std = np.zeros(d), np.ones(d)
            input_clip = np.full(b, np.inf) if input_clip is None else input_clip
        else:
            mean, std = normalizer
        mean = np.broadcast_to(np.asarray(mean), (b, d))
        std = np.broadcast_to(np.asarray(std), (b, d))
        record = np.zeros(b, bool) if record_mask is None else np.asarray(record_mask, bool)
        return cls(population, mean, std, seeds, record, input_clip)

    def validate(
        self, evaluator: Evaluator, max_steps: int, clip_dtype: Any = np.float32
    ) -> tuple[np.ndarray, np.ndarray]:
        """Check the batch against an evaluator's sizes and the bounds of ``input_clip``.

        Args:
            evaluator: the evaluator (its ``task``, ``observation_size``, ``action_size`` and
                ``spec.obs_clip``).
            max_steps: the episode length limit, >= 1.
            clip_dtype: the dtype of the returned bounds.

        Returns:
            ``(weights, clip)``: the networks' weights as a (B, N, N) float32 array and the
            (B,) clip bounds (the spec's ``obs_clip``, or inf, where ``input_clip`` is None).

        Raises:
            ValueError: naming the field whose shape or value is wrong.
        """
        population = self.population
        weights = np.asarray(population.weights, np.float32)
        if weights.ndim != 3:
            raise ValueError(f"population must have batch shape (B,), got {weights.shape[:-2]}")
        b, d = weights.shape[0], evaluator.observation_size
        if (population.n_inputs, population.n_outputs) != (d, evaluator.action_size):
            raise ValueError(
                f"networks have {population.n_inputs} inputs and {population.n_outputs} outputs; "
                f"{evaluator.task} needs {d} and {evaluator.action_size}"
            )
        for name, want in (
            ("norm_mean", (b, d)),
            ("norm_std", (b, d)),
            ("reset_seeds", (b,)),
            ("record_mask", (b,)),
        ):
            shape = tuple(np.shape(getattr(self, name)))
            if shape != want:
                raise ValueError(f"{name} must have shape {want}, got {shape}")
        if not np.all(np.asarray(self.norm_std) > 0):
            raise ValueError("norm_std must be positive everywhere")
        if int(max_steps) < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        if self.input_clip is None:
            default = evaluator.spec.obs_clip
            return weights, np.full(b, np.inf if default is None else default, clip_dtype)
        clip = np.asarray(self.input_clip, clip_dtype)
        if clip.shape != (b,):
            raise ValueError(f"input_clip must have shape ({b},), got {clip.shape}")
        if np.isnan(clip).any() or (clip <= 0).any():
            raise ValueError("input_clip bounds must be > 0 (inf for no clipping), without NaN")
        return weights, clip

    @staticmethod
    def concatenate(batches: Sequence[EvalBatch]) -> tuple[EvalBatch, list[slice]]:
        """One batch of several, networks zero-padded to the largest capacity.

        Args:
            batches: the batches, in order; each gives its ``input_clip`` (or there is one).

        Returns:
            ``(batch, slices)``: the joint batch (the only batch itself when there is one)
            and where each batch's episodes are in it.
        """
        slices, start = [], 0
        for b in batches:
            slices.append(slice(start, start + len(b)))
            start += len(b)
        if len(batches) == 1:
            return batches[0], slices
        if any(b.input_clip is None for b in batches):
            raise ValueError("batches evaluated together give their own input_clip")
        population = concatenate_populations([b.population for b in batches])

        def cat(name: str) -> np.ndarray:
            return np.concatenate([np.asarray(getattr(b, name)) for b in batches])

        fields = ("norm_mean", "norm_std", "reset_seeds", "record_mask", "input_clip")
        return EvalBatch(population, *(cat(f) for f in fields)), slices


@dataclasses.dataclass
class EvalResult:
    """One episode per network (host numpy arrays).

    Attributes:
        returns: (B,) float64 undiscounted returns.
        lengths: (B,) int64 steps taken.
        diverged: (B,) bool, the episode hit a non-finite / diverged state.
        obs_sum: (B, D) float64 sum of the recorded raw observations (0 if not recorded).
        obs_sumsq: (B, D) float64 sum of their squares.
        obs_count: (B,) float64 number of recorded observations.
        compile_seconds: time spent compiling in this call.
        eval_seconds: device time of the rollout (after any compile, until results are ready).
        transfer_seconds: host -> device and device -> host copies.
        compiled: whether this call compiled a new program.
        steps_run: environment steps the batch actually ran (the early-exit loop stops once
            every episode has ended; on the episode queue the steps of the longest-running
            device's loop; None for backends that do not report it).
        executed_steps: env steps the device(s) computed, those of padding rows and of
            slots whose episode had ended included (lockstep: the padded batch x
            ``steps_run``; queue: slots x the steps each device's loop ran); None for
            backends that step only running episodes.
        slots: the number of queue slots the call ran (None: a lockstep batch, or a backend
            without slots).
        episode_executed: (B,) int64 each episode's share of ``executed_steps`` when the
            result is a part of a larger batch's (:meth:`episodes` sets it); None: computed
            from the batch (:meth:`executed_by_episode`).
    """

    returns: np.ndarray
    lengths: np.ndarray
    diverged: np.ndarray
    obs_sum: np.ndarray
    obs_sumsq: np.ndarray
    obs_count: np.ndarray
    compile_seconds: float = 0.0
    eval_seconds: float = 0.0
    transfer_seconds: float = 0.0
    compiled: bool = False
    steps_run: int | None = None
    executed_steps: int | None = None
    slots: int | None = None
    episode_executed: np.ndarray | None = None

    @property
    def env_steps(self) -> int:
        """Total environment steps of the batch."""
        return int(np.sum(self.lengths))

    def executed_by_episode(self) -> np.ndarray:
        """Each episode's share of the env steps the device computed (``history.csv``'s
        ``env_steps_executed`` is the sum over a trial's episodes).

        A backend that steps only running episodes (``executed_steps`` None) computed an
        episode's own steps: its length. Otherwise the call's ``executed_steps`` is split
        evenly over its B episodes, padding and idle slots included, in whole steps:
        episode i gets ``floor(E (i + 1) / B) - floor(E i / B)``, so the shares of any
        partition of the batch add up to exactly E (on the lockstep batch every episode's
        share is ``steps_run`` plus its part of the padding rows' steps).

        Returns:
            (B,) int64.
        """
        if self.episode_executed is not None:
            return np.asarray(self.episode_executed, np.int64)
        if self.executed_steps is None:
            return np.asarray(self.lengths, np.int64)
        b = len(self.lengths)
        edges = np.arange(b + 1, dtype=np.int64) * int(self.executed_steps) // max(b, 1)
        return np.diff(edges)

    def episodes(self, sl: slice) -> EvalResult:
        """The result of the episodes ``sl`` of the batch (the batch's timings kept).

        Args:
            sl: a slice of the batch.

        Returns:
            A result whose per-episode arrays (and episodes' shares of the executed steps,
            :meth:`executed_by_episode`) are cut to ``sl``.
        """
        per_episode = ("returns", "lengths", "diverged", "obs_sum", "obs_sumsq", "obs_count")
        part = {f: getattr(self, f)[sl] for f in per_episode}
        return dataclasses.replace(self, **part, episode_executed=self.executed_by_episode()[sl])


class Evaluator(Protocol):
    """An evaluator: built from an :class:`EvalSpec`, it runs the physics of a batch.

    It knows nothing of the algorithm that made the networks. Episode semantics (every
    backend follows them):

    * the node state is 0 at the start; each step the network sees the current observation,
      its actions (``phenotype.outputs_to_actions``) go to ``env.step``; the reward of a step
      counts if the episode was still running before it and the step did not diverge
      (returns are always finite);
    * an episode ends at termination (``done``), at divergence (``info["diverged"]``, or a
      non-finite reward or observation) or after ``max_steps`` steps; ``lengths`` counts the
      steps taken, the ending one included;
    * recorded statistics: the raw observations the network acted on (the reset observation
      included, the terminal one not), finite ones only. The caller leaves diverged episodes
      out.

    Attributes:
        spec: the spec it was built from.
        task: the task.
        backend: ``"mjx"``, ``"mujoco"`` or ``"function"``.
        observation_size: the network inputs D.
        action_size: the network outputs.
        n_compiles: programs compiled so far (0 for a backend that does not compile).
    """

    spec: EvalSpec
    task: str
    backend: str
    observation_size: int
    action_size: int
    n_compiles: int

    def evaluate(self, batch: EvalBatch, max_steps: int) -> EvalResult:
        """Run one episode per network of ``batch``, each at most ``max_steps`` steps.

        Returns:
            The result, in the batch's order.
        """
        ...


def evaluate_batch(evaluator: Evaluator, batch: EvalBatch, max_steps: int) -> EvalResult:
    """``evaluator.evaluate(batch, max_steps)``: one episode per network, with any evaluator."""
    return evaluator.evaluate(batch, max_steps)
