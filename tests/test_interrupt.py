"""Interrupts and failed starts: what a run directory holds afterwards, and what may follow.

An interrupt (``KeyboardInterrupt``: Ctrl-C, or SIGTERM on the command line) checkpoints every
run at its last complete generation, whether it lands in a callback, in an evaluation or
while a generation's files are being written, and ``resume`` then gives exactly the
uninterrupted history; the command line's one line says what was saved, read back from the
directory. A run that fails before its first generation leaves a directory that the
corrected run may replace; one with a completed generation stays protected. The runs are the
toy task's, tiny (``tests/test_callbacks.py``'s settings); the subprocess test of a real
SIGINT and SIGTERM is ``tests/test_bad_input.py``'s.
"""

from __future__ import annotations

import csv
import io
from contextlib import redirect_stderr

import pytest

import mbeann_jax
from mbeann_jax import cli, cli_checks, presets
from mbeann_jax.evaluation.registry import get_evaluator
from mbeann_jax.formats import checkpoint as ckpt
from mbeann_jax.runs import evolution
from mbeann_jax.runs.evolution import TIMING_COLUMNS
from mbeann_jax.runs.run_dir import RunDirectory, RunSpec, run_status
from mbeann_jax.settings import es_config

TASK = "PointReach-v0"
SMALL = dict(population=6, generations=5, episode_steps=20, chunk_steps=10)
ES_SMALL = dict(generations=4, pairs=4, episode_steps=20, chunk_steps=10)


def _config(**extra):
    return presets.paper(TASK, "split-mbeann", **{**SMALL, **extra})


def _csv(path):
    """history.csv's rows as strings, the timing columns left out."""
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(f)]


def _steps(out):
    return ckpt.all_steps(out / "checkpoints")


class Failing:
    """An evaluator that raises ``error`` on its ``fail_at``-th call (from 1), else is ``inner``."""

    def __init__(self, inner, error, fail_at=1):
        self.inner, self.error, self.fail_at, self.calls = inner, error, fail_at, 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def evaluate(self, *args, **kwargs):
        self.calls += 1
        if self.calls == self.fail_at:
            raise self.error
        return self.inner.evaluate(*args, **kwargs)


def _interrupt_after(generation):
    def callback(g):
        if g.generation == generation:
            raise KeyboardInterrupt

    return callback


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """The uninterrupted 2-trial, 5-generation run."""
    out = tmp_path_factory.mktemp("full") / "run"
    mbeann_jax.run(_config(), trials=2, seed=3, out=out, progress=False)
    return out


def test_an_interrupt_in_a_callback_saves_that_generation_and_resume_completes_it(full, tmp_path):
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt) as caught:
        mbeann_jax.run(
            _config(), trials=2, seed=3, out=out, progress=False, callback=_interrupt_after(2)
        )
    assert _steps(out) == [3]  # the default checkpoint_every (10) would have saved none
    assert caught.value.__notes__ == [
        f"{out}: checkpoint after generation 2 saved; resume continues it"
    ]
    args = cli.build_parser().parse_args(["run", "--task", TASK, "--algorithm", "mbeann"])
    args.out = str(out)
    assert cli_checks.interrupted_message(args, caught.value) == (
        f"mbeann-jax: interrupted (Ctrl-C): {out} holds a checkpoint after generation 2; "
        f"continue with `mbeann-jax resume {out}`"
    )
    mbeann_jax.resume(out, progress=False)
    assert _csv(out / "history.csv") == _csv(full / "history.csv")


def test_an_interrupt_while_a_generation_is_written_drops_that_generation(
    full, tmp_path, monkeypatch
):
    """Generation 3 is told (its state has moved on) but its files are cut short: the state of
    generation 2 is the one saved, and resume evaluates generation 3 again."""
    original = RunDirectory.champion

    def champion(self, name, champion):
        if champion.generation == 3:
            raise KeyboardInterrupt
        original(self, name, champion)

    monkeypatch.setattr(RunDirectory, "champion", champion)
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        mbeann_jax.run(_config(), trials=2, seed=3, out=out, progress=False)
    monkeypatch.undo()
    assert _steps(out) == [3]
    mbeann_jax.resume(out, progress=False)
    assert _csv(out / "history.csv") == _csv(full / "history.csv")


