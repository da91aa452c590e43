"""The run loop on the toy task: SPLIT, batching of trials, determinism, resume, learning."""

from __future__ import annotations

import copy
import csv
import json

import numpy as np
import pytest
from benchmark_module import load_benchmark

from mbeann_jax import presets
from mbeann_jax.bridge.phenotype import transform
from mbeann_jax.evaluation.registry import get_evaluator
from mbeann_jax.evaluation.types import EvalBatch
from mbeann_jax.genomes.genome import Genome
from mbeann_jax.genomes.normalizer import usable_episodes
from mbeann_jax.runs.evolution import (
    GROUP_ELITE,
    GROUP_PARAMETER,
    GROUP_TOPOLOGY,
    MBEANN,
    TIMING_COLUMNS,
    breed,
    resume,
    run,
    run_generation,
)

# Strong topology mutation so that genomes grow quickly (more than 10 hidden nodes).
GROW = dict(
    population=6,
    generations=8,
    episode_steps=30,
    p_node=1.0,
    p_link=1.0,
    calc_obstat_prob=0.5,
    chunk_steps=10,
    checkpoint_every=3,
)


def _topology(g: Genome):
    return (g.node_id.tolist(), g.link_id.tolist(), g.link_src.tolist(), g.link_dst.tolist())


# ---------------------------------------------------------------------- SPLIT and breeding


def test_split_groups_sizes_parameter_group_keeps_topology_and_selection_uses_union():
    cfg = presets.paper(
        "PointReach-v0",
        "split-mbeann",
        population=40,
        split_ratio=0.25,
        elitism=2,
        p_node=1.0,
        p_link=1.0,
        tournament_size=4,
    )
    rng = np.random.default_rng(0)
    pop = [Genome.initial(6, 2, rng) for _ in range(40)]
    # The fittest individuals sit in the second half (the previous parameter-only group).
    fitness = np.arange(40.0)
    children, parents, groups = breed(pop, fitness, cfg, np.random.default_rng(1))
    assert len(children) == 40
    assert (groups == GROUP_ELITE).sum() == 2
    assert (groups == GROUP_TOPOLOGY).sum() == cfg.group_sizes[1] == 10
    assert (groups == GROUP_PARAMETER).sum() == cfg.group_sizes[2] == 28
    np.testing.assert_array_equal(parents[:2], [39, 38])
    for child, parent, group in zip(children, parents, groups, strict=True):
        same = _topology(child) == _topology(pop[parent])
        if group == GROUP_PARAMETER:
            assert same
            assert not np.array_equal(child.link_weight, pop[parent].link_weight)
        elif group == GROUP_TOPOLOGY:
            assert not same  # p_node = 1: every topology child grew
        else:
            assert child.equals(pop[parent])
    # Both groups draw from the whole population.
    for group in (GROUP_TOPOLOGY, GROUP_PARAMETER):
        assert parents[groups == group].min() >= 4  # k = 4: the 4 worst never win
        assert parents[groups == group].max() == 39 or group == GROUP_TOPOLOGY


def test_parameter_only_group_never_changes_topology_over_generations():
    cfg = presets.paper("PointReach-v0", "split-mbeann", population=20, p_node=1.0, p_link=1.0)
    rng = np.random.default_rng(2)
    pop = [Genome.initial(6, 2, rng) for _ in range(20)]
    for _ in range(5):
        fitness = rng.normal(size=20)
        children, parents, groups = breed(pop, fitness, cfg, rng)
        for c, p, g in zip(children, parents, groups, strict=True):
            if g == GROUP_PARAMETER:
                assert _topology(c) == _topology(pop[p])
        pop = children
    assert max(g.n_hidden for g in pop) > 0


def test_non_split_algorithms_mutate_everyone():
    cfg = presets.paper("PointReach-v0", "in-mbeann", population=10, p_node=1.0)
    rng = np.random.default_rng(3)
    pop = [Genome.initial(6, 2, rng) for _ in range(10)]
    children, parents, groups = breed(pop, np.zeros(10), cfg, rng)
    assert np.all(groups == GROUP_TOPOLOGY)
    assert all(c.n_hidden == 1 for c in children)


# ---------------------------------------------------------------------- batching and resume


