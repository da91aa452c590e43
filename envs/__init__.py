"""The task registry: the library's tasks by name, entry points "module:attr" of your own envs.

`envs.make(name, **options)` builds a task from a lazy "module:Class" entry point, so importing
`envs` is cheap (no JAX, MuJoCo or brax import until a task is made); `check_task` and
`env_options_problem` check a task and its options without making it. The tasks are the MJX
mirrors of Gymnasium's HalfCheetah-v5, Hopper-v5 and Walker2d-v5 (`envs.mjx_env`, their rules
in `envs.tasks`) and the toy task PointReach-v0 (`envs.toy`).

Example:
    >>> from mbeann_jax import envs
    >>> env = envs.make("HalfCheetah-v5", ctrl_cost_weight=0.2)
    >>> env.observation_size, env.action_size
    (17, 6)
"""

from __future__ import annotations

import importlib
import inspect
import os
import sys
from typing import Any

from . import tasks
from .quiet import MJX_IMPORT_LINES, output_to_log

__all__ = [
    "TOY_TASKS",
    "TaskImportError",
    "check_env_options",
    "check_options",
    "check_task",
    "env_options_problem",
    "entry_point",
    "is_entry_point",
    "known_tasks",
    "load_entry_point",
    "make",
    "register",
    "registered_names",
]

_REGISTRY: dict[str, str] = {
    "HalfCheetah-v5": "mbeann_jax.envs.mjx_env:HalfCheetah",
    "Hopper-v5": "mbeann_jax.envs.mjx_env:Hopper",
    "Walker2d-v5": "mbeann_jax.envs.mjx_env:Walker2d",
    "PointReach-v0": "mbeann_jax.envs.toy:PointReach",
}


TOY_TASKS: tuple[str, ...] = ("PointReach-v0",)
"""The toy task of the engine's tests and demos (`envs.toy`)."""


def register(name: str, entry_point: str) -> None:
    """Add (or replace) a task in the registry.

    Args:
        name: the task name, e.g. "MyTask-v0".
        entry_point: a lazy "module:Class" string; the class is called with `make`'s options.

    Raises:
        ValueError: if `entry_point` is not of the form "module:Class".
    """
    module, sep, attr = entry_point.partition(":")
    if not sep or not module or not attr:
        raise ValueError(f"entry_point must be 'module:Class', got {entry_point!r}")
    _REGISTRY[name] = entry_point


def registered_names() -> tuple[str, ...]:
    """Return the registered task names.

    Returns:
        The names `make` accepts, in registration order.
    """
    return tuple(_REGISTRY)


def known_tasks() -> tuple[str, ...]:
    """The registered task names, sorted (a task may also be an entry point "module:attr").

    Returns:
        The names.
    """
    return tuple(sorted(_REGISTRY))


def is_entry_point(name: str) -> bool:
    """Whether `name` has the form of an entry point, "module:attr" (not a registered name).

    Args:
        name: a task name.

    Returns:
        True for "package.module:attr".
    """
    module, sep, attr = str(name).partition(":")
    return bool(sep and module and attr) and name not in _REGISTRY


class TaskImportError(ValueError):
    """The module of a task's entry point "module:attr" cannot be imported here.

    The message says which module is missing: the task's own (then where it was looked for,
    and to run from the folder that holds it or to add that folder to PYTHONPATH), or one that
    it imports.

    Attributes:
        task: the entry point.
        module: its module.
        missing: the name of the module that was not found.
        reason: the message without its ``cannot import task '...':`` opening.
    """

    def __init__(self, task: str, error: ModuleNotFoundError, cwd: str) -> None:
        self.task = task
        self.module = task.partition(":")[0]
        self.missing = error.name
        parts = self.module.split(".")
        packages = {".".join(parts[: i + 1]) for i in range(len(parts))}  # a, a.b, a.b.c
        if error.name is None or error.name in packages:
            holder = f"{self.module}.py" if len(parts) == 1 else f"the package {parts[0]}"
            why = (
                f"its module {self.module!r} could not be imported ({error}; looked on sys.path "
                f"and in the working directory {cwd}): run the command from the folder that "
                f"holds {holder}, or add that folder to PYTHONPATH"
            )
        else:
            why = f"its module {self.module!r} imports {error.name!r}, which is missing ({error})"
        self.reason = why
        super().__init__(f"cannot import task {task!r}: {why}")


