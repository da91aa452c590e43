"""The evaluator interface: an evaluation spec in, one episode per network out.

An evaluator runs the physics and knows nothing of the algorithm that made the networks. It is
built from an :class:`EvalSpec` (task, environment options, backend, episode length, default
input clip, chunking, devices, threads, slots) by :func:`make_evaluator` (or the cached
:func:`get_evaluator`), and has

* ``spec`` (the :class:`EvalSpec`), ``task``, ``backend`` (str), ``observation_size``,
  ``action_size`` (int);
* ``n_compiles`` (int): how many programs it has compiled so far (0 for a backend that does
  not compile);
* ``evaluate(population, norm_mean, norm_std, reset_seeds, record_mask, max_steps,
  input_clip=None) -> EvalResult``, one episode per network, where

  - ``population``: a ``phenotype.Population`` with batch shape ``(B,)`` (numpy arrays, as
    ``phenotype.transform`` returns them; B = trials x individuals, trial-major);
  - ``norm_mean``, ``norm_std``: ``(B, obs)`` float32; the network input is
    ``clip((obs - mean) / std, -clip_b, clip_b)`` (``phenotype.network_inputs``);
  - ``input_clip``: ``(B,)`` per-episode clip bounds ``clip_b`` (``inf``: no clipping), or
    None for the spec's ``obs_clip`` on every episode. Per-episode bounds let runs with and
    without input normalization share one batch;
  - ``reset_seeds``: ``(B,)`` uint32; episode b starts from ``env.reset(PRNGKey(seed_b))``
    (a native backend uses the seed for its own reset generator);
  - ``record_mask``: ``(B,)`` bool; only those episodes' observations are summed;
  - ``max_steps``: the episode length limit (truncation), the spec's ``episode_steps`` for
    the episodes of a run.

  and :class:`EvalResult` holds ``returns (B,)``, ``lengths (B,)``, ``diverged (B,)``,
  ``obs_sum``/``obs_sumsq (B, obs)`` and ``obs_count (B,)`` (zero where not recorded), as
  numpy float64 / int64 / bool, plus the timings of the call.

Episode semantics (every backend must follow them):

* the node state is 0 at the start; each step the network sees the current observation, its
  actions (``phenotype.outputs_to_actions``) go to ``env.step``; the reward of a step counts if
  the episode was still running before it and the step did not diverge (returns are always
  finite);
* an episode ends at termination (``done``), at divergence (``info["diverged"]``, or a
  non-finite reward or observation) or after ``max_steps`` steps; ``lengths`` counts the
  steps taken, the ending one included;
* recorded statistics: the raw observations the network acted on (the reset observation
  included, the terminal one not), finite ones only. The caller leaves diverged episodes out.

Backends (:data:`BACKENDS`, loaded lazily by name): ``"mjx"`` (``mbeann_jax.evaluation.mjx``, any
brax env: the library's tasks, the toy task and envs of your own), ``"mujoco"`` (native MuJoCo,
``mbeann_jax.evaluation.native``, the Gymnasium tasks), ``"function"``
(``mbeann_jax.evaluation.function``, a :class:`~mbeann_jax.problems.FitnessProblem`: one call
of its fitness function per network), and ``"auto"``: the function for a fitness problem,
else MJX on an accelerator and native MuJoCo on a CPU where the task has it
(:func:`resolve_backend`). A task is a registered name or an entry point ``"module:attr"``
(``mbeann_jax.problems``, :func:`check_task`).

This module imports neither JAX nor a backend: the backends import it.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import json
import logging
import math
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from mbeann_jax.envs.tasks import TASK_NAMES

BACKENDS: dict[str, str] = {
    "mjx": "mbeann_jax.evaluation.mjx:MJXEvaluator",
    "mujoco": "mbeann_jax.evaluation.native:NativeEvaluator",
    "function": "mbeann_jax.evaluation.function:FunctionEvaluator",
}
"""Backend name -> lazy ``"module:Class"``; the class is called as ``Class(spec)``."""

BACKEND_NAMES: tuple[str, ...] = ("auto", *BACKENDS)

PHYSICS: tuple[str, ...] = ("auto", "jax", "warp")
"""The MJX backend's physics settings: ``"auto"`` (:func:`resolve_physics`) or an implementation
of ``envs.make(..., impl=...)``."""

TOY_TASKS: tuple[str, ...] = ("PointReach-v0",)
PAPER_TASKS: tuple[str, ...] = ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5")


def known_tasks() -> tuple[str, ...]:
    """The registered task names: the paper's tasks, the toy task and ``envs``' registry.

    A spec may also name an entry point ``"module:attr"`` (:func:`check_task`).

    Returns:
        Sorted task names.
    """
    from mbeann_jax import envs

    return tuple(sorted(set(PAPER_TASKS) | set(TOY_TASKS) | set(envs.registered_names())))


def check_task(task: Any) -> None:
    """Check that a task can be built: a registered name, or an entry point that loads.

    Args:
        task: the task string (``mbeann_jax.problems``).

    Raises:
        ValueError: naming the problem (not a string, an unknown name with the known ones, or
            why the entry point does not load).
    """
    from mbeann_jax import envs

    if not isinstance(task, str):
        raise ValueError(
            f"task must be a string (a registered name or 'module:attr'), got "
            f"{type(task).__name__}; for an object use mbeann_jax.problems.entry_point_of"
        )
    if task in known_tasks():
        return
    if not envs.is_entry_point(task):
        raise ValueError(
            f"unknown task {task!r}; known tasks: {', '.join(known_tasks())}, or an entry point "
            "'module:attr' of a brax env or a FitnessProblem of your own"
        )
    envs.load_entry_point(task)  # raises ValueError with the reason


GYMNASIUM_TASK_OPTIONS: tuple[str, ...] = (
    "solver_iterations",
    "ls_iterations",
    "precision",
    "max_episode_steps",
)
"""The options a run may give a Gymnasium task besides Gymnasium's own keyword arguments
(``envs.tasks.task_options``), on every backend (the native one ignores ``precision`` and
``max_episode_steps``); the MJX physics implementation is the run's ``physics`` setting."""


