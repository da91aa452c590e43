"""Tests of the OpenAI-ES baseline: fitness shaping, the strategy, the network mapping, a run,
checkpoints and resume."""

from __future__ import annotations

import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mbeann_jax import presets
from mbeann_jax.algorithms import es_strategy as strategy
from mbeann_jax.algorithms import fixed_topology as ft
from mbeann_jax.bridge.phenotype import transform
from mbeann_jax.formats import checkpoint as ckpt
from mbeann_jax.formats.history_io import HISTORY_COLUMNS, load_champion, load_run
from mbeann_jax.genomes.genome import Genome
from mbeann_jax.runs.es_run import run_openai_es
from mbeann_jax.runs.evolution import TIMING_COLUMNS, resume, run
from mbeann_jax.runs.run_dir import RUN_FORMAT, RunSpec, env_steps_of_run, run_status
from mbeann_jax.settings import es_config

TASK = "PointReach-v0"


def numpy_centered_ranks(x: np.ndarray) -> np.ndarray:
    """The evolution-strategies-starter's ``compute_centered_ranks`` (distinct values)."""
    flat = x.ravel()
    ranks = np.empty(flat.size, dtype=np.float64)
    ranks[flat.argsort()] = np.arange(flat.size)
    return (ranks.reshape(x.shape) / (x.size - 1) - 0.5).astype(np.float32)


# ---------------------------------------------------------------------- fitness shaping


def test_centered_ranks_match_numpy_reference():
    rng = np.random.default_rng(0)
    for size in (2, 7, 64):
        x = rng.normal(size=size) * 100.0
        got = np.asarray(strategy.centered_ranks(jnp.asarray(x)))
        np.testing.assert_allclose(got, numpy_centered_ranks(x), atol=1e-7)
        assert got.min() == -0.5 and got.max() == 0.5
    # Non-finite fitness ranks lowest; ties give a permutation of the same rank values.
    got = np.asarray(strategy.centered_ranks(jnp.array([1.0, jnp.nan, -jnp.inf, 2.0, 2.0])))
    assert got[3:].max() == 0.5 and got[0] == 0.0 and set(got[1:3]) == {-0.5, -0.25}
    with pytest.raises(ValueError, match="at least 2"):
        strategy.centered_ranks(jnp.zeros(1))


# ---------------------------------------------------------------------- the strategy


def quadratic(x: jax.Array, target: jax.Array) -> jax.Array:
    return -jnp.sum((x - target) ** 2, axis=-1)


def test_antithetic_gradient_points_uphill_on_a_quadratic():
    dim = 10
    target = jnp.linspace(-1.0, 1.0, dim)
    theta = jnp.asarray(np.random.default_rng(4).normal(size=dim), jnp.float32)
    es = strategy.openai_es(pairs=500, sigma=0.02)

    @jax.jit
    def estimate(key):
        noise, cand = es.ask(es.init(theta), key)
        fitness = quadratic(cand, target)
        swapped = fitness.reshape(-1, 2)[:, ::-1].reshape(-1)
        g = strategy.antithetic_gradient(noise, fitness)
        return noise, cand, g, strategy.antithetic_gradient(noise, swapped)

    noise, cand, g, g_swapped = estimate(jax.random.PRNGKey(1))
    # ask: interleaved antithetic pairs around theta.
    assert noise.shape == (500, dim) and cand.shape == (1000, dim)
    np.testing.assert_allclose(cand[0::2] - theta, 0.02 * noise, atol=1e-6)
    np.testing.assert_allclose(cand[1::2] - theta, -0.02 * noise, atol=1e-6)
    true = 2.0 * (target - theta)  # gradient of the fitness
    cosine = float(g @ true / (jnp.linalg.norm(g) * jnp.linalg.norm(true)))
    assert cosine > 0.8
    # Swapping the members of every pair reverses the estimate.
    np.testing.assert_allclose(g_swapped, -g, atol=1e-6)


