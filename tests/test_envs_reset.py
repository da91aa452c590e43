"""Registry, options, state structure and the reset distribution of the MJX tasks.

Nothing here compiles MJX physics: structure comes from `jax.eval_shape`, and the reset
distribution from `env.sample_reset_state` (the noise `env.reset` starts from), jitted and
vmapped over many keys and compared with Gymnasium's own resets.
"""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbeann_jax import envs
from mbeann_jax.envs.tasks import TASK_NAMES, TaskRules

N_KEYS = 20_000
N_GYM = 2_000


@pytest.fixture(scope="module")
def made() -> dict[str, envs.mjx_env.MjxLocomotionEnv]:
    return {name: envs.make(name) for name in TASK_NAMES}


def test_import_is_lazy() -> None:
    code = (
        "import sys; from mbeann_jax import envs; "
        "assert 'jax' not in sys.modules and 'mujoco' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_registry_names_and_errors() -> None:
    names = envs.registered_names()
    assert set(TASK_NAMES) | {"PointReach-v0"} <= set(names)
    with pytest.raises(ValueError, match="unknown task 'Ant-v5'; known tasks: HalfCheetah-v5"):
        envs.make("Ant-v5")
    with pytest.raises(ValueError, match="HalfCheetah-v5 has no option.*healthy_reward"):
        envs.make("HalfCheetah-v5", healthy_reward=1.0)
    with pytest.raises(ValueError, match="its options are:.*solver_iterations"):
        envs.make("Hopper-v5", frame_skip=2)
    with pytest.raises(ValueError, match="precision must be one of"):
        envs.make("Hopper-v5", precision="float16")
    with pytest.raises(ValueError, match="module:Class"):
        envs.register("X-v0", "no_colon")


def test_float64_needs_x64_with_a_clear_message() -> None:
    assert not jax.config.read("jax_enable_x64")
    with pytest.raises(ValueError, match="JAX_ENABLE_X64=1"):
        envs.make("Walker2d-v5", precision="float64")


@pytest.mark.parametrize("name", TASK_NAMES)
def test_interface_and_state_structure(name: str, made: dict) -> None:
    env = made[name]
    rules = TaskRules(name)
    assert env.backend == "mjx" and env.action_size == rules.spec.action_size
    assert env.observation_size == rules.spec.observation_size
    assert env.dt == rules.dt
    assert (env.solver_iterations, env.ls_iterations) == (8, 8)
    assert (env.mj_model.opt.iterations, env.mj_model.opt.ls_iterations) == (8, 8)
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    after = jax.eval_shape(env.step, state, jnp.zeros(env.action_size))
    # brax scans over step: the whole State must keep its structure, shapes and dtypes.
    assert jax.tree.structure(state) == jax.tree.structure(after)
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(after), strict=True):
        assert (a.shape, a.dtype) == (b.shape, b.dtype)
    assert set(state.metrics) == set(rules.info_keys()) - {"reward"}
    assert set(state.info) == {"elapsed_steps", "truncation", "diverged"}
    assert state.obs.shape == (rules.spec.observation_size,) and state.obs.dtype == jnp.float32
    vstate = jax.eval_shape(jax.vmap(env.reset), jax.random.split(jax.random.PRNGKey(0), 5))
    assert vstate.obs.shape == (5, env.observation_size) and vstate.done.shape == (5,)


def test_options_change_structure() -> None:
    env = envs.make("Hopper-v5", exclude_current_positions_from_observation=False)
    assert env.observation_size == 12
    env = envs.make("Walker2d-v5", solver_iterations=100, ls_iterations=50)
    assert (env.mj_model.opt.iterations, env.mj_model.opt.ls_iterations) == (100, 50)
    with pytest.raises(ValueError, match=">= 1"):
        envs.make("Walker2d-v5", solver_iterations=0)


def _gym_resets(name: str) -> tuple[np.ndarray, np.ndarray]:
    env = gym.make(name).unwrapped
    qpos, qvel = [], []
    for seed in range(N_GYM):
        env.reset(seed=seed)
        qpos.append(env.data.qpos.copy())
        qvel.append(env.data.qvel.copy())
    return np.asarray(qpos), np.asarray(qvel)


def _kurtosis(x: np.ndarray) -> np.ndarray:
    z = (x - x.mean(0)) / x.std(0)
    return (z**4).mean(0) - 3.0


@pytest.mark.parametrize("name", TASK_NAMES)
def test_reset_distribution_matches_gymnasium(name: str, made: dict) -> None:
    env, rules = made[name], TaskRules(name)
    keys = jax.random.split(jax.random.PRNGKey(1), N_KEYS)
    qpos, qvel = jax.jit(jax.vmap(env.sample_reset_state))(keys)
    qpos, qvel = np.asarray(qpos, np.float64), np.asarray(qvel, np.float64)
    assert qpos.shape == (N_KEYS, rules.spec.nq) and qvel.shape == (N_KEYS, rules.spec.nv)
    init = np.asarray(rules.spec.init_qpos)
    s = rules.options["reset_noise_scale"]
    gym_qpos, gym_qvel = _gym_resets(name)
    samples = {
        "qpos": (qpos - init, gym_qpos - init, "uniform"),
        "qvel": (qvel, gym_qvel, rules.qvel_noise[0]),
    }
    for label, (ours, theirs, kind) in samples.items():
        # Ranges: uniform noise stays inside [-s, s] (float32 rounding aside).
        if kind == "uniform":
            assert np.abs(ours).max() <= s * (1 + 1e-6), label
            assert np.abs(ours).max() > 0.99 * s, label
            std, kurt = s / np.sqrt(3.0), -1.2
        else:
            assert np.abs(ours).max() > 3 * s, label  # a normal has tails
            std, kurt = s, 0.0
        # Moments against the theory (5 standard errors) and against Gymnasium's draws.
        n = ours.shape[0]
        assert np.all(np.abs(ours.mean(0)) < 5 * std / np.sqrt(n)), label
        assert np.allclose(ours.std(0), std, rtol=0.03), label
        assert np.allclose(_kurtosis(ours), kurt, atol=0.15), label
        assert np.allclose(theirs.std(0), std, rtol=0.1), label
        assert np.allclose(_kurtosis(theirs), kurt, atol=0.4), label
        assert np.all(np.abs(ours.mean(0) - theirs.mean(0)) < 5 * std / np.sqrt(N_GYM)), label
    # qpos and qvel noise are independent draws, and every key gives a new state.
    corr = np.corrcoef(qpos[:, 0], qvel[:, 0])[0, 1]
    assert abs(corr) < 0.05
    assert len(np.unique(qpos[:, 0])) > 0.99 * N_KEYS


def test_reset_noise_scale_option(made: dict) -> None:
    env = envs.make("HalfCheetah-v5", reset_noise_scale=0.0)
    qpos, qvel = jax.jit(jax.vmap(env.sample_reset_state))(
        jax.random.split(jax.random.PRNGKey(0), 8)
    )
    assert np.all(np.asarray(qpos) == 0.0) and np.all(np.asarray(qvel) == 0.0)
