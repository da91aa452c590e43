"""``report`` on synthetic run directories, and a tiny resumable ``experiment`` end to end."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

from mbeann_jax.analysis.report import find_run_dirs, report, task_slug
from mbeann_jax.formats.history_io import load_run, read_history, write_history

PNG = b"\x89PNG\r\n\x1a\n"


def _write_run(
    root: Path, task: str, algorithm: str, n_trials: int, n_gens: int, seed: int, first_seed=0
):
    rng = np.random.default_rng(seed)
    d = root / f"{task}-{algorithm}"
    d.mkdir(parents=True)
    cfg = {"format": "mbeann_jax.run", "config": {"task": task, "algorithm": algorithm}}
    (d / "config.json").write_text(json.dumps({**cfg, "trials": n_trials, "seed": 0}))
    rows: dict[str, list] = {c: [] for c in ("generation", "trial", "seed", "best", "mean")}
    rows.update({c: [] for c in ("best_hidden", "best_links", "best_operons", "env_steps")})
    for t in range(n_trials):
        best = np.cumsum(rng.exponential(1.0 + seed, n_gens))
        for g in range(n_gens):
            row = (("generation", g), ("trial", t), ("seed", first_seed + t), ("best", best[g]))
            for k, v in row:
                rows[k].append(v)
            rows["mean"].append(best[g] / 2)
            rows["best_hidden"].append(g // 2)
            rows["best_links"].append(33 + g + (t * (seed + 3)) % 7)
            rows["best_operons"].append(1 + g // 4)
            rows["env_steps"].append(100 * (g + 1))
    write_history(d / "history.csv", rows)
    return d


LINKS_HEADING = "Links of the final best individual"


def _table_rows(md: str, section: str, links: bool = False) -> list[list[str]]:
    """Rows of a task's pairwise table: the fitness one, or with ``links`` the links one."""
    body = md.split(f"## {section}")[1].split("\n## ")[0]
    body = body.split(LINKS_HEADING)[1] if links else body.split(LINKS_HEADING)[0]
    rows = []
    for line in body.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| ") and len(cells) == 10 and cells[0] not in ("A", "---"):
            rows.append(cells)
    return rows


def test_report_synthetic(tmp_path: Path) -> None:
    algs = ["split-mbeann", "mbeann", "in-mbeann"]
    dirs = [_write_run(tmp_path / "runs", "Hopper-v5", a, 7, 5, i) for i, a in enumerate(algs)]
    other = _write_run(tmp_path / "runs", "Walker2d-v5", "mbeann", 3, 4, 9)
    rep = report([*dirs, other], tmp_path / "out")

    assert set(rep.figures) == {"Hopper-v5", "Walker2d-v5"}
    for task, figs in rep.figures.items():
        for kind in ("fitness", "topology", "final", "steps"):
            assert figs[kind] == tmp_path / "out" / f"{task_slug(task)}_{kind}.png"
            assert figs[kind].read_bytes()[:8] == PNG
    md = rep.markdown_path.read_text()
    assert "Bonferroni factor 3 (pairs)" in md
    assert "Only one algorithm: no pairwise test." in md.split("## Walker2d-v5")[1]
    assert "![Hopper-v5: final best fitness of each trial](hopper-v5_final.png)" in md

    # The table's p-values are scipy's on the final-generation best of each trial.
    finals = {a: load_run(d).final_best() for a, d in zip(algs, dirs, strict=True)}
    label = {"mbeann": "MBEANN", "in-mbeann": "IN-MBEANN", "split-mbeann": "SPLIT-MBEANN"}
    rows = _table_rows(md, "Hopper-v5")
    assert [(r[0], r[1]) for r in rows] == [
        ("MBEANN", "IN-MBEANN"),
        ("MBEANN", "SPLIT-MBEANN"),
        ("IN-MBEANN", "SPLIT-MBEANN"),
    ]
    inverse = {v: k for k, v in label.items()}
    for r in rows:
        a, b = inverse[r[0]], inverse[r[1]]
        p = float(scipy.stats.mannwhitneyu(finals[a], finals[b], alternative="two-sided").pvalue)
        assert float(r[7]) == pytest.approx(p, rel=1e-3, abs=1e-4)
        assert float(r[8]) == pytest.approx(min(1.0, 3 * p), rel=1e-3, abs=1e-4)
        assert r[9].startswith("yes") == (min(1.0, 3 * p) < 0.05)
    js = json.loads(rep.json_path.read_text())
    assert js["tasks"]["Hopper-v5"]["n_pairs"] == 3
    np.testing.assert_allclose(js["tasks"]["Hopper-v5"]["final_best"]["mbeann"], finals["mbeann"])

    # The topology claims get the same tests on the links of each trial's final best.
    links = {a: load_run(d).final_best("best_links") for a, d in zip(algs, dirs, strict=True)}
    assert len({tuple(v) for v in links.values()}) == 3  # the fixture's link counts differ
    link_rows = _table_rows(md, "Hopper-v5", links=True)
    assert len(link_rows) == 3
    for r in link_rows:
        a, b = inverse[r[0]], inverse[r[1]]
        p = float(scipy.stats.mannwhitneyu(links[a], links[b], alternative="two-sided").pvalue)
        assert float(r[7]) == pytest.approx(p, rel=1e-3, abs=1e-4)
        assert float(r[8]) == pytest.approx(min(1.0, 3 * p), rel=1e-3, abs=1e-4)
    assert f"| MBEANN | 7 | {np.mean(links['mbeann']):.2f} |" in md.split(LINKS_HEADING)[1]
    np.testing.assert_allclose(js["tasks"]["Hopper-v5"]["final_links"]["mbeann"], links["mbeann"])
    assert len(js["tasks"]["Hopper-v5"]["link_tests"]) == 3
    assert rep.link_tables["Walker2d-v5"] is None  # one algorithm there


