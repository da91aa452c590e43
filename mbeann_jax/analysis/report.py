"""``report(run_dirs, out_dir)``: the paper's figures and statistics for a set of runs.

Per task found among the run directories (any algorithm; runs of one algorithm pooled as more
trials): the fitness, topology, final-fitness and env-step figures, ``report.md`` with the
Mann-Whitney U tables, and ``report.json``; optionally replays of the champions in
``gymnasium.make``. What each file holds: ``docs/architecture.md`` ("Module notes").
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mbeann_jax.analysis import curves, plot, style
from mbeann_jax.analysis.replay import replay_best_champion, replay_trial_champions
from mbeann_jax.analysis.report_rows import (
    blank_line_after,
    cost_rows,
    final_links,
    nonfinite_trials,
    pairwise_table,
    replay_rows,
    run_cost,
    run_warnings,
    summary_rows,
    trial_replay_rows,
    unreplayed_trials,
)
from mbeann_jax.analysis.stats import ComparisonTable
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

    options = _Options(out, alpha, dpi, gymnasium_episodes, trial_episodes, progress)
    results = {task: _report_task(task, by_task[task], options) for task in sorted(by_task)}
    md = ["# Results", ""] + [line for r in results.values() for line in r.md]
    js: dict[str, Any] = {"alpha": alpha, "tasks": {t: r.js for t, r in results.items()}}
    figures = {t: r.figures for t, r in results.items()}
    tables = {t: r.table for t, r in results.items()}
    finals = {t: r.final for t, r in results.items()}
    runs_used = {t: {a: [x.path for x in rs] for a, rs in by_task[t].items()} for t in by_task}
    replays = {t: r.replays for t, r in results.items() if r.replays is not None}
    link_tables = {t: r.link_table for t, r in results.items()}
    final_links = {t: r.links for t, r in results.items()}
    trial_replays = {t: r.trial_means for t, r in results.items() if r.trial_means is not None}
    trial_replay_tables = {
        t: r.trial_table for t, r in results.items() if r.trial_means is not None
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


@dataclasses.dataclass(frozen=True)
class _Options:
    """What :func:`report` was asked for, as every task's section needs it."""

    out: Path
    alpha: float
    dpi: int
    gymnasium_episodes: int
    trial_episodes: int
    progress: bool


@dataclasses.dataclass
class _TaskResult:
    """One task's part of the report: its markdown lines, JSON and numbers."""

    md: list[str]
    js: dict[str, Any]
    figures: dict[str, Path]
    table: ComparisonTable | None
    final: dict[str, np.ndarray]
    links: dict[str, np.ndarray]
    link_table: ComparisonTable | None
    replays: dict[str, dict[str, Any]] | None = None
    trial_means: dict[str, np.ndarray] | None = None
    trial_table: ComparisonTable | None = None


def _figures(task: str, groups: Any, runs: dict[str, list[RunData]], o: _Options) -> dict:
    """Draw a task's fitness, topology, final and (with env steps) steps figures."""
    import matplotlib.pyplot as plt  # slow to import: only when figures are drawn

    slug, figs = task_slug(task), {}
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    plot.plot_fitness(groups, ax=ax, title=f"{task}: best fitness")
    figs["fitness"] = plot.save_figure(fig, o.out / f"{slug}_fitness.png", dpi=o.dpi)
    fig, axes = plt.subplots(1, 2, figsize=(11.5, 4.2))
    plot.plot_topology(groups, "best_hidden", ax=axes[0], title=f"{task}: hidden nodes")
    plot.plot_topology(groups, "best_links", ax=axes[1], title=f"{task}: links")
    fig.tight_layout()
    figs["topology"] = plot.save_figure(fig, o.out / f"{slug}_topology.png", dpi=o.dpi)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    plot.plot_final(groups, ax=ax, title=f"{task}: final best fitness per trial")
    figs["final"] = plot.save_figure(fig, o.out / f"{slug}_final.png", dpi=o.dpi)
    if all("env_steps" in r.history for rs in runs.values() for r in rs):
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        title = f"{task}: best fitness by env steps"
        plot.plot_fitness_by_env_steps(groups, ax=ax, title=title)
        figs["steps"] = plot.save_figure(fig, o.out / f"{slug}_steps.png", dpi=o.dpi)
    return figs


def _runs_rows(groups: Any, runs: dict[str, list[RunData]]) -> list[str]:
    """The markdown table of a task's runs: directories, trials and generations."""
    md = [
        "| algorithm | run directories | trials | generations |",
        "| --- | --- | ---: | ---: |",
    ]
    for alg in groups:
        rs = runs[alg]
        n_trials = sum(int(r.trials.size) for r in rs)
        # Pooled runs that ran for different lengths (one still in progress) show a range.
        lengths = [int(r.generations.max()) + 1 for r in rs]
        low, high = min(lengths), max(lengths)
        n_gen = f"{low}" if low == high else f"{low}-{high}"
        paths = ", ".join(f"`{r.path}`" for r in rs)
        md.append(f"| {style.label_of(alg)} | {paths} | {n_trials} | {n_gen} |")
    return md