def test_an_interrupt_during_a_checkpoint_save_keeps_the_previous_one(full, tmp_path, monkeypatch):
    """Ctrl-C inside orbax's save of step 3 (its arrays written, its metadata not): step 3 stays
    an unfinished temporary folder, step 2 is intact and is what resume continues from."""
    import orbax.checkpoint as ocp

    handler = ocp.handlers.JsonCheckpointHandler
    original, calls = handler.async_save, []

    def async_save(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return original(self, *args, **kwargs)

    monkeypatch.setattr(handler, "async_save", async_save)
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt) as caught:
        mbeann_jax.run(_config(checkpoint_every=1), trials=2, seed=3, out=out, progress=False)
    monkeypatch.undo()
    assert _steps(out) == [1, 2]
    assert any(p.name.startswith("3.") for p in (out / "checkpoints").iterdir())
    assert caught.value.__notes__ == [
        f"{out}: checkpoint after generation 1 saved; resume continues it"
    ]
    mbeann_jax.resume(out, progress=False)
    assert _csv(out / "history.csv") == _csv(full / "history.csv")


def test_an_interrupt_during_an_evaluation_saves_the_generation_before(full, tmp_path):
    out = tmp_path / "run"
    config = _config()
    failing = Failing(get_evaluator(config.eval_spec()), KeyboardInterrupt, fail_at=3)
    with pytest.raises(KeyboardInterrupt):
        mbeann_jax.run(config, trials=2, seed=3, out=out, progress=False, evaluator=failing)
    assert _steps(out) == [2]
    mbeann_jax.resume(out, progress=False)
    assert _csv(out / "history.csv") == _csv(full / "history.csv")


def test_an_interrupt_before_any_generation_saves_nothing_and_says_so(tmp_path, monkeypatch):
    """On the command line: one line saying nothing can be resumed, and the same command then
    runs (the directory holds no completed generation)."""
    out = tmp_path / "run"
    argv = ["run", "--task", TASK, "--algorithm", "split-mbeann", "--population", "6"]
    argv += ["--generations", "2", "--episode-steps", "20", "--out", str(out), "--no-progress"]
    real = evolution.get_evaluator
    monkeypatch.setattr(
        evolution, "get_evaluator", lambda spec: Failing(real(spec), KeyboardInterrupt)
    )
    err = io.StringIO()
    with redirect_stderr(err):
        assert cli.main(argv) == cli_checks.INTERRUPTED
    assert err.getvalue() == (
        f"mbeann-jax: interrupted (Ctrl-C): no generation of {out} completed, so nothing was "
        "saved and nothing can be resumed; run the same command again to start it\n"
    )
    assert (out / "config.json").exists() and _steps(out) == []
    monkeypatch.undo()
    with redirect_stderr(io.StringIO()):
        assert cli.main(argv) == 0
    assert len(_csv(out / "history.csv")) == 2


def test_an_openai_es_run_interrupted_resumes_to_the_uninterrupted_result(tmp_path):
    config = es_config.preset(TASK, **ES_SMALL)
    args = dict(trials=2, seed=1)
    full = mbeann_jax.run(config, out=tmp_path / "full", progress=False, **args)
    out = tmp_path / "part"
    with pytest.raises(KeyboardInterrupt) as caught:
        mbeann_jax.run(config, out=out, callback=_interrupt_after(1), progress=False, **args)
    assert _steps(out) == [2]
    assert caught.value.__notes__ == [
        f"{out}: checkpoint after generation 1 saved; resume continues it"
    ]
    resumed = mbeann_jax.resume(out, progress=False)
    strip = [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in resumed.rows]
    assert strip == [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in full.rows]
    assert _csv(out / "history.csv") == _csv(tmp_path / "full" / "history.csv")
    for name in ("trial00_best.json", "trial01_final_center.json"):
        part, whole = (d / "champions" / name for d in (out, tmp_path / "full"))
        assert part.read_bytes() == whole.read_bytes()


