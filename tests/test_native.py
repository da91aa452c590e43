"""Tests of the native MuJoCo backend: `envs.native` and `mbeann_jax.evaluation.native`.

Real `gymnasium.make(task)` is the oracle: the same reset seeds and the same actions must give
the same physics, rewards and terminations (float64, bit for bit in practice; asserted to
1e-9), and whole episodes of the same genome must give the same returns and lengths.
"""

from __future__ import annotations

import json

import gymnasium
import mujoco
import numpy as np
import pytest
from benchmark_module import load_benchmark

from mbeann_jax.analysis.replay import gymnasium_returns
from mbeann_jax.bridge.phenotype import HostNetwork, transform
from mbeann_jax.envs.native import NativeBatchEnv, reset_states
from mbeann_jax.envs.tasks import TASK_NAMES, TaskRules, task_spec
from mbeann_jax.evaluation.native import NativeEvaluator, replay_native, supports
from mbeann_jax.evaluation.registry import make_evaluator
from mbeann_jax.evaluation.types import EvalBatch, EvalResult
from mbeann_jax.genomes.genome import Genome
from mbeann_jax.genomes.mutation import MutationConfig, mutate
from mbeann_jax.runs.evolution import run
from mbeann_jax.settings.config import Config

TOL = 1e-9


def grow(task: str, count: int, rounds: int = 5, seed: int = 0) -> list[Genome]:
    """Genomes of a task with hidden nodes and recurrent links (genome i: i % (rounds+1) rounds)."""
    spec = task_spec(task)
    rng = np.random.default_rng(seed)
    config = MutationConfig(p_param=1.0, step_size=0.3, p_node=0.5, p_link=0.9)
    out = []
    for i in range(count):
        g = Genome.initial(spec.observation_size, spec.action_size, rng, std=0.3)
        for _ in range(i % (rounds + 1)):
            g = mutate(g, config, rng)
        out.append(g)
    return out


def gymnasium_episode(
    task: str, genome: Genome, seed: int, mean: np.ndarray, std: np.ndarray, max_steps: int
) -> tuple[float, int, bool, np.ndarray]:
    """One episode of real Gymnasium driven by the genome (the evaluator's network, B = 1)."""
    net = HostNetwork(transform([genome]))
    values = net.initial_values()
    env = gymnasium.make(task)
    obs, _ = env.reset(seed=seed)
    total, steps, terminated, obs_sum = 0.0, 0, False, np.zeros_like(obs)
    for _ in range(max_steps):
        obs_sum += obs
        x = np.clip((obs - mean) / std, -5.0, 5.0)
        values, y = net.step(values, x[None])
        obs, reward, terminated, _, _ = env.step(2.0 * y[0] - 1.0)
        total += reward
        steps += 1
        if terminated:
            break
    env.close()
    return total, steps, bool(terminated), obs_sum


@pytest.mark.parametrize("task", TASK_NAMES)
def test_reset_states_equal_gymnasium(task: str) -> None:
    seeds = np.array([0, 1, 17, 123456])
    qpos, qvel = reset_states(TaskRules(task), seeds)
    env = NativeBatchEnv(task, len(seeds), threads=1)
    obs = env.reset(seeds)
    gym = gymnasium.make(task)
    for k, seed in enumerate(seeds):
        gym_obs, _ = gym.reset(seed=int(seed))
        np.testing.assert_array_equal(qpos[k], gym.unwrapped.data.qpos)
        np.testing.assert_array_equal(qvel[k], gym.unwrapped.data.qvel)
        np.testing.assert_array_equal(obs[k], gym_obs)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_steps_equal_gymnasium(task: str) -> None:
    """Per step: observation, every reward term and termination equal Gymnasium's."""
    n = 3
    env = NativeBatchEnv(task, n, threads=2)
    gyms = [gymnasium.make(task) for _ in range(n)]
    seeds = [5, 6, 7]
    for g, s in zip(gyms, seeds, strict=True):
        g.reset(seed=s)
    # Start from a set_state state (not a reset draw) to exercise reset_to.
    rng = np.random.default_rng(0)
    qpos, qvel = reset_states(env.rules, np.array(seeds))
    qvel = qvel + rng.normal(0, 0.5, qvel.shape)
    for k, g in enumerate(gyms):
        g.unwrapped.set_state(qpos[k], qvel[k])
    env.reset_to(qpos, qvel)
    running = np.ones(n, bool)
    worst = 0.0
    for t in range(80):
        ids = np.flatnonzero(running)
        if ids.size == 0:
            break
        scale = 1.5 if t % 3 == 0 else 1.0  # beyond the control range: clamped, still costed
        action = rng.uniform(-scale, scale, (ids.size, env.action_size))
        out = env.step(action, ids=ids)
        for j, k in enumerate(ids):
            obs, reward, terminated, truncated, info = gyms[k].step(action[j])
            worst = max(
                worst, np.abs(obs - out.obs[j]).max(), abs(reward - out.reward["reward"][j])
            )
            assert set(info) <= set(out.reward)
            for key, value in info.items():
                worst = max(worst, abs(value - out.reward[key][j]))
            assert bool(terminated) == bool(out.terminated[j]), (t, k)
            assert not truncated and not out.diverged[j]
            running[k] = not terminated
    assert worst <= TOL