def test_es_solves_a_quadratic_and_l2_decay_acts_alone():
    dim = 10
    target = jnp.asarray(np.random.default_rng(2).uniform(-1, 1, dim), jnp.float32)
    es = strategy.openai_es(pairs=20, sigma=0.05, learning_rate=0.05, l2_coeff=0.0)

    def generation(state, key):
        noise, cand = es.ask(state, key)
        state, _ = es.tell(state, noise, quadratic(cand, target))
        return state, None

    state = es.init(jnp.zeros(dim))
    start = float(jnp.linalg.norm(state.params - target))
    keys = jax.random.split(jax.random.PRNGKey(3), 300)
    state, _ = jax.jit(lambda s, k: jax.lax.scan(generation, s, k))(state, keys)
    assert int(state.generation) == 300
    assert float(jnp.linalg.norm(state.params - target)) < 0.1 * start

    # Zero noise: no fitness signal, the loss gradient is l2_coeff * theta alone, and Adam's
    # first step moves every parameter by lr against its sign.
    es = strategy.openai_es(pairs=4, l2_coeff=0.5, learning_rate=0.1)
    state, info = jax.jit(es.tell)(es.init(jnp.full(3, 2.0)), jnp.zeros((4, 3)), jnp.arange(8.0))
    assert float(info["grad_norm"]) == 0.0
    np.testing.assert_allclose(state.params, 1.9, atol=1e-4)


@pytest.mark.parametrize("l2_coeff", [0.005, 0.0])
def test_the_optax_l2_step_equals_the_hand_written_gradient_bit_for_bit(l2_coeff):
    """``add_decayed_weights`` chained before Adam is the former update: Adam on
    ``-g + l2_coeff * theta`` (written out here), the same bits over several generations."""
    es = strategy.openai_es(pairs=6, sigma=0.05, learning_rate=0.05, l2_coeff=l2_coeff)
    adam = optax.adam(0.05, b1=0.9, b2=0.999, eps=1e-8)

    def former_tell(params, adam_state, noise, fitness):
        grad = -strategy.antithetic_gradient(noise, fitness) + l2_coeff * params
        updates, adam_state = adam.update(grad, adam_state, params)
        return optax.apply_updates(params, updates), adam_state

    init = jnp.asarray(np.random.default_rng(4).normal(0, 1, 9), jnp.float32)
    state = es.init(init)
    params, adam_state = init, adam.init(init)
    tell, former = jax.jit(es.tell), jax.jit(former_tell)
    for key in jax.random.split(jax.random.PRNGKey(7), 5):
        noise, cand = es.ask(state, key)
        fitness = -jnp.sum(cand**2, axis=-1)
        state, _ = tell(state, noise, fitness)
        params, adam_state = former(params, adam_state, noise, fitness)
        np.testing.assert_array_equal(state.params, params)
        for mine, theirs in zip(
            jax.tree_util.tree_leaves(state.opt_state),
            jax.tree_util.tree_leaves(adam_state),
            strict=True,
        ):
            np.testing.assert_array_equal(mine, theirs)
    assert not np.array_equal(state.params, init)


def test_strategy_rejects_bad_settings():
    with pytest.raises(ValueError, match="pairs"):
        strategy.openai_es(pairs=0)
    with pytest.raises(ValueError, match="sigma"):
        strategy.openai_es(pairs=2, sigma=0.0)
    es = strategy.openai_es(pairs=2)
    state = es.init(jnp.zeros(3))
    with pytest.raises(ValueError, match="fitness"):
        es.tell(state, jnp.zeros((2, 3)), jnp.zeros(3))


# ---------------------------------------------------------------------- the network


@pytest.mark.parametrize("n_hidden", [0, 5])
def test_params_to_population_equals_compiled_genome(n_hidden):
    top = ft.FixedTopology(6, 2, n_hidden)
    assert top.n_params == 6 * 2 + 6 * n_hidden + n_hidden * 2 + 2 + n_hidden
    rng = np.random.default_rng(n_hidden)
    params = rng.normal(size=(4, top.n_params)).astype(np.float32)
    genomes = [ft.params_to_genome(top, p) for p in params]
    for g in genomes:
        g.validate()
        assert (g.n_hidden, g.n_links, g.n_operons) == (n_hidden, top.n_links, top.n_operons)
        assert Genome.from_json(json.loads(json.dumps(g.to_json()))).equals(g)
    for capacity in (None, 48):
        ref = transform(genomes, capacity=capacity)
        pop = jax.jit(ft.params_to_population, static_argnums=(0, 2))(top, params, capacity)
        assert (pop.n_inputs, pop.n_outputs, pop.capacity) == (6, 2, ref.capacity)
        for field in ("weights", "bias", "hidden_mask"):
            got, want = np.asarray(getattr(pop, field)), getattr(ref, field)
            assert got.dtype == want.dtype and got.shape == want.shape
            np.testing.assert_array_equal(got, want)
    # A (K, M, D) batch maps to batch shape (K, M).
    assert ft.params_to_population(top, params.reshape(2, 2, -1)).batch_shape == (2, 2)
    with pytest.raises(ValueError, match="shape"):
        ft.params_to_population(top, params[:, :-1])