def _import_task_module(name: str) -> Any:
    """Import a task's module; mujoco-mjx's "Failed to import warp" lines (printed if the
    module imports brax or mujoco-mjx without a working Warp) go to the log."""
    with output_to_log(f"import of {name}", only=MJX_IMPORT_LINES):
        return importlib.import_module(name)


def load_entry_point(ref: str) -> Any:
    """Import the object an entry point "module:attr" names (`attr` may be dotted).

    The module is imported from `sys.path`; when it is not found there, the working
    directory is tried as well (as a command run from the folder that holds the user's
    module expects).

    Args:
        ref: "module:attr", e.g. "my_tasks:PointMass".

    Returns:
        The object.

    Raises:
        TaskImportError: if its module (or one that it imports) is not found; a ValueError
            too.
        ValueError: if `ref` is not of that form or its module has no such attribute.
    """
    module_name, sep, attr = str(ref).partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"an entry point is 'module:attr', got {ref!r}")
    try:
        module = _import_task_module(module_name)
    except ModuleNotFoundError as e:
        cwd = os.getcwd()
        if e.name != module_name.split(".")[0] or cwd in sys.path or "" in sys.path:
            raise TaskImportError(str(ref), e, cwd) from e
        sys.path.append(cwd)
        try:
            module = _import_task_module(module_name)
        except ModuleNotFoundError as e2:
            sys.path.remove(cwd)
            raise TaskImportError(str(ref), e2, cwd) from e2
    obj: Any = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"cannot load task {ref!r}: {module_name} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return obj


def entry_point(name: str) -> str:
    """The entry point that rebuilds a task in any process: the registry's, or `name` itself.

    Args:
        name: a registered name or an entry point "module:attr".

    Returns:
        "module:attr".

    Raises:
        ValueError: for a name that is neither.
    """
    if name in _REGISTRY:
        return _REGISTRY[name]
    if is_entry_point(name):
        return name
    raise ValueError(f"unknown task {name!r}; known tasks: {', '.join(_REGISTRY)}")