def test_report_gives_each_runs_env_steps_and_evaluation_seconds(tmp_path: Path) -> None:
    d = _write_run(tmp_path, "Hopper-v5", "mbeann", 2, 3, 0)  # env_steps 100 (g + 1) per row
    h = read_history(d / "history.csv")
    # A history from before env_steps_executed, resumed at generation 1 (the column empty on
    # the older rows); time_eval is the generation's, repeated on each trial's row.
    h["env_steps_executed"] = np.where(h["generation"] >= 1, 3 * h["env_steps"], np.nan)
    h["time_eval"] = 0.5 * (h["generation"] + 1.0)
    write_history(d / "history.csv", h)
    rep = report([d], tmp_path / "out")
    cost = json.loads(rep.json_path.read_text())["tasks"]["Hopper-v5"]["cost"]
    assert cost == {
        "mbeann": [
            {
                "run": str(d),
                "env_steps_taken": 1200,
                "env_steps_executed": 3000,
                "executed_over_taken": 3.0,  # over the rows that have both
                "eval_seconds": 3.0,
            }
        ]
    }
    assert f"| MBEANN | `{d}` | 1,200 | 3,000 | 3.000 | 3.0 |" in rep.markdown_path.read_text()


def test_find_run_dirs(tmp_path: Path) -> None:
    a = _write_run(tmp_path / "exp", "Hopper-v5", "mbeann", 2, 2, 0)
    b = _write_run(tmp_path / "exp", "Hopper-v5", "in-mbeann", 2, 2, 1)
    (tmp_path / "exp" / "report").mkdir()
    assert find_run_dirs([tmp_path / "exp"]) == sorted([a, b])
    assert find_run_dirs([a, tmp_path / "exp"]) == [a, b]  # no duplicate, given order first
    with pytest.raises(FileNotFoundError, match="holds none"):
        find_run_dirs([tmp_path / "exp" / "report"])
    with pytest.raises(FileNotFoundError, match="does not exist"):
        find_run_dirs([tmp_path / "nope"])


