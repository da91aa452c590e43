"""The tables and warnings of a report: per-run checks, costs and markdown rows.

What :func:`mbeann_jax.analysis.report.report` writes about each task's runs besides the
figures: the runs' warnings (unfinished, pooled with other settings, no finite fitness, no
champion replayed), their env-step cost and the markdown rows of the summaries and tests.
"""

from __future__ import annotations

import collections
from collections.abc import Sequence
from typing import Any

import numpy as np

from mbeann_jax.analysis import curves, style
from mbeann_jax.analysis.stats import ComparisonTable, pairwise_mann_whitney
from mbeann_jax.formats.history_io import RunData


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
                f"{style.label_of(algorithm)}: trial(s) {shown} of `{run.path}` have no "
                f"best-champion file, so the re-evaluation leaves them out "
                f"({run.trials.size - len(left)} of {run.trials.size} trials of that run)."
            )
    return notes


def replay_rows(replays: dict[str, dict[str, Any]], episodes: int) -> list[str]:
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
            f"| {style.label_of(alg)} | `{r['run']}` | {r['trial']} | {r['generation']} "
            f"| {fitness} | {r['gym_mean']:.1f} | {r['gym_std']:.1f} |"
        )
    return rows + [""]


def trial_replay_rows(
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
    rows += summary_rows(means) + [""]
    if table is None:
        return rows + ["Only one algorithm: no pairwise test.", ""]
    return rows + ["The same tests on these means:", "", table.to_markdown()]


def blank_line_after(md: list[str]) -> list[str]:
    """The blank line that separates the next markdown block from ``md``'s last one, unless
    that block already ends with one (an empty line, or a test table ending in a newline)."""
    return [] if md[-1] == "" or md[-1].endswith("\n") else [""]


def summary_rows(final: dict[str, np.ndarray]) -> list[str]:
    lines = [
        "| algorithm | trials | mean | std | median | min | max |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for alg, v in final.items():
        if v.size == 0:  # no trial with a finite value (see nonfinite_trials)
            lines.append(f"| {style.label_of(alg)} | 0 | - | - | - | - | - |")
            continue
        lines.append(
            f"| {style.label_of(alg)} | {v.size} | {np.mean(v):.2f} | {np.std(v):.2f} | "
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
            f"{style.label_of(algorithm)}: trial(s) {', '.join(map(str, left))} of `{run.path}` "
            f"never had a finite fitness (every evaluation NaN or infinite{episodes}; a "
            "non-finite fitness counts as -inf), so they have no best fitness and are left out "
            f"of the fitness figures, summaries and tests ({len(left)} of {run.trials.size} "
            "trials of that run)."
        )
    return notes


def pairwise_table(samples: dict[str, np.ndarray], alpha: float) -> ComparisonTable | None:
    """The Mann-Whitney tests between every pair of ``samples`` (algorithm -> one value per
    trial), labelled by display name; None with fewer than two algorithms that have a value
    (an algorithm none of whose trials had a finite fitness is left out)."""
    samples = {a: v for a, v in samples.items() if np.asarray(v).size}
    if len(samples) < 2:
        return None
    return pairwise_mann_whitney({style.label_of(a): v for a, v in samples.items()}, alpha=alpha)


def final_links(groups: Any, runs: dict[str, list[RunData]]) -> dict[str, np.ndarray]:
    """Links of each trial's final best individual, per algorithm; empty when a history
    lacks the ``best_links`` column (then no link test is made)."""
    if not all("best_links" in r.history for rs in runs.values() for r in rs):
        return {}
    return curves.final_samples(groups, "best_links")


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
                f"{style.label_of(algorithm)}: `{r.path}` is incomplete ({last} of {want} "
                "generations); its final values are those of its last generation."
            )
    if len(runs) > 1:
        cfgs = [r.config.get("config", r.config) for r in runs]
        keys = sorted(set().union(*cfgs) - _BOOKKEEPING)
        differ = [k for k in keys if any(c.get(k) != cfgs[0].get(k) for c in cfgs[1:])]
        if differ:
            notes.append(
                f"{style.label_of(algorithm)}: the pooled runs differ in {', '.join(differ)}."
            )
        shared = _shared_seeds(runs)
        if shared:
            notes.append(
                f"{style.label_of(algorithm)}: the pooled runs share trial seeds "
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


def cost_rows(costs: dict[str, list[dict[str, Any]]]) -> list[str]:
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
                f"| {style.label_of(alg)} | `{c['run']}` | {cell(c['env_steps_taken'], ',')} "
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