def check_options(name: str, factory: Any, options: dict[str, Any]) -> None:
    """Check options against the keyword arguments of a task's class or factory.

    Args:
        name: the task's name, for the message.
        factory: the class or function `make` calls.
        options: the options it would be called with.

    Raises:
        ValueError: "<name> has no option(s) ...; its options are: ..." for unknown options
            (none for a factory that takes `**kwargs` or has no signature).
    """
    try:
        signature = inspect.signature(factory)
    except (TypeError, ValueError):  # pragma: no cover - builtins without a signature
        return
    params = signature.parameters.values()
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params):
        return
    accepted = [
        p.name
        for p in params
        if p.kind in (inspect.Parameter.KEYWORD_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    ]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise ValueError(
            f"{name} has no option(s) {', '.join(unknown)}; "
            f"its options are: {', '.join(accepted) or '(none)'}"
        )


def make(name: str, **options: Any) -> Any:
    """Build a task: a registered name, or an entry point "module:attr" of your own env.

    An entry point names a `brax.envs.base.Env` subclass or factory (called with `options`)
    or an env instance (no options). Envs that are not the library's own are wrapped by
    `mbeann_jax.envs.adapt.adapt_env`, which adds what the evaluator needs and a plain brax env
    lacks (the divergence flag `State.info["diverged"]`).

    Args:
        name: a registered task name (see `registered_names()`) or "module:attr".
        **options: the task's constructor options; for the MJX tasks Gymnasium's keyword
            arguments plus `solver_iterations`, `ls_iterations`, `precision`,
            `max_episode_steps`, and the physics implementation `impl` ("jax", the default,
            or "warp": MuJoCo Warp, the optional `warp` extra) with Warp's `nconmax`, `njmax`
            and `on_overflow` (see `envs.mjx_env.MjxLocomotionEnv`).

    Returns:
        The environment (a `brax.envs.base.Env`).

    Raises:
        ValueError: on an unknown task name (listing the known ones), an entry point that does
            not load or is not an env, or unknown options (listing the accepted ones).
    """
    ref = entry_point(name)
    factory = load_entry_point(ref)
    own = ref.startswith("mbeann_jax.envs.")
    if callable(factory) and not _is_env(factory):
        check_options(name, factory, options)
        env = factory(**options)
    elif options:
        raise ValueError(f"{name} is an env instance; it takes no options, got {sorted(options)}")
    else:
        env = factory
    if own:
        return env
    from .adapt import adapt_env  # imports JAX: only for an env of your own

    return adapt_env(env, name)


def _is_env(obj: Any) -> bool:
    """An env instance (it has `reset` and `step`; a class or a function is a factory)."""
    return not isinstance(obj, type) and hasattr(obj, "reset") and hasattr(obj, "step")


def check_task(task: Any) -> None:
    """Check that a task can be built: a registered name, or an entry point that loads.

    Args:
        task: the task string.

    Raises:
        ValueError: naming the problem (not a string, an unknown name with the known ones, or
            why the entry point does not load).
    """
    if not isinstance(task, str):
        raise ValueError(
            f"task must be a string (a registered name or 'module:attr'), got "
            f"{type(task).__name__}; for an object use mbeann_jax.problems.entry_point_of"
        )
    if task in _REGISTRY:
        return
    if not is_entry_point(task):
        raise ValueError(
            f"unknown task {task!r}; known tasks: {', '.join(known_tasks())}, or an entry point "
            "'module:attr' of a brax env or a FitnessProblem of your own"
        )
    load_entry_point(task)  # raises ValueError with the reason


def env_options_problem(task: str, options: Any) -> str | None:
    """What is wrong with a task's options (None when nothing is), without making the task.

    A Gymnasium task takes its Gymnasium keyword arguments and `tasks.GYMNASIUM_TASK_OPTIONS`;
    an env class or factory of your own (or the toy task) takes its keyword arguments
    (`check_options`); anything else (an env instance, a `FitnessProblem`) takes none.

    Args:
        task: the task name.
        options: the options (a run's `env_options` with its solver settings).

    Returns:
        `"<task> has no option(s) ...; its options are: ..."` or None.

    Example:
        >>> env_options_problem("Hopper-v5", {"dtt": 2})[:40]
        'Hopper-v5 has no option(s) dtt; its opti'
    """
    if not isinstance(options, dict) or not isinstance(task, str):
        return None  # the settings' own validation reports these
    if task in tasks.TASK_NAMES:
        known = [*tasks.task_options(task), *tasks.GYMNASIUM_TASK_OPTIONS]
        unknown = sorted(set(options) - set(known))
        if not unknown:
            return None
        return f"{task} has no option(s) {', '.join(unknown)}; its options are: {', '.join(known)}"
    try:
        factory = load_entry_point(entry_point(task))
    except ValueError:
        return None  # check_task reports it
    if not callable(factory) or _is_env(factory):
        if not options:
            return None
        return f"{task} takes no env_options, got {', '.join(sorted(options))}"
    try:
        check_options(task, factory, options)
    except ValueError as e:
        return str(e)
    return None


def check_env_options(task: str, options: Any) -> None:
    """Refuse options the task does not take (`env_options_problem`).

    Raises:
        ValueError: `"<task> has no option(s) ...; its options are: ..."`.
    """
    problem = env_options_problem(task, options)
    if problem:
        raise ValueError(problem)