def test_init_params_layout():
    top = ft.FixedTopology(17, 6, 8)
    assert (top.n_links, top.n_params) == (286, 300)
    p = ft.init_params(top, np.random.default_rng(0), hidden_init_scale=0.5)
    w_ih = p[102:238].reshape(17, 8)
    np.testing.assert_allclose(np.linalg.norm(w_ih, axis=0), 0.5, rtol=1e-5)
    assert np.all(p[-8:] == 0) and np.abs(p[:102]).max() < 0.1


# ---------------------------------------------------------------------- a run on the toy task


def matrix(history, name):
    """One history column as a (K, G) array, trial-major (NaN where a trial has no row)."""
    k = 1 + max(int(r["trial"]) for r in history.rows)
    g = 1 + max(int(r["generation"]) for r in history.rows)
    out = np.full((k, g), np.nan)
    for r in history.rows:
        out[int(r["trial"]), int(r["generation"])] = r[name]
    return out


class Last:
    """A callback keeping the state and the generations it was called for."""

    def __init__(self):
        self.state, self.generations = None, []

    def __call__(self, g):
        self.state = g.state
        self.generations.append(g.generation)


def es(config, trials=2, seed=5, out=None, **options):
    """``run`` of an OpenAI-ES config: the history and the last state it reached."""
    last = Last()
    history = run(config, trials, seed, out, progress=False, callback=last, **options)
    return history, last


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    """Two trials of 20 generations on PointReach-v0 (16 pairs), written to a run dir."""
    # Larger steps than Salimans et al.'s (0.01, 0.02): the toy task needs big weights.
    config = es_config.preset(
        TASK, generations=20, learning_rate=0.05, sigma=0.05, calc_obstat_prob=0.1
    )
    out = tmp_path_factory.mktemp("es") / "openai-es"
    history, last = es(config, out=out)
    return config, out, history, last.state


def test_run_improves_fitness_on_the_toy_task(toy_run):
    config, _, history, _ = toy_run
    assert config.pairs == 16 and config.episodes_per_generation == 33
    mean = matrix(history, "mean")
    assert mean.shape == (2, 20)
    first, last = mean[:, :3].mean(), mean[:, -3:].mean()
    assert last > first + 5.0, (first, last)
    assert np.all(np.isfinite(history.column("center")))
    assert np.all(matrix(history, "best_ever")[:, -1] >= matrix(history, "best").max(axis=1))


def test_a_hand_written_init_ask_tell_loop_equals_the_run(toy_run):
    import pickle

    from mbeann_jax.algorithms.openai_es import OpenAIES
    from mbeann_jax.evaluation.registry import get_evaluator
    from mbeann_jax.evaluation.types import evaluate_batch

    config, _, history, final = toy_run
    ev = get_evaluator(config.eval_spec())
    state = OpenAIES.init(config, 5, sizes=(ev.observation_size, ev.action_size), trials=2)
    rows = []
    while not state.done:
        before = pickle.dumps((state.rngs, state.stats, state.env_steps_total))
        es_before = jax.tree_util.tree_map(np.asarray, (state.es, state.keys))
        result = evaluate_batch(ev, OpenAIES.ask(state), config.episode_steps)
        told, metrics = OpenAIES.tell(state, result)
        # Neither ask nor tell changed the state they were given.
        assert pickle.dumps((state.rngs, state.stats, state.env_steps_total)) == before
        jax.tree_util.tree_map(np.testing.assert_array_equal, (state.es, state.keys), es_before)
        for row, champion in zip(metrics.rows, metrics.champions, strict=True):
            assert champion.fitness == row["best"] and champion.trial == row["trial"]
        rows += metrics.rows
        state = told
    drop = {"best_ever", "capacity", *TIMING_COLUMNS} - {"env_steps_executed"}
    expected = [{k: v for k, v in r.items() if k not in drop} for r in history.rows]
    assert rows == expected
    np.testing.assert_array_equal(np.asarray(state.es.params), np.asarray(final.es.params))


