"""The mbeann-jax command line: run, resume, evaluate, errors; one end-to-end MJX run."""

from __future__ import annotations

import csv
import json
import shutil

import pytest

from mbeann_jax import cli


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_run_resume_evaluate_on_the_toy_task(tmp_path, capsys):
    out = tmp_path / "toy"
    argv = [
        "run",
        "--task",
        "PointReach-v0",
        "--algorithm",
        "split-mbeann-2",
        "--trials",
        "2",
        "--population",
        "6",
        "--generations",
        "3",
        "--episode-steps",
        "20",
        "--chunk-steps",
        "10",
        "--elitism",
        "1",
        "--seed",
        "3",
        "--out",
        str(out),
        "--no-progress",
    ]
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert "trial 1: best fitness" in printed
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["config"]["p_node"] == pytest.approx(0.06)
    assert cfg["config"]["elitism"] == 1 and cfg["seed"] == 3 and cfg["trials"] == 2
    assert len(_rows(out / "history.csv")) == 6
    assert cli.main(["resume", str(out), "--no-progress"]) == 0
    assert len(_rows(out / "history.csv")) == 6
    assert cli.main(["evaluate", str(out), "--episodes", "3"]) == 0
    printed = capsys.readouterr().out
    assert "no Gymnasium counterpart" in printed
    assert "mjx mean return over 3 episodes" in printed
    assert len(printed.split("mjx returns: ")[1].split("\n")[0].split()) == 3
    assert cli.main(["evaluate", str(out), "--mjx-batch", "0"]) == 2
    assert "--mjx-batch must be >= 1" in capsys.readouterr().err
    # Pooled runs of one task: the fittest champion of all of them (here the second run's).
    second = tmp_path / "toy2"
    shutil.copytree(out, second)
    best = second / "champions" / "trial01_best.json"
    champion = json.loads(best.read_text())
    champion["fitness"] = float(champion["fitness"]) + 1.0
    best.write_text(json.dumps(champion))
    assert cli.main(["evaluate", str(out), str(second), "--episodes", "1", "--no-mjx"]) == 0
    assert f"champion {best}: trial 1" in capsys.readouterr().out
    cfg = json.loads((second / "config.json").read_text())
    cfg["config"]["task"] = "HalfCheetah-v5"
    (second / "config.json").write_text(json.dumps(cfg))
    assert cli.main(["evaluate", str(out), str(second), "--no-mjx"]) == 2
    assert "pools runs of one task" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--task", "Nope-v0", "--algorithm", "mbeann"], "unknown task"),
        (
            [
                "run",
                "--task",
                "PointReach-v0",
                "--algorithm",
                "mbeann",
                "--population",
                "4",
                "--tournament-size",
                "5",
            ],
            "larger than the population",
        ),
        (
            [
                "run",
                "--task",
                "PointReach-v0",
                "--algorithm",
                "split-mbeann",
                "--split-ratio",
                "1.0",
            ],
            "group empty",
        ),
        (["run", "--task", "PointReach-v0", "--algorithm", "mbeann", "--p-link", "3"], "p_link"),
        (["resume", "/nonexistent/run"], "no config.json"),
        (
            ["experiment", "--task", "PointReach-v0", "--algorithms", "mbeann"]
            + ["--es-env-steps", "240"],
            "do not include openai-es",
        ),
        (
            ["experiment", "--task", "PointReach-v0", "--algorithms", "openai-es"]
            + ["--es-env-steps", "0"],
            "es_env_steps must be an integer >= 1",
        ),
        (
            ["experiment", "--task", "PointReach-v0", "--algorithms", "openai-es"]
            + ["--es-trials", "3"],
            "es_trials needs es_env_steps",
        ),
        (
            ["experiment", "--task", "PointReach-v0", "--algorithms", "openai-es"]
            + ["--es-env-steps", "240", "--es-trials", "0"],
            "es_trials must be an integer >= 1",
        ),
    ],
)
def test_bad_input_exits_with_a_clear_message(argv, message, capsys):
    assert cli.main(argv) == 2
    assert message in capsys.readouterr().err


def test_slots_flag_reaches_the_config_and_is_checked(monkeypatch, capsys, tmp_path):
    from mbeann_jax.runs import evolution, experiment

    seen = {}

    def fake_run(config, **kwargs):
        seen["run"] = config
        raise ValueError("stop here")

    def fake_experiment(task, algorithms, **kwargs):
        seen["experiment"] = kwargs
        raise ValueError("stop here")

    monkeypatch.setattr(evolution, "run", fake_run)
    monkeypatch.setattr(experiment, "experiment", fake_experiment)
    base = ["--task", "PointReach-v0", "--slots", "48"]
    assert cli.main(["run", *base, "--algorithm", "mbeann", "--out", str(tmp_path / "r")]) == 2
    assert seen["run"].slots == 48 and seen["run"].eval_spec().slots == 48
    assert cli.main(["experiment", *base, "--out", str(tmp_path / "e")]) == 2
    assert seen["experiment"]["slots"] == 48
    capsys.readouterr()
    assert cli.main(["run", *base[:2], "--algorithm", "mbeann", "--slots", "0"]) == 2
    assert "--slots must be >= 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    assert "--slots" in capsys.readouterr().out


