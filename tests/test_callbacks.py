"""The per-generation callback (``mbeann_jax.runs.driver.Generation``), stop requests that
resume to the uninterrupted result, the library's logging and the TensorBoard writer."""

from __future__ import annotations

import csv
import json
import logging
import struct

import numpy as np
import pytest

import mbeann_jax
from mbeann_jax import presets
from mbeann_jax.runs import es_run
from mbeann_jax.runs.driver import Generation, StopRun
from mbeann_jax.runs.evolution import TIMING_COLUMNS, RunRequest
from mbeann_jax.settings import es_config

TASK = "PointReach-v0"
SMALL = dict(population=6, generations=4, episode_steps=20, chunk_steps=10, checkpoint_every=0)


def _config(algorithm="split-mbeann", **extra):
    return presets.paper(TASK, algorithm, **{**SMALL, **extra})


def _csv(path, drop=TIMING_COLUMNS):
    """history.csv's rows as strings (the machine-dependent columns left out)."""
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


def _as_csv(row, drop=()):
    """A history row as ``history.csv`` writes it (floats by ``repr``)."""
    return {k: repr(v) if isinstance(v, float) else str(v) for k, v in row.items() if k not in drop}


class Recorder:
    """A callback that keeps every record and asks to stop after ``stop_at`` calls (by
    returning True, or by raising StopRun with ``raise_stop``)."""

    def __init__(self, stop_at=None, raise_stop=False):
        self.records: list[Generation] = []
        self.stop_at, self.raise_stop = stop_at, raise_stop

    def __call__(self, gen):
        self.records.append(gen)
        if self.stop_at is not None and len(self.records) == self.stop_at:
            if self.raise_stop:
                raise StopRun
            return True
        return None


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """A 2-trial, 4-generation toy run written to a run directory, with its records."""
    out = tmp_path_factory.mktemp("cb") / "split-mbeann"
    rec = Recorder()
    history = mbeann_jax.run(_config(), trials=2, seed=3, out=out, progress=False, callback=rec)
    return out, history, rec.records


def test_the_callback_sees_every_generation_in_order_with_the_rows_of_history_csv(uninterrupted):
    out, history, records = uninterrupted
    assert [g.generation for g in records] == [0, 1, 2, 3]
    assert [g.done for g in records] == [False, False, False, True]
    g0 = records[0]
    assert (g0.name, g0.algorithm, g0.task, g0.out, g0.index) == (
        "split-mbeann",
        "split-mbeann",
        TASK,
        out,
        0,
    )
    # Every row, the timing columns included, as history.csv holds it.
    rows = [r for g in records for r in g.rows]
    assert [_as_csv(r) for r in rows] == _csv(out / "history.csv", drop=())
    assert rows == history.rows
    assert [[r["trial"] for r in g.rows] for g in records] == [[0, 1]] * 4
    # The state after the generation: the one the next generation starts from.
    assert [g.state.generation for g in records] == [1, 2, 3, 4]
    # Rows are copies: changing them changes neither the history nor the state.
    records[0].rows[0]["best"] = -1e9
    assert history.rows[0]["best"] != -1e9


def test_champions_are_those_of_the_champion_files(uninterrupted):
    out, _, records = uninterrupted
    for g in (records[1], records[3]):
        champs = g.champions()
        assert [c.trial for c in champs] == [0, 1]
        for c, row in zip(champs, g.rows, strict=True):
            data = json.loads(
                (out / "champions" / f"trial{c.trial:02d}_gen{g.generation:04d}.json").read_text()
            )
            assert c.generation == g.generation == data["generation"]
            assert c.fitness == data["fitness"] == row["best"]
            assert c.genome.to_json() == data["genome"]
            assert c.normalizer == data["normalizer"]


@pytest.mark.parametrize("raise_stop", [False, True])
def test_a_stop_request_checkpoints_and_resume_gives_the_uninterrupted_run(
    uninterrupted, tmp_path, raise_stop
):
    full_dir, full, _ = uninterrupted
    out = tmp_path / "split-mbeann"
    rec = Recorder(stop_at=2, raise_stop=raise_stop)
    part = mbeann_jax.run(_config(), trials=2, seed=3, out=out, progress=False, callback=rec)
    assert [g.generation for g in rec.records] == [0, 1]
    assert len(part) == 4  # 2 generations x 2 trials
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["2"]
    later = Recorder()
    resumed = mbeann_jax.resume(out, progress=False, callback=later)
    assert [g.generation for g in later.records] == [2, 3]
    assert resumed.evolution_rows() == full.evolution_rows()
    assert _csv(out / "history.csv") == _csv(full_dir / "history.csv")
    for name in ("trial00_best.json", "trial01_best.json", "trial01_gen0003.json"):
        assert (out / "champions" / name).read_text() == (full_dir / "champions" / name).read_text()


