"""Checks of the command line's own numbers, and how it ends on Ctrl-C or a repaired file.

The run settings (population, probabilities, ...) are checked by ``Config.validate``; the
options that only the command line has (``evaluate --episodes``, ``report --alpha``, ...) are
checked here, before anything slow starts, so a bad value is one line naming the option and
its range (exit status 2), never a numpy message from deep inside a replay.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import signal
import sys
import threading
import time
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from mbeann_jax.formats import checkpoint as ckpt
from mbeann_jax.formats.files import FileWarning, holds_no_generation

INTERRUPTED = 130
"""Exit status after Ctrl-C (128 + SIGINT), as shells report it."""

TERMINATED = 143
"""Exit status after SIGTERM (128 + SIGTERM)."""


class Terminated(KeyboardInterrupt):
    """A SIGTERM, raised like Ctrl-C's ``KeyboardInterrupt`` (:func:`sigterm_as_interrupt`) so
    that a run stopped by a batch system or ``kill`` saves its last complete generation."""


# (sub-command, attribute, option, lowest allowed value); None values are not checked. The
# options of `run` and `experiment` are settings that the library checks itself.
_MINIMUM: tuple[tuple[str, str, str, int], ...] = (
    ("evaluate", "episodes", "--episodes", 1),
    ("evaluate", "trial", "--trial", 0),
    ("evaluate", "seed", "--seed", 0),
    ("evaluate", "max_steps", "--max-steps", 1),
    ("evaluate", "mjx_batch", "--mjx-batch", 1),
    ("resume", "from_generation", "--from-generation", 0),
    ("resume", "generations", "--generations", 1),
    ("report", "gymnasium_episodes", "--gymnasium-episodes", 0),
    ("report", "trial_episodes", "--trial-episodes", 0),
    ("run", "slots", "--slots", 1),
    ("experiment", "slots", "--slots", 1),
)


def check_args(args: argparse.Namespace) -> None:
    """Reject out-of-range values of the command line's own options.

    Args:
        args: the parsed arguments.

    Raises:
        ValueError: naming the option, its allowed range and the value given.
    """
    for command, attr, option, low in _MINIMUM:
        value = getattr(args, attr, None)
        if args.command == command and value is not None and value < low:
            what = "a positive number" if low == 1 else "zero or more"
            raise ValueError(f"{option} must be >= {low} ({what}), got {value}")
    alpha = getattr(args, "alpha", None)
    if args.command == "report" and not (math.isfinite(alpha) and 0.0 < alpha < 1.0):
        raise ValueError(f"--alpha is a significance level in (0, 1), got {alpha}")
    limit = getattr(args, "time_limit", None)  # checked here too: experiment() makes --out first
    if args.command == "experiment" and limit is not None:
        if not (math.isfinite(limit) and limit > 0):
            raise ValueError(f"--time-limit must be a number of seconds > 0, got {limit}")


def check_trial(trial: int | None, trials_of: Mapping[Any, int]) -> None:
    """Reject ``evaluate --trial K`` when a run has no trial K.

    Args:
        trial: the requested trial (None: the best over trials).
        trials_of: run directory -> its number of trials.

    Raises:
        ValueError: naming the runs and the trials they have.
    """
    if trial is None:
        return
    short = {d: n for d, n in trials_of.items() if trial >= n}
    if short:
        parts = [f"{d} has trial{'s 0-' + str(n - 1) if n > 1 else ' 0'}" for d, n in short.items()]
        raise ValueError(f"--trial {trial} is not a trial of every run: {'; '.join(parts)}")


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Inside the block, SIGTERM raises :class:`Terminated` (a ``KeyboardInterrupt``), so the
    run loop saves every run's last complete generation as it does on Ctrl-C; the previous
    handler comes back on leaving. Outside the main thread (where Python allows no signal
    handler) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def terminate(signum: int, frame: Any) -> None:
        raise Terminated

    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _saved(run_dir: Path) -> tuple[int | None, bool]:
    """What an interrupted run left in ``run_dir``: the newest complete checkpoint step (None
    if none) and whether any generation completed (a history row or a checkpoint)."""
    try:
        step = ckpt.latest_step(run_dir / "checkpoints")
    except Exception:  # an unreadable checkpoint folder: say nothing of a checkpoint
        step = None
    return step, not holds_no_generation(run_dir)


def interrupted_message(args: argparse.Namespace, interrupt: BaseException | None = None) -> str:
    """The one line printed when Ctrl-C (or SIGTERM) stops a command.

    For the commands that write runs, it says what the run directories hold, as read back
    from them: the generation of the newest checkpoint and how to continue from it, or that
    no generation completed, so nothing can be resumed and the same command starts again.

    Args:
        args: the parsed arguments.
        interrupt: the ``KeyboardInterrupt`` (a :class:`Terminated` names SIGTERM).

    Returns:
        The message.
    """
    cause = "SIGTERM" if isinstance(interrupt, Terminated) else "Ctrl-C"
    head = f"mbeann-jax: interrupted ({cause})"
    if args.command in ("run", "resume"):
        where = Path(
            args.run_dir
            if args.command == "resume"
            else (args.out or f"runs/{args.task}-{args.algorithm}")
        )
        step, started = _saved(where)
        if step is not None:
            return (
                f"{head}: {where} holds a checkpoint after generation {step - 1}; continue "
                f"with `mbeann-jax resume {where}`"
            )
        if started:
            return (
                f"{head}: {where} has history rows but no checkpoint; start it again with "
                f"`mbeann-jax resume {where} --from-generation 0`"
            )
        return (
            f"{head}: no generation of {where} completed, so nothing was saved and nothing can "
            "be resumed; run the same command again to start it"
        )
    if args.command == "experiment":
        return _experiment_message(head, args)
    return f"{head}: {args.command} stopped"


def _experiment_message(head: str, args: argparse.Namespace) -> str:
    """:func:`interrupted_message` of ``experiment``: what each algorithm's run holds."""
    from mbeann_jax.runs.experiment import parse_algorithms  # loads JAX: only when needed

    root = Path(args.out or f"runs/{args.task}")
    try:
        names = parse_algorithms(args.algorithms)
    except ValueError:
        names = []
    parts = []
    for name in names:
        step, started = _saved(root / name)
        if step is not None:
            parts.append(f"{name} checkpoint after generation {step - 1}")
        elif started:
            parts.append(f"{name} no checkpoint yet (it starts again)")
    if not parts:
        return (
            f"{head}: no generation of {root} completed, so nothing was saved and nothing can "
            "be resumed; run the same command again to start it"
        )
    return (
        f"{head}: {root}: {', '.join(parts)}; run the same `mbeann-jax experiment` command "
        "again to continue"
    )


