"""The episode queue (continuous batching) against the lockstep rollout and known episodes.

Two environments: the toy task with networks of varied weight scales (episodes that leave
the arena after 17 to 200 steps), compared bit for bit with the lockstep rollout; and a
counting environment whose episodes end at a length fixed by their seed, so that lengths,
returns and recorded observations are known exactly and any step taken by a finished episode,
or a result written to the wrong episode, shows.

Then the queue inside ``MJXEvaluator`` (``EvalSpec.slots``): a batch evaluated with several
slot counts equals the lockstep batch bit for bit, and a run with a small slot count equals
the default run and resumes to its uninterrupted self.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State

from mbeann_jax import presets
from mbeann_jax.bridge.phenotype import transform
from mbeann_jax.envs.toy import PointReach
from mbeann_jax.evaluation.queue import (
    EpisodeInputs,
    build_queue_rollout,
    default_slots,
    mbeann_network,
    round_slots,
)
from mbeann_jax.evaluation.registry import get_evaluator, make_evaluator
from mbeann_jax.evaluation.rollout import build_reset, build_rollout, can_terminate, make_env
from mbeann_jax.evaluation.spec import EvalSpec
from mbeann_jax.evaluation.types import EvalBatch, evaluate_batch
from mbeann_jax.genomes.genome import Genome
from mbeann_jax.runs.evolution import resume, run
from mbeann_jax.settings import es_config
from mbeann_jax.settings.config import Config

CHUNK = 10


@pytest.fixture(scope="module")
def toy_batch():
    env = PointReach()
    rng = np.random.default_rng(0)
    n = 48
    genomes = [Genome.initial(6, 2, rng, std=float(rng.uniform(0.1, 3.0))) for _ in range(n)]
    pop = transform(genomes, capacity=16)
    params = tuple(
        jnp.asarray(a) for a in (pop.weights.astype(np.float32), pop.bias.astype(np.float32))
    ) + (jnp.asarray(pop.hidden_mask),)
    inputs = EpisodeInputs(
        params=params,
        mean=jnp.asarray(rng.normal(0.0, 0.1, (n, 6)), jnp.float32),
        std=jnp.asarray(rng.uniform(0.5, 2.0, (n, 6)), jnp.float32),
        clip=jnp.where(jnp.arange(n) % 3 == 0, jnp.inf, 5.0).astype(jnp.float32),
        seeds=jnp.asarray(rng.integers(0, 2**31, n), jnp.uint32),
        record=jnp.arange(n) % 2 == 0,
    )
    return env, inputs


def test_queue_equals_lockstep_bit_for_bit_at_any_slot_count(toy_batch):
    env, inputs = toy_batch
    max_steps = jnp.int32(200)
    lockstep = jax.jit(build_rollout(env, 6, 2, CHUNK, None))
    states = jax.jit(build_reset(env))(inputs.seeds)
    want = jax.device_get(
        lockstep(
            *inputs.params, inputs.mean, inputs.std, inputs.clip, states, inputs.record, max_steps
        )
    )[:6]
    lengths = np.asarray(want[1])
    assert len(set(lengths.tolist())) > 10 and lengths.min() < 50 and lengths.max() == 200
    step, init = mbeann_network(6, 2)
    for slots in (16, 48):
        got, stats = jax.jit(build_queue_rollout(env, step, init, slots, CHUNK))(inputs, max_steps)
        got = jax.device_get(got)
        for name, a, b in zip(got._fields, got, want, strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
        assert int(stats.active_slot_steps) == int(lengths.sum())
        assert int(stats.executed_slot_steps) == int(stats.chunks) * CHUNK * slots
    # 16 slots for 48 episodes: the queue executes far fewer slot-steps than the lockstep
    # batch, which runs all 48 for the longest episode's 200 steps.
    assert int(stats.executed_slot_steps) <= 48 * 200


class Countdown(Env):
    """Episodes of a length fixed by the seed: ``1 + seed % 23`` steps.

    The observation is ``(t, seed, 1)`` with t the steps taken so far; the reward of a step is
    ``seed + 1`` (independent of the action), so an episode's return is ``(seed + 1) * L``
    and its recorded observation sum is ``(sum of t over 0..L-1, seed * L, L)``.
    """

    observation_size = 3
    action_size = 1
    backend = "jax"

    def reset(self, rng: jax.Array) -> State:
        seed = jax.random.key_data(rng)[..., -1].astype(jnp.float32)
        t = jnp.zeros(())
        return State(
            pipeline_state={"t": t, "seed": seed},
            obs=jnp.stack([t, seed, jnp.ones(())]),
            reward=jnp.zeros(()),
            done=jnp.zeros(()),
            info={"diverged": jnp.zeros((), bool)},
        )

    def step(self, state: State, action: jax.Array) -> State:
        ps = state.pipeline_state
        t = ps["t"] + 1.0
        length = 1.0 + jnp.mod(ps["seed"], 23.0)
        return state.replace(
            pipeline_state={"t": t, "seed": ps["seed"]},
            obs=jnp.stack([t, ps["seed"], jnp.ones(())]),
            reward=ps["seed"] + 1.0 + 0.0 * action[0],
            done=jnp.where(t >= length, 1.0, 0.0),
        )


def _countdown_inputs(n: int) -> EpisodeInputs:
    seeds = (np.arange(n, dtype=np.uint32) * 37 + 5) % 1000
    return EpisodeInputs(
        params=jnp.zeros((n, 1), jnp.float32),
        mean=jnp.zeros((n, 3), jnp.float32),
        std=jnp.ones((n, 3), jnp.float32),
        clip=jnp.full((n,), jnp.inf, jnp.float32),
        seeds=jnp.asarray(seeds),
        record=jnp.ones((n,), bool),
    )


@pytest.mark.parametrize("max_steps", [100, 9])
def test_known_lengths_land_on_their_episodes_and_no_finished_episode_is_stepped(max_steps):
    n, slots, chunk = 40, 16, 4
    inputs = _countdown_inputs(n)

    def step(params, state, x):
        return state, jnp.full((1,), 0.5) + 0.0 * params[0]

    rollout = jax.jit(build_queue_rollout(Countdown(), step, lambda p: jnp.zeros(()), slots, chunk))
    out, stats = jax.device_get(rollout(inputs, jnp.int32(max_steps)))
    seeds = np.asarray(inputs.seeds, np.float64)
    length = np.minimum(1 + seeds % 23, max_steps)
    np.testing.assert_array_equal(out.lengths, length)
    np.testing.assert_array_equal(out.returns, (seeds + 1) * length)
    assert not out.diverged.any()
    np.testing.assert_array_equal(out.obs_count, length)
    np.testing.assert_array_equal(out.obs_sum[:, 0], length * (length - 1) / 2)
    np.testing.assert_array_equal(out.obs_sum[:, 1], seeds * length)
    np.testing.assert_array_equal(out.obs_sumsq[:, 2], length)
    # Every active slot-step is a step of a running episode; the rest is bounded by the
    # refill granularity (< chunk per episode) and the drain once the queue is empty.
    assert int(stats.active_slot_steps) == int(length.sum())
    idle = int(stats.executed_slot_steps) - int(stats.active_slot_steps)
    assert 0 <= idle < n * (chunk - 1) + slots * (chunk + length.max())


def test_only_the_first_n_valid_episodes_are_queued():
    """Padding rows beyond ``n_valid`` are never started: no steps, zero results."""
    n, slots, chunk, valid = 40, 16, 4, 27
    inputs = _countdown_inputs(n)

    def step(params, state, x):
        return state, jnp.full((1,), 0.5) + 0.0 * params[0]

    rollout = jax.jit(build_queue_rollout(Countdown(), step, lambda p: jnp.zeros(()), slots, chunk))
    out, stats = jax.device_get(rollout(inputs, jnp.int32(100), jnp.int32(valid)))
    length = 1 + np.asarray(inputs.seeds, np.float64) % 23
    np.testing.assert_array_equal(out.lengths[:valid], length[:valid])
    assert not out.lengths[valid:].any() and not out.obs_count[valid:].any()
    assert int(stats.active_slot_steps) == int(length[:valid].sum())


def test_default_slots_rule():
    # A CPU: an eighth of the batch, at least 64, whole blocks of 16, never beyond the batch.
    assert default_slots(48) == 48
    assert default_slots(1000) == 128
    assert default_slots(100_000) == 12_512
    assert default_slots(1000, n_devices=4) == 256
    # An accelerator, whose loop step costs about the same for 1 or 10,000 slots, steps the
    # whole batch (lockstep) ...
    assert default_slots(24_000, platform="gpu") == 24_000
    assert default_slots(60_001, platform="gpu") == 60_016
    assert default_slots(60_000, n_devices=4, platform="gpu") == 60_032
    assert default_slots(7, platform="gpu") == 16
    # ... unless its memory holds fewer; then a queue over as many slots as fit.
    assert default_slots(60_000, platform="gpu", slot_bytes=10**6, memory_bytes=4 * 10**9) == 2000
    assert default_slots(1000, slot_bytes=10**6, memory_bytes=10**8) == 64
    assert round_slots(1) == 16 and round_slots(7, n_devices=2) == 32 and round_slots(33) == 48
    with pytest.raises(ValueError, match="episodes"):
        default_slots(0)
    with pytest.raises(ValueError, match="slots"):
        round_slots(0)


# ---------------------------------------------------------------------- the evaluator's queue

# Episodes that leave |p| > 2.4 diverge (NaN state), those that leave the arena [-2, 2]^2
# along an axis first terminate, and the steady ones run to the step limit.
MIXED_OPTIONS = {"nan_radius": 2.4}
RESULT_FIELDS = ("returns", "lengths", "diverged", "obs_sum", "obs_sumsq", "obs_count")


def test_evaluator_queue_equals_lockstep_for_any_slot_count():
    """S in {1, 7, E/3, E}: the same per-episode results, bit for bit.

    S is rounded up to whole blocks of 16 (1 and 7 run 16 slots), so every slot runs in the
    vectorised body of XLA:CPU's element-wise kernels, as every episode of the lockstep batch
    does; an episode's arithmetic is then the same in both programs and the comparison is
    exact (without the rounding, S = 1 or 7 would put slots in the scalar remainder loop,
    whose results differ by float32 ulps).
    """
    cfg = presets.paper("PointReach-v0", "split-mbeann", chunk_steps=10, env_options=MIXED_OPTIONS)
    rng = np.random.default_rng(0)
    e, max_steps = 96, 120
    genomes = [Genome.initial(6, 2, rng, std=float(rng.uniform(0.1, 3.0))) for _ in range(e)]
    batch = EvalBatch(
        population=transform(genomes, capacity=16),
        norm_mean=rng.normal(0.0, 0.1, (e, 6)).astype(np.float32),
        norm_std=rng.uniform(0.5, 2.0, (e, 6)).astype(np.float32),
        reset_seeds=rng.integers(0, 2**31, e).astype(np.uint32),
        record_mask=np.arange(e) % 2 == 0,
        input_clip=np.where(np.arange(e) % 3 == 0, np.inf, 5.0).astype(np.float32),
    )
    lock_ev = make_evaluator(cfg.eval_spec(slots=e))
    want = evaluate_batch(lock_ev, batch, max_steps)
    assert lock_ev.slots_for(e) is None and want.slots is None  # S >= E: the lockstep batch
    assert want.executed_steps == e * want.steps_run
    # Mixed endings: divergence, termination and truncation, at many different steps.
    assert 10 < want.diverged.sum() < e - 10
    assert (want.lengths == max_steps).sum() > 10 and want.lengths.min() < 20
    assert len(set(want.lengths.tolist())) > 20
    assert 0 < want.obs_count.sum() and not want.obs_count[~batch.record_mask].any()
    for asked, runs in ((1, 16), (7, 16), (e // 3, 32)):
        ev = make_evaluator(cfg.eval_spec(slots=asked))
        got = evaluate_batch(ev, batch, max_steps)
        assert got.slots == runs == ev.slots_for(e)
        for name in RESULT_FIELDS:
            np.testing.assert_array_equal(
                getattr(got, name), getattr(want, name), err_msg=f"slots={asked}: {name}"
            )
        # Only the refill granularity (< chunk per episode) and the final drain are idle.
        assert got.env_steps <= got.executed_steps < want.executed_steps
        assert got.executed_steps == got.steps_run * runs
        assert got.executed_steps - got.env_steps < e * 9 + runs * (10 + max_steps)
        assert ev.compiled_shapes() == [(16, e)]


def _run_config(**changes):
    return presets.paper(
        "PointReach-v0",
        "split-mbeann",
        population=6,
        generations=4,
        episode_steps=30,
        chunk_steps=10,
        calc_obstat_prob=0.5,
        checkpoint_every=2,
        **changes,
    )


def test_run_with_few_slots_equals_the_default_run_and_resumes(tmp_path):
    """3 trials x 6 = 18 episodes: 16 slots run a queue, the default (32) a lockstep batch."""
    queued, default = _run_config(slots=16), _run_config()
    assert get_evaluator(queued.eval_spec()).slots_for(18) == 16
    assert get_evaluator(default.eval_spec()).slots_for(18) is None
    assert queued.eval_spec().batch_key() == default.eval_spec().batch_key()
    full = run(queued, trials=3, seed=2, out=tmp_path / "full", progress=False)
    plain = run(default, trials=3, seed=2, progress=False)
    assert full.evolution_rows() == plain.evolution_rows()
    out = tmp_path / "interrupted"
    run(queued, trials=3, seed=2, out=out, stop_after=3, progress=False)
    resumed = resume(out, progress=False)
    assert resumed.evolution_rows() == full.evolution_rows()


def test_slots_setting_validation_keys_and_old_files():
    for bad in (0, -3, 2.5, True, "8"):
        with pytest.raises(ValueError, match="slots must be an integer >= 1"):
            EvalSpec("PointReach-v0", slots=bad)
        with pytest.raises(ValueError, match="slots must be an integer >= 1"):
            _run_config(slots=bad)
        with pytest.raises(ValueError, match="slots must be an integer >= 1"):
            es_config.OpenAIESConfig("PointReach-v0", pairs=2, generations=1, slots=bad)
    # The setting reaches the spec, the OpenAI-ES baseline copies it, JSON round-trips it.
    cfg = _run_config(slots=48)
    assert cfg.eval_spec().slots == 48
    assert Config.from_json(json.loads(json.dumps(cfg.to_json()))) == cfg
    es = es_config.from_mbeann_config(cfg)
    assert es.slots == 48 and es.eval_spec().slots == 48
    # Another S is another evaluator (other programs), but the same batch: results do not
    # depend on it. The native backend ignores it.
    spec = cfg.eval_spec(backend="mjx")
    assert spec.evaluator_key() != spec.replace(slots=None).evaluator_key()
    assert spec.batch_key() == spec.replace(slots=None).batch_key()
    native = EvalSpec("Hopper-v5", backend="mujoco", slots=64)
    assert native.evaluator_key() == native.replace(slots=None).evaluator_key()
    # The default on a CPU: a queue once the batch exceeds 64 episodes (an eighth of it, at
    # least 64), for tasks that can terminate early; lockstep for those that never do.
    toy = make_evaluator(_run_config().eval_spec())
    assert toy.slots_for(48) is None and toy.slots_for(96) == 64 and toy.slots_for(1000) == 128
    assert can_terminate(make_env("PointReach-v0")) and can_terminate(make_env("Hopper-v5"))
    assert not can_terminate(make_env("HalfCheetah-v5"))
    assert not can_terminate(make_env("Hopper-v5", terminate_when_unhealthy=False))
    cheetah = EvalSpec("HalfCheetah-v5", backend="mjx")
    assert make_evaluator(cheetah).slots_for(1000) is None
    assert make_evaluator(cheetah.replace(slots=100)).slots_for(1000) == 112
    # Older config.json files, written before the setting existed, load with the default.
    data = _run_config().to_json()
    del data["slots"]
    assert Config.from_json(data).slots is None
    es_data = es.to_json()
    del es_data["slots"]
    assert es_config.OpenAIESConfig.from_json(es_data).slots is None