def test_run_directory_is_readable(toy_run):
    config, out, history, final = toy_run
    run_data = load_run(out)
    assert (run_data.task, run_data.algorithm) == (TASK, "openai-es")
    assert run_data.config["trials"] == 2 and run_data.config["network"]["n_params"] == 86
    assert run_data.config["format"] == RUN_FORMAT
    assert run_data.config["algorithm"] == "openai-es"
    assert es_config.OpenAIESConfig.from_json(run_data.config["config"]) == config.resolved()
    h = run_data.history
    assert list(h) == [*HISTORY_COLUMNS, "center", "env_steps_total"]
    assert len(h["generation"]) == 40
    np.testing.assert_array_equal(h["best_links"], 76)
    np.testing.assert_array_equal(h["best_hidden"], 8)
    for k in range(2):
        steps = h["env_steps"][h["trial"] == k]  # per generation, every episode counted
        assert np.all(steps >= 33) and np.all(steps <= 33 * config.episode_steps)
        np.testing.assert_array_equal(np.cumsum(steps), h["env_steps_total"][h["trial"] == k])
    np.testing.assert_array_equal(h["n_diverged"], 0)
    np.testing.assert_array_equal(
        h["best_ever"],
        np.maximum.accumulate(matrix(history, "best"), 1).T.ravel(),  # generation-major rows
    )
    np.testing.assert_allclose(h["best"], [r["best"] for r in history.rows])

    champ = load_champion(out / "champions" / "trial01_best.json")
    assert champ["algorithm"] == "openai-es" and champ["normalizer"] is not None
    assert champ["obs_clip"] == config.obs_clip
    assert champ["fitness"] == pytest.approx(matrix(history, "best_ever")[1, -1])
    assert (out / "champions" / "trial00_gen0019.json").exists()
    final_center = load_champion(out / "champions" / "trial00_final_center.json")
    assert final_center["fitness"] is None
    n_links = final.topology.n_links
    np.testing.assert_allclose(
        final_center["genome"].link_weight, np.asarray(final.es.params)[0][:n_links], atol=1e-7
    )
    assert env_steps_of_run(out, "max") == int(h["env_steps_total"].max())


def test_run_status(toy_run, tmp_path):
    config, out, _, _ = toy_run
    assert run_status(out, RunSpec(config, 2, 5)) == "complete"
    with pytest.raises(ValueError, match="seed"):
        run_status(out, RunSpec(config, 2, 6))
    with pytest.raises(ValueError, match="generations"):
        run_status(out, RunSpec(config.replace(generations=21), 2, 5))
    assert run_status(tmp_path / "nothing", RunSpec(config, 2, 5)) == "new"
    cut = tmp_path / "cut"
    shutil.copytree(out, cut)
    lines = (cut / "history.csv").read_text().splitlines()
    (cut / "history.csv").write_text("\n".join(lines[:-1]) + "\n")  # trial 1's last row lost
    assert run_status(cut, RunSpec(config, 2, 5)) == "partial"


def test_budget_stops_each_trial_after_crossing_it(toy_run):
    config, _, history, _ = toy_run
    steps = matrix(history, "env_steps_total")
    budget = int(steps[1, 4]) - 1  # trial 1 crosses it in generation 4, trial 0 later or sooner
    again, _ = es(config, env_step_budget=budget)
    for k in range(2):
        rows = [r for r in again.rows if r["trial"] == k]
        last = int(np.argmax(steps[k] >= budget))  # the generation that crosses the budget
        assert [r["generation"] for r in rows] == list(range(last + 1))
        # Deterministic: the same seed reproduces the unbudgeted run row for row.
        np.testing.assert_array_equal(
            [r["best"] for r in rows], matrix(history, "best")[k, : last + 1]
        )
    assert [r["generation"] for r in again.rows if r["trial"] == 1][-1] == 4
    # A trial past its budget is no longer updated: its final parameters and normalizer are
    # those after its last recorded generation, while the other trial runs on.
    budget = int(steps[:, 3].max())  # one trial crosses it in generation 3, the other later
    _, early = es(config, env_step_budget=budget)
    lasts = [int(np.argmax(steps[k] >= budget)) for k in range(2)]
    first = int(np.argmin(lasts))
    assert lasts[first] == 3 < lasts[1 - first]
    _, stopped = es(config.replace(generations=4))
    early_params, stopped_params = (np.asarray(x.state.es.params) for x in (early, stopped))
    np.testing.assert_array_equal(early_params[first], stopped_params[first])
    assert early.state.stats[first].count == stopped.state.stats[first].count
    assert not np.array_equal(early_params[1 - first], stopped_params[1 - first])
    with pytest.raises(ValueError, match="env_step_budget is an OpenAI-ES"):
        run(presets.paper(TASK, "mbeann"), env_step_budget=10)