def show_file_warnings() -> None:
    """Print :class:`mbeann_jax.formats.files.FileWarning` as ``mbeann-jax: warning: ...`` lines."""
    previous = warnings.showwarning
    if getattr(previous, "_mbeann_file_warnings", False):
        return  # already installed (main called again in one process)

    def show(message, category, filename, lineno, file=None, line=None):  # noqa: ANN001
        if issubclass(category, FileWarning):
            print(f"mbeann-jax: warning: {message}", file=sys.stderr)
        else:
            previous(message, category, filename, lineno, file, line)

    show._mbeann_file_warnings = True  # type: ignore[attr-defined]
    warnings.showwarning = show


def quiet_event_loop_teardown() -> None:
    """Log, instead of printing, the errors of event loops torn down after a Ctrl-C.

    A Ctrl-C can leave an asyncio event loop of orbax's checkpointing half closed; when the
    interpreter collects it on the way out, its ``__del__`` fails ("Exception ignored in:
    <function BaseEventLoop.__del__ ...> ... Invalid file descriptor"), a traceback after the
    one-line message although the run and its checkpoints are fine. Those errors go to the
    ``mbeann_jax`` logger at DEBUG level; every other unraisable error keeps Python's handling.
    """
    previous = sys.unraisablehook
    logger = logging.getLogger("mbeann_jax")

    def hook(unraisable: Any) -> None:
        if getattr(unraisable.object, "__qualname__", "") == "BaseEventLoop.__del__":
            logger.debug("an event loop failed to close after Ctrl-C: %r", unraisable.exc_value)
            return
        previous(unraisable)

    sys.unraisablehook = hook


def finish_background_writes(timeout: float = 60.0) -> None:
    """Let the threads still writing a checkpoint (orbax's) finish before the process exits.

    Ctrl-C during a checkpoint save leaves orbax's metadata thread running; if the interpreter
    shuts down under it, it prints a second traceback ("cannot schedule new futures after
    interpreter shutdown"). Idle thread-pool workers are not waited for (they end at exit).

    Args:
        timeout: the most seconds to wait in all; a second Ctrl-C stops the wait.
    """
    deadline = time.monotonic() + timeout
    try:
        for t in threading.enumerate():
            if t is threading.current_thread() or t.daemon or not t.is_alive():
                continue
            if t.name.startswith("ThreadPoolExecutor-"):
                continue
            t.join(max(0.0, deadline - time.monotonic()))
    except KeyboardInterrupt:
        pass
