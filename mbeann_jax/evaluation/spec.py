"""What an evaluator is built from: :class:`EvalSpec`, the backends and the physics settings.

Every evaluation setting (task, options, backend, episode length, clip, chunking, devices,
threads, physics, slots) is declared, described and validated here once; a run's settings
hold a spec (``settings.task.TaskSettings``) and the command line makes its flags from these
declarations. This module imports neither JAX nor a backend.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import logging
import math
from typing import Any

from mbeann_jax import envs
from mbeann_jax.envs.tasks import TASK_NAMES
from mbeann_jax.problems import task_kind, task_name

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

MISSING = dataclasses.MISSING


def setting(
    default: Any = MISSING,
    help: str = "",  # noqa: A002
    *,
    choices: tuple | None = None,
    absent: Any = MISSING,
    free_on_resume: bool = False,
):
    """A dataclass field that is a run setting: its default, help text and choices.

    The help text is the setting's one description (the command line's ``--help`` and the
    docs); every settings group of ``mbeann_jax.settings`` and :class:`EvalSpec` declare
    their fields with it.

    Args:
        default: the default value (a dict default is copied per instance).
        help: one line for ``--help`` and the docs.
        choices: the allowed values, if a fixed set.
        absent: the value of a stored record (``config.json``, a checkpoint) that lacks the
            setting, when that differs from ``default``: what the releases before the setting
            existed did.
        free_on_resume: results never depend on the setting (hardware, chunking, checkpoint
            cadence), so a resumed run may change it.

    Returns:
        The field.
    """
    metadata = {"help": help, "choices": choices, "absent": absent}
    if free_on_resume:
        metadata["free_on_resume"] = True
    if isinstance(default, dict):
        return dataclasses.field(default_factory=lambda: dict(default), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


@dataclasses.dataclass(frozen=True)
class EvalSpec:
    """The problem and the hardware of an evaluation, no algorithm settings (validated, frozen).

    Each field's description is its ``help`` metadata (``mbeann-jax run --help`` prints it).
    Results never depend on ``chunk_steps``, ``devices``, ``threads`` or ``slots`` (bitwise on
    the toy task and the native backend; on MJX's MuJoCo tasks to float32 rounding, which
    depends on an episode's position in the batch: ``docs/architecture.md``).

    Example:
        >>> EvalSpec("Hopper-v5", backend="mujoco", threads=2).batch_key() != EvalSpec(
        ...     "Hopper-v5", backend="mujoco", episode_steps=10).batch_key()
        True
    """

    task: str = setting(
        MISSING,
        "task: a registered name (HalfCheetah-v5, Hopper-v5, Walker2d-v5, PointReach-v0) or "
        "'module:attr' of a brax env or a FitnessProblem of your own (mbeann_jax.problems); "
        "an importable problem object is replaced by its 'module:attr'",
    )
    episode_steps: int = setting(1000, "episode length limit (truncation)")
    obs_clip: float | None = setting(
        5.0, "clip of the normalized inputs (the evaluator's default where a batch gives none)"
    )
    env_options: dict[str, Any] = setting(
        {},
        "extra envs.make options: Gymnasium's keyword arguments of the task, solver settings, "
        "MJX's precision, toy-task settings (the native backend ignores precision and "
        "max_episode_steps)",
    )
    backend: str = setting(
        "auto",
        "physics backend (auto: the function of a FitnessProblem; else MJX on an accelerator, "
        "native MuJoCo on a CPU for the Gymnasium tasks)",
        choices=BACKEND_NAMES,
    )
    threads: int | None = setting(
        None, "native backend: simulation threads (default all cores)", free_on_resume=True
    )
    devices: int | None = setting(
        None, "MJX backend: shard evaluation over this many devices", free_on_resume=True
    )
    physics: str = setting(
        "auto",
        "MJX backend: physics 'jax' (MJX's JAX code), 'warp' (MuJoCo Warp) or 'auto': Warp on "
        "an NVIDIA GPU with warp-lang installed, else JAX; a run records the one it resolved to",
        choices=PHYSICS,
        absent="jax",  # the only physics of the releases before the setting
    )
    slots: int | None = setting(
        None,
        "MJX backend: episode-queue slots S over all devices (rounded up to 16 per device); a "
        "batch larger than S runs as a queue that refills a slot when its episode ends, so "
        "episodes that ended are not stepped on. Default: per batch, on a CPU an eighth of it, at "
        "least 64; on an accelerator the whole batch (lockstep), within half its memory; "
        "lockstep for tasks whose episodes never end early. S >= the batch steps it in lockstep",
        free_on_resume=True,
    )
    chunk_steps: int = setting(
        50,
        "steps per scan chunk of the evaluator's early-exit loop (and between queue refills)",
        free_on_resume=True,
    )

    def __post_init__(self) -> None:
        if not isinstance(self.task, str):  # a problem object: its importable name
            object.__setattr__(self, "task", task_name(self.task))
        envs.check_task(self.task)
        if not isinstance(self.env_options, dict):
            raise ValueError(f"env_options must be a dict, got {type(self.env_options).__name__}")
        envs.check_env_options(self.task, self.env_options)
        for name, value in (("backend", self.backend), ("physics", self.physics)):
            choices = _choices(name)
            if value not in choices:
                raise ValueError(f"unknown {name} {value!r}; choose one of {choices}")
        for name in ("episode_steps", "chunk_steps"):
            _check_int(name, getattr(self, name))
        for name in ("devices", "threads", "slots"):
            if getattr(self, name) is not None:
                _check_int(name, getattr(self, name), " or None")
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


def _choices(name: str) -> tuple:
    return next(f.metadata["choices"] for f in dataclasses.fields(EvalSpec) if f.name == name)


def _check_int(name: str, value: Any, optional: str = "") -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1{optional}, got {value!r}")


def resolve_backend(backend: str, task: str | None = None) -> str:
    """Map ``"auto"`` to a concrete backend and check the name (and that it suits the task).

    ``"auto"`` is ``"function"`` for a :class:`~mbeann_jax.problems.FitnessProblem`; for an
    env, MJX when JAX runs on an accelerator, and native MuJoCo on a CPU for the tasks the
    native backend supports (the Gymnasium tasks; the toy task and envs of your own stay on
    MJX): on a CPU, native MuJoCo is the faster one (``benchmarks/results/``).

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
    kind = "env" if task is None else task_kind(task)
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
        import jax  # only to resolve "auto": a spec is made without importing JAX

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
    import jax  # only to resolve "auto": a spec is made without importing JAX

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
