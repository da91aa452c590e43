"""Smoke test of ``benchmarks/mixed_lengths.py`` at tiny size, on the toy task."""

from __future__ import annotations

import json

import pytest
from benchmark_module import load_benchmark

mixed_lengths = load_benchmark("mixed_lengths")


def test_lockstep_and_queue_rows_on_the_toy_task(tmp_path):
    record = mixed_lengths.run(
        tasks=["PointReach-v0"],
        sets=["initial"],
        episodes=40,
        slots=[16],
        steps=40,
        tag="smoke",
        out_dir=tmp_path,
        command="pytest",
        verbose=False,
    )
    lock, queue = record["rows"]
    assert (lock["evaluator"], lock["slots"], queue["evaluator"], queue["slots"]) == (
        "lockstep",
        48,
        "queue",
        16,
    )
    for r in (lock, queue):
        assert r["episodes"] == 40 and r["task"] == "PointReach-v0"
        assert 0 < r["taken_env_steps"] <= r["executed_env_steps"]
        assert r["taken_env_steps_per_s"] > 0 and r["executed_env_steps_per_s"] > 0
        assert r["taken_over_executed"] == r["taken_env_steps"] / r["executed_env_steps"]
        assert r["genome_source"].startswith("Genome.initial")
        # Each row names the physics it stepped (the toy task: JAX code, no MuJoCo solver).
        assert (r["physics"], r["solver_iterations"], r["ls_iterations"]) == ("jax", None, None)
    # The same episodes: the queue's results are the lockstep batch's (the toy task is exact).
    assert queue["taken_env_steps"] == lock["taken_env_steps"]
    assert queue["lengths_equal_fraction"] == 1.0 and queue["max_abs_return_difference"] == 0.0
    # Lockstep executes its padded batch (48) for the longest episode.
    assert lock["executed_env_steps"] == 48 * lock["steps_run"]
    data = json.loads((tmp_path / "mixed_lengths_smoke.json").read_text())
    assert data["command"] == "pytest" and len(data["rows"]) == 2
    md = (tmp_path / "mixed_lengths_smoke.md").read_text()
    assert "| PointReach-v0 | initial | queue | 16 | 40 |" in md


def test_a_run_stopped_part_way_keeps_the_rows_it_measured(tmp_path, monkeypatch):
    calls = []
    evaluate = mixed_lengths.evaluate_batch

    def evaluate_then_stop(*args, **kwargs):
        calls.append(1)
        if len(calls) > 1:  # the lockstep row is measured, the queue's evaluation is stopped
            raise KeyboardInterrupt
        return evaluate(*args, **kwargs)

    monkeypatch.setattr(mixed_lengths, "evaluate_batch", evaluate_then_stop)
    with pytest.raises(KeyboardInterrupt):
        mixed_lengths.run(
            tasks=["PointReach-v0"],
            sets=["initial"],
            episodes=40,
            slots=[16],
            steps=40,
            repeats=1,
            tag="stopped",
            out_dir=tmp_path,
            verbose=False,
        )
    rows = json.loads((tmp_path / "mixed_lengths_stopped.json").read_text())["rows"]
    assert [r["evaluator"] for r in rows] == ["lockstep"]
    md = (tmp_path / "mixed_lengths_stopped.md").read_text()
    assert "| PointReach-v0 | initial | lockstep | 48 | 40 |" in md
