"""``run_together``: several algorithms in shared device batches give each run's own results."""

from __future__ import annotations

import csv
import json

import pytest

from mbeann_jax import presets
from mbeann_jax.runs import driver
from mbeann_jax.runs.evolution import TIMING_COLUMNS, RunRequest, resume, run, run_together

SMALL = dict(
    population=6,
    generations=5,
    episode_steps=30,
    p_node=0.5,
    p_link=1.0,
    calc_obstat_prob=0.5,
    chunk_steps=10,
    checkpoint_every=2,
)


def _config(algorithm, **extra):
    return presets.paper("PointReach-v0", algorithm, **{**SMALL, **extra})


def _requests(tmp, resume_=False):
    # Different populations, trial counts, seeds and generation counts, with and without input
    # normalization (MBEANN's inputs are not clipped): all share one batch.
    return [
        RunRequest(_config("split-mbeann"), trials=2, seed=5, out=tmp / "split", resume=resume_),
        RunRequest(
            _config("in-mbeann", population=8, generations=3),
            trials=1,
            seed=9,
            out=tmp / "in",
            resume=resume_,
        ),
        RunRequest(_config("mbeann"), trials=2, seed=3, out=tmp / "mbeann", resume=resume_),
    ]


def _rows(history):
    return history.evolution_rows()