def test_experiment_resume_and_report(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """2 algorithms x 2 trials x 3 generations on the native MuJoCo backend, interrupted once."""
    from mbeann_jax.runs.experiment import experiment

    monkeypatch.chdir(tmp_path)  # MuJoCo writes its MUJOCO_LOG.TXT into the working directory

    out = tmp_path / "exp"
    settings = dict(
        population=6,
        generations=3,
        episode_steps=30,
        backend="mujoco",
        checkpoint_every=1,
        save_generation_champions=False,
    )
    algs = ["mbeann", "split-mbeann"]
    first = experiment("HalfCheetah-v5", algs, trials=2, out=out, stop_after=1, **settings)
    assert first.actions == {"mbeann": "ran", "split-mbeann": "ran"}
    assert first.status == {"mbeann": "partial", "split-mbeann": "partial"}
    assert not first.complete
    assert read_history(out / "mbeann" / "history.csv")["generation"].max() == 0

    second = experiment("HalfCheetah-v5", algs, trials=2, out=out, **settings)
    assert second.actions == {"mbeann": "resumed", "split-mbeann": "resumed"}
    assert second.complete
    third = experiment("HalfCheetah-v5", "mbeann,split-mbeann", trials=2, out=out, **settings)
    assert third.actions == {"mbeann": "skipped", "split-mbeann": "skipped"}
    record = json.loads((out / "experiment.json").read_text())
    assert record["status"] == {"mbeann": "complete", "split-mbeann": "complete"}

    for a in algs:
        h = read_history(out / a / "history.csv")
        assert sorted(set(zip(h["trial"].tolist(), h["generation"].tolist(), strict=True))) == [
            (k, g) for k in range(2) for g in range(3)
        ]
        assert (out / a / "champions" / "trial01_best.json").exists()
        cfg = json.loads((out / a / "config.json").read_text())["config"]
        assert cfg["population"] == 6 and cfg["tournament_size"] == 2
        assert cfg["step_size"] == 0.01  # the paper's HalfCheetah step size, not overridden

    with pytest.raises(ValueError, match="population: 6 in the run, 8 requested"):
        experiment("HalfCheetah-v5", ["mbeann"], trials=2, out=out, **{**settings, "population": 8})
    with pytest.raises(ValueError, match="unknown algorithm"):
        experiment("HalfCheetah-v5", ["neat"], trials=2, out=out, **settings)

    rep = report([out], out / "report")
    md = rep.markdown_path.read_text()
    assert "## HalfCheetah-v5" in md and "Bonferroni factor 1 (pairs)" in md
    rows = _table_rows(md, "HalfCheetah-v5")
    assert len(rows) == 1 and (rows[0][0], rows[0][1]) == ("MBEANN", "SPLIT-MBEANN")
    assert (rows[0][2], rows[0][3]) == ("2", "2")
    fa = load_run(out / "mbeann").final_best()
    fb = load_run(out / "split-mbeann").final_best()
    p = float(scipy.stats.mannwhitneyu(fa, fb, alternative="two-sided").pvalue)
    assert float(rows[0][7]) == pytest.approx(p, rel=1e-3)
    for kind in ("fitness", "topology", "final", "steps"):
        assert rep.figures["HalfCheetah-v5"][kind].read_bytes()[:8] == PNG
    assert re.search(r"\| MBEANN \| `[^`]*mbeann` \| 2 \| 3 \|", md)
    assert "gymnasium.make" not in md and rep.replays == {}

    # Gymnasium replays: each algorithm's fittest champion, at the run's episode length.
    from mbeann_jax.analysis.replay import gymnasium_returns, load_best_champion

    rep = report([out], out / "report", gymnasium_episodes=2)
    md = rep.markdown_path.read_text()
    assert "replayed in `gymnasium.make` (2 episodes, reset seeds 0-1)" in md
    js = json.loads(rep.json_path.read_text())["tasks"]["HalfCheetah-v5"]["gymnasium_replays"]
    assert set(js) == {"mbeann", "split-mbeann"}
    for a in algs:
        champion = load_best_champion(out / a)
        expected = gymnasium_returns(champion, episodes=2, max_steps=30, seed=0)
        np.testing.assert_allclose(js[a]["returns"], expected)
        assert (js[a]["trial"], js[a]["fitness"]) == (champion["trial"], champion["fitness"])
        label = "MBEANN" if a == "mbeann" else "SPLIT-MBEANN"
        row = f"| {label} | `{out / a}` | {champion['trial']} |"
        assert row in md and f"| {np.mean(expected):.1f} |" in md
    with pytest.raises(ValueError, match="gymnasium_episodes"):
        report([out], out / "report", gymnasium_episodes=-1)

    # Every trial's champion, replayed: one mean return per trial, tested like the fitness.
    rep = report([out], out / "report", trial_episodes=2)
    md = rep.markdown_path.read_text()
    assert "Every trial's best-ever champion replayed in `gymnasium.make` (2 episodes each" in md
    js = json.loads(rep.json_path.read_text())["tasks"]["HalfCheetah-v5"]
    means = {}
    for a in algs:
        expected = [
            float(np.mean(gymnasium_returns(load_best_champion(out / a, trial=k), 2, 30, 0)))
            for k in range(2)
        ]
        assert [r["trial"] for r in js["trial_replays"][a]] == [0, 1]
        np.testing.assert_allclose([r["gym_mean"] for r in js["trial_replays"][a]], expected)
        np.testing.assert_allclose(rep.trial_replays["HalfCheetah-v5"][a], expected)
        means[a] = expected
    p = float(scipy.stats.mannwhitneyu(*means.values(), alternative="two-sided").pvalue)
    (test,) = js["trial_replay_tests"]
    assert test["pvalue"] == pytest.approx(p) and test["pvalue_corrected"] == pytest.approx(p)
    assert rep.trial_replay_tables["HalfCheetah-v5"].n_pairs == 1
    figure = rep.figures["HalfCheetah-v5"]["reevaluation"]
    assert figure.read_bytes()[:8] == PNG and js["figures"]["reevaluation"] == figure.name
    assert f"({figure.name})" in md
    with pytest.raises(ValueError, match="trial_episodes"):
        report([out], out / "report", trial_episodes=1.5)

    # A record, the experiment without its checkpoints (as docs/results keeps the finished GPU
    # runs), reports the same and still gives the OpenAI-ES budget.
    from mbeann_jax.runs.es_run import env_steps_of_run

    record = tmp_path / "record"
    shutil.copytree(out, record, ignore=shutil.ignore_patterns("checkpoints", "report"))
    assert list(out.rglob("checkpoints")) and not list(record.rglob("checkpoints"))
    again = report([record], tmp_path / "record_report", trial_episodes=2)
    assert again.markdown_path.read_text() == md.replace(str(out), str(record))
    assert env_steps_of_run(record / "split-mbeann") == env_steps_of_run(out / "split-mbeann")
    assert "have no best-champion file" not in md

    # A trial without its champion file is left out of the re-evaluation, and the report says so.
    (record / "mbeann" / "champions" / "trial01_best.json").unlink()
    again = report([record], tmp_path / "record_report", trial_episodes=2)
    note = (
        f"MBEANN: trial(s) 1 of `{record / 'mbeann'}` have no best-champion file, so the "
        "re-evaluation leaves them out (1 of 2 trials of that run)."
    )
    assert f"> **Warning:** {note}" in again.markdown_path.read_text()
    assert json.loads(again.json_path.read_text())["tasks"]["HalfCheetah-v5"]["warnings"] == [note]
    np.testing.assert_allclose(again.trial_replays["HalfCheetah-v5"]["mbeann"], means["mbeann"][:1])


def test_report_warns_about_incomplete_and_mixed_runs(tmp_path: Path) -> None:
    a = _write_run(tmp_path / "runs", "Hopper-v5", "mbeann", 3, 4, 0)
    b = _write_run(tmp_path / "runs2", "Hopper-v5", "mbeann", 3, 2, 1)
    for d, population in ((a, 10), (b, 20)):
        data = json.loads((d / "config.json").read_text())
        data["config"].update(generations=4 if d == a else 9, population=population)
        # bookkeeping, not differences: the checkpoint interval and the thread count
        data["config"].update(checkpoint_every=population, threads=population // 10)
        (d / "config.json").write_text(json.dumps(data))
    rep = report([a, b], tmp_path / "out")
    md = rep.markdown_path.read_text()
    assert f"`{b}` is incomplete (2 of 9 generations)" in md
    assert f"`{a}` is incomplete" not in md
    assert f"| MBEANN | `{a}`, `{b}` | 6 | 2-4 |" in md  # the pooled runs' lengths
    assert "the pooled runs differ in generations, population." in md
    assert "MBEANN: the pooled runs share trial seeds 0, 1, 2, so those trials are repeats" in md
    js = json.loads(rep.json_path.read_text())
    assert len(js["tasks"]["Hopper-v5"]["warnings"]) == 3
    assert rep.final["Hopper-v5"]["mbeann"].size == 6  # pooled trials


def test_report_pools_runs_with_distinct_seeds_silently(tmp_path: Path) -> None:
    """Trials 0-2 and 3-6 (``--seed 3``) of one setting pool into 7 trials, with no warning;
    a third run repeating seeds 5-6 is named."""
    a = _write_run(tmp_path / "a", "Hopper-v5", "split-mbeann", 3, 4, 0)
    b = _write_run(tmp_path / "b", "Hopper-v5", "split-mbeann", 4, 4, 1, first_seed=3)
    rep = report([a, b], tmp_path / "out")
    assert json.loads(rep.json_path.read_text())["tasks"]["Hopper-v5"]["warnings"] == []
    np.testing.assert_array_equal(
        rep.final["Hopper-v5"]["split-mbeann"],
        np.concatenate([load_run(a).final_best(), load_run(b).final_best()]),
    )
    c = _write_run(tmp_path / "c", "Hopper-v5", "split-mbeann", 2, 4, 2, first_seed=5)
    md = report([a, b, c], tmp_path / "out").markdown_path.read_text()
    assert "SPLIT-MBEANN: the pooled runs share trial seeds 5, 6, so" in md