@pytest.fixture(scope="module")
def grow_config():
    return presets.paper("PointReach-v0", "split-mbeann", **GROW)


@pytest.fixture(scope="module")
def two_trial_run(grow_config, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "two"
    history = run(grow_config, trials=2, seed=5, out=out, progress=False)
    return out, history


def test_k_trial_batch_equals_single_trial_runs(grow_config, two_trial_run, monkeypatch):
    _, batched = two_trial_run
    assert len(batched) == 2 * grow_config.generations
    # The single-trial runs pad their networks 16 slots more than their bucket, so every
    # generation is evaluated at another capacity than in the batch (and in a smaller batch).
    from mbeann_jax.algorithms import mbeann
    from mbeann_jax.bridge import phenotype

    def padded(genomes):
        n = max(g.n_nodes for g in genomes)
        return phenotype.transform(genomes, capacity=phenotype.capacity_bucket(n) + 16)

    monkeypatch.setattr(mbeann, "transform", padded)
    for k in range(2):
        single = run(grow_config, trials=1, seed=5 + k, progress=False)
        a, b = batched.evolution_rows(k), single.evolution_rows(0)
        assert all(ra["capacity"] != rb["capacity"] for ra, rb in zip(a, b, strict=True))
        drop = lambda rows: [{x: v for x, v in r.items() if x != "capacity"} for r in rows]  # noqa: E731
        assert drop(a) == drop(b)
    # The genomes grew (recurrent hidden structure is exercised).
    assert max(batched.column("best_hidden")) > 10


def test_same_seed_same_history_and_other_seed_differs(grow_config, two_trial_run):
    _, first = two_trial_run
    again = run(grow_config, trials=2, seed=5, progress=False)
    assert again.evolution_rows() == first.evolution_rows()
    other = run(grow_config, trials=2, seed=6, progress=False)
    assert other.evolution_rows(0) == first.evolution_rows(1)  # trial 0 of seed 6 = seed 5 + 1
    assert other.evolution_rows(1) != first.evolution_rows(1)


def _csv_rows(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def test_resume_equals_uninterrupted(grow_config, two_trial_run, tmp_path):
    full_dir, full = two_trial_run
    out = tmp_path / "interrupted"
    # Crash after generation 4 (checkpoint at 3), then resume.
    partial = run(grow_config, trials=2, seed=5, out=out, stop_after=4, progress=False)
    assert len(partial) == 8
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["3"]
    resumed = resume(out, progress=False)
    assert resumed.evolution_rows() == full.evolution_rows()
    assert _csv_rows(out / "history.csv") == _csv_rows(full_dir / "history.csv")
    for name in ("trial00_best.json", "trial01_best.json", "trial01_gen0007.json"):
        a = json.loads((out / "champions" / name).read_text())
        b = json.loads((full_dir / "champions" / name).read_text())
        assert a == b
    # A finished run resumes to itself.
    assert resume(out, progress=False).evolution_rows() == full.evolution_rows()


def test_without_generation_champions_the_final_generation_is_kept(tmp_path):
    # Native MuJoCo (nothing to compile): each trial's best-ever champion, and the champion
    # of the final generation, also for a run interrupted and resumed, or extended later.
    config = presets.paper(
        "Hopper-v5",
        "mbeann",
        population=4,
        generations=3,
        episode_steps=10,
        backend="mujoco",
        threads=1,
        checkpoint_every=1,
        save_generation_champions=False,
    )

    def files(out):
        return {p.name: json.loads(p.read_text()) for p in (out / "champions").iterdir()}

    full = run(config, trials=2, seed=1, out=tmp_path / "full", progress=False)
    out = tmp_path / "resumed"
    run(config, trials=2, seed=1, out=out, stop_after=2, progress=False)
    assert not [n for n in files(out) if "_gen" in n]  # not the final generation yet
    resume(out, progress=False)
    final = {f"trial{k:02d}_gen0002.json" for k in range(2)}
    assert set(files(tmp_path / "full")) == final | {"trial00_best.json", "trial01_best.json"}
    assert files(out) == files(tmp_path / "full")
    for k in range(2):
        last = [r for r in full.rows if r["trial"] == k][-1]
        assert files(out)[f"trial{k:02d}_gen0002.json"]["fitness"] == last["best"]
    # Extended by a generation: its final generation's files too; the earlier ones stay.
    resume(out, generations=4, progress=False)
    assert {n for n in files(out) if "_gen" in n} == final | {
        "trial00_gen0003.json",
        "trial01_gen0003.json",
    }


def test_a_hand_written_init_ask_tell_loop_equals_run(grow_config, two_trial_run):
    import pickle

    from mbeann_jax.evaluation.types import evaluate_batch

    _, history = two_trial_run
    cfg = grow_config
    ev = get_evaluator(cfg.eval_spec())
    state = MBEANN.init(cfg, 5, sizes=(ev.observation_size, ev.action_size), trials=2)
    rows = []
    while not state.done:
        before = pickle.dumps(state)
        batch = MBEANN.ask(state)
        again = MBEANN.ask(state)  # asking draws from copies: the same batch every time
        np.testing.assert_array_equal(batch.reset_seeds, again.reset_seeds)
        np.testing.assert_array_equal(batch.record_mask, again.record_mask)
        result = evaluate_batch(ev, batch, cfg.episode_steps)
        told, metrics = MBEANN.tell(state, result)
        assert pickle.dumps(state) == before  # neither ask nor tell changed the state
        assert told.generation == state.generation + 1 and told.trials[0].rng is not None
        for row, champion in zip(metrics.rows, metrics.champions, strict=True):
            assert (champion.trial, champion.generation) == (row["trial"], state.generation)
            assert champion.fitness == row["best"]  # the generation's best, per trial
        rows += metrics.rows
        state = told
    # The algorithm's columns: the run adds best_ever, capacity and the timings; the executed
    # env steps come with the evaluation, as in the run.
    drop = {"best_ever", "capacity", *TIMING_COLUMNS} - {"env_steps_executed"}
    expected = [{k: v for k, v in r.items() if k not in drop} for r in history.rows]
    assert rows == expected  # bitwise: the toy task is deterministic


def test_run_directory_layout_and_champions(grow_config, two_trial_run):
    out, history = two_trial_run
    cfg = json.loads((out / "config.json").read_text())
    assert (
        cfg["config"] == grow_config.resolved().to_json()
        and cfg["trials"] == 2
        and cfg["seed"] == 5
    )
    assert "jax" in cfg["versions"]
    header = (out / "history.csv").read_text().splitlines()[0].split(",")
    assert header[:19] == [
        "generation",
        "trial",
        "seed",
        "best",
        "mean",
        "std",
        "min",
        "best_hidden",
        "best_links",
        "best_operons",
        "mean_hidden",
        "mean_links",
        "mean_operons",
        "env_steps",
        "env_steps_executed",
        "time_eval",
        "time_host",
        "time_compile",
        "time_transfer",
    ]
    champs = sorted(p.name for p in (out / "champions").iterdir())
    assert len(champs) == 2 * grow_config.generations + 2
    best = json.loads((out / "champions" / "trial01_best.json").read_text())
    assert best["fitness"] == pytest.approx(history.column("best_ever", 1)[-1])
    assert best["task"] == "PointReach-v0" and best["algorithm"] == "split-mbeann"
    assert set(best["normalizer"]) >= {"mean", "std", "count"}
    Genome.from_json(best["genome"])
    assert min(history.column("time_compile")) == 0.0  # later generations compile nothing
    with pytest.raises(ValueError, match="already holds a run"):
        run(grow_config, trials=2, seed=5, out=out, progress=False)


# ---------------------------------------------------------------------- normalization


def test_generation_statistics_equal_reference_with_one_generation_lag(grow_config):
    cfg = grow_config
    ev = get_evaluator(cfg.eval_spec())
    state = MBEANN.init(cfg, 11, sizes=(6, 2), trials=2)
    for _ in range(2):  # the second generation uses non-trivial statistics
        before = [copy.deepcopy(ts) for ts in state.trials]
        state, _, _ = run_generation(state, ev)
        genomes, means, stds, seeds, records = [], [], [], [], []
        for ts in before:
            seeds.append(ts.rng.integers(0, 2**32, size=cfg.population, dtype=np.uint32))
            records.append(ts.rng.random(cfg.population) < cfg.calc_obstat_prob)
            genomes += ts.population
            means.append(np.tile(ts.stat.mean.astype(np.float32), (cfg.population, 1)))
            stds.append(np.tile(ts.stat.std.astype(np.float32), (cfg.population, 1)))
        batch = EvalBatch(
            transform(genomes),
            np.concatenate(means),
            np.concatenate(stds),
            np.concatenate(seeds),
            np.concatenate(records),
        )
        res = ev.evaluate(batch, cfg.episode_steps)
        for k, (old, new) in enumerate(zip(before, state.trials, strict=True)):
            sl = slice(k * cfg.population, (k + 1) * cfg.population)
            np.testing.assert_array_equal(new.fitness, res.returns[sl])  # old normalizer used
            use = usable_episodes(records[k], res.diverged[sl], res.obs_sum[sl], res.obs_sumsq[sl])
            assert use.any()
            np.testing.assert_allclose(new.stat.sum, old.stat.sum + res.obs_sum[sl][use].sum(0))
            np.testing.assert_allclose(
                new.stat.sumsq, old.stat.sumsq + res.obs_sumsq[sl][use].sum(0)
            )
            assert new.stat.count == pytest.approx(old.stat.count + res.obs_count[sl][use].sum())


def test_divergent_episodes_never_crash_or_poison(tmp_path):
    cfg = presets.paper(
        "PointReach-v0",
        "split-mbeann",
        population=8,
        generations=3,
        episode_steps=30,
        calc_obstat_prob=1.0,
        step_size=0.5,
        chunk_steps=10,
        env_options={"nan_radius": 0.45, "arena": 100.0},  # as in test_evaluation.py
    )
    history = run(cfg, trials=1, seed=0, out=tmp_path / "div", progress=False)
    assert sum(history.column("n_diverged")) > 0
    finite = history.column("best")
    assert np.all(np.isfinite(finite[~np.isnan(finite)]))
    champ = json.loads((tmp_path / "div" / "champions" / "trial00_gen0002.json").read_text())
    assert all(np.isfinite(champ["normalizer"]["mean"]))
    assert all(np.isfinite(champ["normalizer"]["std"]))


# ---------------------------------------------------------------------- learning


def test_learning_improves_best_fitness_for_several_seeds():
    # Plain MBEANN with some selection pressure; three seeds in one batch (trials 0..2).
    cfg = presets.paper(
        "PointReach-v0", "mbeann", population=32, generations=12, tournament_size=8, elitism=2
    )
    history = run(cfg, trials=3, seed=0, progress=False)
    for k in range(3):
        best = history.column("best", k)
        assert np.mean(best[-4:]) > best[0] + 5.0, best
    # A hand-made steering policy scores about 130 here; evolution is on its way.
    assert max(history.column("best_ever")) > 25.0


# ---------------------------------------------------------------------- bad input


def test_bad_arguments(grow_config, tmp_path):
    with pytest.raises(ValueError, match="trials"):
        run(grow_config, trials=0)
    with pytest.raises(ValueError, match="seed"):
        run(grow_config, seed=-1)
    with pytest.raises(ValueError, match="Config"):
        run({"task": "PointReach-v0"})
    with pytest.raises(ValueError, match="needs the run directory"):
        run(grow_config, resume=True)
    with pytest.raises(ValueError, match="no config.json"):
        resume(tmp_path)


def test_generation_benchmark_runs_at_tiny_size():
    bench = load_benchmark("generation")
    result = bench.run(
        tasks=("PointReach-v0",), trials=(2,), population=6, steps=30, generations=2, write=False
    )
    (case,) = result["cases"]
    assert case["batch"] == 12 and case["wall_per_generation"] > 0
    assert 0 <= case["host_share"] <= 1
    assert case["bare_rollout"]["env_steps_per_s"] > 0
    assert "device" in result["machine"]
    # Two algorithms in one joint batch (as experiment runs them): the batch doubles.
    joint = bench.run(
        tasks=("PointReach-v0",),
        trials=(2,),
        population=6,
        steps=30,
        generations=2,
        ceiling=False,
        write=False,
        algorithm="mbeann,split-mbeann",
    )
    (case,) = joint["cases"]
    assert case["batch"] == 24 and case["algorithm"] == "mbeann,split-mbeann"
    assert case["generations"][0]["env_steps"] > result["cases"][0]["generations"][0]["env_steps"]