def _csv(path):
    with open(path) as f:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def together(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("together")
    calls, executed = [], []
    real = driver.step

    def spy(runs, evaluator):
        calls.append(tuple(r.spec.config.algorithm for r in runs))
        told, result, rows = real(runs, evaluator)
        executed.append(result.executed_steps)  # the evaluator call's, all runs together
        return told, result, rows

    driver.step = spy
    try:
        histories = run_together(_requests(tmp), progress=False)
    finally:
        driver.step = real
    return tmp, histories, calls, executed


def test_shared_batches_give_each_run_its_own_results(together):
    tmp, histories, _, _ = together
    for req, hist in zip(_requests(tmp), histories, strict=True):
        alone = run(req.config, req.trials, req.seed, progress=False)
        assert len(hist) == req.trials * req.config.generations
        assert _rows(hist) == _rows(alone)


def test_capacity_column_is_the_runs_own_whatever_shares_its_batch(tmp_path):
    # A run whose networks grow past the first capacity buckets beside one whose networks do
    # not (native MuJoCo: no compilation): the shared batch is padded to the larger networks,
    # but each run records the capacity of its own, so its history is the one it has alone
    # (also after a resume that puts it beside other generations of the other run).
    native = dict(population=6, generations=8, episode_steps=10, backend="mujoco", threads=1)
    grows = presets.paper("Hopper-v5", "mbeann", p_node=1.0, p_link=1.0, **native)
    stays = presets.paper("Hopper-v5", "split-mbeann", p_node=0.0, p_link=0.0, **native)
    together = run_together([RunRequest(grows), RunRequest(stays)], progress=False)
    alone = [run(c, progress=False) for c in (grows, stays)]
    assert [r["capacity"] for r in alone[0].rows] != [r["capacity"] for r in alone[1].rows]
    assert {r["capacity"] for r in alone[1].rows} == {32}
    for a, b in zip(together, alone, strict=True):
        assert a.evolution_rows() == b.evolution_rows()
    for h in (*together, *alone):  # native MuJoCo steps only running episodes
        assert [r["env_steps_executed"] for r in h.rows] == [r["env_steps"] for r in h.rows]


def test_every_algorithm_shares_each_generation_batch(together):
    _, _, calls, _ = together
    # Generations 0-2: all three together; 3-4: IN-MBEANN has finished.
    assert calls == [("split-mbeann", "in-mbeann", "mbeann")] * 3 + [("split-mbeann", "mbeann")] * 2


def test_executed_env_steps_of_a_joint_mjx_batch_add_up_to_the_calls(together):
    tmp, histories, _, executed = together
    # The lockstep batch steps every episode (and padding row) until its loop ends: each
    # trial's executed steps are at least its taken ones, and the rows of all runs of one
    # evaluator call (generation g: one call) add up to exactly that call's executed steps.
    rows = [r for h in histories for r in h.rows]
    assert all(r["env_steps_executed"] >= r["env_steps"] for r in rows)
    assert sum(r["env_steps_executed"] for r in rows) > sum(r["env_steps"] for r in rows)
    per_call = [
        sum(r["env_steps_executed"] for r in rows if r["generation"] == g) for g in range(5)
    ]
    assert per_call == executed
    with open(tmp / "split" / "history.csv") as f:
        written = [int(r["env_steps_executed"]) for r in csv.DictReader(f)]
    assert written == [r["env_steps_executed"] for r in histories[0].rows]


def test_interrupted_shared_run_resumes_to_the_same_files(together, tmp_path):
    full_dir, full, _, _ = together
    partial = run_together(_requests(tmp_path), progress=False, stop_after=3)
    assert [len(h) for h in partial] == [6, 3, 6]
    # Checkpoints every 2 generations: SPLIT and MBEANN resume from generation 2, IN-MBEANN
    # finished (3 generations) and was checkpointed at its end.
    assert sorted(p.name for p in (tmp_path / "split" / "checkpoints").iterdir()) == ["2"]
    assert sorted(p.name for p in (tmp_path / "in" / "checkpoints").iterdir()) == ["2", "3"]
    resumed = run_together(_requests(tmp_path, resume_=True), progress=False)
    for a, b in zip(resumed, full, strict=True):
        assert a.evolution_rows() == b.evolution_rows()
    for name in ("split", "in", "mbeann"):
        assert _csv(tmp_path / name / "history.csv") == _csv(full_dir / name / "history.csv")
        a = json.loads((tmp_path / name / "champions" / "trial00_best.json").read_text())
        b = json.loads((full_dir / name / "champions" / "trial00_best.json").read_text())
        assert a == b
    # Each run directory also resumes alone, as a finished run.
    assert resume(tmp_path / "in", progress=False).evolution_rows() == full[1].evolution_rows()


def test_bad_requests(tmp_path):
    with pytest.raises(ValueError, match="at least one"):
        run_together([])
    same = [RunRequest(_config("mbeann"), out=tmp_path / "x")] * 2
    with pytest.raises(ValueError, match="same run directory"):
        run_together(same)
    with pytest.raises(ValueError, match="RunRequest"):
        run_together([_config("mbeann")])
    with pytest.raises(ValueError, match="trials must be"):
        run_together([RunRequest(_config("mbeann"), trials=0)])
    with pytest.raises(ValueError, match="resume=True needs"):
        run_together([RunRequest(_config("mbeann"), resume=True)])


def test_experiment_es_baseline_waits_for_the_mbeann_runs(tmp_path):
    from mbeann_jax.runs.experiment import experiment

    settings = dict(population=6, generations=2, episode_steps=20, chunk_steps=10)
    algs = ["split-mbeann", "openai-es"]
    first = experiment("PointReach-v0", algs, trials=1, out=tmp_path, stop_after=1, **settings)
    # SPLIT-MBEANN's run is partial: the baseline's env-step budget is not known yet.
    assert first.actions == {"split-mbeann": "ran", "openai-es": "waiting"}
    assert first.status == {"split-mbeann": "partial", "openai-es": "new"}
    assert not (tmp_path / "openai-es").exists()
    second = experiment("PointReach-v0", algs, trials=1, out=tmp_path, **settings)
    assert second.actions == {"split-mbeann": "resumed", "openai-es": "ran"}
    assert second.complete


def test_experiment_es_alone_at_a_given_budget_equals_the_es_of_the_full_experiment(tmp_path):
    from mbeann_jax.runs.es_run import env_steps_of_run
    from mbeann_jax.runs.experiment import experiment

    settings = dict(population=6, generations=2, episode_steps=20, chunk_steps=10)
    full = experiment(
        "PointReach-v0", ["split-mbeann", "openai-es"], trials=1, out=tmp_path / "full", **settings
    )
    assert full.complete
    budget = env_steps_of_run(tmp_path / "full" / "split-mbeann")
    alone = experiment(
        "PointReach-v0",
        "openai-es",
        trials=1,
        out=tmp_path / "alone",
        es_env_steps=budget,
        **settings,
    )
    assert alone.actions == {"openai-es": "ran"} and alone.complete
    # The same budget gives the same baseline, row for row, as the one run after SPLIT-MBEANN.
    es_rows = _csv(tmp_path / "alone" / "openai-es" / "history.csv")
    assert es_rows == _csv(tmp_path / "full" / "openai-es" / "history.csv")
    assert len(es_rows) == 2  # 240 env steps: two generations of 1 + 2 x 3 episodes of 20 steps
    record = json.loads((tmp_path / "alone" / "experiment.json").read_text())
    assert record["es_env_steps"] == budget == 240
    again = experiment(
        "PointReach-v0",
        "openai-es",
        trials=1,
        out=tmp_path / "alone",
        es_env_steps=budget,
        **settings,
    )
    assert again.actions == {"openai-es": "skipped"}
    with pytest.raises(ValueError, match="env_step_budget"):
        experiment(
            "PointReach-v0",
            "openai-es",
            trials=1,
            out=tmp_path / "alone",
            es_env_steps=budget + 20,
            **settings,
        )


def test_experiment_es_with_a_given_budget_runs_beside_the_mbeann_runs(tmp_path, monkeypatch):
    """With es_env_steps the baseline joins the MBEANN runs' device batch (its own trials and
    seed allowed), and on the toy task every run still equals, bitwise, the one it has alone."""
    from mbeann_jax.runs.experiment import experiment

    settings = dict(population=6, generations=2, episode_steps=20, chunk_steps=10)
    rounds = []
    real = driver.evaluate_batch

    def spy(evaluator, batch, steps):
        rounds.append(len(batch))
        return real(evaluator, batch, steps)

    monkeypatch.setattr(driver, "evaluate_batch", spy)

    def run_beside():
        return experiment(
            "PointReach-v0",
            ["split-mbeann", "openai-es"],
            trials=1,
            seed=1,
            out=tmp_path / "beside",
            es_env_steps=240,
            es_trials=2,
            es_seed=0,
            checkpoint_every=1,
            keep_checkpoints=1,
            **settings,
        )

    beside = run_beside()
    assert beside.actions == {"split-mbeann": "ran", "openai-es": "ran"} and beside.complete
    # Checkpointing every generation and keeping one: so for both (the baseline takes it too).
    for name in ("split-mbeann", "openai-es"):
        assert [p.name for p in (tmp_path / "beside" / name / "checkpoints").iterdir()] == ["2"]
    # Each generation one batch: SPLIT-MBEANN's 6 episodes and ES's 2 trials x 7.
    assert rounds == [20, 20]
    record = json.loads((tmp_path / "beside" / "experiment.json").read_text())
    assert (record["es_env_steps"], record["es_trials"], record["es_seed"]) == (240, 2, 0)

    monkeypatch.setattr(driver, "evaluate_batch", real)
    split_alone = experiment(
        "PointReach-v0", "split-mbeann", trials=1, seed=1, out=tmp_path / "split", **settings
    )
    es_alone = experiment(
        "PointReach-v0", "openai-es", trials=2, out=tmp_path / "es", es_env_steps=240, **settings
    )
    assert split_alone.complete and es_alone.complete
    for name, alone in (("split-mbeann", "split"), ("openai-es", "es")):
        rows = _csv(tmp_path / "beside" / name / "history.csv")
        assert rows == _csv(tmp_path / alone / name / "history.csv") and rows
        for k in range(2 if name == "openai-es" else 1):
            a = json.loads(
                (tmp_path / "beside" / name / "champions" / f"trial{k:02d}_best.json").read_text()
            )
            b = json.loads(
                (tmp_path / alone / name / "champions" / f"trial{k:02d}_best.json").read_text()
            )
            assert a == b
    again = run_beside()
    assert again.actions == {"split-mbeann": "skipped", "openai-es": "skipped"}
    with pytest.raises(ValueError, match="es_trials needs es_env_steps"):
        experiment("PointReach-v0", ["split-mbeann", "openai-es"], out=tmp_path / "x", es_trials=2)
    with pytest.raises(ValueError, match="es_seed must be an integer >= 0"):
        experiment("PointReach-v0", "openai-es", out=tmp_path / "x", es_env_steps=240, es_seed=-1)


def test_a_failing_baseline_beside_the_mbeann_runs_stops_them_with_its_error(tmp_path, monkeypatch):
    from mbeann_jax.algorithms import openai_es
    from mbeann_jax.runs import algorithm_run
    from mbeann_jax.runs.experiment import experiment

    def failing(state):
        raise OSError("disk full while writing the baseline's files")

    es = algorithm_run.OpenAIES._replace(ask=failing)
    real = algorithm_run.algorithm_of
    monkeypatch.setattr(
        algorithm_run,
        "algorithm_of",
        lambda config: (es, real(config)[1]) if config.algorithm == "openai-es" else real(config),
    )
    assert openai_es.OpenAIES.ask is not failing
    settings = dict(population=6, generations=2, episode_steps=20, chunk_steps=10)
    with pytest.raises(OSError, match="disk full"):
        experiment(
            "PointReach-v0",
            ["split-mbeann", "openai-es"],
            trials=1,
            out=tmp_path,
            es_env_steps=240,
            **settings,
        )
    # The joint loop stopped at its first generation, before writing any of it.
    history = tmp_path / "split-mbeann" / "history.csv"
    assert not history.exists() or _csv(history) == []


@pytest.mark.parametrize("bad", [0, -5, 2.5, True, "240"])
def test_experiment_es_env_steps_must_be_a_positive_integer(tmp_path, bad):
    from mbeann_jax.runs.experiment import experiment

    with pytest.raises(ValueError, match="es_env_steps must be an integer >= 1"):
        experiment("PointReach-v0", "openai-es", trials=1, out=tmp_path, es_env_steps=bad)


def test_experiment_es_env_steps_needs_the_es_baseline(tmp_path):
    from mbeann_jax.runs.experiment import experiment

    with pytest.raises(ValueError, match="do not include openai-es"):
        experiment("PointReach-v0", "split-mbeann", trials=1, out=tmp_path, es_env_steps=240)
    assert not (tmp_path / "experiment.json").exists()


def _warnings(caplog) -> str:
    """The WARNING messages of the ``mbeann_jax.runs`` logger, one a line."""
    return "\n".join(
        r.getMessage()
        for r in caplog.records
        if r.name == "mbeann_jax.runs" and r.levelname == "WARNING"
    )


def test_experiment_time_limit_gives_the_es_baseline_calls_of_its_own(tmp_path, caplog):
    from mbeann_jax.runs.experiment import experiment

    settings = dict(population=6, generations=2, episode_steps=20, chunk_steps=10)
    algs = ["split-mbeann", "openai-es"]

    def call(**limit):
        return experiment("PointReach-v0", algs, trials=1, out=tmp_path, **settings, **limit)

    # A limit shorter than any generation: each call runs one generation, then checkpoints.
    first = call(time_limit=1e-9)
    assert first.actions == {"split-mbeann": "ran", "openai-es": "waiting"}
    second = call(time_limit=1e-9)
    # SPLIT-MBEANN finished in this call, which has no time left for ES: the next starts it.
    assert second.actions == {"split-mbeann": "resumed", "openai-es": "deferred"}
    assert second.status == {"split-mbeann": "complete", "openai-es": "new"}
    caplog.clear()
    third = call(time_limit=1e-9)
    # ES needs two generations for SPLIT-MBEANN's 240 env steps; the limit stops it after one.
    assert third.actions == {"split-mbeann": "skipped", "openai-es": "ran"}
    assert third.status["openai-es"] == "partial"
    assert "time limit: stopping OpenAI-ES after 1 generation(s)" in _warnings(caplog)
    assert sorted(p.name for p in (tmp_path / "openai-es" / "checkpoints").iterdir()) == ["1"]
    fourth = call()
    assert fourth.actions == {"split-mbeann": "skipped", "openai-es": "resumed"}
    assert fourth.complete


def test_time_limit_stops_cleanly_with_a_checkpoint(together, tmp_path, caplog):
    full_dir, full, _, _ = together
    # Any limit shorter than a generation: one generation runs, then every run checkpoints.
    partial = run_together(_requests(tmp_path), progress=False, time_limit=1e-9)
    assert [len(h) for h in partial] == [2, 1, 2]
    assert "time limit: stopping after 1 generation(s)" in _warnings(caplog)
    for name in ("split", "in", "mbeann"):
        assert sorted(p.name for p in (tmp_path / name / "checkpoints").iterdir()) == ["1"]
    resumed = run_together(_requests(tmp_path, resume_=True), progress=False)
    for a, b in zip(resumed, full, strict=True):
        assert a.evolution_rows() == b.evolution_rows()
    with pytest.raises(ValueError, match="time_limit must be > 0"):
        run_together(_requests(tmp_path / "other"), time_limit=0)