def test_an_interrupted_experiment_checkpoints_every_run_and_continues(tmp_path):
    algs = ["split-mbeann", "openai-es"]
    settings = dict(SMALL, generations=3, es_env_steps=400)

    def call(out, callback=None):
        return mbeann_jax.experiment(TASK, algs, trials=1, out=out, callback=callback, **settings)

    assert call(tmp_path / "full").complete
    out = tmp_path / "part"
    with pytest.raises(KeyboardInterrupt):
        call(out, _interrupt_after(0))
    assert _steps(out / "split-mbeann") == [1] and _steps(out / "openai-es") == [1]
    args = cli.build_parser().parse_args(["experiment", "--task", TASK, "--algorithms", "x"])
    args.out, args.algorithms = str(out), ",".join(algs)
    assert cli_checks.interrupted_message(args, cli_checks.Terminated()) == (
        f"mbeann-jax: interrupted (SIGTERM): {out}: split-mbeann checkpoint after generation 0, "
        "openai-es checkpoint after generation 0; run the same `mbeann-jax experiment` command "
        "again to continue"
    )
    assert call(out).complete
    for a in algs:
        assert _csv(out / a / "history.csv") == _csv(tmp_path / "full" / a / "history.csv")


# ---------------------------------------------------------------------- failed starts


def test_a_run_that_failed_before_generation_0_is_replaced_by_the_corrected_one(full, tmp_path):
    out = tmp_path / "run"
    big = _config(population=8)
    failing = Failing(get_evaluator(big.eval_spec()), MemoryError("out of memory"))
    with pytest.raises(MemoryError):
        mbeann_jax.run(big, trials=2, seed=3, out=out, progress=False, evaluator=failing)
    assert (out / "config.json").exists() and _csv(out / "history.csv") == []
    # The corrected run (other settings) proceeds, and is the run it is alone.
    mbeann_jax.run(_config(), trials=2, seed=3, out=out, progress=False)
    assert _csv(out / "history.csv") == _csv(full / "history.csv")
    assert sorted(p.name for p in (out / "champions").iterdir()) == sorted(
        p.name for p in (full / "champions").iterdir()
    )
    # A directory with a completed generation is still protected.
    with pytest.raises(ValueError, match="already holds a run; resume it"):
        mbeann_jax.run(_config(), trials=2, seed=3, out=out, progress=False)
    part = tmp_path / "part"
    mbeann_jax.run(_config(), trials=2, seed=3, out=part, progress=False, stop_after=1)
    assert _steps(part) == []  # one history row, no checkpoint: still a run to resume
    with pytest.raises(ValueError, match="already holds a run; resume it"):
        mbeann_jax.run(_config(), trials=2, seed=3, out=part, progress=False)


def test_an_openai_es_run_and_an_experiment_that_failed_first_are_replaced(tmp_path, monkeypatch):
    config = es_config.preset(TASK, **ES_SMALL)
    out = tmp_path / "es"
    bad = config.replace(pairs=5)
    failing = Failing(get_evaluator(bad.eval_spec()), ValueError("fitness of shape (3,)"))
    with pytest.raises(ValueError, match="fitness of shape"):
        mbeann_jax.run(bad, trials=2, seed=1, out=out, evaluator=failing, progress=False)
    assert run_status(out, RunSpec(config, 2, 1)) == "new"  # the other settings are not checked
    mbeann_jax.run(config, trials=2, seed=1, out=out, resume=True, stop_after=1, progress=False)
    with pytest.raises(ValueError, match="pairs"):
        run_status(out, RunSpec(bad, 2, 1))

    exp = tmp_path / "exp"
    real = evolution.get_evaluator
    monkeypatch.setattr(
        evolution, "get_evaluator", lambda spec: Failing(real(spec), RuntimeError("boom"))
    )
    with pytest.raises(RuntimeError, match="boom"):
        mbeann_jax.experiment(TASK, ["mbeann"], trials=1, out=exp, **dict(SMALL, population=8))
    monkeypatch.undo()
    result = mbeann_jax.experiment(TASK, ["mbeann"], trials=1, out=exp, **SMALL)
    assert result.complete and result.actions == {"mbeann": "ran"}
    with pytest.raises(ValueError, match="population"):
        mbeann_jax.experiment(TASK, ["mbeann"], trials=1, out=exp, **dict(SMALL, population=8))