@pytest.mark.parametrize("task", TASK_NAMES)
def test_evaluator_episodes_equal_gymnasium(task: str) -> None:
    """Whole episodes of fixed genomes: returns, lengths, termination steps and statistics."""
    genomes = grow(task, 4, seed=1)
    d = task_spec(task).observation_size
    rng = np.random.default_rng(2)
    mean = rng.normal(0, 0.2, (4, d))
    std = rng.uniform(0.5, 2.0, (4, d))
    seeds = np.array([11, 12, 13, 14])
    ev = NativeEvaluator(task, threads=2)
    res = ev.evaluate(EvalBatch(transform(genomes), mean, std, seeds, np.ones(4, bool)), 1000)
    ended_early = 0
    for k, g in enumerate(genomes):
        ret, steps, terminated, obs_sum = gymnasium_episode(
            task, g, int(seeds[k]), mean[k], std[k], 1000
        )
        assert abs(ret - res.returns[k]) <= TOL
        assert steps == res.lengths[k]
        assert np.abs(obs_sum - res.obs_sum[k]).max() <= TOL * max(1.0, np.abs(obs_sum).max())
        assert res.obs_count[k] == steps
        ended_early += terminated
    assert not res.diverged.any()
    if task_spec(task).has_health:
        assert ended_early >= 1  # the termination step is exercised
    else:
        assert (res.lengths == 1000).all()


def test_host_network_is_batch_invariant() -> None:
    genomes = grow("Walker2d-v5", 8, rounds=7)
    assert max(g.n_hidden for g in genomes) >= 3
    pop = transform(genomes)
    batch = HostNetwork(pop)
    single_nets = [HostNetwork(transform([g])) for g in genomes]
    rows = np.array([1, 4, 6])
    subset = HostNetwork(pop, rows)
    values, sub_values = batch.initial_values(), subset.initial_values()
    single_values = [n.initial_values() for n in single_nets]
    rng = np.random.default_rng(3)
    for _ in range(15):
        x = rng.normal(0, 2, (8, 17))
        values, y = batch.step(values, x)
        sub_values, y_sub = subset.step(sub_values, x[rows])
        np.testing.assert_array_equal(y_sub, y[rows])
        for k, net in enumerate(single_nets):  # a network's outputs do not depend on the batch
            single_values[k], y_k = net.step(single_values[k], x[k : k + 1])
            np.testing.assert_array_equal(y_k[0], y[k])


def test_batch_equals_single_episodes() -> None:
    """Episodes that end early shrink the batch; the survivors' results do not change."""
    task = "Hopper-v5"
    genomes = grow(task, 8, seed=4)
    seeds = np.arange(8) + 40
    ev = NativeEvaluator(task, threads=2)
    unit = np.zeros(11), np.ones(11)
    batch = ev.evaluate(EvalBatch.of(transform(genomes), seeds, unit, np.ones(8, bool)), 300)
    assert len(set(batch.lengths.tolist())) > 2  # episodes of many lengths
    for k, g in enumerate(genomes):
        one = ev.evaluate(EvalBatch.of(transform([g]), seeds[k : k + 1], unit, [True]), 300)
        assert one.returns[0] == batch.returns[k]
        assert one.lengths[0] == batch.lengths[k]
        np.testing.assert_array_equal(one.obs_sumsq[0], batch.obs_sumsq[k])