def test_unknown_algorithm_is_rejected_by_the_parser(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["run", "--task", "Hopper-v5", "--algorithm", "neat"])
    assert e.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_halfcheetah_end_to_end_with_gymnasium_replay(tmp_path, capsys):
    # One MJX program set (reset + rollout) is compiled; `evaluate` reuses it in-process.
    out = tmp_path / "cheetah"
    argv = [
        "run",
        "--task",
        "HalfCheetah-v5",
        "--algorithm",
        "split-mbeann",
        "--trials",
        "1",
        "--population",
        "4",
        "--generations",
        "2",
        "--episode-steps",
        "50",
        "--out",
        str(out),
        "--no-progress",
        "--backend",
        "mjx",
    ]
    assert cli.main(argv) == 0
    rows = _rows(out / "history.csv")
    assert len(rows) == 2 and all(int(r["env_steps"]) == 4 * 50 for r in rows)
    assert (out / "champions" / "trial00_best.json").is_file()
    capsys.readouterr()
    assert cli.main(["evaluate", str(out), "--episodes", "2"]) == 0
    printed = capsys.readouterr().out
    gym = [line for line in printed.splitlines() if line.startswith("gymnasium mean return")]
    mjx = [line for line in printed.splitlines() if line.startswith("mjx mean return")]
    assert len(gym) == 1 and len(mjx) == 1
    gym_value, mjx_value = float(gym[0].split()[-1]), float(mjx[0].split()[-1])
    assert abs(gym_value) < 100 and abs(mjx_value) < 100
    # The native backend's exact re-check runs Gymnasium's physics on the same reset seeds.
    lines = printed.splitlines()
    native = [line for line in lines if line.startswith("native mujoco (exact")]
    assert len(native) == 1 and float(native[0].split()[-1]) == gym_value
    returns = {
        k: [line for line in lines if line.startswith(f"{k} returns: ")]
        for k in ("gymnasium", "native mujoco", "mjx")
    }
    assert all(len(v) == 1 and len(v[0].split(": ")[1].split()) == 2 for v in returns.values())
    assert returns["gymnasium"][0].split(": ")[1] == returns["native mujoco"][0].split(": ")[1]
    assert int(rows[-1]["compiles"]) == 2  # reset + rollout, nothing recompiled


def test_resume_evaluate_report_export_take_an_openai_es_run_directory(tmp_path, capsys):
    from mbeann_jax import run
    from mbeann_jax.runs.run_dir import read_run
    from mbeann_jax.settings import es_config

    config = es_config.preset(
        "PointReach-v0", pairs=3, generations=3, episode_steps=20, chunk_steps=10
    )
    started = tmp_path / "started"
    argv = ["run", "--task", "PointReach-v0", "--algorithm", "openai-es", "--population", "6"]
    argv += ["--generations", "3", "--episode-steps", "20", "--chunk-steps", "10"]
    argv += ["--trials", "2", "--seed", "4", "--out", str(started), "--no-progress"]
    assert cli.main(argv) == 0
    spec = read_run(started)
    assert (spec.algorithm, spec.trials, spec.seed) == ("openai-es", 2, 4)
    assert spec.config.pairs == 3 and len(_rows(started / "history.csv")) == 6
    out = tmp_path / "openai-es"
    run(config.replace(checkpoint_every=2), 2, 4, out, progress=False, stop_after=2)
    assert len(_rows(out / "history.csv")) == 4
    assert cli.main(["resume", str(out), "--no-progress"]) == 0
    assert "trial 1: best fitness" in capsys.readouterr().out
    assert len(_rows(out / "history.csv")) == 6
    assert cli.main(["evaluate", str(out), "--episodes", "2"]) == 0
    printed = capsys.readouterr().out
    assert f"champion {out / 'champions'}" in printed and "mjx mean return" in printed
    assert cli.main(["report", str(out), "--out", str(tmp_path / "report")]) == 0
    assert "PointReach-v0: 1 algorithm(s)" in capsys.readouterr().out
    policy = tmp_path / "policy.py"
    champion = out / "champions" / "trial00_best.json"
    assert cli.main(["export", str(champion), "--out", str(policy)]) == 0
    assert "\nOBS_CLIP = 5.0\n" in policy.read_text()  # the champion file's obs_clip
    # An OpenAI-ES run stopped before its first checkpoint is refused as an MBEANN one is.
    early = tmp_path / "early"
    run(config.replace(checkpoint_every=0), 2, 4, early, progress=False, stop_after=1)
    capsys.readouterr()
    assert cli.main(["resume", str(early), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "no complete checkpoint" in err and "--from-generation 0" in err
