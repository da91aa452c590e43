"""The settings groups that every algorithm shares: the task and its evaluation, the run's files.

:class:`TaskSettings` holds the run's :class:`~mbeann_jax.evaluation.spec.EvalSpec`, whose
fields are the evaluation settings; :class:`OutputSettings` says what a run writes besides its
history. Both MBEANN's ``Config`` and the baseline's ``OpenAIESConfig`` hold one of each.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from mbeann_jax import envs
from mbeann_jax.evaluation.spec import EvalSpec
from mbeann_jax.settings.base import check_int, check_number, setting


@dataclasses.dataclass(frozen=True)
class TaskSettings:
    """The task and how its episodes are evaluated (no algorithm settings).

    ``spec`` is a nested group: its fields (task, episode length, input clip, options,
    backend, physics, hardware) are run settings declared once, on
    :class:`~mbeann_jax.evaluation.spec.EvalSpec`. The solver settings are this group's own:
    they go into the spec's ``env_options`` (:meth:`eval_spec`).
    """

    spec: EvalSpec
    solver_iterations: int | None = setting(None, "physics solver iterations (default: model's)")
    ls_iterations: int | None = setting(None, "physics line-search iterations")

    def __post_init__(self) -> None:
        if not isinstance(self.spec, EvalSpec):
            raise ValueError(f"spec must be an EvalSpec, got {type(self.spec).__name__}")
        for name in ("solver_iterations", "ls_iterations"):
            check_int(name, getattr(self, name), 1, optional=True)
        check_number("obs_clip", self.spec.obs_clip, positive=True)  # a run's clip is a number
        envs.check_env_options(self.spec.task, self.env_kwargs())

    def resolved(self) -> TaskSettings:
        """These settings with ``physics="auto"`` resolved for this process's devices.

        A run resolves it once when it starts and records the result, so its resume keeps the
        physics it ran with (:func:`~mbeann_jax.evaluation.spec.resolve_physics`).

        Returns:
            The settings (``self`` when nothing is left to resolve).
        """
        if self.spec.physics != "auto":
            return self
        concrete = self.eval_spec(normalize=False).resolved_physics
        return dataclasses.replace(self, spec=self.spec.replace(physics=concrete or "jax"))

    def env_kwargs(self) -> dict[str, Any]:
        """Keyword options for ``envs.make``: the solver settings that are set, then env_options.

        Returns:
            The options dict.
        """
        solver = {"solver_iterations": self.solver_iterations, "ls_iterations": self.ls_iterations}
        return {**{k: v for k, v in solver.items() if v is not None}, **self.spec.env_options}

    def eval_spec(self, normalize: bool, **changes: Any) -> EvalSpec:
        """The evaluation spec: the input clip is ``obs_clip`` with normalization, none without.

        Args:
            normalize: whether the inputs are normalized (an algorithm setting).
            **changes: spec fields to change (e.g. ``backend="mjx"``).

        Returns:
            The :class:`~mbeann_jax.evaluation.spec.EvalSpec`.
        """
        clip = float(self.spec.obs_clip) if normalize else None
        return self.spec.replace(**{"env_options": self.env_kwargs(), "obs_clip": clip, **changes})


@dataclasses.dataclass(frozen=True)
class OutputSettings:
    """What a run writes to its directory besides ``history.csv`` and the best-ever champion."""

    checkpoint_every: int = setting(
        10, "checkpoint every N generations (0: only at the end)", free_on_resume=True
    )
    keep_checkpoints: int = setting(2, "checkpoints kept", free_on_resume=True)
    save_generation_champions: bool = setting(
        True, "write every generation's champion file (False: the final generation's only)"
    )

    def __post_init__(self) -> None:
        check_int("checkpoint_every", self.checkpoint_every, 0)
        check_int("keep_checkpoints", self.keep_checkpoints, 1)
        if not isinstance(self.save_generation_champions, bool):
            raise ValueError("save_generation_champions must be True or False")
