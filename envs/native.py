"""Batched native MuJoCo versions of the Gymnasium v5 tasks (float64, Gymnasium's exact physics).

`NativeBatchEnv` holds `nsim` episodes of one task in a `mujoco.batch.Batch`, which steps them
on native threads, at any thread count bit-identical to a loop of `mujoco.mj_step` over one
`MjData` per episode.
The model is the very XML file Gymnasium loads, no option changed, and the task rules
(observation, reward, health, reset noise) come from `envs.tasks.TaskRules`, shared with the
MJX backend. As in `gymnasium.envs.mujoco.MujocoEnv`, a reset is `mj_resetData`, then qpos and
qvel, then `mj_forward` (`reset(seeds)` draws `gymnasium.make(task).reset(seed=seed)`'s noise),
and a step sets `ctrl = action` unclipped and calls `mj_step` `frame_skip` times. A simulation
that MuJoCo resets itself (a bad position, velocity, acceleration or control warning) or in
which it raised an error is flagged in `NativeStep.diverged`; the others are untouched.

Example:
    >>> env = NativeBatchEnv("Hopper-v5", nsim=4, threads=1)
    >>> obs = env.reset(np.arange(4))
    >>> out = env.step(np.zeros((4, 3)))
    >>> out.obs.shape, out.reward["reward"].shape
    ((4, 11), (4,))
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import mujoco
import mujoco.batch
import numpy as np

from .quiet import LOGGER, mujoco_log_off, mujoco_warnings_to_log
from .tasks import TaskRules
from .tasks import task_options as task_options_of

__all__ = ["NativeBatchEnv", "NativeStep", "default_threads", "reset_states"]

# Warnings after which MuJoCo has reset a simulation by itself: its state has diverged.
_DIVERGENCE_WARNINGS = np.array(
    [
        int(mujoco.mjtWarning.mjWARN_BADQPOS),
        int(mujoco.mjtWarning.mjWARN_BADQVEL),
        int(mujoco.mjtWarning.mjWARN_BADQACC),
        int(mujoco.mjtWarning.mjWARN_BADCTRL),
    ]
)


def default_threads() -> int:
    """Return the number of CPU cores this process may run on (the default thread count).

    Returns:
        `len(os.sched_getaffinity(0))` where available, else `os.cpu_count()` (at least 1).
    """
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def reset_states(rules: TaskRules, seeds: Any) -> tuple[np.ndarray, np.ndarray]:
    """Draw Gymnasium's reset states, one per seed.

    State `k` equals the qpos and qvel of `gymnasium.make(task).reset(seed=seeds[k])` bit for bit:
    Gymnasium seeds its `np_random` with `numpy.random.default_rng(seed)`'s generator.

    Args:
        rules: the task rules (they know the noise distributions and scales).
        seeds: `(n,)` non-negative integer seeds.

    Returns:
        `(qpos (n, nq), qvel (n, nv))` float64 arrays.
    """
    seeds = np.asarray(seeds)
    if seeds.ndim != 1 or not np.issubdtype(seeds.dtype, np.integer):
        raise ValueError(f"seeds must be a 1-D integer array, got {seeds.dtype} {seeds.shape}")
    if seeds.size and seeds.min() < 0:
        raise ValueError(f"seeds must be non-negative, got min {seeds.min()}")
    spec = rules.spec
    qpos = np.empty((seeds.shape[0], spec.nq))
    qvel = np.empty((seeds.shape[0], spec.nv))
    for k, seed in enumerate(seeds.tolist()):
        qpos[k], qvel[k] = rules.sample_reset(np.random.default_rng(seed))
    return qpos, qvel


@dataclass(frozen=True)
class NativeStep:
    """What one batched environment step returns (for the simulations it stepped).

    Attributes:
        obs: `(n, observation_size)` float64 observations after the step.
        reward: dict of `(n,)` float64 arrays from `TaskRules.reward` ("reward", "x_position",
            "x_velocity", "reward_forward", "reward_ctrl", and for Hopper and Walker2d
            "reward_survive" and "z_distance_from_origin").
        terminated: `(n,)` bool, Gymnasium's `terminated` (never set by the time limit).
        diverged: `(n,)` bool, MuJoCo reset the simulation or raised during this step.
        qpos: `(n, nq)` float64 positions after the step.
        qvel: `(n, nv)` float64 velocities after the step.
    """

    obs: np.ndarray
    reward: dict[str, np.ndarray]
    terminated: np.ndarray
    diverged: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray


class NativeBatchEnv:
    """`nsim` simulations of one Gymnasium v5 task, stepped by `mujoco.batch.Batch` in float64.

    Args:
        task: a Gymnasium id, e.g. "HalfCheetah-v5" (see `envs.tasks.TASK_NAMES`).
        nsim: number of simulations (>= 1).
        threads: native threads stepping the batch; None for all cores of this process.
            Results do not depend on it.
        solver_iterations: the model's solver iterations; None keeps Gymnasium's (100).
            Any other value changes the physics: the task is then no longer exactly v5.
        ls_iterations: the model's line-search iterations; None keeps Gymnasium's (50).
        **task_options: Gymnasium's constructor keyword arguments of the task (for example
            `ctrl_cost_weight`), passed to `TaskRules`.

    Attributes:
        rules: the shared v5 task rules.
        spec: the task's `TaskSpec`.
        model: the `mujoco.MjModel` loaded from Gymnasium's XML file.
        nsim: number of simulations.
        threads: number of native threads.
    """

    def __init__(
        self,
        task: str,
        nsim: int,
        threads: int | None = None,
        *,
        solver_iterations: int | None = None,
        ls_iterations: int | None = None,
        **task_options: Any,
    ) -> None:
        known = task_options_of(task)  # validates the name
        unknown = sorted(set(task_options) - set(known))
        if unknown:
            raise ValueError(
                f"{task} has no option(s) {', '.join(unknown)}; its options are: "
                f"{', '.join([*known, 'solver_iterations', 'ls_iterations'])}"
            )
        self.rules = TaskRules(task, **task_options)
        self.spec = self.rules.spec
        nsim = int(nsim)
        if nsim < 1:
            raise ValueError(f"nsim must be >= 1, got {nsim}")
        threads = default_threads() if threads is None else int(threads)
        if threads < 1:
            raise ValueError(f"threads must be >= 1 (or None for all cores), got {threads}")
        self.nsim = nsim
        self.threads = threads
        with mujoco_warnings_to_log(self.spec.xml_path):  # HalfCheetah's settotalmass
            self.model = mujoco.MjModel.from_xml_path(self.spec.xml_path)
        if self.model.opt.timestep != self.spec.timestep or self.model.nu != self.spec.action_size:
            raise ValueError(
                f"{self.spec.xml_path} does not match the {task} spec (timestep "
                f"{self.model.opt.timestep} vs {self.spec.timestep}, nu {self.model.nu} vs "
                f"{self.spec.action_size})"
            )
        for name, value in (("iterations", solver_iterations), ("ls_iterations", ls_iterations)):
            if value is not None:
                if int(value) < 1:
                    raise ValueError(f"{name} must be >= 1, got {value}")
                setattr(self.model.opt, name, int(value))
        self.batch = mujoco.batch.Batch(self.model, nsim, min(threads, nsim))
        self._qpos = self.batch.bind("qpos")
        self._qvel = self.batch.bind("qvel")
        self._ctrl = self.batch.bind("ctrl")
        self.batch.reset()
        self._warnings = self._divergence_counts()

    @property
    def observation_size(self) -> int:
        """Length of one observation."""
        return self.rules.observation_size

    @property
    def action_size(self) -> int:
        """Length of one action (the number of actuators)."""
        return self.spec.action_size

    @property
    def dt(self) -> float:
        """Environment step in seconds (Gymnasium's `dt`)."""
        return self.rules.dt

    def _ids(self, ids: Any) -> np.ndarray | None:
        if ids is None:
            return None
        ids = np.asarray(ids)
        if ids.dtype == bool:
            if ids.shape != (self.nsim,):
                raise ValueError(
                    f"a boolean ids mask must have shape ({self.nsim},), got {ids.shape}"
                )
            ids = np.flatnonzero(ids)
        if ids.ndim != 1 or not np.issubdtype(ids.dtype, np.integer):
            raise ValueError(f"ids must be a 1-D integer array or a bool mask, got {ids.dtype}")
        if ids.size and (ids.min() < 0 or ids.max() >= self.nsim):
            raise ValueError(f"ids must lie in [0, {self.nsim}), got [{ids.min()}, {ids.max()}]")
        return ids.astype(np.int64)

    def _count(self, ids: np.ndarray | None) -> int:
        return self.nsim if ids is None else int(ids.shape[0])

    def _divergence_counts(self) -> np.ndarray:
        return self.batch.warning[:, _DIVERGENCE_WARNINGS, 1].sum(axis=1)

    def _rows(self, array: np.ndarray, ids: np.ndarray | None) -> np.ndarray:
        return array.copy() if ids is None else array[ids]

    def state(self, ids: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """Return copies of the current qpos and qvel.

        Args:
            ids: simulations (integer indices or a `(nsim,)` bool mask); None for all.

        Returns:
            `(qpos (n, nq), qvel (n, nv))`.
        """
        ids = self._ids(ids)
        return self._rows(self._qpos, ids), self._rows(self._qvel, ids)

    def observe(self, ids: Any = None) -> np.ndarray:
        """Return the current observations.

        Args:
            ids: simulations (integer indices or a bool mask); None for all.

        Returns:
            `(n, observation_size)` float64.
        """
        qpos, qvel = self.state(ids)
        return self.rules.observation(np, qpos, qvel)

    def reset_to(self, qpos: Any, qvel: Any, ids: Any = None) -> np.ndarray:
        """Reset simulations to given states, as Gymnasium's `reset` + `set_state`.

        The whole simulation state is reset first (time, solver warm start and controls
        zeroed), then qpos and qvel are written and `mj_forward` runs.

        Args:
            qpos: `(n, nq)` positions.
            qvel: `(n, nv)` velocities.
            ids: the `n` simulations to reset (indices or a bool mask); None for all.

        Returns:
            `(n, observation_size)` reset observations.
        """
        ids = self._ids(ids)
        n = self._count(ids)
        qpos = np.asarray(qpos, dtype=np.float64)
        qvel = np.asarray(qvel, dtype=np.float64)
        if qpos.shape != (n, self.spec.nq) or qvel.shape != (n, self.spec.nv):
            raise ValueError(
                f"qpos and qvel must have shapes {(n, self.spec.nq)} and {(n, self.spec.nv)}, "
                f"got {qpos.shape} and {qvel.shape}"
            )
        if n == 0:
            return np.empty((0, self.observation_size))
        self.batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)
        # Baseline before mj_forward: a bad state it warns about counts at the next step.
        counts = self._divergence_counts()
        if ids is None:
            self._warnings = counts
            self._qpos[:] = qpos
            self._qvel[:] = qvel
        else:
            self._warnings[ids] = counts[ids]
            self._qpos[ids] = qpos
            self._qvel[ids] = qvel
        self.batch.forward(ids)
        return self.observe(ids)

    def reset(self, seeds: Any, ids: Any = None) -> np.ndarray:
        """Reset simulations to Gymnasium's reset states of the given seeds.

        Args:
            seeds: `(n,)` integer seeds; simulation `ids[k]` gets the state of
                `gymnasium.make(task).reset(seed=seeds[k])`.
            ids: the `n` simulations to reset; None for all.

        Returns:
            `(n, observation_size)` reset observations.
        """
        qpos, qvel = reset_states(self.rules, seeds)
        return self.reset_to(qpos, qvel, ids)

    def step(self, action: Any, ids: Any = None) -> NativeStep:
        """Advance simulations by one environment step (`frame_skip` physics steps).

        Args:
            action: `(n, action_size)` actions for the `n` simulations stepped, as given to
                Gymnasium's `step` (not clipped here).
            ids: the simulations to step (indices or a bool mask); None for all. The others
                are not touched.

        Returns:
            A `NativeStep` for the stepped simulations, in the order of `ids`.
        """
        ids = self._ids(ids)
        n = self._count(ids)
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (n, self.action_size):
            raise ValueError(f"action must have shape {(n, self.action_size)}, got {action.shape}")
        if ids is None:
            x_before = self._qpos[:, 0].copy()
            self._ctrl[:] = action
        else:
            x_before = self._qpos[ids, 0]
            self._ctrl[ids] = action
        failed = np.zeros(n, dtype=bool)
        if n:
            try:
                with mujoco_log_off():  # a diverged simulation's warning: counted below
                    self.batch.step(ids, nstep=self.spec.frame_skip)
            except mujoco.batch.SimulationError as error:
                sel = np.arange(self.nsim) if ids is None else ids
                failed = np.isin(sel, error.ids)
        qpos, qvel = self._rows(self._qpos, ids), self._rows(self._qvel, ids)
        counts = self._divergence_counts()
        if ids is None:
            diverged = counts > self._warnings
            self._warnings = counts
        else:
            diverged = counts[ids] > self._warnings[ids]
            self._warnings[ids] = counts[ids]
        diverged |= failed
        if diverged.any():
            LOGGER.info("MuJoCo reset %d diverged %s simulation(s)", diverged.sum(), self.spec.name)
        rules = self.rules
        reward = rules.reward(np, x_before, qpos, qvel, action, rules.dt)
        return NativeStep(
            obs=rules.observation(np, qpos, qvel),
            reward=reward,
            terminated=np.asarray(rules.terminated(np, qpos, qvel), dtype=bool),
            diverged=diverged,
            qpos=qpos,
            qvel=qvel,
        )
