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
import json
import logging
import math
import os
import sys
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from mbeann_jax import __version__, cli_checks
from mbeann_jax.formats import files
from mbeann_jax.settings.config import ALGORITHMS, Config

# Settings that the sub-commands take as their own arguments (or not at all) rather than as
TASK_HELP = (
    "HalfCheetah-v5, Hopper-v5, Walker2d-v5, PointReach-v0, or module:attr of a brax env or a "
    "FitnessProblem of your own (mbeann_jax.problems)"
)
# generated flags: the task and algorithm are named explicitly.
_NOT_FLAGS = ("task", "algorithm")
# `experiment` compares the algorithms as the presets define them, so it does not override
# what tells them apart.
_NOT_EXPERIMENT_FLAGS = ("normalize",)


def _json_object(text: str) -> dict[str, object]:
    """A JSON object given on the command line (``--env-options '{"dt": 0.05}'``)."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"not JSON ({e.msg}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object {{...}}, got {text!r}")
    return value


def _flag_type(annotation: str) -> Any:
    for name, typ in (("bool", bool), ("int", int), ("float", float), ("str", str)):
        if annotation.split(" ")[0] == name:
            return typ
    if annotation.startswith("dict["):
        return _json_object
    raise TypeError(f"no command-line type for a setting of type {annotation}")


def add_setting_flags(parser: argparse.ArgumentParser, skip: Sequence[str] = ()) -> list[str]:
    """Add a ``--kebab-case`` flag for every run setting, from the settings declarations.

    Every setting of :class:`~mbeann_jax.settings.config.Config` (its algorithm, evaluation and
    output groups) gets a flag with the declaration's help text and choices; a True/False
    setting gets ``--name`` / ``--no-name``, a dict setting (``env_options``) a JSON object. A
    flag that is not given stays None, so the preset's value is kept.

    Args:
        parser: the sub-command's parser.
        skip: setting names to leave out.

    Returns:
        The setting names that got a flag (the namespace attributes to read back).
    """
    names = []
    for _, _, field in Config._layout():
        if field.name in _NOT_FLAGS or field.name in skip:
            continue
        flag = "--" + field.name.replace("_", "-")
        help_text = field.metadata["help"]
        typ = _flag_type(str(field.type))
        if typ is bool:
            parser.add_argument(
                flag, action=argparse.BooleanOptionalAction, default=None, help=help_text
            )
        else:
            choices = field.metadata.get("choices")
            parser.add_argument(flag, type=typ, default=None, choices=choices, help=help_text)
        names.append(field.name)
    return names


def _overrides(args: argparse.Namespace) -> dict[str, object]:
    """The settings given on the command line (None: not given, the preset's value stays)."""
    return {name: getattr(args, name) for name in args.setting_flags}


def _add_champions_alias(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--no-generation-champions",
        dest="save_generation_champions",
        action="store_false",
        default=None,
        help="only the best-ever and the final generation's champion files (same as "
        "--no-save-generation-champions)",
    )


def package_version() -> str:
    """The installed package's version (``importlib.metadata``), or the source's when the
    package is not installed (a checkout on ``PYTHONPATH``).

    Returns:
        The version, e.g. ``"0.1.0"``.
    """
    try:
        return metadata.version("mbeann-jax")
    except metadata.PackageNotFoundError:
        return __version__


def build_parser() -> argparse.ArgumentParser:
    """The argument parser.

    Returns:
        The parser with the ``run``, ``resume`` and ``evaluate`` sub-commands.
    """
    parser = argparse.ArgumentParser(
        prog="mbeann-jax", description="MBEANN-family neuroevolution on MJX locomotion tasks."
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("run", help="start a run")
    p.add_argument("--task", required=True, help=TASK_HELP)
    p.add_argument("--algorithm", required=True, choices=ALGORITHMS)
    p.add_argument("--trials", type=int, default=1, help="independent trials (batched)")
    p.add_argument("--seed", type=int, default=0, help="run seed; trial k uses seed + k")
    p.add_argument("--out", default=None, help="run directory (default runs/<task>-<algorithm>)")
    p.set_defaults(setting_flags=add_setting_flags(p))
    _add_champions_alias(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_tensorboard_flag(p)

    p = sub.add_parser(
        "resume",
        help="continue a run from its newest intact checkpoint (or a given generation's), "
        "optionally to a new generation count",
    )
    p.add_argument("run_dir")
    p.add_argument(
        "--from-generation",
        type=int,
        default=None,
        metavar="G",
        help="resume from the checkpoint of generation G (0: start again), dropping the "
        "history rows, champions and checkpoints after it",
    )
    p.add_argument(
        "--generations",
        type=int,
        default=None,
        metavar="N",
        help="run to N generations: extends a finished run (equal to a run started with N)",
    )
    p.add_argument("--no-progress", action="store_true")
    _add_tensorboard_flag(p)

    p = sub.add_parser(
        "evaluate",
        help="replay the best champion in Gymnasium and MJX (of one run, or the fittest of "
        "several runs of one task, e.g. the trials of one experiment split over several runs)",
    )
    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--trial", type=int, default=None, help="one trial's champion (default best)")
    p.add_argument("--seed", type=int, default=0, help="first reset seed")
    p.add_argument("--max-steps", type=int, default=None, help="default: the run's episode length")
    p.add_argument("--no-gymnasium", action="store_true")
    p.add_argument("--no-native", action="store_true", help="skip the native MuJoCo re-check")
    p.add_argument("--no-mjx", action="store_true")
    p.add_argument(
        "--mjx-batch",
        type=int,
        default=None,
        help="MJX batch (default the run's trials x population, whose compiled program the "
        "cache may hold; on a CPU a batch of --episodes is much faster)",
    )
    p = sub.add_parser("experiment", help="run several algorithms on one task (resumable)")
    p.add_argument("--task", required=True, help=TASK_HELP)
    p.add_argument(
        "--algorithms",
        default=",".join(ALGORITHMS),
        help="comma-separated (default: the paper's four; add openai-es for the ES baseline)",
    )
    p.add_argument("--trials", type=int, default=30, help="independent trials per algorithm")
    p.add_argument("--seed", type=int, default=0, help="seed shared by the algorithms")
    p.add_argument("--out", default=None, help="experiment directory (default runs/<task>)")
    p.set_defaults(setting_flags=add_setting_flags(p, skip=_NOT_EXPERIMENT_FLAGS))
    _add_champions_alias(p)
    p.add_argument(
        "--stop-after", type=int, default=None, help="at most N generations per algorithm now"
    )
    p.add_argument(
        "--time-limit",
        type=float,
        default=None,
        help="seconds this call may run: stops cleanly with a checkpoint before a generation "
        "that would end past it (run the same command again to resume)",
    )
    p.add_argument(
        "--es-env-steps",
        type=int,
        default=None,
        help="openai-es: env-step budget per trial (default SPLIT-MBEANN's mean, from the "
        "same experiment); given, the baseline runs beside the MBEANN runs in their device "
        "batch, or alone for several experiments' trials",
    )
    p.add_argument(
        "--es-trials",
        type=int,
        default=None,
        help="openai-es (with --es-env-steps): its number of trials, if not --trials",
    )
    p.add_argument(
        "--es-seed",
        type=int,
        default=None,
        help="openai-es (with --es-env-steps): its first seed, if not --seed",
    )
    p.add_argument(
        "--no-batch-algorithms",
        action="store_true",
        help="run the algorithms one after the other instead of in shared device batches",
    )
    p.add_argument("--no-report", action="store_true", help="skip the report at the end")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_tensorboard_flag(p)

    p = sub.add_parser("report", help="the paper's figures and Mann-Whitney U tables of runs")
    p.add_argument("run_dirs", nargs="+", help="run directories or experiment directories")
    p.add_argument("--out", default=None, help="output directory (default <first>/report)")
    p.add_argument("--alpha", type=float, default=0.05, help="significance level")
    p.add_argument(
        "--gymnasium-episodes",
        type=int,
        default=0,
        metavar="N",
        help="replay each algorithm's best-ever champion for N episodes in gymnasium.make "
        "(reset seeds 0..N-1) and add the returns to the report (default 0: no replay)",
    )
    p.add_argument(
        "--trial-episodes",
        type=int,
        default=0,
        metavar="N",
        help="replay every trial's best-ever champion for N episodes in gymnasium.make and "
        "test the per-trial mean returns pairwise like the fitness, with a figure of each "
        "champion's fitness against its mean return (default 0: no replay)",
    )

    p = sub.add_parser("export", help="write a champion as a standalone Python policy (numpy only)")
    p.add_argument("champion", metavar="CHAMPION_JSON", help="a champion file of a run")
    p.add_argument("--format", default="numpy", choices=("numpy",), help="the export format")
    p.add_argument(
        "--out",
        default=None,
        metavar="FILE.py",
        help="the file to write (default <algorithm>_<task>_<champion>.py here)",
    )
    return parser


def _add_tensorboard_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--tensorboard",
        default=None,
        metavar="DIR",
        help="write TensorBoard scalars of every generation (best, mean, best_ever, sizes, "
        "env steps) per run and trial into DIR (needs tensorboardX)",
    )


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
    records (``mbeann_jax.runs``: the OpenAI-ES baseline's generation lines) and every WARNING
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
