"""The ``mbeann-jax`` command line: ``run``, ``resume``, ``evaluate``, ``experiment``,
``report`` and ``export``.

Each command is a thin layer over the library (``mbeann_jax.run``, ``resume``,
``analysis.replay``, ``runs.experiment``, ``analysis.report``, ``analysis.export``); ``resume``,
``evaluate``, ``report`` and ``export`` take the run directory of any algorithm. Commands and
options: ``README.md`` and ``mbeann-jax COMMAND --help``.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mbeann_jax import cli_checks
from mbeann_jax.cli_parser import add_setting_flags, build_parser, package_version  # noqa: F401
from mbeann_jax.cli_parser import overrides as _overrides
from mbeann_jax.formats import files


@contextlib.contextmanager
def _tensorboard(args: argparse.Namespace):
    """The ``--tensorboard`` callback of a command (None without the flag), closed after it."""
    if getattr(args, "tensorboard", None) is None:
        yield None
        return
    from mbeann_jax.runs.logging_hooks import TensorBoardCallback  # lazily: no JAX for --help

    with TensorBoardCallback(args.tensorboard) as tb:
        yield tb


def _cmd_run(args: argparse.Namespace) -> int:
    from mbeann_jax import presets  # lazily: the parser answers without loading JAX
    from mbeann_jax.runs.evolution import run
    from mbeann_jax.settings import es_config

    if args.algorithm == es_config.ALGORITHM:  # the baseline, as an experiment sets it up
        mbeann = presets.for_task(args.task, "in-mbeann", **_overrides(args))
        config = es_config.from_mbeann_config(mbeann)
    else:
        config = presets.for_task(args.task, args.algorithm, **_overrides(args))
    out = args.out or f"runs/{args.task}-{args.algorithm}"
    files.check_output_dir(out, "run")
    with _tensorboard(args) as callback:
        history = run(
            config,
            trials=args.trials,
            seed=args.seed,
            out=out,
            progress=not args.no_progress,
            callback=callback,
        )
    return _summary(history, out)


def _summary(history, out: str) -> int:
    """Print each trial's best fitness and non-finite episodes; the exit status: 1 when no
    trial has a finite fitness (every episode NaN or infinite), else 0."""
    finite = 0
    for k in history.trials:
        best = history.column("best_ever", k)
        bad = sum(int(r.get("n_diverged", 0)) for r in history.rows if r["trial"] == k)
        count = f"{bad} episode(s) non-finite, each counted as -inf"
        if math.isfinite(best[-1]):
            finite += 1
            line = f"trial {k}: best fitness {best[-1]:.3f} after {len(best)} generations"
            print(f"{line} ({count})" if bad else line)
        else:
            print(
                f"trial {k}: no finite fitness after {len(best)} generations ({count}): no "
                "best champion"
            )
    print(f"results in {out}")
    if finite == 0 and history.trials:
        print(
            f"mbeann-jax: error: no trial of {out} has a finite fitness: every episode was "
            "NaN or infinite (see the task's fitness function or environment)",
            file=sys.stderr,
        )
        return 1
    return 0


def _cmd_resume(args: argparse.Namespace) -> int:
    from mbeann_jax.runs.evolution import resume  # lazily: the parser answers without loading JAX

    with _tensorboard(args) as callback:
        history = resume(
            args.run_dir,
            generation=args.from_generation,
            generations=args.generations,
            progress=not args.no_progress,
            callback=callback,
        )
    return _summary(history, args.run_dir)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from mbeann_jax.analysis import replay  # lazily: the parser answers without loading JAX
    from mbeann_jax.problems import task_kind
    from mbeann_jax.runs.run_dir import read_run
    from mbeann_jax.settings.config import PAPER_TASKS

    if args.mjx_batch is not None and args.mjx_batch < 1:
        raise ValueError(f"--mjx-batch must be >= 1, got {args.mjx_batch}")
    specs = {Path(d): read_run(d) for d in args.run_dirs}
    cli_checks.check_trial(args.trial, {d: spec.trials for d, spec in specs.items()})
    tasks = sorted({spec.config.task for spec in specs.values()})
    if len(tasks) > 1:
        raise ValueError(f"evaluate pools runs of one task; these run {', '.join(tasks)}")
    champion = replay.load_best_champion(args.run_dirs, args.trial)
    # The champion is replayed under its own run's settings (episode length, env options,
    # batch), which pooled runs of one task may not share; its file is RUN_DIR/champions/*.
    run_dir = Path(champion["path"]).parent.parent
    spec = specs[run_dir]
    config = spec.config
    steps = args.max_steps or config.episode_steps
    print(
        f"champion {champion['path']}: trial {champion['trial']}, generation "
        f"{champion['generation']}, fitness {champion['fitness']}"
    )
    if not args.no_gymnasium:
        if config.task in PAPER_TASKS:
            r = replay.gymnasium_returns(
                champion, args.episodes, steps, args.seed, env_options=config.env_options
            )
            print(f"gymnasium mean return over {args.episodes} episodes: {np.mean(r):.3f}")
            _print_returns("gymnasium", r)
        else:
            print(f"gymnasium: {config.task} has no Gymnasium counterpart (skipped)")
    if not args.no_native and config.task in PAPER_TASKS:
        from mbeann_jax.evaluation.native import replay_native

        res = replay_native(
            champion["genome"],
            champion.get("normalizer"),
            config.task,
            args.episodes,
            args.seed,
            max_steps=steps,
            threads=config.threads,
            obs_clip=champion["obs_clip"],
            **config.env_kwargs(),
        )
        print(
            f"native mujoco (exact Gymnasium physics) mean return over {args.episodes} "
            f"episodes: {np.mean(res.returns):.3f}"
        )
        _print_returns("native mujoco", res.returns)
    if not args.no_mjx:
        # The run's batch and the champion's capacity: the same program as during the run, so
        # the persistent compilation cache can serve it.
        capacity = _champion_capacity(run_dir, champion)
        r = replay.mjx_returns(
            champion,
            config,
            args.episodes,
            steps,
            args.seed,
            batch=args.mjx_batch or spec.trials * _episodes_per_trial(config),
            capacity=capacity,
        )
        m = float(np.nanmean(r)) if np.any(np.isfinite(r)) else math.nan
        label = "function" if task_kind(config.task) == "fitness" else "mjx"
        print(f"{label} mean return over {args.episodes} episodes: {m:.3f}")
        _print_returns(label, r)
    return 0


def _cmd_experiment(args: argparse.Namespace) -> int:
    from mbeann_jax.analysis.report import report  # lazily: the parser answers without loading JAX
    from mbeann_jax.runs.experiment import experiment

    out = args.out or f"runs/{args.task}"
    files.check_output_dir(out, "experiment")
    with _tensorboard(args) as callback:
        result = experiment(
            args.task,
            args.algorithms,
            trials=args.trials,
            out=out,
            seed=args.seed,
            progress=not args.no_progress,
            stop_after=args.stop_after,
            batch_algorithms=not args.no_batch_algorithms,
            time_limit=args.time_limit,
            es_env_steps=args.es_env_steps,
            es_trials=args.es_trials,
            es_seed=args.es_seed,
            callback=callback,
            **_overrides(args),
        )
    for alg, action in result.actions.items():
        print(f"{alg}: {action}, {result.status[alg]} ({result.run_dirs[alg]})")
    if not result.complete:
        print("experiment incomplete: run the same command again to resume it")
    elif not args.no_report:
        rep = report([result.out], result.out / "report")
        print(f"report in {rep.markdown_path}")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from mbeann_jax.analysis.report import report  # lazily: the parser answers without loading JAX

    out = args.out or str(Path(args.run_dirs[0]) / "report")
    rep = report(
        args.run_dirs,
        out,
        alpha=args.alpha,
        gymnasium_episodes=args.gymnasium_episodes,
        trial_episodes=args.trial_episodes,
        progress=True,
    )
    for task, table in rep.tables.items():
        n_sig = 0 if table is None else sum(r.significant for r in table.rows)
        print(f"{task}: {len(rep.final[task])} algorithm(s), {n_sig} significant pair(s)")
    print(f"report in {rep.markdown_path}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from mbeann_jax.analysis.export import export_numpy  # lazily: no JAX for --help

    out = export_numpy(args.champion, args.out)
    print(f"wrote {out} (import its Policy, or run it: python {out} --help says how)")
    return 0


def _print_returns(simulator: str, returns: Sequence[float]) -> None:
    """One line of per-episode returns (``evaluate``), e.g. ``mjx returns: 1.0 2.5``."""
    print(f"{simulator} returns: " + " ".join(f"{x:.1f}" for x in returns))


def _episodes_per_trial(config: Any) -> int:
    """A run's episodes per trial and generation: MBEANN's population, OpenAI-ES's
    ``episodes_per_generation``."""
    per_trial = getattr(config, "episodes_per_generation", None)
    return int(config.population if per_trial is None else per_trial)


def _champion_capacity(run_dir: str | os.PathLike[str], champion: dict) -> int | None:
    try:  # read_csv leaves out (with a warning) a last row cut off mid-write
        header, rows = files.read_csv(os.path.join(run_dir, "history.csv"))
        for values in rows:
            row = dict(zip(header, values, strict=False))
            if int(row["generation"]) == champion["generation"]:
                return int(row["capacity"])
    except (OSError, KeyError, ValueError):
        pass
    return None


def enable_compilation_cache() -> str | None:
    """Turn on JAX's persistent compilation cache (MJX programs take minutes to compile).

    The directory is ``$MBEANN_JAX_CACHE_DIR`` or ``~/.cache/mbeann_jax/xla``; an empty value
    or ``off`` disables it. Nothing changes if a cache directory is already configured.

    Returns:
        The cache directory in use, or None.
    """
    import jax  # lazily: the parser answers without loading JAX

    path = os.environ.get(
        "MBEANN_JAX_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "mbeann_jax", "xla")
    )
    current = jax.config.jax_compilation_cache_dir
    if current:
        return current
    if not path or path.lower() in ("0", "off", "none"):
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return path


class _StderrHandler(logging.StreamHandler):
    """A handler that writes to whatever ``sys.stderr`` is when a record is emitted (a
    redirected or captured stderr included), not the one it was made with."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property
    def stream(self):  # noqa: ANN201 - the logging.StreamHandler attribute
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:  # noqa: ANN001
        pass


