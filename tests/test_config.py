"""Configuration and presets: the paper's settings, overrides, validation, JSON round trip."""

from __future__ import annotations

import json

import pytest

from mbeann_jax import presets
from mbeann_jax.settings.config import ALGORITHMS, Config


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("task", ["HalfCheetah-v5", "Hopper-v5", "Walker2d-v5"])
def test_paper_presets(task, algorithm):
    cfg = presets.paper(task, algorithm)
    big = task != "HalfCheetah-v5"
    assert cfg.population == (500 if big else 200)
    assert cfg.generations == (500 if big else 200)
    assert cfg.step_size == (0.005 if big else 0.01)
    assert cfg.tournament_size == cfg.population // 10
    assert cfg.p_param == 1.0 and cfg.elitism == 0 and cfg.episode_steps == 1000
    assert cfg.normalize == (algorithm != "mbeann")
    assert cfg.calc_obstat_prob == 0.01
    assert cfg.split == algorithm.startswith("split")
    factor = 2 if algorithm == "split-mbeann-2" else 1
    assert cfg.p_node == pytest.approx(0.03 * factor)
    assert cfg.p_link == pytest.approx(0.3 * factor)


def test_split_2_doubles_topology_probabilities_in_mutation_config():
    one = presets.paper("Hopper-v5", "split-mbeann").mutation_config()
    two = presets.paper("Hopper-v5", "split-mbeann-2").mutation_config()
    assert two.p_node == pytest.approx(2 * one.p_node)
    assert two.p_link == pytest.approx(2 * one.p_link)
    assert two.p_param == one.p_param and two.step_size == one.step_size


def test_group_sizes():
    cfg = presets.paper("HalfCheetah-v5", "split-mbeann")
    assert cfg.group_sizes == (0, 100, 100)
    cfg = presets.paper("HalfCheetah-v5", "split-mbeann", split_ratio=0.25, elitism=4)
    assert cfg.group_sizes == (4, 49, 147)
    assert presets.paper("HalfCheetah-v5", "in-mbeann").group_sizes == (0, 200, 0)


def test_overrides_and_tournament_follows_population():
    cfg = presets.paper("HalfCheetah-v5", "split-mbeann", population=20, generations=5)
    assert (cfg.population, cfg.generations, cfg.tournament_size) == (20, 5, 2)
    cfg = presets.paper("HalfCheetah-v5", "split-mbeann", population=20, tournament_size=7)
    assert cfg.tournament_size == 7
    cfg = presets.paper("Hopper-v5", "mbeann", normalize=True, calc_obstat_prob=0.5)
    assert cfg.normalize and cfg.calc_obstat_prob == 0.5
    cfg = presets.paper("Hopper-v5", "mbeann", solver_iterations=2, ls_iterations=3)
    assert cfg.env_kwargs() == {"solver_iterations": 2, "ls_iterations": 3}


def test_json_round_trip():
    cfg = presets.paper(
        "Walker2d-v5", "split-mbeann-2", elitism=3, env_options={"ctrl_cost_weight": 0.2}
    )
    text = json.dumps(cfg.to_json())
    assert Config.from_json(json.loads(text)) == cfg
    with pytest.raises(ValueError, match="unknown config setting"):
        Config.from_json({**cfg.to_json(), "bogus": 1})


@pytest.mark.parametrize(
    ("task", "algorithm", "overrides", "match"),
    [
        ("Nope-v5", "mbeann", {}, "unknown task"),
        ("Hopper-v5", "neat", {}, "unknown algorithm"),
        ("Hopper-v5", "mbeann", {"population": 10, "tournament_size": 11}, "larger than the pop"),
        ("Hopper-v5", "mbeann", {"p_node": 1.5}, r"p_node must be a probability in \[0, 1\]"),
        ("Hopper-v5", "mbeann", {"p_link": -0.1}, "p_link must be a probability"),
        ("Hopper-v5", "mbeann", {"calc_obstat_prob": 2.0}, "calc_obstat_prob"),
        ("Hopper-v5", "split-mbeann", {"split_ratio": 0.0}, "topology group empty"),
        ("Hopper-v5", "split-mbeann", {"split_ratio": 1.0}, "parameter-only group empty"),
        ("Hopper-v5", "split-mbeann", {"population": 1, "tournament_size": 1}, "group empty"),
        ("Hopper-v5", "mbeann", {"population": 0}, "population must be an integer >= 1"),
        ("Hopper-v5", "mbeann", {"step_size": -1.0}, "step_size"),
        ("Hopper-v5", "mbeann", {"elitism": 500}, "elitism"),
        ("Hopper-v5", "mbeann", {"backend": "cuda"}, "unknown backend"),
        ("Hopper-v5", "mbeann", {"probability_mode": "x"}, "probability_mode"),
        ("Hopper-v5", "mbeann", {"episode_steps": 0}, "episode_steps"),
        ("Hopper-v5", "mbeann", {"wings": 2}, "unknown config setting"),
    ],
)
def test_invalid_settings_raise_clear_errors(task, algorithm, overrides, match):
    with pytest.raises(ValueError, match=match):
        presets.paper(task, algorithm, **overrides)