def env_options_problem(task: str, options: Any) -> str | None:
    """What is wrong with a task's ``env_options`` (None when nothing is), without making it.

    The rule of every backend: a Gymnasium task takes its Gymnasium keyword arguments and
    :data:`GYMNASIUM_TASK_OPTIONS`; an env of your own (or the toy task) takes the keyword
    arguments of its class or factory (``envs.check_options``); a ``FitnessProblem`` or an env
    instance takes none.

    Args:
        task: the task name.
        options: the ``env_options`` dict of a config.

    Returns:
        ``"<task> has no option(s) ...; its options are: ..."`` or None.

    Example:
        >>> env_options_problem("Hopper-v5", {"dtt": 2})[:40]
        'Hopper-v5 has no option(s) dtt; its opti'
    """
    from mbeann_jax import envs
    from mbeann_jax.envs import tasks
    from mbeann_jax.problems import FitnessProblem

    if not isinstance(options, dict) or not isinstance(task, str):
        return None  # the settings' own validation reports these
    if task in tasks.TASK_NAMES:
        known = [*tasks.task_options(task), *GYMNASIUM_TASK_OPTIONS]
        unknown = sorted(set(options) - set(known))
        if not unknown:
            return None
        return f"{task} has no option(s) {', '.join(unknown)}; its options are: {', '.join(known)}"
    try:
        factory = envs.load_entry_point(envs.entry_point(task))
    except ValueError:
        return None  # check_task reports it
    if isinstance(factory, FitnessProblem) or not callable(factory):
        if not options:
            return None
        return f"{task} takes no env_options, got {', '.join(sorted(options))}"
    try:
        envs.check_options(task, factory, options)
    except ValueError as e:
        return str(e)
    return None


def check_env_options(task: str, options: Any) -> None:
    """Refuse ``env_options`` the task does not take (:func:`env_options_problem`).

    Called where a run's settings are validated (``TaskSettings``, :class:`EvalSpec`), so an
    unknown option stops a run before anything is evaluated, on every backend.

    Raises:
        ValueError: ``"<task> has no option(s) ...; its options are: ..."``.
    """
    problem = env_options_problem(task, options)
    if problem:
        raise ValueError(problem)