class _CommandLineFormatter(logging.Formatter):
    """INFO records as their message (progress lines), warnings and errors as
    ``mbeann-jax: warning: ...`` (like the file warnings of :mod:`mbeann_jax.cli_checks`)."""

    def format(self, record: logging.LogRecord) -> str:
        message = record.getMessage()
        if record.levelno >= logging.WARNING:
            return f"mbeann-jax: {record.levelname.lower()}: {message}"
        return message


def _shown_on_the_command_line(record: logging.LogRecord) -> bool:
    """The run loop's progress (``mbeann_jax.runs`` at INFO) and every warning; the physics
    libraries' INFO messages (``mbeann_jax.envs``) stay quiet, as in a library call."""
    return record.levelno >= logging.WARNING or record.name.startswith("mbeann_jax.runs")


@contextlib.contextmanager
def command_line_logging():
    """Inside the block, the library's log records are the command line's output on stderr.

    The ``mbeann_jax`` logger gets level INFO and a handler that passes the run loop's INFO
    records (``mbeann_jax.runs``: a stop at a callback's request) and every WARNING
    or worse (a time limit's stop among them), written as plain lines (INFO) or as
    ``mbeann-jax: warning: ...``. Its records stop there: they do not reach the root logger,
    whose handler, when a library installed one (absl's ``logging.basicConfig()`` when orbax
    is imported), would print each again and the INFO records kept quiet (the physics
    libraries' messages, ``mbeann_jax.envs``) as ``INFO:mbeann_jax.envs:...``. All this is
    undone on leaving. A program that imports the library configures :mod:`logging` itself
    instead (``logging.basicConfig(level=logging.INFO)``).

    Yields:
        The handler.
    """
    logger = logging.getLogger("mbeann_jax")
    level, propagate = logger.level, logger.propagate
    handler = _StderrHandler()
    handler.setFormatter(_CommandLineFormatter())
    handler.addFilter(_shown_on_the_command_line)
    logger.addHandler(handler)
    logger.propagate = False
    if level == logging.NOTSET or level > logging.INFO:
        logger.setLevel(logging.INFO)
    try:
        yield handler
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
        logger.propagate = propagate


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``mbeann-jax`` console script.

    Args:
        argv: arguments (default ``sys.argv[1:]``).

    Returns:
        The exit status (0 on success, 1 when ``run`` or ``resume`` ends without any finite
        fitness, 2 on a usage or configuration error, 130 after Ctrl-C and 143 after SIGTERM,
        each with the runs saved at their last complete generation).
    """
    args = build_parser().parse_args(argv)
    cli_checks.show_file_warnings()
    commands = {
        "run": _cmd_run,
        "resume": _cmd_resume,
        "evaluate": _cmd_evaluate,
        "experiment": _cmd_experiment,
        "report": _cmd_report,
        "export": _cmd_export,
    }
    try:
        cli_checks.check_args(args)
        enable_compilation_cache()
        with command_line_logging(), cli_checks.sigterm_as_interrupt():
            return commands[args.command](args)
    except (ValueError, NotImplementedError, FileNotFoundError) as e:
        print(f"mbeann-jax: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:  # Ctrl-C or SIGTERM: the runs saved their last generation
        cli_checks.finish_background_writes()
        cli_checks.quiet_event_loop_teardown()
        print(cli_checks.interrupted_message(args, e), file=sys.stderr)
        terminated = isinstance(e, cli_checks.Terminated)
        return cli_checks.TERMINATED if terminated else cli_checks.INTERRUPTED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
