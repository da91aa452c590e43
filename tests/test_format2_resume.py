"""Run directories of checkpoint format 2 (MBEANN and OpenAI-ES) resume to the results
their uninterrupted runs had (``data/format2_runs/README.md`` says how they were written)."""

from __future__ import annotations

import csv
import hashlib
import json
import shutil
from pathlib import Path

import pytest

from mbeann_jax import resume

FIXTURE = Path(__file__).parent / "data" / "format2_runs"

LEFT_OUT = ("compiles", "env_steps_executed")


def _rows(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "history.csv", newline="") as f:
        return [
            {k: v for k, v in r.items() if not (k.startswith("time_") or k in LEFT_OUT)}
            for r in csv.DictReader(f)
        ]


def _champions(run_dir: Path, names: list[str]) -> dict[str, str]:
    out = {}
    for name in names:
        d = json.loads((run_dir / "champions" / name).read_text())
        keep = {k: d.get(k) for k in ("trial", "generation", "fitness", "genome", "normalizer")}
        out[name] = hashlib.sha256(json.dumps(keep, sort_keys=True).encode()).hexdigest()
    return out


@pytest.fixture
def runs(tmp_path: Path) -> tuple[Path, dict]:
    out = tmp_path / "runs"
    shutil.copytree(FIXTURE, out)
    return out, json.loads((out / "expected.json").read_text())


@pytest.mark.parametrize("name", ["split-mbeann", "openai-es"])
def test_format2_run_directory_resumes_to_the_uninterrupted_result(runs, name) -> None:
    out, expected = runs
    want = expected[name]
    assert len(_rows(out / name)) < len(want["history"])  # the fixture is a partial run
    resume(out / name, progress=False)
    rows = _rows(out / name)
    # Every column the fixture's code wrote is as it was; OpenAI-ES rows have gained the
    # common ``capacity`` column (empty on the rows restored from the checkpoint).
    assert [{k: r[k] for k in w} for r, w in zip(rows, want["history"], strict=True)] == want[
        "history"
    ]
    assert {k for r in rows for k in r} - {k for w in want["history"] for k in w} <= {"capacity"}
    assert _champions(out / name, sorted(want["champions"])) == want["champions"]


def test_old_run_directories_report(runs, tmp_path) -> None:
    """The run directories of 0.1.0 (format 1 and 2, MBEANN and OpenAI-ES) are reported as
    they are, partial ones with a warning."""
    from mbeann_jax.analysis.report import report

    out, _ = runs
    format1 = tmp_path / "format1"
    shutil.copytree(FIXTURE.parent / "format1_experiment", format1)
    rep = report([out, format1], tmp_path / "report")
    assert set(rep.final) == {"PointReach-v0", "Hopper-v5"}
    assert set(rep.final["PointReach-v0"]) == {"split-mbeann", "openai-es"}
    assert set(rep.final["Hopper-v5"]) == {"mbeann", "split-mbeann", "openai-es"}
    text = rep.markdown_path.read_text()
    assert "openai-es" in text.lower() and "## PointReach-v0" in text
