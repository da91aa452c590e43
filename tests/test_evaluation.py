"""Tests of the host network and the batched evaluator (on the toy task: no MJX compile)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbeann_jax import presets
from mbeann_jax.bridge import phenotype
from mbeann_jax.bridge.phenotype import HostNetwork, forward
from mbeann_jax.evaluation.registry import get_evaluator, make_evaluator
from mbeann_jax.evaluation.rollout import make_env
from mbeann_jax.evaluation.types import EvalBatch
from mbeann_jax.genomes.genome import Genome

MAX_STEPS = 40


# The same evaluator settings (and batch shapes) as tests/test_evolution.py, so that the
# cached evaluator's compiled programs are shared within a pytest session.
DIVERGE_OPTIONS = {"nan_radius": 0.45, "arena": 100.0}


@pytest.fixture(scope="module")
def config():
    return presets.paper("PointReach-v0", "split-mbeann", chunk_steps=10)


@pytest.fixture(scope="module")
def evaluator(config):
    # A fresh evaluator (not the process-wide cache): its compile counts start at zero, whatever
    # other test modules compiled before.
    return make_evaluator(config.eval_spec())


def _inputs(b, rng, d=6):
    mean = rng.normal(size=(b, d)).astype(np.float32) * 0.3
    std = rng.uniform(0.5, 2.0, size=(b, d)).astype(np.float32)
    return mean, std


def test_host_network_equals_device_forward(grown_toy_genomes):
    genomes = grown_toy_genomes
    assert max(g.n_hidden for g in genomes) >= 3  # recurrent hidden structure is exercised
    pop = phenotype.transform(genomes)
    host = HostNetwork(pop)
    step = jax.jit(jax.vmap(forward))
    state = jnp.zeros((len(genomes), pop.capacity), jnp.float32)
    values = host.initial_values()
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = rng.normal(size=(len(genomes), 6)).astype(np.float32)
        state, y_dev = step(pop, state, jnp.asarray(x))
        values, y_host = host.step(values, x)
        np.testing.assert_allclose(y_host, np.asarray(y_dev), atol=2e-5)
        np.testing.assert_allclose(values, np.asarray(state), atol=2e-5)
    assert np.all(host.initial_values() == 0)


def test_forward_is_padding_invariant(grown_toy_genomes):
    genomes = grown_toy_genomes
    small = phenotype.transform(genomes)
    large = phenotype.transform(genomes, capacity=small.capacity + 16)
    step = jax.jit(jax.vmap(forward))
    n, big = small.capacity, large.capacity
    s_small, s_large = jnp.zeros((len(genomes), n)), jnp.zeros((len(genomes), big))
    rng = np.random.default_rng(2)
    for _ in range(15):
        x = jnp.asarray(rng.normal(size=(len(genomes), 6)), jnp.float32)
        s_small, y_small = step(small, s_small, x)
        s_large, y_large = step(large, s_large, x)
        # Bitwise the same at another capacity: padding contributes exact zeros.
        np.testing.assert_array_equal(np.asarray(y_small), np.asarray(y_large))
        np.testing.assert_array_equal(np.asarray(s_small), np.asarray(s_large)[:, :n])


def test_evaluation_is_padding_and_batch_invariant_and_compiles_once_per_shape(
    evaluator, grown_toy_genomes
):
    genomes = grown_toy_genomes
    b = len(genomes)
    rng = np.random.default_rng(3)
    mean, std = _inputs(b, rng)
    seeds = rng.integers(0, 2**32, size=b, dtype=np.uint32)
    rec = np.ones(b, bool)
    small = phenotype.transform(genomes)
    n0 = evaluator.n_compiles
    r1 = evaluator.evaluate(EvalBatch(small, mean, std, seeds, rec), MAX_STEPS)
    n1 = evaluator.n_compiles
    assert r1.compiled and n1 > n0 and r1.compile_seconds > 0
    # A different population of the same (capacity, batch): no compile.
    other = phenotype.transform(genomes[::-1])
    flipped = EvalBatch(other, mean[::-1], std[::-1], seeds[::-1], rec)
    r_other = evaluator.evaluate(flipped, MAX_STEPS)
    assert not r_other.compiled and r_other.compile_seconds == 0.0
    assert evaluator.n_compiles == n1
    np.testing.assert_array_equal(r_other.returns, r1.returns[::-1])
    # Larger capacity bucket: one compile (the rollout; the reset is per batch size only),
    # and bitwise identical results.
    large = phenotype.transform(genomes, capacity=small.capacity + 16)
    r2 = evaluator.evaluate(EvalBatch(large, mean, std, seeds, rec), MAX_STEPS)
    assert evaluator.n_compiles == n1 + 1
    assert (large.capacity, evaluator.padded_batch(b)) in evaluator.compiled_shapes()
    for name in ("returns", "lengths", "diverged", "obs_sum", "obs_sumsq", "obs_count"):
        np.testing.assert_array_equal(getattr(r1, name), getattr(r2, name), err_msg=name)


def _reference_rollout(config, genomes, mean, std, seeds, record, max_steps):
    """Step-by-step loop with the same device functions; statistics in numpy float64."""
    env = make_env(config.task, **config.env_kwargs())
    pop = phenotype.transform(genomes)
    net_step = jax.jit(jax.vmap(forward))
    env_step = jax.jit(jax.vmap(env.step))
    state = jax.jit(jax.vmap(env.reset))(jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds)))
    b = len(genomes)
    net = jnp.zeros((b, pop.capacity))
    alive = np.ones(b, bool)
    ret = np.zeros(b)
    length = np.zeros(b, int)
    osum, osq, ocount = np.zeros((b, 6)), np.zeros((b, 6)), np.zeros(b)
    for _ in range(max_steps):
        obs = np.asarray(state.obs, np.float64)
        x = np.clip((np.asarray(state.obs) - mean) / std, -5, 5).astype(np.float32)
        net, y = net_step(pop, net, jnp.asarray(x))
        state = env_step(state, 2.0 * y - 1.0)
        rec = alive & record
        osum[rec] += obs[rec]
        osq[rec] += obs[rec] ** 2
        ocount[rec] += 1
        ret[alive] += np.asarray(state.reward)[alive]
        length[alive] += 1
        alive &= np.asarray(state.done) == 0
    return ret, length, osum, osq, ocount


def test_statistics_and_returns_equal_numpy_reference(config, evaluator, grown_toy_genomes):
    genomes = grown_toy_genomes
    b = len(genomes)
    rng = np.random.default_rng(4)
    mean, std = _inputs(b, rng)
    seeds = rng.integers(0, 2**32, size=b, dtype=np.uint32)
    record = rng.random(b) < 0.5
    assert 0 < record.sum() < b
    batch = EvalBatch(phenotype.transform(genomes), mean, std, seeds, record)
    res = evaluator.evaluate(batch, MAX_STEPS)
    ret, length, osum, osq, ocount = _reference_rollout(
        config, genomes, mean, std, seeds, record, MAX_STEPS
    )
    assert np.any(length < MAX_STEPS) and np.any(length == MAX_STEPS)  # terminations happen
    np.testing.assert_array_equal(res.lengths, length)
    np.testing.assert_allclose(res.returns, ret, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(res.obs_count, ocount)
    np.testing.assert_allclose(res.obs_sum, osum, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(res.obs_sumsq, osq, rtol=1e-5, atol=1e-4)
    assert np.all(res.obs_sum[~record] == 0) and np.all(res.obs_count[~record] == 0)
    assert res.env_steps == int(length.sum())


def _runaway_genomes(n):
    """Genomes whose outputs saturate (biases +-1): the point runs off at full speed."""
    rng = np.random.default_rng(0)
    out = []
    for _ in range(n):
        g = Genome.initial(6, 2, rng)
        g.node_bias[6:] = rng.choice([-1.0, 1.0], size=2)
        out.append(g)
    return out


def test_divergent_episodes_are_flagged_and_the_loop_exits_early(config):
    cfg = config.replace(env_options=DIVERGE_OPTIONS)
    ev = get_evaluator(cfg.eval_spec())
    genomes = _runaway_genomes(8)
    b = len(genomes)
    max_steps = 200
    unit = (np.zeros(6), np.ones(6))
    batch = EvalBatch.of(phenotype.transform(genomes), np.arange(b), unit, np.ones(b, bool))
    res = ev.evaluate(batch, max_steps)
    assert res.diverged.all()
    assert np.all(np.isfinite(res.returns))  # the diverging step's NaN reward is not added
    assert np.all(np.isfinite(res.obs_sum)) and np.all(np.isfinite(res.obs_sumsq))
    np.testing.assert_array_equal(res.obs_count, res.lengths)  # NaN observations never enter
    # Every episode ended early, so the chunked loop stopped after the last one ended.
    assert res.lengths.max() < 20
    assert res.steps_run == cfg.chunk_steps * int(np.ceil(res.lengths.max() / cfg.chunk_steps))
    assert res.steps_run < max_steps


def test_bad_backend_and_shapes(config, evaluator, grown_toy_genomes):
    with pytest.raises(ValueError, match="unknown backend"):
        make_evaluator(config.eval_spec(backend="tpu"))
    pop = phenotype.transform(grown_toy_genomes)
    b = len(grown_toy_genomes)
    seeds, record = np.zeros(b, np.uint32), np.ones(b, bool)
    with pytest.raises(ValueError, match="norm_mean must have shape"):
        evaluator.evaluate(EvalBatch(pop, np.zeros((b, 5)), np.ones((b, 6)), seeds, record), 5)
    with pytest.raises(ValueError, match="norm_std must be positive"):
        evaluator.evaluate(EvalBatch(pop, np.zeros((b, 6)), np.zeros((b, 6)), seeds, record), 5)
    with pytest.raises(ValueError, match="max_steps must be >= 1"):
        evaluator.evaluate(EvalBatch.of(pop, seeds), 0)
    wrong = phenotype.transform(_wrong_size_genomes())
    with pytest.raises(ValueError, match="inputs"):
        evaluator.evaluate(EvalBatch.of(wrong, np.zeros(1)), 5)


def _wrong_size_genomes():
    return [Genome.initial(3, 2, np.random.default_rng(0))]


def test_per_episode_input_clip_equals_each_evaluators_default(evaluator, grown_toy_genomes):
    """Clipped (normalized) and unclipped (MBEANN) episodes share a batch exactly."""
    genomes = grown_toy_genomes
    b = len(genomes)
    rng = np.random.default_rng(5)
    mean = rng.normal(size=(b, 6)).astype(np.float32) * 0.3
    std = np.full((b, 6), 0.05, np.float32)  # inputs far outside [-5, 5]
    seeds = rng.integers(0, 2**32, size=b, dtype=np.uint32)
    rec = np.ones(b, bool)
    pop = phenotype.transform(genomes)
    raw_config = presets.paper("PointReach-v0", "mbeann", chunk_steps=10)
    raw = get_evaluator(raw_config.eval_spec())
    assert raw.obs_clip is None and evaluator.obs_clip == 5.0
    clips = np.where(np.arange(b) % 2 == 0, 5.0, np.inf)
    batch = EvalBatch(pop, mean, std, seeds, rec)
    mixed = evaluator.evaluate(EvalBatch(pop, mean, std, seeds, rec, clips), MAX_STEPS)
    a = evaluator.evaluate(batch, MAX_STEPS)
    c = raw.evaluate(batch, MAX_STEPS)
    assert not np.array_equal(a.returns, c.returns)  # the clip matters here
    even = np.arange(b) % 2 == 0
    for name in ("returns", "lengths", "obs_sum"):
        got = getattr(mixed, name)
        np.testing.assert_array_equal(got[even], getattr(a, name)[even], err_msg=name)
        np.testing.assert_array_equal(got[~even], getattr(c, name)[~even], err_msg=name)
    with pytest.raises(ValueError, match="input_clip must have shape"):
        evaluator.evaluate(EvalBatch(pop, mean, std, seeds, rec, clips[:-1]), 5)
    with pytest.raises(ValueError, match="must be > 0"):
        evaluator.evaluate(EvalBatch(pop, mean, std, seeds, rec, -clips), 5)


def test_batch_defaults_and_joint_batches(grown_toy_genomes):
    pop = phenotype.transform(grown_toy_genomes)
    b = len(grown_toy_genomes)
    raw = EvalBatch.of(pop, np.arange(b))  # no normalizer: the raw observations, unclipped
    assert (
        np.all(raw.norm_mean == 0) and np.all(raw.norm_std == 1) and raw.norm_mean.shape == (b, 6)
    )
    assert np.all(np.isinf(raw.input_clip)) and not raw.record_mask.any()
    normalized = EvalBatch.of(pop, np.arange(b), (np.full(6, 0.5), np.full(6, 2.0)))
    assert normalized.input_clip is None  # the evaluator's obs_clip
    np.testing.assert_array_equal(normalized.norm_std[-1], np.full(6, 2.0))
    joint, slices = EvalBatch.concatenate([raw, raw])
    assert len(joint) == 2 * b and slices == [slice(0, b), slice(b, 2 * b)]
    with pytest.raises(ValueError, match="give their own input_clip"):
        EvalBatch.concatenate([raw, normalized])