_CAPTIONS = (
    ("fitness", "best fitness per generation (mean and std over trials)"),
    ("topology", "topology size of the best individual per generation"),
    ("final", "final best fitness of each trial"),
    ("steps", "best fitness so far against the environment steps spent"),
)


def _report_task(task: str, runs: dict[str, list[RunData]], o: _Options) -> _TaskResult:
    """One task's figures, tables, replays and markdown (see :func:`report`)."""
    groups = curves.group_runs({a: list(rs) for a, rs in runs.items()})
    figs = _figures(task, groups, runs, o)
    final = curves.final_samples(groups)
    table = pairwise_table(final, o.alpha)
    md = [f"## {task}", "", *_runs_rows(groups, runs)]
    notes = [n for alg in groups for n in run_warnings(alg, runs[alg])]
    unusable = [n for alg in groups for n in nonfinite_trials(alg, runs[alg])]
    for n in unusable:
        LOGGER.warning("%s: %s", task, n.replace("`", ""))
    notes += unusable
    if notes:
        md += [""] + [f"> **Warning:** {n}" for n in notes]
    costs = {a: [run_cost(r) for r in runs[a]] for a in groups}
    md += [""] + cost_rows(costs)
    md += ["", "Final best fitness (best of the final generation, one value per trial):", ""]
    md += summary_rows(final) + [""]
    for key, caption in _CAPTIONS:
        if key in figs:
            md += [f"![{task}: {caption}]({figs[key].name})", ""]
    if table is None and len(groups) > 1:
        md += ["Fewer than two algorithms with a finite fitness: no pairwise test.", ""]
    elif table is None:
        md += ["Only one algorithm: no pairwise test.", ""]
    else:
        md.append(table.to_markdown())
    links = final_links(groups, runs)
    link_table = pairwise_table(links, o.alpha)
    if link_table is not None:
        md += ["Links of the final best individual (one value per trial):", ""]
        md += summary_rows(links) + ["", "The same tests on the links:", ""]
        md.append(link_table.to_markdown())
    result = _TaskResult(md, {}, figs, table, final, links, link_table)
    _replays(task, groups, runs, o, result, notes)
    result.js = {
        "runs": {a: [str(r.path) for r in rs] for a, rs in runs.items()},
        "final_best": {a: v.tolist() for a, v in final.items()},
        "figures": {k: p.name for k, p in figs.items()},
        "tests": table.as_dicts() if table is not None else [],
        "n_pairs": table.n_pairs if table is not None else 0,
        "warnings": notes,
        "cost": costs,
        "final_links": {a: v.tolist() for a, v in links.items()},
        "link_tests": link_table.as_dicts() if link_table is not None else [],
        "gymnasium_replays": result.replays or {},
        "trial_replays": result.js.get("trial_replays", {}),
        "trial_replay_tests": (
            result.trial_table.as_dicts() if result.trial_table is not None else []
        ),
    }
    return result


def _replays(
    task: str,
    groups: Any,
    runs: dict[str, list[RunData]],
    o: _Options,
    result: _TaskResult,
    notes: list[str],
) -> None:
    """The Gymnasium replays of a task's champions, added to ``result`` (and its warnings to
    ``notes``)."""
    md = result.md
    if o.gymnasium_episodes and task in PAPER_TASKS:
        played = {a: replay_best_champion(runs[a], o.gymnasium_episodes) for a in groups}
        result.replays = {a: r for a, r in played.items() if r is not None}
        md += blank_line_after(md) + replay_rows(result.replays, o.gymnasium_episodes)
    elif o.gymnasium_episodes:
        md += ["", f"{task} has no Gymnasium counterpart: no replay.", ""]
    if not o.trial_episodes:
        return
    if task not in PAPER_TASKS:
        md += ["", f"{task} has no Gymnasium counterpart: no trial replays.", ""]
        return
    per_trial = {
        a: replay_trial_champions(
            runs[a],
            o.trial_episodes,
            progress=f"{task} {style.label_of(a)}" if o.progress else None,
        )
        for a in groups
    }
    means = {a: np.array([r["gym_mean"] for r in rs]) for a, rs in per_trial.items() if rs}
    result.trial_means, result.js["trial_replays"] = means, per_trial
    result.trial_table = pairwise_table(means, o.alpha)
    md += blank_line_after(md) + trial_replay_rows(means, o.trial_episodes, result.trial_table)
    missing = [n for a in groups for n in unreplayed_trials(a, runs[a], per_trial[a])]
    if missing:
        md += [f"> **Warning:** {n}" for n in missing] + [""]
        notes += missing
    if means:
        fig = plot.plot_reevaluation(per_trial, o.trial_episodes, title=task)
        path = o.out / f"{task_slug(task)}_reevaluation.png"
        result.figures["reevaluation"] = plot.save_figure(fig, path, dpi=o.dpi)
        caption = "each trial's champion, fitness against its mean return"
        md += blank_line_after(md)
        md += [f"![{task}: {caption}]({result.figures['reevaluation'].name})", ""]
