"""A run directory written by checkpoint format 1 resumes and finishes as it would have.

``data/format1_experiment`` is an experiment (MBEANN, SPLIT-MBEANN and the OpenAI-ES baseline
beside them, on native MuJoCo Hopper-v5) written by the release whose checkpoints are format 1
and stopped after two of four generations, with a checkpoint. ``expected.json`` holds what the
same release wrote for the uninterrupted experiment: every non-timing column of every
``history.csv`` row, and a digest of every champion. Resuming with the current code must give
exactly those (the native backend is bitwise deterministic). The release wrote no
``env_steps_executed`` column and, without generation champions, no champion of the final
generation: the resumed run adds both (checked by :func:`_check_additions`).
"""

from __future__ import annotations

import csv
import hashlib
import json
import shutil
from pathlib import Path

import pytest

from mbeann_jax import resume
from mbeann_jax.runs.experiment import experiment

FIXTURE = Path(__file__).parent / "data" / "format1_experiment"

ARGS = dict(
    task="Hopper-v5",
    algorithms="mbeann,split-mbeann,openai-es",
    trials=2,
    seed=3,
    es_env_steps=900,
    es_trials=3,
    es_seed=5,
    population=8,
    generations=4,
    episode_steps=30,
    checkpoint_every=2,
    keep_checkpoints=1,
    backend="mujoco",
    threads=1,
    save_generation_champions=False,
    progress=False,
)


ADDED = ("compiles", "env_steps_executed")
"""Columns left out of the comparison: machine-dependent, or added after the release."""


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return [
            {k: v for k, v in r.items() if not (k.startswith("time_") or k in ADDED)}
            for r in csv.DictReader(f)
        ]


def _check_additions(run_dir: Path, resumed_from: int) -> None:
    """The rows from the resume on have ``env_steps_executed`` (= ``env_steps`` on native
    MuJoCo), the release's rows have it empty; the final generation's champion of each trial
    is written (its fitness the history's ``best`` of that row)."""
    with open(run_dir / "history.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        old = int(r["generation"]) < resumed_from
        assert r["env_steps_executed"] == ("" if old else r["env_steps"]), r
    last = {}
    for r in rows:
        last[int(r["trial"])] = r  # the history is in generation order
    names = {p.name for p in (run_dir / "champions").glob("*_gen*.json")}
    assert names == {f"trial{k:02d}_gen{int(r['generation']):04d}.json" for k, r in last.items()}
    for k, r in last.items():
        name = f"trial{k:02d}_gen{int(r['generation']):04d}.json"
        d = json.loads((run_dir / "champions" / name).read_text())
        assert d["fitness"] == float(r["best"])


def _champion_digest(path: Path) -> str:
    d = json.loads(path.read_text())
    keep = {k: d[k] for k in ("trial", "generation", "fitness", "genome", "normalizer")}
    return hashlib.sha256(json.dumps(keep, sort_keys=True).encode()).hexdigest()


def _check(run_dir: Path, expected: dict) -> None:
    rows = _rows(run_dir / "history.csv")
    # The release's columns are as it wrote them; OpenAI-ES rows have gained the common
    # ``capacity`` column since (empty on the rows restored from its checkpoint).
    want = expected["history"]
    assert [{k: r[k] for k in w} for r, w in zip(rows, want, strict=True)] == want
    assert {k for r in rows for k in r} - {k for w in want for k in w} <= {"capacity"}
    champions = sorted(p for p in (run_dir / "champions").glob("*.json") if "_gen" not in p.name)
    assert {p.name: _champion_digest(p) for p in champions} == expected["champions"]


@pytest.fixture
def format1(tmp_path: Path) -> tuple[Path, dict]:
    out = tmp_path / "experiment"
    shutil.copytree(FIXTURE, out)
    expected = json.loads((out / "expected.json").read_text())
    (out / "expected.json").unlink()
    return out, expected


def test_format1_experiment_resumes_to_the_uninterrupted_result(format1) -> None:
    out, expected = format1
    resumed_from = {}
    for algorithm in expected:  # the fixture really is a partial run
        rows = _rows(out / algorithm / "history.csv")
        assert len(rows) < len(expected[algorithm]["history"])
        resumed_from[algorithm] = 1 + max(int(r["generation"]) for r in rows)
    result = experiment(out=out, **ARGS)
    assert result.complete
    assert result.actions == {a: "resumed" for a in expected}
    for algorithm, want in expected.items():
        _check(out / algorithm, want)
        _check_additions(out / algorithm, resumed_from[algorithm])


def test_format1_run_directory_resumes_alone(format1) -> None:
    out, expected = format1
    resumed_from = len({r["generation"] for r in _rows(out / "split-mbeann" / "history.csv")})
    resume(out / "split-mbeann", progress=False)
    _check(out / "split-mbeann", expected["split-mbeann"])
    _check_additions(out / "split-mbeann", resumed_from)
