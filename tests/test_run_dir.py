"""The one run-directory format: finite-only JSON, the champion format and its reader."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from mbeann_jax.formats.champion import (
    Champion,
    champion_from_record,
    champion_record,
    load_champion,
    write_champion,
)
from mbeann_jax.formats.files import finite_json, write_json
from mbeann_jax.genomes.genome import Genome
from mbeann_jax.runs.run_dir import read_run, versions

FORMAT1 = Path(__file__).parent / "data" / "format1_experiment"


def test_write_json_writes_non_finite_numbers_as_null(tmp_path):
    data = {"a": math.nan, "b": [1.5, -math.inf, np.float64(math.inf)], "c": np.arange(2)}
    assert finite_json(data) == {"a": None, "b": [1.5, None, None], "c": [0, 1]}
    write_json(tmp_path / "x.json", data)
    text = (tmp_path / "x.json").read_text()
    assert "Infinity" not in text and "NaN" not in text
    assert json.loads(text) == {"a": None, "b": [1.5, None, None], "c": [0, 1]}


def test_a_champion_of_a_trial_whose_episodes_all_diverged_has_null_fitness(tmp_path):
    genome = Genome.initial(3, 2, np.random.default_rng(0))
    norm = {"mean": [0.0] * 3, "std": [1.0] * 3, "count": 1.0}
    path = tmp_path / "champions" / "trial00_gen0000.json"
    path.parent.mkdir()
    write_champion(path, Champion(0, 0, -math.inf, genome, norm), "PointReach-v0", "openai-es", 5)
    data = json.loads(path.read_text())
    assert data["fitness"] is None and data["obs_clip"] == 5
    back = load_champion(path)
    assert back["genome"].to_json() == genome.to_json() and back["obs_clip"] == 5
    record = champion_record(Champion(1, 4, 2.5, genome, None), "PointReach-v0", "mbeann", 5.0)
    assert record["obs_clip"] is None  # no normalizer, no clip
    back = champion_from_record(record)
    assert (back.trial, back.generation, back.fitness, back.normalizer) == (1, 4, 2.5, None)
    assert back.genome.to_json() == genome.to_json()


def test_a_0_1_0_openai_es_champion_reads_its_runs_clip(tmp_path):
    run = tmp_path / "openai-es"
    shutil.copytree(FORMAT1 / "openai-es", run)
    raw = json.loads((run / "champions" / "trial00_best.json").read_text())
    assert "obs_clip" not in raw and raw["normalizer"] is not None  # as 0.1.0 wrote it
    assert load_champion(run / "champions" / "trial00_best.json")["obs_clip"] == 5.0
    data = json.loads((run / "config.json").read_text())
    data["config"]["obs_clip"] = 3.0
    (run / "config.json").write_text(json.dumps(data))
    assert load_champion(run / "champions" / "trial00_best.json")["obs_clip"] == 3.0
    spec = read_run(run)  # the 0.1.0 format names no algorithm at the top: its config does
    assert spec.algorithm == "openai-es" and spec.env_step_budget == data["env_step_budget"]


def test_versions_name_the_library_and_its_dependencies():
    got = versions()
    assert {"mbeann_jax", "python", "jax", "numpy", "optax"} <= set(got)
    with pytest.raises(TypeError):
        versions(1)  # type: ignore[call-arg]