def test_trial_k_equals_a_single_trial_run_with_seed_plus_k(toy_run):
    config, _, history, _ = toy_run
    single, _ = es(config.replace(generations=4), trials=1, seed=6)
    for g, row in enumerate(single.rows):
        assert row["seed"] == 6 and row["env_steps"] == matrix(history, "env_steps")[1, g]
        assert row["env_steps_total"] == matrix(history, "env_steps_total")[1, g]
        assert row["best"] == pytest.approx(matrix(history, "best")[1, g], abs=1e-4)
        assert row["center"] == pytest.approx(matrix(history, "center")[1, g], abs=1e-4)


# ---------------------------------------------------------------------- checkpoints and resume


def _csv_rows(path):
    """history.csv's rows as strings, timing columns left out."""
    import csv

    with open(path) as f:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(f)]


def _json(path):
    return json.loads(path.read_text())


def _evolution(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def test_interrupted_then_resumed_equals_uninterrupted(toy_run, tmp_path, capsys):
    config, full_dir, full, final = toy_run
    # The uninterrupted run checkpointed with the default interval: after 10 and 20 gens.
    assert sorted(p.name for p in (full_dir / "checkpoints").iterdir()) == ["10", "20"]
    out = tmp_path / "interrupted"
    every4 = config.replace(checkpoint_every=4)
    part, _ = es(every4, out=out, stop_after=7)
    # Crash after generation 6 (checkpoint at 4): rows 0..6 written, no final files.
    assert [r["generation"] for r in part.rows[::2]] == list(range(7))
    assert len(_csv_rows(out / "history.csv")) == 14
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["4"]
    assert not (out / "champions" / "trial00_final_center.json").exists()
    assert run_status(out, RunSpec(config, 2, 5)) == "partial"
    assert ckpt.latest_step(out / "checkpoints") == 4
    # A new run into it is refused: its checkpoints are never deleted.
    with pytest.raises(ValueError, match="already holds a run; resume it"):
        es(every4, out=out)
    assert ckpt.latest_step(out / "checkpoints") == 4

    last = Last()
    resumed = resume(out, callback=last, progress=False)
    assert last.generations == list(range(4, 20))  # continued, not restarted
    assert capsys.readouterr().out == ""
    assert _evolution(resumed.rows) == _evolution(full.rows)
    assert _csv_rows(out / "history.csv") == _csv_rows(full_dir / "history.csv")
    for name in (
        "trial00_best.json",
        "trial01_best.json",
        "trial00_gen0005.json",
        "trial01_gen0019.json",
        "trial00_final_center.json",
        "trial01_final_center.json",
    ):
        assert _json(out / "champions" / name) == _json(full_dir / "champions" / name), name
    np.testing.assert_array_equal(np.asarray(last.state.es.params), np.asarray(final.es.params))
    np.testing.assert_array_equal(last.state.stats[1].sum, final.stats[1].sum)
    assert run_status(out, RunSpec(config, 2, 5)) == "complete"
    # A finished run resumes to itself without running a generation; a best-ever file
    # damaged after the last checkpoint, and missing final files, are written again.
    (out / "champions" / "trial00_best.json").write_text(json.dumps({"stale": True}))
    for k in range(2):
        (out / "champions" / f"trial{k:02d}_final_center.json").unlink()
    last = Last()
    again = resume(out, callback=last, progress=False)
    assert last.generations == [] and len(again.rows) == 40
    for name in ("trial00_best.json", "trial01_final_center.json"):
        assert _json(out / "champions" / name) == _json(full_dir / "champions" / name), name
    assert _csv_rows(out / "history.csv") == _csv_rows(full_dir / "history.csv")


def test_time_limit_stops_with_a_checkpoint_and_resumes_exactly(toy_run, tmp_path, caplog):
    config, full_dir, _, final = toy_run
    out = tmp_path / "limited"
    # A limit shorter than any generation: the first runs, then the run checkpoints and stops.
    part, _ = es(config, out=out, time_limit=1e-9)
    assert len(part.rows) == 2
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warned) == 1 and warned[0].startswith("time limit: stopping")
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["1"]
    assert run_status(out, RunSpec(config, 2, 5)) == "partial"
    last = Last()
    resume(out, callback=last, progress=False)
    assert _csv_rows(out / "history.csv") == _csv_rows(full_dir / "history.csv")
    np.testing.assert_array_equal(np.asarray(last.state.es.params), np.asarray(final.es.params))
    with pytest.raises(ValueError, match="time_limit must be > 0"):
        es(config, time_limit=0)


