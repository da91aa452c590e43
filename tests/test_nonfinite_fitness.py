"""A non-finite fitness counts as -inf, from selection to the report (docs/problems.md)."""

from __future__ import annotations

import csv
import json
import logging
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from mbeann_jax import cli, presets, run


def _strict_json(path: Path) -> object:
    def refuse(name: str) -> None:
        raise AssertionError(f"{path} holds {name}")

    return json.loads(path.read_text(), parse_constant=refuse)


def _rows(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "history.csv", newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def all_nan_run(tmp_path_factory) -> tuple[Path, int, str, str]:
    """``mbeann-jax run`` of a problem whose fitness is NaN for every network."""
    out = tmp_path_factory.mktemp("nonfinite") / "all-nan"
    argv = ["run", "--task", "_nonfinite_problems:ALL_NAN", "--algorithm", "split-mbeann"]
    argv += ["--trials", "2", "--population", "8", "--generations", "2", "--out", str(out)]
    capture = _Capture()
    with capture:
        status = cli.main([*argv, "--no-progress"])
    return out, status, capture.out, capture.err


class _Capture:
    """stdout and stderr of a block (a module-scoped fixture cannot use capsys)."""

    def __enter__(self) -> None:
        import contextlib
        import io

        self._out, self._err = io.StringIO(), io.StringIO()
        self._stack = contextlib.ExitStack()
        self._stack.enter_context(contextlib.redirect_stdout(self._out))
        self._stack.enter_context(contextlib.redirect_stderr(self._err))

    def __exit__(self, *exc: object) -> None:
        self._stack.close()
        self.out, self.err = self._out.getvalue(), self._err.getvalue()


def test_an_all_nan_run_says_how_many_episodes_were_non_finite_and_fails(all_nan_run):
    out, status, stdout, stderr = all_nan_run
    assert status == 1  # no trial has a finite fitness: not a success
    assert stdout.splitlines()[:2] == [
        f"trial {k}: no finite fitness after 2 generations (16 episode(s) non-finite, each "
        "counted as -inf): no best champion"
        for k in (0, 1)
    ]
    for g in (0, 1):  # a warning per generation
        assert (
            f"mbeann-jax: warning: all-nan generation {g}: no finite fitness in trial(s) 0, 1 "
            "(16 non-finite episode(s): NaN or infinite, each counts as -inf)"
        ) in stderr
    assert f"mbeann-jax: error: no trial of {out} has a finite fitness" in stderr
    assert "Traceback" not in stderr and "RuntimeWarning" not in stderr


def test_its_files_stay_finite_json_and_count_the_episodes(all_nan_run):
    out = all_nan_run[0]
    rows = _rows(out)
    assert len(rows) == 4 and all(r["n_diverged"] == "8" for r in rows)
    assert all(math.isnan(float(r[c])) for r in rows for c in ("best", "mean", "best_ever"))
    champions = sorted(p.name for p in (out / "champions").iterdir())
    assert not [c for c in champions if c.endswith("_best.json")]  # -inf is never a best
    assert champions == [f"trial{k:02d}_gen{g:04d}.json" for k in (0, 1) for g in (0, 1)]
    for path in [out / "config.json", *(out / "champions").iterdir()]:
        data = _strict_json(path)
        if "genome" in data:
            assert data["fitness"] is None  # formats.md: null when not finite


def test_report_and_evaluate_say_so_instead_of_warnings(all_nan_run, tmp_path, capsys):
    out = all_nan_run[0]
    rep = tmp_path / "report"
    capsys.readouterr()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's RuntimeWarnings fail the test
        assert cli.main(["report", str(out), "--out", str(rep)]) == 0
    err = capsys.readouterr().err
    message = "trial(s) 0, 1 of {} never had a finite fitness (every evaluation NaN or infinite, "
    assert message.format(out) + "32 episodes" in err and "mbeann-jax: warning: " in err
    assert message.format(f"`{out}`") in (rep / "report.md").read_text()
    assert "| SPLIT-MBEANN | 0 | - | - | - | - | - |" in (rep / "report.md").read_text()
    data = _strict_json(rep / "report.json")
    assert data["tasks"]["_nonfinite_problems:ALL_NAN"]["final_best"] == {"split-mbeann": []}

    assert cli.main(["evaluate", str(out), "--episodes", "2"]) == 2
    err = capsys.readouterr().err
    assert f"no trial of {out} had a finite fitness in its 2 generation(s)" in err
    assert "32 episodes" in err and err.count("\n") == 1


def test_some_non_finite_episodes_are_counted_and_the_run_goes_on(tmp_path, caplog):
    config = presets.for_task("_nonfinite_problems:SOME_NAN", population=40, generations=3)
    with caplog.at_level(logging.WARNING, logger="mbeann_jax"):
        history = run(config, trials=2, seed=1, out=tmp_path / "r")
    bad = history.column("n_diverged")
    assert bad.sum() > 0 and np.all(bad < 40)  # about half of the initial networks are NaN
    assert np.all(np.isfinite(history.column("best"))) and np.all(history.column("best") <= 0.5)
    assert not caplog.records  # every generation had a finite fitness: nothing to warn about
    best = _strict_json(tmp_path / "r" / "champions" / "trial00_best.json")
    assert math.isfinite(best["fitness"])


def test_the_summary_line_counts_them(tmp_path, capsys):
    argv = ["run", "--task", "_nonfinite_problems:SOME_NAN", "--algorithm", "in-mbeann"]
    argv += ["--population", "20", "--generations", "1", "--out", str(tmp_path / "r")]
    assert cli.main([*argv, "--no-progress"]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    n = int(_rows(tmp_path / "r")[0]["n_diverged"])
    assert 0 < n < 20
    assert line.startswith("trial 0: best fitness ") and line.endswith(
        f" after 1 generations ({n} episode(s) non-finite, each counted as -inf)"
    )
