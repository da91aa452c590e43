"""The ``mbeann-jax`` argument parser: its sub-commands, and a flag for every run setting.

:func:`build_parser` is what :mod:`mbeann_jax.cli` parses with; :func:`add_setting_flags` makes
the run settings' flags from their declarations (``mbeann_jax.settings``), so a setting is
declared once.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from importlib import metadata
from typing import Any

from mbeann_jax import __version__
from mbeann_jax.settings.config import ALGORITHMS, Config
from mbeann_jax.settings.es_config import ALGORITHM as ES_ALGORITHM

TASK_HELP = (
    "HalfCheetah-v5, Hopper-v5, Walker2d-v5, PointReach-v0, or module:attr of a brax env or a "
    "FitnessProblem of your own (mbeann_jax.problems)"
)
# Settings that the sub-commands take as their own arguments (or not at all) rather than as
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


def overrides(args: argparse.Namespace) -> dict[str, object]:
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
    """The argument parser: the ``run``, ``resume``, ``evaluate``, ``experiment``, ``report``
    and ``export`` sub-commands."""
    parser = argparse.ArgumentParser(
        prog="mbeann-jax", description="MBEANN-family neuroevolution on MJX locomotion tasks."
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_run(sub)
    _add_resume(sub)
    _add_evaluate(sub)
    _add_experiment(sub)
    _add_report(sub)
    _add_export(sub)
    return parser


def _add_run(sub: Any) -> None:
    """The ``run`` sub-command's arguments."""
    p = sub.add_parser("run", help="start a run")
    p.add_argument("--task", required=True, help=TASK_HELP)
    p.add_argument(
        "--algorithm",
        required=True,
        choices=(*ALGORITHMS, ES_ALGORITHM),
        help="an MBEANN variant, or openai-es: the baseline on the IN-MBEANN preset's task "
        "settings (pairs = population / 2)",
    )
    p.add_argument("--trials", type=int, default=1, help="independent trials (batched)")
    p.add_argument("--seed", type=int, default=0, help="run seed; trial k uses seed + k")
    p.add_argument("--out", default=None, help="run directory (default runs/<task>-<algorithm>)")
    p.set_defaults(setting_flags=add_setting_flags(p))
    _add_champions_alias(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_tensorboard_flag(p)


def _add_resume(sub: Any) -> None:
    """The ``resume`` sub-command's arguments."""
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


def _add_evaluate(sub: Any) -> None:
    """The ``evaluate`` sub-command's arguments."""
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


def _add_experiment(sub: Any) -> None:
    """The ``experiment`` sub-command's arguments."""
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


def _add_report(sub: Any) -> None:
    """The ``report`` sub-command's arguments."""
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


def _add_export(sub: Any) -> None:
    """The ``export`` sub-command's arguments."""
    p = sub.add_parser("export", help="write a champion as a standalone Python policy (numpy only)")
    p.add_argument("champion", metavar="CHAMPION_JSON", help="a champion file of a run")
    p.add_argument("--format", default="numpy", choices=("numpy",), help="the export format")
    p.add_argument(
        "--out",
        default=None,
        metavar="FILE.py",
        help="the file to write (default <algorithm>_<task>_<champion>.py here)",
    )


def _add_tensorboard_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--tensorboard",
        default=None,
        metavar="DIR",
        help="write TensorBoard scalars of every generation (best, mean, best_ever, sizes, "
        "env steps) per run and trial into DIR (needs tensorboardX)",
    )
