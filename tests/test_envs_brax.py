"""The MJX tasks inside brax: its registry, its training wrappers and its ES trainer."""

from __future__ import annotations

import _envs_jobs
import jax
import jax.numpy as jnp
from brax import envs as brax_envs
from brax.envs.wrappers import training as brax_training

from mbeann_jax import envs
from mbeann_jax.envs.mjx_env import MjxLocomotionEnv

USES_ENV_JOBS = True  # tests/conftest.py starts the jobs early and runs these tests last


def test_registered_with_brax() -> None:
    envs.make("Hopper-v5")  # importing envs.mjx_env registers the tasks
    env = brax_envs.get_environment("Hopper-v5", ctrl_cost_weight=0.01)
    assert isinstance(env, MjxLocomotionEnv) and env.rules.options["ctrl_cost_weight"] == 0.01
    for name in ("HalfCheetah-v5", "Walker2d-v5"):
        assert name in brax_envs._envs


def test_brax_training_wrappers_keep_structure() -> None:
    env = brax_training.wrap(envs.make("Walker2d-v5"), episode_length=10, action_repeat=1)
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    state = jax.eval_shape(env.reset, keys)
    after = jax.eval_shape(env.step, state, jnp.zeros((3, 6)))
    assert jax.tree.structure(state) == jax.tree.structure(after)
    assert state.obs.shape == (3, 17)
    assert {"truncation", "steps", "diverged"} <= set(after.info)


def test_brax_es_trainer_runs() -> None:
    res = _envs_jobs.result("es")
    assert res["action_shape"] == [6]
    # One epoch, evaluated once: 4 antithetic pairs (8 episodes) of 8 steps each. brax counts
    # the steps its EpisodeWrapper keeps alive, so an env that advanced `info["steps"]` itself
    # (ending each wrapped episode at half its length) would report 32.
    [(steps, reward)] = res["progress"]
    assert steps == 2 * 4 * 8
    assert abs(reward) < 1e3  # a finite, sane 8-step HalfCheetah return
