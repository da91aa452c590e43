"""Settings by concern: groups, the flat namespace over them, JSON and the generated CLI flags."""

from __future__ import annotations

import dataclasses

import pytest

from mbeann_jax import cli, presets
from mbeann_jax.evaluation.spec import EvalSpec
from mbeann_jax.genomes.mutation import MutationConfig
from mbeann_jax.settings.base import setting_fields
from mbeann_jax.settings.config import Config, MBEANNSettings
from mbeann_jax.settings.es_config import ESSettings, OpenAIESConfig, from_mbeann_config
from mbeann_jax.settings.task import OutputSettings, TaskSettings


def test_every_setting_has_one_home_and_reads_through_the_bundle() -> None:
    groups = [MBEANNSettings, MutationConfig, TaskSettings, EvalSpec, OutputSettings]
    names = [f.name for g in groups for f in setting_fields(g)]
    assert len(names) == len(set(names)), "a setting is declared in two groups"
    assert set(Config.setting_names()) == set(names)
    es_names = [
        f.name
        for g in (ESSettings, TaskSettings, EvalSpec, OutputSettings)
        for f in setting_fields(g)
    ]
    assert sorted(OpenAIESConfig.setting_names()) == sorted(es_names)

    cfg = presets.paper("Hopper-v5", "split-mbeann-2", generations=3, threads=2)
    assert cfg.p_node == cfg.search.mutation.p_node == pytest.approx(0.06)
    assert cfg.threads == cfg.evaluation.spec.threads == cfg.eval_spec().threads == 2
    assert cfg.checkpoint_every == cfg.output.checkpoint_every
    assert cfg.mutation_config() is cfg.search.mutation
    with pytest.raises(AttributeError, match="no setting 'wings'"):
        _ = cfg.wings


def test_built_by_name_or_from_groups_is_the_same_config() -> None:
    by_name = Config(
        task="PointReach-v0", algorithm="mbeann", population=8, generations=2, p_link=0.5
    )
    from_groups = Config(
        search=MBEANNSettings(
            algorithm="mbeann", population=8, generations=2, mutation=MutationConfig(p_link=0.5)
        ),
        evaluation=TaskSettings(spec=EvalSpec("PointReach-v0")),
        output=OutputSettings(),
    )
    assert by_name == from_groups
    changed = by_name.replace(p_link=0.25, episode_steps=7, keep_checkpoints=3)
    assert (changed.p_link, changed.episode_steps, changed.keep_checkpoints) == (0.25, 7, 3)
    assert by_name.p_link == 0.5, "replace must not change the original"
    with pytest.raises(dataclasses.FrozenInstanceError):
        by_name.search = None  # type: ignore[misc]


def test_config_json_is_flat_round_trips_and_reads_an_older_record() -> None:
    cfg = presets.paper("Walker2d-v5", "in-mbeann", population=20, generations=4, p_node=0.1)
    data = cfg.to_json()
    assert list(data)[:4] == ["task", "algorithm", "population", "generations"]
    assert all(not isinstance(v, dict) for k, v in data.items() if k != "env_options")
    assert Config.from_json(data) == cfg
    older = {k: v for k, v in data.items() if k not in ("devices", "step_mode")}
    assert Config.from_json(older) == cfg  # settings an older record lacks take their defaults
    with pytest.raises(ValueError, match="unknown config setting"):
        Config.from_json({**data, "wings": 2})
    with pytest.raises(ValueError, match="lacks the setting"):
        Config.from_json({k: v for k, v in data.items() if k != "population"})


def test_normalized_record_frees_only_the_settings_results_do_not_depend_on() -> None:
    cfg = presets.paper("PointReach-v0", "mbeann")
    saved = cfg.to_json()
    wanted = cfg.replace(threads=3, checkpoint_every=1, keep_checkpoints=5).to_json()
    assert Config.normalized_json(saved, wanted) == wanted
    other = cfg.replace(p_param=0.5).to_json()
    assert Config.normalized_json(saved, other) != other
    free = ["threads", "devices", "slots", "chunk_steps", "checkpoint_every", "keep_checkpoints"]
    assert (
        sorted(Config.free_on_resume()) == sorted(OpenAIESConfig.free_on_resume()) == sorted(free)
    )
    assert Config.normalized_json("garbage", wanted) == "garbage"


def test_group_errors_name_the_setting() -> None:
    with pytest.raises(ValueError, match=r"p_link must be a probability in \[0, 1\]"):
        presets.paper("Hopper-v5", "mbeann", p_link=1.5)
    with pytest.raises(ValueError, match="keep_checkpoints must be an integer >= 1"):
        presets.paper("Hopper-v5", "mbeann", keep_checkpoints=0)
    with pytest.raises(ValueError, match="sigma must be > 0"):
        OpenAIESConfig(task="Hopper-v5", pairs=2, generations=1, sigma=0.0)
    with pytest.raises(ValueError, match="unknown OpenAI-ES setting"):
        OpenAIESConfig(task="Hopper-v5", pairs=2, generations=1, p_node=0.1)


def test_es_config_shares_the_evaluation_and_output_groups() -> None:
    cfg = presets.paper("Hopper-v5", "in-mbeann", episode_steps=50, checkpoint_every=3)
    es = from_mbeann_config(cfg)
    assert es.evaluation == cfg.evaluation and es.output == cfg.output
    assert es.pairs == cfg.population // 2
    data = es.to_json()
    assert data["algorithm"] == "openai-es" and OpenAIESConfig.from_json(data) == es


def test_cli_flags_come_from_the_declarations() -> None:
    parser = cli.build_parser()
    sub = parser._subparsers._group_actions[0].choices  # type: ignore[union-attr]
    run_flags = {o for a in sub["run"]._actions for o in a.option_strings}
    exp_flags = {o for a in sub["experiment"]._actions for o in a.option_strings}
    for name in Config.setting_names():
        if name in ("task", "algorithm", "env_options"):
            continue
        flag = "--" + name.replace("_", "-")
        assert flag in run_flags, flag
        assert (flag in exp_flags) == (name != "normalize"), flag
    args = parser.parse_args(
        [
            "run",
            "--task",
            "Hopper-v5",
            "--algorithm",
            "mbeann",
            "--no-normalize",
            "--p-node",
            "0.2",
            "--step-mode",
            "sa_one",
            "--no-generation-champions",
        ]
    )
    cfg = presets.paper(args.task, args.algorithm, **cli._overrides(args))
    assert (cfg.normalize, cfg.p_node, cfg.step_mode) == (False, 0.2, "sa_one")
    assert cfg.save_generation_champions is False
    assert cfg.population == 500  # not given: the preset's value
    with pytest.raises(SystemExit):
        parser.parse_args(["run", "--task", "Hopper-v5", "--algorithm", "mbeann", "--backend", "x"])


def test_positional_settings_follow_the_required_order() -> None:
    cfg = Config("PointReach-v0", "mbeann", 8, 2)
    assert (cfg.task, cfg.algorithm, cfg.population, cfg.generations) == (
        "PointReach-v0",
        "mbeann",
        8,
        2,
    )
    with pytest.raises(TypeError, match="given twice: task"):
        Config("PointReach-v0", task="Hopper-v5", algorithm="mbeann", population=8, generations=2)
    with pytest.raises(TypeError, match="at most 3 positional"):
        OpenAIESConfig("PointReach-v0", 2, 1, 5)