def test_run_together_reports_every_run_and_a_stop_stops_them_all(uninterrupted, tmp_path):
    _, full, _ = uninterrupted
    requests = [
        RunRequest(_config(), 2, 3, tmp_path / "a"),
        RunRequest(_config("mbeann"), 1, 0, tmp_path / "b"),
    ]
    rec = Recorder(stop_at=3)  # the first run's second generation: the second is still told
    parts = mbeann_jax.run_together(requests, progress=False, callback=rec)
    assert [(g.index, g.name, g.generation) for g in rec.records] == [
        (0, "a", 0),
        (1, "b", 0),
        (0, "a", 1),
        (1, "b", 1),
    ]
    assert [len(h) for h in parts] == [4, 2]
    for name in ("a", "b"):
        assert sorted(p.name for p in (tmp_path / name / "checkpoints").iterdir()) == ["2"]
    resumed = mbeann_jax.run_together(
        [RunRequest(r.config, r.trials, r.seed, r.out, True) for r in requests], progress=False
    )
    assert resumed[0].evolution_rows() == full.evolution_rows()


def test_the_openai_es_run_reports_its_generations_and_resumes_after_a_stop(tmp_path):
    config = es_config.preset(TASK, generations=4, pairs=4, episode_steps=20, chunk_steps=10)
    args = dict(trials=2, seed=1, checkpoint_every=0)
    full_rec = Recorder()
    full = es_run.run_openai_es(TASK, config, out=tmp_path / "full", callback=full_rec, **args)
    assert [g.generation for g in full_rec.records] == [0, 1, 2, 3]
    assert [r for g in full_rec.records for r in g.rows] == full.rows
    g = full_rec.records[2]
    assert (g.name, g.algorithm) == ("full", "openai-es")
    champs = g.champions()
    for c, row in zip(champs, g.rows, strict=True):
        data = json.loads(
            (tmp_path / "full" / "champions" / f"trial{c.trial:02d}_gen0002.json").read_text()
        )
        assert c.fitness == data["fitness"] == row["best"]
        assert c.genome.to_json() == data["genome"]

    out = tmp_path / "stopped"
    part = es_run.run_openai_es(TASK, config, out=out, callback=Recorder(stop_at=1), **args)
    assert len(part.rows) == 2
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["1"]
    assert not (out / "champions" / "trial00_final_center.json").exists()
    resumed = mbeann_jax.resume(out, progress=False)
    drop = set(TIMING_COLUMNS)
    strip = [{k: v for k, v in r.items() if k not in drop} for r in resumed.rows]
    assert strip == [{k: v for k, v in r.items() if k not in drop} for r in full.rows]
    final = "trial01_final_center.json"
    assert (out / "champions" / final).read_bytes() == (
        tmp_path / "full" / "champions" / final
    ).read_bytes()


def test_an_experiment_stopped_by_its_callback_defers_the_rest_and_continues(tmp_path):
    algs = ["split-mbeann", "mbeann"]
    settings = dict(SMALL, generations=3)

    def call(out, callback=None):
        return mbeann_jax.experiment(
            TASK, algs, trials=1, out=out, batch_algorithms=False, callback=callback, **settings
        )

    full = call(tmp_path / "full")
    assert full.complete
    rec = Recorder(stop_at=2)
    first = call(tmp_path / "part", rec)
    assert [(g.name, g.generation) for g in rec.records] == [
        ("split-mbeann", 0),
        ("split-mbeann", 1),
    ]
    assert first.actions == {"split-mbeann": "ran", "mbeann": "deferred"}
    assert first.status == {"split-mbeann": "partial", "mbeann": "new"}
    later = Recorder()
    second = call(tmp_path / "part", later)
    assert second.complete
    assert [(g.name, g.generation) for g in later.records] == [
        ("split-mbeann", 2),
        ("mbeann", 0),
        ("mbeann", 1),
        ("mbeann", 2),
    ]
    for a in algs:
        assert _csv(tmp_path / "part" / a / "history.csv") == _csv(
            tmp_path / "full" / a / "history.csv"
        )


def test_a_callback_that_is_not_callable_is_refused_before_anything_is_written(tmp_path):
    out = tmp_path / "never"
    calls = [
        lambda: mbeann_jax.run(_config(), out=out, callback="print"),
        lambda: mbeann_jax.run_together([RunRequest(_config(), out=out)], callback=3),
        lambda: mbeann_jax.resume(out, callback=[]),
        lambda: mbeann_jax.experiment(TASK, ["mbeann"], trials=1, out=out, callback=1.5),
        lambda: es_run.run_openai_es(TASK, es_config.preset(TASK), out=out, callback=object()),
    ]
    for call in calls:
        with pytest.raises(TypeError, match="callback must be a callable"):
            call()
    assert not out.exists()


