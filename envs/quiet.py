"""Messages of the physics libraries go to a logger, not to the terminal or the working folder.

mujoco-mjx prints ``Failed to import warp`` on its first import without a working NVIDIA Warp
(brax's ``brax.envs.base`` imports it), and MuJoCo's default warning handler writes each warning
to the terminal and to ``MUJOCO_LOG.TXT`` (HalfCheetah's deprecated ``settotalmass`` whenever
its XML is loaded, ``Nan, Inf or huge value`` when a simulation diverges).
:func:`output_to_log` catches what Python prints inside it (``only=MJX_IMPORT_LINES``: those
lines only, as around a user's task module), :func:`mujoco_warnings_to_log` collects MuJoCo's
warnings raised inside it (model loading) and :func:`mujoco_log_off` silences the default
handler (batched physics steps, whose warnings come from MuJoCo's own threads). What they catch
goes to :data:`LOGGER` at INFO level; none of them changes a result (MuJoCo's warning counters,
which tell divergence, still count).
"""

from __future__ import annotations

import contextlib
import io
import logging
import sys
import threading
from collections.abc import Iterator

LOGGER = logging.getLogger("mbeann_jax.envs")
"""The logger of the physics libraries' messages (a child of the library's ``mbeann_jax``)."""
_WARNING_HANDLER_LOCK = threading.RLock()


MJX_IMPORT_LINES: tuple[str, ...] = ("Failed to import warp", "Failed to import mujoco_warp")
"""How the lines begin that mujoco-mjx prints when it is imported without a working Warp."""


@contextlib.contextmanager
def output_to_log(source: str, only: tuple[str, ...] | None = None) -> Iterator[None]:
    """Catch what Python code prints on stdout inside the block and log it, line by line.

    Args:
        source: what printed it, for the log record (e.g. ``"mujoco-mjx import"``).
        only: log only the lines that begin with one of these (e.g. :data:`MJX_IMPORT_LINES`)
            and print the others on stdout as they were, after the block; None logs every line.

    Yields:
        None; inside the block ``sys.stdout`` is a buffer.
    """
    stdout = sys.stdout
    buffer = io.StringIO()
    try:
        with contextlib.redirect_stdout(buffer):
            yield
    finally:
        for line in buffer.getvalue().splitlines(keepends=True):
            if only is not None and not line.strip().startswith(only):
                stdout.write(line)
            elif line.strip():
                LOGGER.info("%s: %s", source, line.strip())


@contextlib.contextmanager
def mujoco_warnings_to_log(source: str) -> Iterator[None]:
    """Route MuJoCo's warnings inside the block to :data:`LOGGER` (no terminal, no log file).

    MuJoCo has one warning handler per process, so the blocks of concurrent threads (envs
    built in compile threads) run one at a time: otherwise one thread's exit would put back
    a handler another thread is still being called through, and its warnings would reach
    the terminal or a handler already gone.

    Args:
        source: what raised them, for the log record (e.g. the model file).

    Yields:
        None; inside the block MuJoCo's warning handler collects the messages.
    """
    import mujoco  # on use: output_to_log also runs around tasks that need no MuJoCo

    caught: list[str] = []
    with _WARNING_HANDLER_LOCK:  # one process-wide handler: threads take turns
        previous = mujoco.get_mju_user_warning()
        mujoco.set_mju_user_warning(caught.append)
        try:
            yield
        finally:
            mujoco.set_mju_user_warning(previous)  # None restores MuJoCo's default handler
    for message in caught:
        LOGGER.info("MuJoCo warning (%s): %s", source, message.strip())


@contextlib.contextmanager
def mujoco_log_off() -> Iterator[None]:
    """MuJoCo's default warning handler writes neither to the terminal nor to a file inside
    the block (its configuration is restored after; a user's own handler is not affected).

    Yields:
        None.
    """
    import mujoco  # as in mujoco_warnings_to_log

    saved = mujoco.MjLogConfig.get()
    quiet = mujoco.MjLogConfig.get()
    quiet.logto_console = False
    quiet.logto_file = False
    quiet.set()
    try:
        yield
    finally:
        saved.set()