def test_budget_run_resumes_its_env_step_counters(toy_run, tmp_path):
    config, _, full, _ = toy_run
    steps = matrix(full, "env_steps_total")
    budget = int(steps[1, 4]) - 1  # as in test_budget_stops_each_trial_after_crossing_it
    last = [int(np.argmax(steps[k] >= budget)) for k in range(2)]
    out = tmp_path / "budget"
    every2 = config.replace(checkpoint_every=2)
    es(every2, out=out, env_step_budget=budget, stop_after=3)
    assert run_status(out, RunSpec(config, 2, 5, budget)) == "partial"
    assert len(list((out / "checkpoints").iterdir())) == 1  # step 2 (none at stop_after)
    # keep_checkpoints is no part of the run's identity: the resumed call keeps just the newest.
    resumed, _ = es(
        every2.replace(keep_checkpoints=1), out=out, env_step_budget=budget, resume=True
    )
    assert [p.name for p in (out / "checkpoints").iterdir()] == [str(max(last) + 1)]
    want = [r for r in full.rows if r["generation"] <= last[r["trial"]]]
    assert _evolution(resumed.rows) == _evolution(want)
    assert run_status(out, RunSpec(config, 2, 5, budget)) == "complete"


def test_resume_without_checkpoint_is_refused_as_mbeanns(toy_run, tmp_path):
    config, full_dir, _, _ = toy_run
    short = config.replace(generations=3, checkpoint_every=0)
    out = tmp_path / "early"
    # checkpoint_every=0: only after the last generation, so the interrupted run has none.
    es(short, out=out, stop_after=1)
    assert not (out / "checkpoints").exists()
    assert run_status(out, RunSpec(short, 2, 5)) == "partial"
    before = _csv_rows(out / "history.csv")
    with pytest.raises(ckpt.CheckpointError, match="no complete checkpoint.*--from-generation 0"):
        resume(out, progress=False)
    assert _csv_rows(out / "history.csv") == before  # nothing changed
    last = Last()
    resume(out, generation=0, callback=last, progress=False)  # the start again it proposes
    assert last.generations == [0, 1, 2]
    # The first 3 generations of the 20-generation run (rows are generation-major).
    assert _csv_rows(out / "history.csv") == _csv_rows(full_dir / "history.csv")[:6]
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["3"]
    assert run_status(out, RunSpec(short, 2, 5)) == "complete"


def test_resume_of_another_run_names_the_difference(toy_run, tmp_path):
    config, full_dir, _, _ = toy_run
    out = tmp_path / "other"
    shutil.copytree(full_dir, out)
    with pytest.raises(ValueError, match="sigma: 0.05 in the run, 0.06 requested"):
        es(config.replace(sigma=0.06), out=out, resume=True)
    with pytest.raises(ValueError, match="trials: 2 in the run, 3 requested"):
        es(config, trials=3, out=out, resume=True)
    with pytest.raises(ValueError, match="env_step_budget: None in the run, 500 requested"):
        es(config, out=out, env_step_budget=500, resume=True)
    # config.json edited to the new settings, but the checkpoint holds the old run.
    data = _json(out / "config.json")
    data["config"]["sigma"] = 0.06
    (out / "config.json").write_text(json.dumps(data))
    other = config.replace(sigma=0.06)
    with pytest.raises(ckpt.CheckpointError, match="another run.*sigma: 0.05 in the run"):
        es(other, out=out, resume=True)
    with pytest.raises(ValueError, match="resume=True needs"):
        es(config, resume=True)