def test_thread_count_does_not_change_results() -> None:
    task = "Walker2d-v5"
    genomes = grow(task, 12, rounds=6, seed=5)
    pop = transform(genomes)
    seeds = np.arange(12, dtype=np.uint32)
    record = np.arange(12) % 3 == 0
    mean, std = np.zeros((12, 17), np.float32), np.ones((12, 17), np.float32)
    batch = EvalBatch(pop, mean, std, seeds, record)
    one = NativeEvaluator(task, threads=1).evaluate(batch, 400)
    two = NativeEvaluator(task, threads=2).evaluate(batch, 400)
    for field in ("returns", "lengths", "diverged", "obs_sum", "obs_sumsq", "obs_count"):
        np.testing.assert_array_equal(getattr(one, field), getattr(two, field))
    # only recorded episodes have statistics, one row per observation acted on
    np.testing.assert_array_equal(one.obs_count, np.where(record, one.lengths, 0))
    assert np.all(one.obs_sum[~record] == 0)


def test_divergence_is_flagged_and_isolated() -> None:
    env = NativeBatchEnv("Hopper-v5", 2, threads=2)
    qpos, qvel = reset_states(env.rules, np.array([0, 1]))
    bad = qvel.copy()
    bad[1] = 1e12
    env.reset_to(qpos, bad)
    out = env.step(np.zeros((2, 3)))
    assert out.diverged.tolist() == [False, True]
    clean = NativeBatchEnv("Hopper-v5", 1, threads=1)
    clean.reset_to(qpos[:1], qvel[:1])
    np.testing.assert_array_equal(clean.step(np.zeros((1, 3))).obs[0], out.obs[0])
    # MuJoCo reset the diverged simulation (as in Gymnasium); the flag is per step, not sticky
    assert not env.step(np.zeros((2, 3))).diverged.any()


def test_make_evaluator_mujoco_backend() -> None:
    config = Config(
        task="Hopper-v5",
        algorithm="mbeann",
        population=4,
        generations=1,
        tournament_size=2,
        normalize=False,
        backend="mujoco",
    )
    ev = make_evaluator(config.eval_spec())
    assert isinstance(ev, NativeEvaluator)
    assert (ev.backend, ev.observation_size, ev.action_size, ev.n_compiles) == ("mujoco", 11, 3, 0)
    assert ev.obs_clip is None  # no normalization: raw observations, no clipping
    pop = transform(grow("Hopper-v5", 4))
    res = ev.evaluate(EvalBatch.of(pop, np.arange(4), (np.zeros(11), np.ones(11))), 50)
    assert isinstance(res, EvalResult) and res.returns.shape == (4,)
    assert res.env_steps == res.lengths.sum() > 0
    assert supports("Hopper-v5") and not supports("PointReach-v0")


def test_bad_inputs_raise() -> None:
    with pytest.raises(ValueError, match="nsim"):
        NativeBatchEnv("Hopper-v5", 0)
    with pytest.raises(ValueError, match="unknown task"):
        NativeBatchEnv("Ant-v5", 1)
    with pytest.raises(ValueError, match="healthy_reward"):
        NativeBatchEnv("HalfCheetah-v5", 1, healthy_reward=2.0)
    env = NativeBatchEnv("Hopper-v5", 2, threads=1)
    env.reset(np.array([0, 1]))
    with pytest.raises(ValueError, match="action must have shape"):
        env.step(np.zeros((2, 6)))
    with pytest.raises(ValueError, match="ids must lie"):
        env.step(np.zeros((1, 3)), ids=[5])
    with pytest.raises(ValueError, match="seeds"):
        env.reset(np.array([-1, 2]))
    with pytest.raises(ValueError, match="mujoco backend runs only"):
        NativeEvaluator("PointReach-v0")
    ev = NativeEvaluator("Hopper-v5", threads=1)
    pop = transform(grow("Hopper-v5", 2))
    with pytest.raises(ValueError, match="reset_seeds"):
        ev.evaluate(EvalBatch(pop, np.zeros((2, 11)), np.ones((2, 11)), np.arange(3), [0, 0]), 10)
    with pytest.raises(ValueError, match="inputs"):
        ev.evaluate(EvalBatch.of(transform(grow("Walker2d-v5", 2)), [0, 1]), 10)
    with pytest.raises(ValueError, match="norm_std"):
        ev.evaluate(EvalBatch.of(pop, np.arange(2), (np.zeros(11), np.zeros(11))), 10)