def test_the_library_logs_on_the_mbeann_jax_logger_and_prints_nothing(tmp_path, caplog, capsys):
    caplog.set_level(logging.DEBUG, logger="mbeann_jax")
    mbeann_jax.run(_config(generations=2), trials=1, out=tmp_path / "r", progress=False)
    mine = [r for r in caplog.records if r.name.startswith("mbeann_jax")]
    lines = [r.getMessage() for r in mine if r.name == "mbeann_jax.runs"]
    assert [ln.split(":")[0] for ln in lines] == ["r generation 0", "r generation 1"]
    assert all(r.levelno == logging.DEBUG for r in mine if r.name == "mbeann_jax.runs")
    # A time limit's stop is a WARNING; a callback's an INFO line.
    caplog.clear()
    mbeann_jax.run(_config(generations=3), out=tmp_path / "t", progress=False, time_limit=1e-9)
    mbeann_jax.run(_config(), out=tmp_path / "c", progress=False, callback=lambda g: True)
    said = [r for r in caplog.records if r.name == "mbeann_jax.runs" and r.levelno > logging.DEBUG]
    assert [r.levelname for r in said] == ["WARNING", "INFO"]
    assert said[0].getMessage().startswith("time limit: stopping after 1 generation(s)")
    assert said[1].getMessage().startswith("a callback asked to stop after c generation 0")
    assert capsys.readouterr().out == ""


def test_the_command_line_shows_the_run_loops_records_on_stderr(capsys):
    from mbeann_jax.cli import command_line_logging

    runs, envs = logging.getLogger("mbeann_jax.runs"), logging.getLogger("mbeann_jax.envs")
    with command_line_logging():
        runs.info("gen    0 trial  0 best 1.00")
        runs.debug("not shown")
        envs.info("Failed to import warp: not shown either")
        envs.warning("shown")
    assert capsys.readouterr() == ("", "gen    0 trial  0 best 1.00\nmbeann-jax: warning: shown\n")
    assert logging.getLogger("mbeann_jax").handlers == []  # undone on leaving


# ---------------------------------------------------------------------- TensorBoard


def _read_events(folder):
    """Every scalar of the event files in ``folder``: {tag: {step: value}} (TFRecord framing:
    length, its CRC, the serialized Event, its CRC)."""
    from tensorboardX.proto import event_pb2

    scalars: dict[str, dict[int, float]] = {}
    files = sorted(folder.glob("events.out.tfevents.*"))
    assert files, f"no event file in {folder}"
    for path in files:
        data = path.read_bytes()
        i = 0
        while i < len(data):
            (length,) = struct.unpack("<Q", data[i : i + 8])
            event = event_pb2.Event.FromString(data[i + 12 : i + 12 + length])
            i += 12 + length + 4
            for v in event.summary.value:
                scalars.setdefault(v.tag, {})[event.step] = v.simple_value
    return scalars


def test_tensorboard_scalars_match_history_csv(tmp_path):
    pytest.importorskip("tensorboardX")
    from mbeann_jax.runs.logging_hooks import SCALARS, TensorBoardCallback

    out, logdir = tmp_path / "split-mbeann", tmp_path / "tb"
    with TensorBoardCallback(logdir) as tb:
        mbeann_jax.run(_config(generations=3), trials=2, seed=1, out=out, callback=tb)
    assert sorted(p.name for p in (logdir / "split-mbeann").iterdir()) == ["trial00", "trial01"]
    rows = _csv(out / "history.csv", drop=())
    for k in (0, 1):
        scalars = _read_events(logdir / "split-mbeann" / f"trial{k:02d}")
        mine = [r for r in rows if int(r["trial"]) == k]
        expected = [c for c in SCALARS if c in rows[0]]
        assert sorted(scalars) == sorted(expected)
        assert {"best", "mean", "best_ever", "best_hidden", "best_links", "env_steps"} <= set(
            scalars
        )
        for column in expected:
            want = {int(r["generation"]): np.float32(float(r[column])) for r in mine}
            got = {g: np.float32(v) for g, v in scalars[column].items()}
            assert got == want, column


def test_tensorboard_flag_of_the_command_line(tmp_path):
    pytest.importorskip("tensorboardX")
    from mbeann_jax.cli import main

    out, logdir = tmp_path / "run", tmp_path / "tb"
    argv = ["run", "--task", TASK, "--algorithm", "mbeann", "--population", "6"]
    argv += ["--generations", "2", "--episode-steps", "20", "--chunk-steps", "10"]
    argv += ["--out", str(out)]
    assert main([*argv, "--no-progress", "--tensorboard", str(logdir)]) == 0
    scalars = _read_events(logdir / "run" / "trial00")
    rows = _csv(out / "history.csv")
    assert scalars["best_ever"] == {
        int(r["generation"]): float(np.float32(float(r["best_ever"]))) for r in rows
    }


def test_tensorboard_callback_rejects_bad_scalars(tmp_path):
    pytest.importorskip("tensorboardX")
    from mbeann_jax.runs.logging_hooks import TensorBoardCallback

    with pytest.raises(TypeError, match="scalars must be a sequence"):
        TensorBoardCallback(tmp_path, scalars="best")


def test_no_module_of_the_library_but_the_command_line_calls_print():
    """The library's output goes through ``logging``; only the command line prints."""
    import ast
    from pathlib import Path

    package = Path(mbeann_jax.__file__).parent
    allowed = {"cli.py", "cli_checks.py", "launch.py"}
    calls = []
    for path in sorted(package.rglob("*.py")):
        if path.relative_to(package).as_posix() in allowed:
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "print":
                calls.append(f"{path.relative_to(package)}:{node.lineno}")
    assert calls == []