def test_resume_from_damaged_checkpoints_is_an_error(toy_run, tmp_path):
    config, full_dir, _, _ = toy_run
    # Only a partial step (a save that never finished: orbax's temporary directory).
    out = tmp_path / "partial_step"
    shutil.copytree(full_dir, out)
    shutil.rmtree(out / "checkpoints" / "20")
    (out / "checkpoints" / "10").rename(out / "checkpoints" / "10.orbax-checkpoint-tmp-1")
    assert ckpt.latest_step(out / "checkpoints") is None
    with pytest.raises(ckpt.CheckpointError, match="no complete checkpoint"):
        resume(out, progress=False)
    # A complete step whose array files are garbage.
    out = tmp_path / "garbage"
    shutil.copytree(full_dir, out)
    shutil.rmtree(out / "checkpoints" / "10")
    damaged = 0
    for f in (out / "checkpoints" / "20" / "arrays").rglob("*"):
        if f.is_file() and "d" in f.parent.name:
            f.write_bytes(b"garbage")
            damaged += 1
    assert damaged > 0
    with pytest.raises(ckpt.CheckpointError, match="damaged"):
        resume(out, progress=False)
    # The run directory was left as it was: nothing deleted, nothing restarted.
    assert _csv_rows(out / "history.csv") == _csv_rows(full_dir / "history.csv")
    assert (out / "checkpoints" / "20").is_dir()


def test_checkpoint_arguments_are_checked():
    with pytest.raises(ValueError, match="checkpoint_every"):
        run_openai_es(TASK, es_config.preset(TASK), checkpoint_every=-1)
    with pytest.raises(ValueError, match="stop_after"):
        run_openai_es(TASK, es_config.preset(TASK), stop_after=-1)
    with pytest.raises(ValueError, match="keep_checkpoints must be an integer >= 1"):
        run_openai_es(TASK, es_config.preset(TASK), keep_checkpoints=0)


def test_run_openai_es_is_run_of_its_config(toy_run):
    config, _, history, _ = toy_run
    short = run_openai_es(TASK, config.replace(generations=2), trials=2, seed=5)
    drop = {*TIMING_COLUMNS}
    assert _evolution(short.rows) == _evolution(history.rows[:4])
    assert all(set(r) >= set(HISTORY_COLUMNS) - drop for r in short.rows)


def test_config_and_preset_validation():
    cfg = es_config.preset("HalfCheetah-v5")
    assert (cfg.pairs, cfg.generations, cfg.sigma, cfg.learning_rate, cfg.l2_coeff) == (
        100,
        200,
        0.02,
        0.01,
        0.005,
    )
    assert es_config.preset("Hopper-v5", population=64).pairs == 32
    from mbeann_jax import presets

    mb = presets.paper(TASK, "in-mbeann", population=40, episode_steps=50, backend="mjx")
    es = es_config.from_mbeann_config(mb, sigma=0.05)
    assert (es.pairs, es.generations, es.episode_steps, es.backend, es.sigma) == (
        20,
        mb.generations,
        50,
        "mjx",
        0.05,
    )
    assert es.normalize and es.calc_obstat_prob == mb.calc_obstat_prob
    with pytest.raises(ValueError, match="unknown OpenAI-ES setting"):
        es_config.from_mbeann_config(mb, p_node=0.1)
    with pytest.raises(ValueError, match="unknown OpenAI-ES setting"):
        es_config.preset(TASK, popsize=3)
    with pytest.raises(ValueError, match="sigma"):
        cfg.replace(sigma=-1.0)
    with pytest.raises(ValueError, match="unknown task"):
        es_config.OpenAIESConfig(task="Nope-v0", pairs=2, generations=1)
    with pytest.raises(ValueError, match="task"):
        run_openai_es("Hopper-v5", es_config.preset(TASK))