@pytest.mark.parametrize("task", ["HalfCheetah-v5", "Walker2d-v5"])
def test_replay_native_matches_gymnasium_replay(task: str) -> None:
    """The exact re-check equals the engine's one-episode-at-a-time Gymnasium replay."""
    genome = grow(task, 4, seed=8)[3]
    stat = {"mean": np.full(17, 0.1), "std": np.full(17, 1.5)}
    res = replay_native(genome, stat, task, episodes=2, seed=21, threads=2)
    champion = {"task": task, "genome": genome, "normalizer": stat}
    expected = gymnasium_returns(champion, episodes=2, max_steps=1000, seed=21)
    np.testing.assert_allclose(res.returns, expected, rtol=0, atol=TOL)
    assert not res.diverged.any()


def test_benchmark_smoke(tmp_path) -> None:
    native_throughput = load_benchmark("native_throughput")

    out = tmp_path / "native.json"
    result = native_throughput.run(
        tasks=("Hopper-v5",),
        population=4,
        max_steps=20,
        threads=(1,),
        processes=2,
        mjx_batch=0,
        repeats=1,
        network_micro=False,
        out=str(out),
        verbose=False,
    )
    methods = {row["method"] for row in result["rows"]}
    assert methods == {"native[1t]", "reference[1p]", "reference[2p]"}
    assert all(row["env_steps"] > 0 and row["steps_per_s"] > 0 for row in result["rows"])
    assert all(row["steps_per_cpu_s"] > 0 for row in result["rows"])
    assert json.loads(out.read_text())["machine"]["mujoco"] == mujoco.__version__


def test_evolution_history_independent_of_threads() -> None:
    """A whole (small) SPLIT-MBEANN run on the mujoco backend: 1 thread == all cores."""
    config = Config(
        task="Hopper-v5",
        algorithm="split-mbeann",
        population=8,
        generations=3,
        episode_steps=100,
        tournament_size=2,
        step_size=0.05,
        p_node=0.3,
        p_link=0.5,
        calc_obstat_prob=0.5,
        backend="mujoco",
    )
    histories = [
        run(config, trials=2, seed=3, evaluator=NativeEvaluator(config.eval_spec(threads=t)))
        for t in (1, 2)
    ]
    rows = [h.evolution_rows() for h in histories]
    assert len(rows[0]) == 3 * 2
    assert rows[0] == rows[1]
    assert run(config, trials=2, seed=3).evolution_rows() == rows[0]  # the backend="mujoco" hook


def test_per_episode_input_clip_equals_each_evaluators_default() -> None:
    """Clipped and unclipped episodes in one batch give what each evaluator gives alone."""
    task = "HalfCheetah-v5"
    genomes = grow(task, 4, seed=6)
    pop = transform(genomes)
    seeds = np.arange(4) + 3
    record = np.ones(4, bool)
    normalizer = np.zeros(17), np.full(17, 0.05)  # small std: inputs leave [-5, 5]
    clipped = NativeEvaluator(task, threads=1, obs_clip=5.0)
    raw = NativeEvaluator(task, threads=1, obs_clip=None)

    def batch(clip=None):
        return EvalBatch.of(pop, seeds, normalizer, record, clip)

    mixed = clipped.evaluate(batch([5, np.inf, 5, np.inf]), 60)
    a = clipped.evaluate(batch(), 60)
    b = raw.evaluate(batch(), 60)
    assert not np.array_equal(a.returns, b.returns)  # the clip matters here
    for k, ref in enumerate((a, b, a, b)):
        assert mixed.returns[k] == ref.returns[k]
        np.testing.assert_array_equal(mixed.obs_sum[k], ref.obs_sum[k])
    with pytest.raises(ValueError, match=r"input_clip must have shape \(4,\)"):
        clipped.evaluate(batch([5.0]), 5)
    with pytest.raises(ValueError, match="must be > 0"):
        clipped.evaluate(batch([5.0, 0.0, 1.0, np.nan]), 5)
