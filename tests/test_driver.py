"""The one generation loop (``mbeann_jax.runs.driver``): typed batches, joint evaluation, one
clock."""

from __future__ import annotations

import numpy as np
import pytest

from mbeann_jax import presets
from mbeann_jax.bridge.phenotype import concatenate_populations, pad_population, transform
from mbeann_jax.evaluation.spec import EvalSpec
from mbeann_jax.evaluation.types import EvalBatch, EvalResult
from mbeann_jax.genomes.genome import Genome
from mbeann_jax.genomes.mutation import MutationConfig, add_node


def _population(n, capacity=None, grow=0, seed=0):
    rng = np.random.default_rng(seed)
    genomes = []
    for _ in range(n):
        g = Genome.initial(3, 2, rng)
        for _ in range(grow):
            g = add_node(g, MutationConfig(p_node=1.0), rng)
        genomes.append(g)
    return transform(genomes, capacity)


def _batch(pop, seed0, clip):
    b = pop.bias.shape[0]
    return EvalBatch(
        pop,
        np.full((b, 3), 0.5, np.float32),
        np.ones((b, 3), np.float32),
        np.arange(seed0, seed0 + b, dtype=np.uint32),
        np.arange(b) % 2 == 0,
        np.full(b, clip, np.float32),
    )


def test_padding_a_population_equals_compiling_it_larger():
    small = _population(4, capacity=32, grow=3)
    big = _population(4, capacity=48, grow=3)
    padded = pad_population(small, 48)
    for name in ("weights", "bias", "hidden_mask"):
        np.testing.assert_array_equal(getattr(padded, name), np.asarray(getattr(big, name)))
    assert pad_population(small, 32) is small
    with pytest.raises(ValueError, match="cannot pad"):
        pad_population(big, 32)


def test_concatenated_batch_pads_to_the_largest_capacity_and_keeps_the_order():
    a = _batch(_population(3, capacity=32), 0, 5.0)
    b = _batch(_population(2, grow=20, seed=1), 100, np.inf)
    assert b.capacity > 32
    joint, slices = EvalBatch.concatenate([a, b])
    assert len(joint) == 5 and joint.capacity == b.capacity
    assert slices == [slice(0, 3), slice(3, 5)]
    np.testing.assert_array_equal(joint.reset_seeds, [0, 1, 2, 100, 101])
    np.testing.assert_array_equal(joint.input_clip, [5, 5, 5, np.inf, np.inf])
    np.testing.assert_array_equal(joint.record_mask, [True, False, True, True, False])
    np.testing.assert_array_equal(joint.population.weights[:3, :32, :32], a.population.weights)
    assert not joint.population.weights[:3, 32:].any()
    alone, only = EvalBatch.concatenate([a])
    assert alone is a and only == [slice(0, 3)]
    other = _batch(transform([Genome.initial(4, 2, np.random.default_rng(0))]), 0, 5.0)
    with pytest.raises(ValueError, match="one input/output size"):
        concatenate_populations([a.population, other.population])


def test_eval_spec_is_validated_and_keys_batches():
    spec = presets.paper("PointReach-v0", "split-mbeann").eval_spec()
    assert spec.obs_clip == 5.0 and spec.episode_steps == 100
    raw = presets.paper("PointReach-v0", "mbeann").eval_spec()
    assert raw.obs_clip is None  # MBEANN: raw observations
    # The clip goes per episode, so runs with and without normalization share a batch...
    assert spec.batch_key() == raw.batch_key() and spec.evaluator_key() != raw.evaluator_key()
    # ...but not runs of another episode length.
    assert spec.batch_key() != spec.replace(episode_steps=50).batch_key()
    for bad, match in (
        (dict(task="Nope-v0"), "unknown task"),
        (dict(backend="tpu"), "unknown backend"),
        (dict(episode_steps=0), "episode_steps must be an integer >= 1"),
        (dict(threads=0), "threads must be an integer >= 1 or None"),
        (dict(obs_clip=-1.0), "obs_clip must be > 0"),
        (dict(env_options=[]), "env_options must be a dict"),
    ):
        with pytest.raises(ValueError, match=match):
            spec.replace(**bad)
    assert isinstance(EvalSpec("Hopper-v5").env_options, dict)


def test_result_episodes_cut_the_per_episode_arrays():
    z = np.zeros((4, 2))
    res = EvalResult(np.arange(4.0), np.arange(4), np.zeros(4, bool), z, z, np.ones(4), 1.0, 2.0)
    part = res.episodes(slice(1, 3))
    np.testing.assert_array_equal(part.returns, [1.0, 2.0])
    assert part.obs_sum.shape == (2, 2) and part.eval_seconds == 2.0


def test_a_callback_sees_every_generation_and_may_stop_the_loop_resumably(tmp_path):
    from mbeann_jax.runs.evolution import run

    config = presets.paper(
        "PointReach-v0", "split-mbeann", population=6, generations=4, episode_steps=20
    )
    config = config.replace(chunk_steps=10, checkpoint_every=0)
    full = run(config, trials=2, seed=3, progress=False)
    seen = []

    def stop_after_two(gen):
        assert gen.index == 0 and len(gen.rows) == 2  # one run, a row per trial
        seen.append(gen.generation)
        return len(seen) == 2

    out = tmp_path / "run"
    part = run(config, trials=2, seed=3, out=out, progress=False, callback=stop_after_two)
    assert seen == [0, 1] and len(part) == 4
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["2"]
    resumed = run(config, trials=2, seed=3, out=out, resume=True, progress=False)
    assert resumed.evolution_rows() == full.evolution_rows()


def test_the_algorithms_import_neither_an_evaluator_nor_the_driver():
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from mbeann_jax import MBEANN, OpenAIES\n"
        "print(sorted(m for m in sys.modules if m.startswith('mbeann_jax.')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = eval(out.stdout)  # a list of module names
    assert "mbeann_jax.algorithms.mbeann" in loaded and "mbeann_jax.algorithms.openai_es" in loaded
    above = [m for m in loaded if m.startswith(("mbeann_jax.runs", "mbeann_jax.analysis"))]
    backends = [
        m for m in loaded if m in ("mbeann_jax.evaluation.mjx", "mbeann_jax.evaluation.native")
    ]
    assert above == [] and backends == []
