"""The Gymnasium v5 task rules, written once and shared by every physics backend.

What makes HalfCheetah-v5, Hopper-v5 and Walker2d-v5 those tasks apart from the physics: the
model file, frame skip, reset noise, observation, health test, termination and reward terms.
Every rule is a function of arrays and an array namespace `xp` (`numpy` or `jax.numpy`) that
follows Gymnasium 1.4.0's arithmetic operation by operation, so the MJX (`envs.mjx_env`) and
native (`envs.native`) backends reproduce Gymnasium's numbers to rounding.

Example:
    >>> import numpy as np
    >>> rules = TaskRules("Hopper-v5")
    >>> qpos, qvel = rules.sample_reset(np.random.default_rng(0))
    >>> rules.observation(np, qpos, qvel).shape
    (11,)
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "GYMNASIUM_TASK_OPTIONS",
    "PAPER_TASKS",
    "TASK_NAMES",
    "TaskRules",
    "TaskSpec",
    "gymnasium_asset_dir",
    "task_spec",
]


@dataclass(frozen=True)
class TaskSpec:
    """Static facts of one Gymnasium v5 task (what the model file and the task class fix).

    Attributes:
        name: the Gymnasium id, e.g. "HalfCheetah-v5".
        xml_path: absolute path of the model file inside the installed gymnasium package.
        frame_skip: physics steps per environment step.
        observation_size: observation length with the default options (current x excluded).
        action_size: number of actuators; the action space is [-1, 1] per actuator.
        timestep: the model's physics timestep in seconds (from the XML).
        nq: length of qpos.
        nv: length of qvel.
        init_qpos: the model's qpos0 (Gymnasium's `init_qpos`); `init_qvel` is all zeros.
        has_health: whether the task has a health test (Hopper, Walker2d) or not (HalfCheetah).
    """

    name: str
    xml_path: str
    frame_skip: int
    observation_size: int
    action_size: int
    timestep: float
    nq: int
    nv: int
    init_qpos: tuple[float, ...]
    has_health: bool


def gymnasium_asset_dir() -> str:
    """Return the directory of the MuJoCo XML assets shipped inside the installed gymnasium.

    Returns:
        The absolute path `.../site-packages/gymnasium/envs/mujoco/assets`.
    """
    spec = importlib.util.find_spec("gymnasium")
    if spec is None or spec.origin is None:
        raise ValueError("gymnasium is not installed; it provides the task XML files")
    return os.path.join(os.path.dirname(spec.origin), "envs", "mujoco", "assets")


# name -> (xml file, frame_skip, timestep, nq, nv, nu, init_qpos, has_health)
_TABLE: dict[str, tuple[str, int, float, int, int, int, tuple[float, ...], bool]] = {
    "HalfCheetah-v5": ("half_cheetah.xml", 5, 0.01, 9, 9, 6, (0.0,) * 9, False),
    "Hopper-v5": ("hopper.xml", 4, 0.002, 6, 6, 3, (0.0, 1.25, 0.0, 0.0, 0.0, 0.0), True),
    "Walker2d-v5": ("walker2d_v5.xml", 4, 0.002, 9, 9, 6, (0.0, 1.25) + (0.0,) * 7, True),
}

TASK_NAMES: tuple[str, ...] = tuple(_TABLE)
"""The Gymnasium v5 tasks (every backend runs them; the native one runs only them)."""

PAPER_TASKS: tuple[str, ...] = TASK_NAMES
"""The tasks of the SPLIT-MBEANN paper: the Gymnasium tasks."""


def task_spec(name: str) -> TaskSpec:
    """Return the static facts of one task.

    Args:
        name: a Gymnasium id from `TASK_NAMES`.

    Returns:
        The task's `TaskSpec`.

    Raises:
        ValueError: on an unknown task name (the message lists the known ones).
    """
    if name not in _TABLE:
        raise ValueError(f"unknown task {name!r}; known tasks: {', '.join(TASK_NAMES)}")
    xml, frame_skip, timestep, nq, nv, nu, init_qpos, has_health = _TABLE[name]
    return TaskSpec(
        name=name,
        xml_path=os.path.join(gymnasium_asset_dir(), xml),
        frame_skip=frame_skip,
        observation_size=nq + nv - 1,
        action_size=nu,
        timestep=timestep,
        nq=nq,
        nv=nv,
        init_qpos=init_qpos,
        has_health=has_health,
    )


# Gymnasium's constructor defaults per task; a task accepts exactly these keyword arguments.
_INF = float("inf")
_DEFAULTS: dict[str, dict[str, Any]] = {
    "HalfCheetah-v5": {
        "forward_reward_weight": 1.0,
        "ctrl_cost_weight": 0.1,
        "reset_noise_scale": 0.1,
        "exclude_current_positions_from_observation": True,
    },
    "Hopper-v5": {
        "forward_reward_weight": 1.0,
        "ctrl_cost_weight": 1e-3,
        "healthy_reward": 1.0,
        "terminate_when_unhealthy": True,
        "healthy_state_range": (-100.0, 100.0),
        "healthy_z_range": (0.7, _INF),
        "healthy_angle_range": (-0.2, 0.2),
        "reset_noise_scale": 5e-3,
        "exclude_current_positions_from_observation": True,
    },
    "Walker2d-v5": {
        "forward_reward_weight": 1.0,
        "ctrl_cost_weight": 1e-3,
        "healthy_reward": 1.0,
        "terminate_when_unhealthy": True,
        "healthy_z_range": (0.8, 2.0),
        "healthy_angle_range": (-1.0, 1.0),
        "reset_noise_scale": 5e-3,
        "exclude_current_positions_from_observation": True,
    },
}

_RANGE_OPTIONS = ("healthy_z_range", "healthy_angle_range", "healthy_state_range")


GYMNASIUM_TASK_OPTIONS: tuple[str, ...] = (
    "solver_iterations",
    "ls_iterations",
    "precision",
    "max_episode_steps",
)
"""The options a run may give a Gymnasium task besides Gymnasium's own keyword arguments, on
every backend (the native one ignores ``precision`` and ``max_episode_steps``)."""


def task_options(name: str) -> dict[str, Any]:
    """Return Gymnasium's default constructor options of one task.

    Args:
        name: a Gymnasium id from `TASK_NAMES`.

    Returns:
        A fresh dict `{option: default}` (the keyword arguments `TaskRules` accepts).
    """
    task_spec(name)  # validates the name
    return dict(_DEFAULTS[name])


class TaskRules:
    """The v5 rules of one task, parameterised by Gymnasium's constructor keyword arguments.

    Every option defaults to `None`, meaning Gymnasium's default; an option the task does not
    have (for example `healthy_reward` for HalfCheetah, or a misspelt name) raises a
    `ValueError` that lists the task's options.

    Attributes:
        spec: the task's `TaskSpec`.
        options: the resolved options (every Gymnasium keyword argument of the task).
        dt: the environment step in seconds, `timestep * frame_skip` (Gymnasium's `dt`).
        observation_size: observation length with these options.
        qpos_noise: `(distribution, scale)` of the reset noise added to `init_qpos`:
            ("uniform", s) means `init_qpos + U(-s, s)` per entry.
        qvel_noise: `(distribution, scale)` of the reset qvel (`init_qvel` is zero):
            ("normal", s) means `s * N(0, 1)` (HalfCheetah), ("uniform", s) means `U(-s, s)`.

    Example:
        >>> rules = TaskRules("Walker2d-v5", healthy_z_range=(0.9, 2.0))
        >>> rules.options["healthy_angle_range"]
        (-1.0, 1.0)
    """

    def __init__(
        self,
        name: str,
        *,
        forward_reward_weight: float | None = None,
        ctrl_cost_weight: float | None = None,
        healthy_reward: float | None = None,
        terminate_when_unhealthy: bool | None = None,
        healthy_z_range: tuple[float, float] | None = None,
        healthy_angle_range: tuple[float, float] | None = None,
        healthy_state_range: tuple[float, float] | None = None,
        reset_noise_scale: float | None = None,
        exclude_current_positions_from_observation: bool | None = None,
        **other: Any,
    ) -> None:
        self.spec = task_spec(name)
        given = {
            "forward_reward_weight": forward_reward_weight,
            "ctrl_cost_weight": ctrl_cost_weight,
            "healthy_reward": healthy_reward,
            "terminate_when_unhealthy": terminate_when_unhealthy,
            "healthy_z_range": healthy_z_range,
            "healthy_angle_range": healthy_angle_range,
            "healthy_state_range": healthy_state_range,
            "reset_noise_scale": reset_noise_scale,
            "exclude_current_positions_from_observation": (
                exclude_current_positions_from_observation
            ),
        }
        defaults = _DEFAULTS[name]
        unknown = sorted(k for k, v in given.items() if v is not None and k not in defaults)
        unknown = sorted({*unknown, *other})
        if unknown:
            raise ValueError(
                f"{name} has no option(s) {', '.join(unknown)}; "
                f"its options are: {', '.join(defaults)}"
            )
        options: dict[str, Any] = {}
        for key, default in defaults.items():
            value = default if given[key] is None else given[key]
            if key in _RANGE_OPTIONS:
                value = _as_range(name, key, value)
            elif isinstance(default, bool):
                value = bool(value)
            else:
                value = float(value)
            options[key] = value
        if options["reset_noise_scale"] < 0:
            raise ValueError(f"reset_noise_scale must be >= 0, got {options['reset_noise_scale']}")
        self.options = options
        # Gymnasium: dt = model.opt.timestep * frame_skip (a Python float product).
        self.dt: float = self.spec.timestep * self.spec.frame_skip
        self.observation_size: int = (
            self.spec.nq + self.spec.nv - int(options["exclude_current_positions_from_observation"])
        )
        scale = options["reset_noise_scale"]
        self.qpos_noise: tuple[str, float] = ("uniform", scale)
        if name == "HalfCheetah-v5":
            self.qvel_noise: tuple[str, float] = ("normal", scale)
        else:
            self.qvel_noise = ("uniform", scale)
        self._clip_qvel = name != "HalfCheetah-v5"

    def __repr__(self) -> str:
        return f"TaskRules({self.spec.name!r}, **{self.options!r})"

    # --------------------------------------------------------------------------- observation
    def observation(self, xp: Any, qpos: Any, qvel: Any) -> Any:
        """Return Gymnasium's observation for a (batch of) state(s).

        `concat(qpos[1:], qvel)`, or with the current x kept `concat(qpos, qvel)`; Hopper and
        Walker2d clip qvel to [-10, 10] (HalfCheetah does not clip).

        Args:
            xp: the array namespace, `numpy` or `jax.numpy`.
            qpos: `(..., nq)` positions.
            qvel: `(..., nv)` velocities.

        Returns:
            `(..., observation_size)` observation.
        """
        position = qpos
        if self.options["exclude_current_positions_from_observation"]:
            position = qpos[..., 1:]
        velocity = xp.clip(qvel, -10, 10) if self._clip_qvel else qvel
        return xp.concatenate((position, velocity), axis=-1)

    # -------------------------------------------------------------------------------- health
    def is_healthy(self, xp: Any, qpos: Any, qvel: Any) -> Any:
        """Return Gymnasium's `is_healthy` (strict comparisons; all-True for HalfCheetah).

        Hopper: every entry of `concat(qpos[2:], qvel)` strictly inside `healthy_state_range`,
        `z = qpos[1]` strictly inside `healthy_z_range` and `angle = qpos[2]` strictly inside
        `healthy_angle_range`. Walker2d: the z and angle tests only. A NaN state is unhealthy.

        Args:
            xp: the array namespace, `numpy` or `jax.numpy`.
            qpos: `(..., nq)` positions.
            qvel: `(..., nv)` velocities.

        Returns:
            `(...)` boolean array.
        """
        if not self.spec.has_health:
            return xp.ones(qpos.shape[:-1], dtype=bool)
        z = qpos[..., 1]
        angle = qpos[..., 2]
        min_z, max_z = self.options["healthy_z_range"]
        min_angle, max_angle = self.options["healthy_angle_range"]
        healthy = xp.logical_and(min_z < z, z < max_z)
        healthy = xp.logical_and(healthy, xp.logical_and(min_angle < angle, angle < max_angle))
        if "healthy_state_range" in self.options:
            min_state, max_state = self.options["healthy_state_range"]
            state = xp.concatenate((qpos[..., 2:], qvel), axis=-1)
            healthy_state = xp.all(xp.logical_and(min_state < state, state < max_state), axis=-1)
            healthy = xp.logical_and(healthy_state, healthy)
        return healthy

    def terminated(self, xp: Any, qpos: Any, qvel: Any) -> Any:
        """Return Gymnasium's `terminated`: `not is_healthy and terminate_when_unhealthy`.

        Args:
            xp: the array namespace, `numpy` or `jax.numpy`.
            qpos: `(..., nq)` positions.
            qvel: `(..., nv)` velocities.

        Returns:
            `(...)` boolean array (all False for HalfCheetah and when
            `terminate_when_unhealthy=False`).
        """
        healthy = self.is_healthy(xp, qpos, qvel)
        if not self.options.get("terminate_when_unhealthy", False):
            return xp.zeros_like(healthy)
        return xp.logical_not(healthy)

    # -------------------------------------------------------------------------------- reward
    def reward(
        self, xp: Any, x_before: Any, qpos_after: Any, qvel_after: Any, action: Any, dt: float
    ) -> dict[str, Any]:
        """Return the step reward and Gymnasium's info values, with Gymnasium's signs.

        `x_velocity = (qpos_after[0] - x_before) / dt`;
        `reward = forward_reward_weight * x_velocity [+ healthy_reward * is_healthy]
        - ctrl_cost_weight * sum(action ** 2)`, with the health bonus on the post-step state
        (v5 pays it only while healthy). The control cost uses the raw, unclipped action.

        Args:
            xp: the array namespace, `numpy` or `jax.numpy`.
            x_before: `(...)` qpos[0] before the step.
            qpos_after: `(..., nq)` positions after the step.
            qvel_after: `(..., nv)` velocities after the step.
            action: `(..., nu)` the action as given to the environment.
            dt: the environment step in seconds (normally `self.dt`).

        Returns:
            A dict of `(...)` arrays: "reward", "x_position", "x_velocity", "reward_forward",
            "reward_ctrl" (= -ctrl_cost), and for Hopper/Walker2d also "reward_survive" and
            "z_distance_from_origin" (= qpos[1] - init_qpos[1]).
        """
        x_after = qpos_after[..., 0]
        x_velocity = (x_after - x_before) / dt
        forward_reward = self.options["forward_reward_weight"] * x_velocity
        ctrl_cost = self.options["ctrl_cost_weight"] * xp.sum(xp.square(action), axis=-1)
        out = {"x_position": x_after}
        if self.spec.has_health:
            healthy = self.is_healthy(xp, qpos_after, qvel_after)
            healthy_reward = healthy * self.options["healthy_reward"]
            rewards = forward_reward + healthy_reward
            reward = rewards - ctrl_cost
            out["z_distance_from_origin"] = qpos_after[..., 1] - self.spec.init_qpos[1]
            out.update(
                x_velocity=x_velocity,
                reward_forward=forward_reward,
                reward_ctrl=-ctrl_cost,
                reward_survive=healthy_reward,
            )
        else:
            reward = forward_reward - ctrl_cost
            out.update(x_velocity=x_velocity, reward_forward=forward_reward, reward_ctrl=-ctrl_cost)
        out["reward"] = reward
        return out

    def info_keys(self) -> tuple[str, ...]:
        """Return the keys of `reward(...)`'s dict, in order.

        Returns:
            A tuple of key names (Gymnasium's step-info keys plus "reward").
        """
        keys = ["x_position"]
        if self.spec.has_health:
            keys.append("z_distance_from_origin")
        keys += ["x_velocity", "reward_forward", "reward_ctrl"]
        if self.spec.has_health:
            keys.append("reward_survive")
        return (*keys, "reward")

    def reset_info(self, xp: Any, qpos: Any) -> dict[str, Any]:
        """Return Gymnasium's reset info (`_get_reset_info`) for a (batch of) state(s).

        Args:
            xp: the array namespace (unused beyond indexing; kept for symmetry).
            qpos: `(..., nq)` positions after reset.

        Returns:
            {"x_position"} and for Hopper/Walker2d also {"z_distance_from_origin"}.
        """
        del xp
        out = {"x_position": qpos[..., 0]}
        if self.spec.has_health:
            out["z_distance_from_origin"] = qpos[..., 1] - self.spec.init_qpos[1]
        return out

    # --------------------------------------------------------------------------------- reset
    def reset_from_noise(self, xp: Any, qpos_unit: Any, qvel_unit: Any) -> tuple[Any, Any]:
        """Map unit noise draws to the reset state with Gymnasium's arithmetic.

        A "uniform" draw `u` in [0, 1) becomes `low + (high - low) * u` (numpy's
        `Generator.uniform`), added to `init_qpos` (or to the zero `init_qvel`); a "normal" draw
        `n` from N(0, 1) becomes `init_qvel + scale * n`.

        Args:
            xp: the array namespace, `numpy` or `jax.numpy`.
            qpos_unit: `(..., nq)` U[0, 1) draws.
            qvel_unit: `(..., nv)` U[0, 1) draws, or N(0, 1) draws where `qvel_noise` is normal.

        Returns:
            `(qpos, qvel)` of the reset state.
        """
        init_qpos = xp.asarray(self.spec.init_qpos, dtype=qpos_unit.dtype)
        qpos = init_qpos + self._scale_unit(self.qpos_noise, qpos_unit)
        init_qvel = xp.zeros(self.spec.nv, dtype=qvel_unit.dtype)
        qvel = init_qvel + self._scale_unit(self.qvel_noise, qvel_unit)
        return qpos, qvel

    @staticmethod
    def _scale_unit(noise: tuple[str, float], unit: Any) -> Any:
        kind, scale = noise
        if kind == "normal":
            return scale * unit
        low, high = -scale, scale
        return low + (high - low) * unit

    def sample_reset(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Draw one reset state exactly as Gymnasium's `reset_model` does.

        With `rng` equal to a Gymnasium env's `np_random`, the result equals the qpos and qvel
        Gymnasium sets on reset (bit for bit): qpos noise is drawn first, then qvel noise.

        Args:
            rng: a numpy random generator (consumed like Gymnasium's `np_random`).

        Returns:
            `(qpos (nq,), qvel (nv,))` float64 arrays.
        """
        scale = self.options["reset_noise_scale"]
        init_qpos = np.asarray(self.spec.init_qpos, dtype=np.float64)
        init_qvel = np.zeros(self.spec.nv)
        qpos = init_qpos + rng.uniform(low=-scale, high=scale, size=self.spec.nq)
        if self.qvel_noise[0] == "normal":
            qvel = init_qvel + scale * rng.standard_normal(self.spec.nv)
        else:
            qvel = init_qvel + rng.uniform(low=-scale, high=scale, size=self.spec.nv)
        return qpos, qvel


def _as_range(name: str, key: str, value: Any) -> tuple[float, float]:
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: {key} must be a (low, high) pair, got {value!r}") from None
    return (low, high)
