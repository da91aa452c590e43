"""The settings groups that every algorithm shares: the task and its evaluation, the run's files.

:class:`TaskSettings` is what an evaluation spec is made from (the task, the physics, the
backend and the hardware); :class:`OutputSettings` says what a run writes besides its history.
Both MBEANN's ``Config`` and the baseline's ``OpenAIESConfig`` hold one of each.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from mbeann_jax.evaluation.interface import (
    BACKEND_NAMES,
    PHYSICS,
    EvalSpec,
    check_env_options,
    check_task,
    env_options,
)
from mbeann_jax.settings.base import check_int, check_number, setting


@dataclasses.dataclass(frozen=True)
class TaskSettings:
    """The task and how its episodes are evaluated (no algorithm settings).

    Results never depend on ``chunk_steps``, ``devices``, ``threads`` or ``slots`` (on MJX up
    to float32 rounding, as for any change of the batch).
    """

    task: str = setting(
        help="task: a registered name (HalfCheetah-v5, Hopper-v5, Walker2d-v5, PointReach-v0) or "
        "'module:attr' of a brax env or a FitnessProblem of your own (mbeann_jax.problems)"
    )
    episode_steps: int = setting(1000, "episode length limit (truncation)")
    obs_clip: float = setting(5.0, "clip of the normalized inputs")
    solver_iterations: int | None = setting(None, "physics solver iterations (default: model's)")
    ls_iterations: int | None = setting(None, "physics line-search iterations")
    env_options: dict[str, Any] = setting({}, "extra envs.make options (toy-task settings, ...)")
    backend: str = setting(
        "auto",
        "physics backend (auto: MJX on an accelerator, native MuJoCo on a CPU)",
        choices=BACKEND_NAMES,
    )
    threads: int | None = setting(None, "native backend: simulation threads (default all cores)")
    devices: int | None = setting(None, "MJX backend: shard evaluation over this many devices")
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
    )
    chunk_steps: int = setting(50, "steps per scan chunk of the evaluator's early-exit loop")

    def __post_init__(self) -> None:
        if not isinstance(self.task, str):  # a problem object: its importable name
            from mbeann_jax.problems import task_name

            object.__setattr__(self, "task", task_name(self.task))
        check_task(self.task)
        check_int("episode_steps", self.episode_steps, 1)
        check_int("chunk_steps", self.chunk_steps, 1)
        for name in ("solver_iterations", "ls_iterations", "threads", "devices", "slots"):
            check_int(name, getattr(self, name), 1, optional=True)
        check_number("obs_clip", self.obs_clip, positive=True)
        if not isinstance(self.env_options, dict):
            raise ValueError(f"env_options must be a dict, got {type(self.env_options).__name__}")
        check_env_options(self.task, self.env_kwargs())
        if self.physics not in PHYSICS:
            raise ValueError(f"unknown physics {self.physics!r}; choose one of {PHYSICS}")
        if self.backend not in BACKEND_NAMES:
            raise ValueError(f"unknown backend {self.backend!r}; choose one of {BACKEND_NAMES}")

    def resolved(self) -> TaskSettings:
        """These settings with ``physics="auto"`` resolved for this process's devices.

        A run resolves it once when it starts and records the result, so its resume keeps the
        physics it ran with (:func:`~mbeann_jax.evaluation.interface.resolve_physics`).

        Returns:
            The settings (``self`` when nothing is left to resolve).
        """
        if self.physics != "auto":
            return self
        spec = self.eval_spec(normalize=False)
        concrete = spec.resolved_physics
        return dataclasses.replace(self, physics=concrete or "jax")

    def env_kwargs(self) -> dict[str, Any]:
        """Keyword options for ``envs.make``: the solver settings that are set, then env_options.

        Returns:
            The options dict.
        """
        return env_options(self.solver_iterations, self.ls_iterations, self.env_options)

    def eval_spec(self, normalize: bool, **changes: Any) -> EvalSpec:
        """The evaluation spec: the input clip is ``obs_clip`` with normalization, none without.

        Args:
            normalize: whether the inputs are normalized (an algorithm setting).
            **changes: spec fields to change (e.g. ``backend="mjx"``).

        Returns:
            The :class:`~mbeann_jax.evaluation.interface.EvalSpec`.
        """
        spec = EvalSpec(
            task=self.task,
            env_options=self.env_kwargs(),
            backend=self.backend,
            episode_steps=self.episode_steps,
            obs_clip=float(self.obs_clip) if normalize else None,
            chunk_steps=self.chunk_steps,
            devices=self.devices,
            threads=self.threads,
            physics=self.physics,
            slots=self.slots,
        )
        return spec.replace(**changes) if changes else spec


@dataclasses.dataclass(frozen=True)
class OutputSettings:
    """What a run writes to its directory besides ``history.csv`` and the best-ever champion."""

    checkpoint_every: int = setting(10, "checkpoint every N generations (0: only at the end)")
    keep_checkpoints: int = setting(2, "checkpoints kept")
    save_generation_champions: bool = setting(
        True, "write every generation's champion file (False: the final generation's only)"
    )

    def __post_init__(self) -> None:
        check_int("checkpoint_every", self.checkpoint_every, 0)
        check_int("keep_checkpoints", self.keep_checkpoints, 1)
        if not isinstance(self.save_generation_champions, bool):
            raise ValueError("save_generation_champions must be True or False")
