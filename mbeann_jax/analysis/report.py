"""``report(run_dirs, out_dir)``: the paper's figures and statistics for a set of runs.

Per task found among the run directories (any algorithm; runs of one algorithm pooled as more
trials): the fitness, topology, final-fitness and env-step figures, ``report.md`` with the
Mann-Whitney U tables, and ``report.json``; optionally replays of the champions in
``gymnasium.make``. What each file holds: ``docs/architecture.md`` ("Module notes").
"""

from __future__ import annotations

import collections
import dataclasses
import json
import logging
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mbeann_jax.analysis import plot
from mbeann_jax.analysis.replay import replay_best_champion, replay_trial_champions
from mbeann_jax.analysis.stats import ComparisonTable, pairwise_mann_whitney
from mbeann_jax.formats.history_io import RunData, load_run
from mbeann_jax.settings.config import PAPER_TASKS

LOGGER = logging.getLogger("mbeann_jax.analysis")
"""The report's warnings (trials without a finite fitness) also go here, so that the command
line shows them."""


@dataclasses.dataclass
class Report:
    """What :func:`report` wrote.

    Attributes:
        out_dir: the output directory.
        markdown_path: ``out_dir / "report.md"``.
        json_path: ``out_dir / "report.json"``.
        figures: task -> {"fitness", "topology", "final"}, plus "steps" when the histories
            count env steps and "reevaluation" with ``trial_episodes`` -> PNG path.
        tables: task -> the pairwise comparison (None with a single algorithm).
        final: task -> algorithm -> final best fitness of each trial.
        runs: task -> algorithm -> the run directories pooled.
        replays: task -> algorithm -> the Gymnasium replay of its best champion (see
            ``replay.replay_best_champion``); empty without ``gymnasium_episodes``.
        link_tables: task -> the pairwise comparison of the final best individual's links
            (None with a single algorithm, or when a history has no ``best_links``).
        final_links: task -> algorithm -> links of each trial's final best individual.
        trial_replays: task -> algorithm -> the mean Gymnasium return of each trial's best-ever
            champion (see ``replay.replay_trial_champions``); empty without
            ``trial_episodes``.
        trial_replay_tables: task -> the pairwise comparison of those means (None with a single
            algorithm).
    """

    out_dir: Path
    markdown_path: Path
    json_path: Path
    figures: dict[str, dict[str, Path]]
    tables: dict[str, ComparisonTable | None]
    final: dict[str, dict[str, np.ndarray]]
    runs: dict[str, dict[str, list[Path]]]
    replays: dict[str, dict[str, dict[str, Any]]] = dataclasses.field(default_factory=dict)
    link_tables: dict[str, ComparisonTable | None] = dataclasses.field(default_factory=dict)
    final_links: dict[str, dict[str, np.ndarray]] = dataclasses.field(default_factory=dict)
    trial_replays: dict[str, dict[str, np.ndarray]] = dataclasses.field(default_factory=dict)
    trial_replay_tables: dict[str, ComparisonTable | None] = dataclasses.field(default_factory=dict)


def unreplayed_trials(
    algorithm: str, runs: Sequence[RunData], replayed: Sequence[dict[str, Any]]
) -> list[str]:
    """Name the trials of some pooled runs that ``replay.replay_trial_champions`` left out.

    A trial without a best-champion file (a run stopped before its first generation was
    written, or a record copied without its ``champions/``) has no re-evaluated return, so the
    re-evaluation covers fewer trials than the fitness table; the report says which.

    Args:
        algorithm: the algorithm's name, for the message.
        runs: the pooled runs of one algorithm on one task.
        replayed: what ``replay_trial_champions(runs, ...)`` returned.

    Returns:
        One warning per run that has trials without a champion file (none when all have one).
    """
    done = {(str(r["run"]), int(r["trial"])) for r in replayed}
    notes = []
    for run in runs:
        left = [t for t in run.trials.tolist() if (str(run.path), int(t)) not in done]
        if left:
            shown = ", ".join(str(t) for t in left)
            notes.append(
                f"{plot.label_of(algorithm)}: trial(s) {shown} of `{run.path}` have no "
                f"best-champion file, so the re-evaluation leaves them out "
                f"({run.trials.size - len(left)} of {run.trials.size} trials of that run)."
            )
    return notes


