"""Your own problem: a brax env, or a fitness function over the networks.

A run's task is a registered name (the paper's ``"Hopper-v5"`` and the others, the toy
``"PointReach-v0"``, a name added with ``mbeann_jax.envs.register``) or an entry point
``"module:attr"`` of a brax env or of a :class:`FitnessProblem`. The run directory records the
string, so ``resume``, ``evaluate`` and ``report`` rebuild the problem in a new process; define
the object at the top level of a module. ``docs/problems.md`` shows both kinds.

Example:
    >>> import jax.numpy as jnp
    >>> def xor_fitness(forward, params, key):
    ...     x = jnp.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0], [1.0, 1.0]])
    ...     y = forward(params, x)[:, 0]
    ...     return 4.0 - jnp.sum((y - jnp.array([0.0, 1.0, 1.0, 0.0])) ** 2)
    >>> XOR = FitnessProblem(xor_fitness, n_inputs=2, n_outputs=1)
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable
from typing import Any

from mbeann_jax import envs

__all__ = [
    "FitnessProblem",
    "entry_point_of",
    "load",
    "register_recorded",
    "task_kind",
    "task_name",
    "task_record",
]


@dataclasses.dataclass(frozen=True)
class FitnessProblem:
    """A problem given by a fitness function over one network (no environment).

    ``fitness(forward, params, key) -> fitness`` is written for **one** network; the
    evaluator maps it over the whole batch with ``jax.vmap`` and compiles it with
    ``jax.jit``, so it must be JAX-traceable. Its arguments:

    * ``forward(params, x) -> y``: the network's response to inputs ``x`` of shape
      ``(..., n_inputs)`` (any leading dimensions, e.g. one row per test case): one
      synchronous two-phase update from the zero state (``docs/algorithm.md``), so input ->
      hidden -> output paths act and recurrent links do not; ``y`` has shape
      ``(..., n_outputs)`` with values in [0, 1]. The inputs reach the network as given (no
      normalization or clipping).
    * ``params``: the network (a single ``phenotype.Population``, a pytree).
    * ``key``: a ``jax.random.PRNGKey`` of the network's evaluation, from the run's seeds
      (the same network in the same trial and generation gets the same key, whatever else
      shares its batch); use it for noisy or sampled fitness cases.

    It returns a scalar fitness (higher is better). A non-finite fitness marks the
    evaluation as diverged, as a diverged episode is (MBEANN gives it fitness ``-inf``).

    Attributes:
        fitness: the function.
        n_inputs: the networks' inputs.
        n_outputs: the networks' outputs.
    """

    fitness: Callable[[Callable[[Any, Any], Any], Any, Any], Any]
    n_inputs: int
    n_outputs: int

    def __post_init__(self) -> None:
        if not callable(self.fitness):
            raise ValueError(
                f"FitnessProblem.fitness must be callable, got {type(self.fitness).__name__}"
            )
        for name in ("n_inputs", "n_outputs"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"FitnessProblem.{name} must be an integer >= 1, got {value!r}")


def load(task: str) -> Any:
    """The object behind a task: a :class:`FitnessProblem`, or the env entry's object.

    Args:
        task: a registered name or ``"module:attr"``.

    Returns:
        The loaded object (an env class, factory or instance, or a :class:`FitnessProblem`).

    Raises:
        ValueError: for an unknown name or an entry point that does not load.
    """
    return envs.load_entry_point(envs.entry_point(task))


def task_kind(task: str) -> str:
    """``"fitness"`` for a :class:`FitnessProblem` entry point, else ``"env"``.

    Registered names are envs without importing anything; an entry point is imported.

    Args:
        task: a registered name or ``"module:attr"``.

    Returns:
        ``"env"`` or ``"fitness"``.

    Raises:
        ValueError: for an unknown name or an entry point that does not load.
    """
    if task in envs.registered_names():
        return "env"
    return "fitness" if isinstance(load(task), FitnessProblem) else "env"


def entry_point_of(obj: Any) -> str:
    """The ``"module:attr"`` under which a problem object can be imported again.

    For a task given as an object (a :class:`FitnessProblem` or an env class, factory or
    instance) rather than a string: finds the module-level name that refers to ``obj``.

    Args:
        obj: the object.

    Returns:
        ``"module:attr"``.

    Raises:
        ValueError: when no importable module has a top-level name for ``obj`` (an object
            made in a function, or in ``__main__``, cannot be rebuilt by another process).
    """
    candidates = [getattr(obj, "__module__", None)]
    if isinstance(obj, FitnessProblem):
        candidates.append(getattr(obj.fitness, "__module__", None))
    for module_name in dict.fromkeys(c for c in candidates if c):
        module = sys.modules.get(module_name)
        if module is None or module_name == "__main__":
            continue
        for attr, value in vars(module).items():
            if value is obj and not attr.startswith("_"):
                return f"{module_name}:{attr}"
    raise ValueError(
        f"cannot find an importable name for {obj!r}: define it at the top level of a module "
        "(not in __main__ or a notebook) and pass its 'module:attr' string as the task"
    )


def task_name(task: Any) -> str:
    """The task string of a task given as a string or as a problem object.

    Args:
        task: a registered name, ``"module:attr"``, or an object (:func:`entry_point_of`).

    Returns:
        The string a run's settings hold.
    """
    return task if isinstance(task, str) else entry_point_of(task)


def task_record(task: str) -> dict[str, str]:
    """What a run directory records, besides the task string, to rebuild the task elsewhere.

    A name registered in this process with ``mbeann_jax.envs.register`` (not one of the
    library's own) is unknown to a new process, so its entry point is recorded too.

    Args:
        task: the run's task string.

    Returns:
        ``{"task_entry_point": "module:attr"}`` for such a name, else ``{}``.
    """
    if task in envs.registered_names():
        ref = envs.entry_point(task)
        if not ref.startswith("mbeann_jax.envs."):
            return {"task_entry_point": ref}
    return {}


def register_recorded(task: Any, record: dict[str, Any]) -> None:
    """Register a run directory's task name again from its recorded entry point, if needed.

    Args:
        task: the recorded task string.
        record: the run's ``config.json`` data (:func:`task_record`'s key, when present).
    """
    ref = record.get("task_entry_point")
    if isinstance(task, str) and isinstance(ref, str) and task not in envs.registered_names():
        envs.register(task, ref)