def env_options(
    solver_iterations: int | None, ls_iterations: int | None, extra: dict[str, Any]
) -> dict[str, Any]:
    """The ``envs.make`` options of a run: the solver settings that are set, then ``extra``.

    Args:
        solver_iterations: MJX/MuJoCo solver iterations (None: the model's default).
        ls_iterations: line-search iterations (None: the model's default).
        extra: other options (toy-task settings, ``precision``, Gymnasium's keywords).

    Returns:
        The options dict.
    """
    out: dict[str, Any] = {}
    if solver_iterations is not None:
        out["solver_iterations"] = solver_iterations
    if ls_iterations is not None:
        out["ls_iterations"] = ls_iterations
    out.update(extra)
    return out


def _check_int(name: str, value: Any, minimum: int, optional: bool = False) -> None:
    if optional and value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        extra = " or None" if optional else ""
        raise ValueError(f"{name} must be an integer >= {minimum}{extra}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class EvalSpec:
    """What an evaluator is built from: the problem and the hardware, no algorithm settings.

    Attributes:
        task: the ``envs.make`` name, e.g. ``"HalfCheetah-v5"`` or ``"PointReach-v0"``.
        env_options: keyword options of ``envs.make`` (solver settings such as
            ``solver_iterations``, MJX's ``precision``, toy-task settings); the native backend
            ignores the MJX-only ``precision`` and ``max_episode_steps``.
        backend: ``"auto"``, ``"mjx"`` or ``"mujoco"``.
        episode_steps: the episode length limit of the runs evaluated with it.
        obs_clip: the input clip of a call that gives no per-episode ``input_clip`` (None:
            none, as for raw observations).
        chunk_steps: MJX: steps per ``lax.scan`` chunk of the early-exit loop (and, on the
            episode queue, the steps between two refills of the slots).
        devices: MJX: how many local devices the batch is sharded over (None: all).
        threads: native: simulation threads (None: all cores).
        physics: MJX: the physics implementation, ``"jax"`` (MJX's JAX code), ``"warp"``
            (MuJoCo Warp's kernels, the optional ``warp`` extra; ``envs.make(..., impl=...)``)
            or ``"auto"``: Warp on an NVIDIA GPU where warp-lang is installed, else JAX
            (:func:`resolve_physics`); the native backend always runs MuJoCo's C physics.
        slots: MJX: S, the episodes stepped at once, in total over the devices (each device
            runs its own queue with S / devices slots). None: chosen per call, lockstep for a
            task whose episodes never terminate early (HalfCheetah), else
            ``evaluation.queue.default_slots`` from the batch size, the device count and kind
            and the device's memory (on a CPU an eighth of the batch, at least 64; on an
            accelerator the whole batch, lockstep, within half its memory). An integer is
            rounded up to a multiple of 16 per device (``evaluation.queue.round_slots``).
            When S is smaller than the (padded) batch the batch runs as a queue of episodes
            over S slots
            (``evaluation.queue``): a slot whose episode ended takes the next one, so no
            finished episode is stepped for long; otherwise it runs in lockstep, every
            episode at once, as a batch of B slots would. The native backend steps only
            running episodes anyway and ignores it.

    Results never depend on ``chunk_steps``, ``devices``, ``threads`` or ``slots`` (bitwise on
    the toy task and the native backend; on MJX's MuJoCo tasks to float32 rounding, which
    depends on an episode's position in the batch: ``evaluation.mjx``).

    Example:
        >>> EvalSpec("Hopper-v5", backend="mujoco", threads=2).batch_key() != EvalSpec(
        ...     "Hopper-v5", backend="mujoco", episode_steps=10).batch_key()
        True
    """

    task: str
    env_options: dict[str, Any] = dataclasses.field(default_factory=dict)
    backend: str = "auto"
    episode_steps: int = 1000
    obs_clip: float | None = 5.0
    chunk_steps: int = 50
    devices: int | None = None
    threads: int | None = None
    physics: str = "auto"
    slots: int | None = None

    def __post_init__(self) -> None:
        check_task(self.task)
        if not isinstance(self.env_options, dict):
            raise ValueError(f"env_options must be a dict, got {type(self.env_options).__name__}")
        check_env_options(self.task, self.env_options)
        if self.backend not in BACKEND_NAMES:
            raise ValueError(f"unknown backend {self.backend!r}; choose one of {BACKEND_NAMES}")
        _check_int("episode_steps", self.episode_steps, 1)
        _check_int("chunk_steps", self.chunk_steps, 1)
        _check_int("devices", self.devices, 1, optional=True)
        _check_int("threads", self.threads, 1, optional=True)
        if self.physics not in PHYSICS:
            raise ValueError(f"unknown physics {self.physics!r}; choose one of {PHYSICS}")
        _check_int("slots", self.slots, 1, optional=True)
        clip = self.obs_clip
        if clip is not None and (
            isinstance(clip, bool) or not isinstance(clip, int | float) or not clip > 0
        ):
            raise ValueError(f"obs_clip must be > 0 or None, got {clip!r}")
        if clip is not None and math.isinf(clip):
            raise ValueError("obs_clip must be finite (None: no clipping)")

    def replace(self, **changes: Any) -> EvalSpec:
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    @property
    def resolved_backend(self) -> str:
        """The concrete backend (``"auto"`` resolved, :func:`resolve_backend`)."""
        return resolve_backend(self.backend, self.task)

    @property
    def resolved_physics(self) -> str | None:
        """The MJX physics implementation (``"auto"`` resolved); None off the MJX backend."""
        if self.resolved_backend != "mjx":
            return None
        return resolve_physics(self.physics, self.task)

    def _settings(self) -> dict[str, Any]:
        name = self.resolved_backend
        return {
            "task": self.task,
            "backend": name,
            "env": self.env_options,
            "chunk_steps": self.chunk_steps,
            "obs_clip": self.obs_clip,
            "devices": self.devices if name == "mjx" else None,
            "physics": self.resolved_physics,
            "slots": self.slots if name == "mjx" else None,
        }

    def evaluator_key(self) -> str:
        """The settings that determine an evaluator (all but the episode length and threads).

        ``devices`` and ``slots`` count for MJX only (the native backend ignores them).

        Returns:
            A JSON string key.
        """
        return json.dumps(self._settings(), sort_keys=True, default=str)

    def batch_key(self) -> str:
        """The settings that episodes evaluated in one batch must share.

        :meth:`evaluator_key` without the input clip (every call can give it per episode,
        so runs with and without input normalization share a batch) and without ``slots``
        (an episode's result does not depend on it: runs that differ only in ``slots`` share
        a batch, evaluated by the first run's evaluator), with the episode length.

        Returns:
            A JSON string key.
        """
        settings = self._settings()
        del settings["obs_clip"], settings["slots"]
        settings["episode_steps"] = self.episode_steps
        return json.dumps(settings, sort_keys=True, default=str)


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


@dataclasses.dataclass
class EvalBatch:
    """What to evaluate: one episode per network (host arrays; B episodes).

    Attributes:
        population: a ``phenotype.Population`` with batch shape (B,).
        norm_mean: (B, D) float32 normalizer means (0 without normalization).
        norm_std: (B, D) float32 normalizer standard deviations (1 without).
        reset_seeds: (B,) uint32 reset seeds.
        record_mask: (B,) bool, the episodes whose observations are summed.
        input_clip: (B,) float32 input clip bounds (inf: none).
    """

    population: Any
    norm_mean: np.ndarray
    norm_std: np.ndarray
    reset_seeds: np.ndarray
    record_mask: np.ndarray
    input_clip: np.ndarray

    def __len__(self) -> int:
        return int(np.shape(self.reset_seeds)[0])

    @property
    def capacity(self) -> int:
        """The networks' capacity N."""
        return int(self.population.capacity)

    @staticmethod
    def concatenate(batches: Sequence[EvalBatch]) -> tuple[EvalBatch, list[slice]]:
        """One batch of several, networks zero-padded to the largest capacity.

        Args:
            batches: the batches, in order.

        Returns:
            ``(batch, slices)``: the joint batch (the only batch itself when there is one)
            and where each batch's episodes are in it.
        """
        from mbeann_jax.bridge.phenotype import concatenate_populations

        slices, start = [], 0
        for b in batches:
            slices.append(slice(start, start + len(b)))
            start += len(b)
        if len(batches) == 1:
            return batches[0], slices
        population = concatenate_populations([b.population for b in batches])

        def cat(name: str) -> np.ndarray:
            return np.concatenate([np.asarray(getattr(b, name)) for b in batches])

        joint = EvalBatch(
            population,
            cat("norm_mean"),
            cat("norm_std"),
            cat("reset_seeds"),
            cat("record_mask"),
            cat("input_clip"),
        )
        return joint, slices


class Evaluator(Protocol):
    """What the run loop needs from a backend (see the module docstring)."""

    spec: EvalSpec
    task: str
    backend: str
    observation_size: int
    action_size: int
    n_compiles: int

    def evaluate(
        self,
        population: Any,
        norm_mean: np.ndarray,
        norm_std: np.ndarray,
        reset_seeds: np.ndarray,
        record_mask: np.ndarray,
        max_steps: int,
        input_clip: np.ndarray | None = None,
    ) -> EvalResult:
        """Run one episode per network; see the module docstring."""
        ...


def resolve_backend(backend: str, task: str | None = None) -> str:
    """Map ``"auto"`` to a concrete backend and check the name (and that it suits the task).

    ``"auto"`` is ``"function"`` for a :class:`~mbeann_jax.problems.FitnessProblem`; for an
    env, MJX when JAX runs on an accelerator, and native MuJoCo on a CPU for the tasks the
    native backend supports (the Gymnasium tasks; the toy task and envs of your own stay on
    MJX): on a CPU, native MuJoCo is several times faster than MJX (``benchmarks/``).

    Args:
        backend: ``"auto"``, ``"mjx"``, ``"mujoco"`` or ``"function"``.
        task: the task, needed to resolve ``"auto"`` and to check the choice (None: MJX).

    Returns:
        The concrete backend name.

    Raises:
        ValueError: for an unknown backend, or one that cannot evaluate the task.
    """
    if backend != "auto" and backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose auto, {', '.join(BACKENDS)}")
    kind = "env" if task is None else _task_kind(task)
    if kind == "fitness":
        if backend not in ("auto", "function"):
            raise ValueError(
                f"{task} is a FitnessProblem: it is evaluated by its function (backend auto or "
                f"function), not by {backend!r}"
            )
        return "function"
    if backend == "function":
        raise ValueError(f"backend 'function' evaluates FitnessProblems; {task} is an env")
    if backend == "auto":
        import jax

        if task is None or jax.default_backend() != "cpu":
            return "mjx"
        return "mujoco" if task in TASK_NAMES else "mjx"
    return backend


_PHYSICS_SAID: set[str] = set()


def resolve_physics(physics: str, task: str | None = None) -> str:
    """Map the physics setting ``"auto"`` to ``"warp"`` or ``"jax"`` (others pass through).

    ``"auto"`` is MuJoCo Warp where JAX's default device is an NVIDIA GPU, warp-lang can be
    imported and the task is one of the library's MuJoCo tasks, and MJX's JAX physics
    everywhere else (a CPU, a TPU, no warp-lang, the toy task or an env of your own); the
    choice is logged once per process.

    Args:
        physics: ``"auto"``, ``"jax"`` or ``"warp"``.
        task: the task (None: one of the library's MuJoCo tasks).

    Returns:
        ``"jax"`` or ``"warp"``.

    Raises:
        ValueError: for an unknown setting.
    """
    if physics not in PHYSICS:
        raise ValueError(f"unknown physics {physics!r}; choose one of {PHYSICS}")
    if physics != "auto":
        return physics
    if task is not None and task not in TASK_NAMES:
        return "jax"
    import jax

    device = jax.devices()[0]
    nvidia = device.platform == "gpu" and "nvidia" in str(device.device_kind).lower()
    warp = importlib.util.find_spec("warp") is not None if nvidia else False
    chosen = "warp" if nvidia and warp else "jax"
    if chosen not in _PHYSICS_SAID:
        _PHYSICS_SAID.add(chosen)
        if chosen == "warp":
            why = f"MuJoCo Warp on {device.device_kind}"
        elif nvidia:
            why = (
                f"MJX's JAX physics on {device.device_kind}: warp-lang is not installed "
                "(pip install 'mbeann-jax[gpu]' runs MuJoCo Warp, several times faster)"
            )
        else:
            why = f"MJX's JAX physics on {device.platform}"
        logging.getLogger("mbeann_jax.evaluation").info("physics auto: %s", why)
    return chosen


def _task_kind(task: str) -> str:
    from mbeann_jax.problems import task_kind

    return task_kind(task)


def make_evaluator(spec: EvalSpec) -> Evaluator:
    """Build the evaluator of a spec.

    Args:
        spec: the evaluation spec.

    Returns:
        An evaluator (see the module docstring).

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


def evaluate_batch(evaluator: Evaluator, batch: EvalBatch, max_steps: int) -> EvalResult:
    """Evaluate a typed batch (one episode per network) with any evaluator.

    Args:
        evaluator: the evaluator.
        batch: the batch.
        max_steps: the episode length limit.

    Returns:
        The result, in the batch's order.
    """
    return evaluator.evaluate(
        batch.population,
        batch.norm_mean,
        batch.norm_std,
        batch.reset_seeds,
        batch.record_mask,
        max_steps,
        input_clip=batch.input_clip,
    )


def check_call(
    evaluator: Evaluator,
    population: Any,
    norm_mean: Any,
    norm_std: Any,
    reset_seeds: Any,
    record_mask: Any,
    max_steps: int,
) -> np.ndarray:
    """Validate the arguments of an ``evaluate`` call against the evaluator's sizes.

    Args:
        evaluator: the evaluator (its ``task``, ``observation_size`` and ``action_size``).
        population: the networks, batch shape (B,).
        norm_mean: (B, observation_size).
        norm_std: (B, observation_size).
        reset_seeds: (B,).
        record_mask: (B,).
        max_steps: the episode length limit, >= 1.

    Returns:
        The population's weights as a (B, N, N) float32 array.

    Raises:
        ValueError: naming the argument whose shape or value is wrong.
    """
    weights = np.asarray(population.weights, np.float32)
    if weights.ndim != 3:
        raise ValueError(f"population must have batch shape (B,), got {weights.shape[:-2]}")
    b, d = weights.shape[0], evaluator.observation_size
    if (population.n_inputs, population.n_outputs) != (d, evaluator.action_size):
        raise ValueError(
            f"networks have {population.n_inputs} inputs and {population.n_outputs} outputs; "
            f"{evaluator.task} needs {d} and {evaluator.action_size}"
        )
    for name, value, want in (
        ("norm_mean", norm_mean, (b, d)),
        ("norm_std", norm_std, (b, d)),
        ("reset_seeds", reset_seeds, (b,)),
        ("record_mask", record_mask, (b,)),
    ):
        if tuple(np.shape(value)) != want:
            raise ValueError(f"{name} must have shape {want}, got {tuple(np.shape(value))}")
    if int(max_steps) < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    return weights


def check_input_clip(
    input_clip: Any, batch: int, default: float | None, dtype: Any = np.float32
) -> np.ndarray:
    """Validate ``input_clip`` (``(B,)``, every bound > 0, inf allowed) or build the default.

    Args:
        input_clip: the argument of ``evaluate``, or None.
        batch: B.
        default: the evaluator's ``obs_clip`` (None: no clipping).
        dtype: the bounds' dtype (float32 for MJX, float64 for native MuJoCo).

    Returns:
        ``(B,)`` bounds.

    Raises:
        ValueError: on a wrong shape, a NaN or a bound <= 0.
    """
    if input_clip is None:
        return np.full(batch, np.inf if default is None else default, dtype)
    clip = np.asarray(input_clip, dtype)
    if clip.shape != (batch,):
        raise ValueError(f"input_clip must have shape ({batch},), got {clip.shape}")
    if np.isnan(clip).any() or (clip <= 0).any():
        raise ValueError("input_clip bounds must be > 0 (inf for no clipping), without NaN")
    return clip