def _replay_rows(replays: dict[str, dict[str, Any]], episodes: int) -> list[str]:
    rows = [
        f"Best-ever champion of each algorithm replayed in `gymnasium.make` ({episodes} "
        f"episodes, reset seeds 0-{episodes - 1}):",
        "",
        "| algorithm | run | trial | generation | fitness during evolution | Gymnasium mean "
        "| std |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for alg, r in replays.items():  # the run tells pooled runs' trial numbers apart
        fitness = "-" if r["fitness"] is None else f"{r['fitness']:.1f}"
        rows.append(
            f"| {plot.label_of(alg)} | `{r['run']}` | {r['trial']} | {r['generation']} "
            f"| {fitness} | {r['gym_mean']:.1f} | {r['gym_std']:.1f} |"
        )
    return rows + [""]


def _trial_replay_rows(
    means: dict[str, np.ndarray], episodes: int, table: ComparisonTable | None
) -> list[str]:
    rows = [
        f"Every trial's best-ever champion replayed in `gymnasium.make` ({episodes} episodes "
        f"each, reset seeds 0-{episodes - 1}); one value per trial, its mean return (fitness "
        "is one episode, so this is the measure a lucky reset cannot inflate):",
        "",
    ]
    if not means:
        return rows + ["No trial has a champion file yet.", ""]
    rows += _summary_rows(means) + [""]
    if table is None:
        return rows + ["Only one algorithm: no pairwise test.", ""]
    return rows + ["The same tests on these means:", "", table.to_markdown()]


def _blank_line_after(md: list[str]) -> list[str]:
    """The blank line that separates the next markdown block from ``md``'s last one, unless
    that block already ends with one (an empty line, or a test table ending in a newline)."""
    return [] if md[-1] == "" or md[-1].endswith("\n") else [""]


def task_slug(task: str) -> str:
    """File-name form of a task name (``HalfCheetah-v5`` -> ``halfcheetah-v5``).

    Args:
        task: the task name.

    Returns:
        Lower case, anything but letters, digits, ``-``, ``_`` and ``.`` replaced by ``-``.
    """
    return re.sub(r"[^a-z0-9_.-]+", "-", task.lower()).strip("-") or "task"


def find_run_dirs(paths: Sequence[str | os.PathLike[str]]) -> list[Path]:
    """Expand the given paths into run directories (those holding a ``history.csv``).

    A path that is a run directory is kept; otherwise its immediate subdirectories that are run
    directories are taken (sorted by name).

    Args:
        paths: run directories or folders of run directories.

    Returns:
        The run directories, without duplicates, in the given order.

    Raises:
        FileNotFoundError: if a path does not exist or holds no run directory.
    """
    out: list[Path] = []
    for p in paths:
        path = Path(p)
        if not path.exists():
            raise FileNotFoundError(f"{path} does not exist")
        if (path / "history.csv").exists():
            found = [path]
        else:
            found = sorted(d for d in path.iterdir() if d.is_dir() and (d / "history.csv").exists())
            if not found:
                raise FileNotFoundError(
                    f"{path} is not a run directory (no history.csv) and holds none"
                )
        for d in found:
            if d.resolve() not in {o.resolve() for o in out}:
                out.append(d)
    return out


def _summary_rows(final: dict[str, np.ndarray]) -> list[str]:
    lines = [
        "| algorithm | trials | mean | std | median | min | max |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for alg, v in final.items():
        if v.size == 0:  # no trial with a finite value (see nonfinite_trials)
            lines.append(f"| {plot.label_of(alg)} | 0 | - | - | - | - | - |")
            continue
        lines.append(
            f"| {plot.label_of(alg)} | {v.size} | {np.mean(v):.2f} | {np.std(v):.2f} | "
            f"{np.median(v):.2f} | {np.min(v):.2f} | {np.max(v):.2f} |"
        )
    return lines


def nonfinite_trials(algorithm: str, runs: Sequence[RunData]) -> list[str]:
    """Name the trials that never had a finite fitness (every episode NaN or infinite).

    A non-finite fitness counts as ``-inf``, so such a trial has no best fitness, no
    best-champion file and no value in the fitness figures, summaries or tests: the report
    leaves it out and says so (in ``report.md``, ``report.json``'s ``warnings`` and a warning
    on the ``mbeann_jax.analysis`` logger).

    Args:
        algorithm: the algorithm's name, for the message.
        runs: the pooled runs of one algorithm on one task.

    Returns:
        One sentence per run with such trials (none when every trial had a finite fitness).
    """
    notes = []
    for run in runs:
        best, trial = run.history["best"], run.history["trial"]
        left = [int(t) for t in run.trials.tolist() if not np.isfinite(best[trial == t]).any()]
        if not left:
            continue
        episodes = ""
        if "n_diverged" in run.history:
            counts = run.history["n_diverged"][np.isin(trial, left)]
            episodes = f", {int(np.nansum(counts)):,} episodes"
        notes.append(
            f"{plot.label_of(algorithm)}: trial(s) {', '.join(map(str, left))} of `{run.path}` "
            f"never had a finite fitness (every evaluation NaN or infinite{episodes}; a "
            "non-finite fitness counts as -inf), so they have no best fitness and are left out "
            f"of the fitness figures, summaries and tests ({len(left)} of {run.trials.size} "
            "trials of that run)."
        )
    return notes


def _pairwise_table(samples: dict[str, np.ndarray], alpha: float) -> ComparisonTable | None:
    """The Mann-Whitney tests between every pair of ``samples`` (algorithm -> one value per
    trial), labelled by display name; None with fewer than two algorithms that have a value
    (an algorithm none of whose trials had a finite fitness is left out)."""
    samples = {a: v for a, v in samples.items() if np.asarray(v).size}
    if len(samples) < 2:
        return None
    return pairwise_mann_whitney({plot.label_of(a): v for a, v in samples.items()}, alpha=alpha)


def _final_links(groups: Any, runs: dict[str, list[RunData]]) -> dict[str, np.ndarray]:
    """Links of each trial's final best individual, per algorithm; empty when a history
    lacks the ``best_links`` column (then no link test is made)."""
    if not all("best_links" in r.history for rs in runs.values() for r in rs):
        return {}
    return plot.final_samples(groups, "best_links")


# Settings that do not change a run's results: how often it checkpoints, and how many native
# threads it steps on (bit-identical for any count: tests/test_native.py).
_BOOKKEEPING = {
    "checkpoint_every",
    "keep_checkpoints",
    "save_generation_champions",
    "chunk_steps",
    "threads",
}


def run_warnings(algorithm: str, runs: Sequence[RunData]) -> list[str]:
    """Notes about runs that should not be compared or pooled as they are.

    Args:
        algorithm: the algorithm's name (for the messages).
        runs: the runs of that algorithm on one task.

    Returns:
        One sentence per problem: a run that has not reached its configured number of
        generations, pooled runs whose settings differ (bookkeeping settings such as the
        checkpoint interval or the thread count are ignored), or pooled runs that share trial
        seeds (those trials repeat each other, so pooling them would count one sample twice).
    """
    notes = []
    for r in runs:
        cfg = r.config.get("config", r.config)
        want = cfg.get("generations")
        last = r.history["generation"].max() + 1 if r.history["generation"].size else 0
        if isinstance(want, int) and last < want:
            notes.append(
                f"{plot.label_of(algorithm)}: `{r.path}` is incomplete ({last} of {want} "
                "generations); its final values are those of its last generation."
            )
    if len(runs) > 1:
        cfgs = [r.config.get("config", r.config) for r in runs]
        keys = sorted(set().union(*cfgs) - _BOOKKEEPING)
        differ = [k for k in keys if any(c.get(k) != cfgs[0].get(k) for c in cfgs[1:])]
        if differ:
            notes.append(
                f"{plot.label_of(algorithm)}: the pooled runs differ in {', '.join(differ)}."
            )
        shared = _shared_seeds(runs)
        if shared:
            notes.append(
                f"{plot.label_of(algorithm)}: the pooled runs share trial seeds "
                f"{_seed_list(shared)}, so those trials are repeats, not independent samples "
                "(trial k has seed `seed + k`: a run adding trials to an N-trial run of seed S "
                "needs --seed S+N)."
            )
    return notes


def run_cost(run: RunData) -> dict[str, Any]:
    """What a run's evaluations cost, from its ``history.csv``.

    Args:
        run: the loaded run directory.

    Returns:
        ``{"run", "env_steps_taken", "env_steps_executed", "executed_over_taken",
        "eval_seconds"}``: the sums of ``env_steps`` and ``env_steps_executed`` over the rows,
        executed / taken over the rows that have both (an older history has no
        ``env_steps_executed``: None, or the rows from a resume on), and the sum of
        ``time_eval`` over the generations (the value of a generation's evaluator call,
        repeated on each trial's row, is counted once; runs evaluated together share it).
        None where the history lacks the column.
    """
    h = run.history
    taken = h.get("env_steps")
    executed = h.get("env_steps_executed")
    out: dict[str, Any] = {"run": str(run.path)}
    out["env_steps_taken"] = None if taken is None else int(np.nansum(taken))
    ratio = total = None
    if taken is not None and executed is not None:
        both = np.isfinite(taken) & np.isfinite(executed)
        if both.any():
            total = int(executed[both].sum())
            took = float(taken[both].sum())
            ratio = total / took if took > 0 else None
    out["env_steps_executed"], out["executed_over_taken"] = total, ratio
    seconds = None
    if "time_eval" in h:
        per_gen = [h["time_eval"][h["generation"] == g] for g in np.unique(h["generation"])]
        finite = [v[np.isfinite(v)] for v in per_gen]
        seconds = float(sum(v.max() for v in finite if v.size))
    out["eval_seconds"] = seconds
    return out


def _cost_rows(costs: dict[str, list[dict[str, Any]]]) -> list[str]:
    """The markdown table of :func:`run_cost` per run."""

    def cell(v: Any, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    rows = [
        "Cost per run (env steps: taken by the episodes, executed by the device):",
        "",
        "| algorithm | run directory | env steps taken | env steps executed | executed / taken "
        "| evaluation s |",
        "| --- | --- | ---: | ---: | ---: | ---: |",
    ]
    for alg, cs in costs.items():
        for c in cs:
            rows.append(
                f"| {plot.label_of(alg)} | `{c['run']}` | {cell(c['env_steps_taken'], ',')} "
                f"| {cell(c['env_steps_executed'], ',')} "
                f"| {cell(c['executed_over_taken'], '.3f')} | {cell(c['eval_seconds'], '.1f')} |"
            )
    return rows


def _shared_seeds(runs: Sequence[RunData]) -> list[int]:
    """Trial seeds that occur in more than one of ``runs`` (sorted)."""
    runs_with = collections.Counter(
        int(s) for r in runs if "seed" in r.history for s in np.unique(r.history["seed"])
    )
    return sorted(s for s, n in runs_with.items() if n > 1)


def _seed_list(seeds: Sequence[int], limit: int = 8) -> str:
    """``0, 1, 2`` or ``0, 1, ..., 9 (10 seeds)`` for a long list."""
    if len(seeds) <= limit:
        return ", ".join(map(str, seeds))
    return f"{', '.join(map(str, seeds[: limit - 1]))}, ..., {seeds[-1]} ({len(seeds)} seeds)"


def report(
    run_dirs: Sequence[str | os.PathLike[str]] | str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    alpha: float = 0.05,
    dpi: int = 110,
    gymnasium_episodes: int = 0,
    trial_episodes: int = 0,
    progress: bool = False,
) -> Report:
    """Write the paper's figures and the Mann-Whitney U tables for a set of runs.

    Args:
        run_dirs: run directories (or folders of run directories, see :func:`find_run_dirs`).
        out_dir: where to write the PNG files, ``report.md`` and ``report.json``.
        alpha: significance level of the Bonferroni-corrected tests.
        dpi: figure resolution.
        gymnasium_episodes: replay each algorithm's best champion for this many episodes in
            Gymnasium (0: no replay).
        trial_episodes: replay every trial's best-ever champion for this many episodes in
            Gymnasium and test the per-trial mean returns pairwise (0: no replay).
        progress: show a progress bar (stderr) while the trials' champions are replayed.

    Returns:
        A :class:`Report` describing the files and the numbers.

    Raises:
        FileNotFoundError: if a run directory is missing.
        ValueError: if a run's history is empty, or ``gymnasium_episodes`` or
            ``trial_episodes`` is not an integer >= 0.
    """
    import matplotlib.pyplot as plt  # slow to import: only when figures are drawn

    for name, value in (
        ("gymnasium_episodes", gymnasium_episodes),
        ("trial_episodes", trial_episodes),
    ):
        if int(value) != value or value < 0:
            raise ValueError(f"{name} must be an integer >= 0, got {value!r}")

    if isinstance(run_dirs, (str, os.PathLike)):
        run_dirs = [run_dirs]
    dirs = find_run_dirs(run_dirs)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    by_task: dict[str, dict[str, list[RunData]]] = {}
    for d in dirs:
        run = load_run(d)
        if run.history["generation"].size == 0:
            raise ValueError(f"{d}/history.csv has no rows yet")
        by_task.setdefault(run.task, {}).setdefault(run.algorithm, []).append(run)

    figures: dict[str, dict[str, Path]] = {}
    tables: dict[str, ComparisonTable | None] = {}
    link_tables: dict[str, ComparisonTable | None] = {}
    final_links: dict[str, dict[str, np.ndarray]] = {}
    finals: dict[str, dict[str, np.ndarray]] = {}
    runs_used: dict[str, dict[str, list[Path]]] = {}
    replays: dict[str, dict[str, dict[str, Any]]] = {}
    trial_replays: dict[str, dict[str, np.ndarray]] = {}
    trial_replay_tables: dict[str, ComparisonTable | None] = {}
    md = ["# Results", ""]
    js: dict[str, Any] = {"alpha": alpha, "tasks": {}}
    for task in sorted(by_task):
        groups = plot.group_runs({a: list(rs) for a, rs in by_task[task].items()})
        slug = task_slug(task)
        figs: dict[str, Path] = {}

        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        plot.plot_fitness(groups, ax=ax, title=f"{task}: best fitness")
        figs["fitness"] = plot.save_figure(fig, out / f"{slug}_fitness.png", dpi=dpi)

        fig, axes = plt.subplots(1, 2, figsize=(11.5, 4.2))
        plot.plot_topology(groups, "best_hidden", ax=axes[0], title=f"{task}: hidden nodes")
        plot.plot_topology(groups, "best_links", ax=axes[1], title=f"{task}: links")
        fig.tight_layout()
        figs["topology"] = plot.save_figure(fig, out / f"{slug}_topology.png", dpi=dpi)

        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        plot.plot_final(groups, ax=ax, title=f"{task}: final best fitness per trial")
        figs["final"] = plot.save_figure(fig, out / f"{slug}_final.png", dpi=dpi)

        if all("env_steps" in r.history for rs in by_task[task].values() for r in rs):
            fig, ax = plt.subplots(figsize=(6.4, 4.2))
            title = f"{task}: best fitness by env steps"
            plot.plot_fitness_by_env_steps(groups, ax=ax, title=title)
            figs["steps"] = plot.save_figure(fig, out / f"{slug}_steps.png", dpi=dpi)
        figures[task] = figs

        final = plot.final_samples(groups)
        finals[task] = final
        table = tables[task] = _pairwise_table(final, alpha)
        runs_used[task] = {a: [r.path for r in rs] for a, rs in by_task[task].items()}

        md += [f"## {task}", ""]
        md += [
            "| algorithm | run directories | trials | generations |",
            "| --- | --- | ---: | ---: |",
        ]
        for alg in groups:
            rs = by_task[task][alg]
            n_trials = sum(int(r.trials.size) for r in rs)
            # Pooled runs that ran for different lengths (one still in progress) show a range.
            lengths = [int(r.generations.max()) + 1 for r in rs]
            n_gen = (
                f"{min(lengths)}"
                if min(lengths) == max(lengths)
                else f"{min(lengths)}-{max(lengths)}"
            )
            paths = ", ".join(f"`{r.path}`" for r in rs)
            md.append(f"| {plot.label_of(alg)} | {paths} | {n_trials} | {n_gen} |")
        notes = [n for alg in groups for n in run_warnings(alg, by_task[task][alg])]
        unusable = [n for alg in groups for n in nonfinite_trials(alg, by_task[task][alg])]
        for n in unusable:
            LOGGER.warning("%s: %s", task, n.replace("`", ""))
        notes += unusable
        if notes:
            md += [""] + [f"> **Warning:** {n}" for n in notes]
        costs = {a: [run_cost(r) for r in by_task[task][a]] for a in groups}
        md += [""] + _cost_rows(costs)
        md += ["", "Final best fitness (best of the final generation, one value per trial):", ""]
        md += _summary_rows(final)
        md += [""]
        for key, caption in (
            ("fitness", "best fitness per generation (mean and std over trials)"),
            ("topology", "topology size of the best individual per generation"),
            ("final", "final best fitness of each trial"),
            ("steps", "best fitness so far against the environment steps spent"),
        ):
            if key not in figs:
                continue
            md.append(f"![{task}: {caption}]({figs[key].name})")
            md.append("")
        if table is None and len(groups) > 1:
            md += ["Fewer than two algorithms with a finite fitness: no pairwise test.", ""]
        elif table is None:
            md += ["Only one algorithm: no pairwise test.", ""]
        else:
            md.append(table.to_markdown())
        links = _final_links(groups, by_task[task])
        link_table = _pairwise_table(links, alpha)
        final_links[task], link_tables[task] = links, link_table
        if link_table is not None:
            md += ["Links of the final best individual (one value per trial):", ""]
            md += _summary_rows(links) + ["", "The same tests on the links:", ""]
            md.append(link_table.to_markdown())
        if gymnasium_episodes and task in PAPER_TASKS:
            played = {a: replay_best_champion(by_task[task][a], gymnasium_episodes) for a in groups}
            replays[task] = {a: r for a, r in played.items() if r is not None}
            md += _blank_line_after(md) + _replay_rows(replays[task], gymnasium_episodes)
        elif gymnasium_episodes:
            md += ["", f"{task} has no Gymnasium counterpart: no replay.", ""]
        per_trial: dict[str, list[dict[str, Any]]] = {}
        trial_table: ComparisonTable | None = None
        if trial_episodes and task in PAPER_TASKS:
            per_trial = {
                a: replay_trial_champions(
                    by_task[task][a],
                    trial_episodes,
                    progress=f"{task} {plot.label_of(a)}" if progress else None,
                )
                for a in groups
            }
            means = {a: np.array([r["gym_mean"] for r in rs]) for a, rs in per_trial.items() if rs}
            trial_replays[task] = means
            trial_table = trial_replay_tables[task] = _pairwise_table(means, alpha)
            md += _blank_line_after(md) + _trial_replay_rows(means, trial_episodes, trial_table)
            missing = [
                n for a in groups for n in unreplayed_trials(a, by_task[task][a], per_trial[a])
            ]
            if missing:
                md += [f"> **Warning:** {n}" for n in missing] + [""]
                notes += missing
            if means:
                fig = plot.plot_reevaluation(per_trial, trial_episodes, title=task)
                figs["reevaluation"] = plot.save_figure(
                    fig, out / f"{slug}_reevaluation.png", dpi=dpi
                )
                caption = "each trial's champion, fitness against its mean return"
                md += _blank_line_after(md)
                md += [f"![{task}: {caption}]({figs['reevaluation'].name})", ""]
        elif trial_episodes:
            md += ["", f"{task} has no Gymnasium counterpart: no trial replays.", ""]
        js["tasks"][task] = {
            "runs": {a: [str(p) for p in ps] for a, ps in runs_used[task].items()},
            "final_best": {a: v.tolist() for a, v in final.items()},
            "figures": {k: p.name for k, p in figs.items()},
            "tests": table.as_dicts() if table is not None else [],
            "n_pairs": table.n_pairs if table is not None else 0,
            "warnings": notes,
            "cost": costs,
            "final_links": {a: v.tolist() for a, v in links.items()},
            "link_tests": link_table.as_dicts() if link_table is not None else [],
            "gymnasium_replays": replays.get(task, {}),
            "trial_replays": per_trial,
            "trial_replay_tests": trial_table.as_dicts() if trial_table is not None else [],
        }

    md_path = out / "report.md"
    md_path.write_text("\n".join(md).rstrip() + "\n")
    json_path = out / "report.json"
    json_path.write_text(json.dumps(js, indent=2))
    return Report(
        out_dir=out,
        markdown_path=md_path,
        json_path=json_path,
        figures=figures,
        tables=tables,
        final=finals,
        runs=runs_used,
        replays=replays,
        link_tables=link_tables,
        final_links=final_links,
        trial_replays=trial_replays,
        trial_replay_tables=trial_replay_tables,
    )
