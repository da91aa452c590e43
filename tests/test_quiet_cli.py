"""Quiet commands: what the physics and checkpoint libraries say reaches no terminal.

Each command runs in a fresh interpreter under the conditions that make the libraries talk:
NVIDIA Warp cannot be imported (mujoco-mjx then prints ``Failed to import warp`` when a task's
module, or anything else, imports it), the task module of ``docs/problems.md`` imports brax,
Gymnasium's HalfCheetah XML is loaded (MuJoCo's ``settotalmass`` deprecation warning) under
the progress bar, and ``resume`` passes over a damaged checkpoint (whose unfinished reads raise
``RuntimeError: Event loop is closed`` once orbax has closed their event loop). The results and
the command line's own warnings stay; the libraries' messages are on the ``mbeann_jax``
logger, which the command line keeps quiet.
"""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_problems import doc_module

ROOT = Path(__file__).resolve().parents[1]

# The command line in a process where `import warp` fails, as on a machine without Warp.
MAIN = (
    "import sys\n"
    "sys.modules['warp'] = None\n"
    "from mbeann_jax.cli import main\n"
    "sys.exit(main(sys.argv[1:]))\n"
)
NOISE = ("Failed to import", "warp", "settotalmass", "INFO:", "Event loop is closed", "Traceback")
XOR = ["--task", "my_problems:XOR", "--algorithm", "in-mbeann", "--population", "6"]


def _cli(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    done = subprocess.run(
        [sys.executable, "-c", MAIN, *args], cwd=cwd, env=env, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def _no_noise(done: subprocess.CompletedProcess) -> None:
    for stream in (done.stdout, done.stderr):
        said = [line for line in stream.splitlines() if any(n in line for n in NOISE)]
        assert said == [], "\n".join(said)


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    """A folder with the page's ``my_problems.py`` (which imports brax) and an XOR run with
    checkpoints 1 and 2, made by the command line."""
    folder = tmp_path_factory.mktemp("quiet")
    (folder / "my_problems.py").write_text(doc_module())
    done = _cli(
        ["run", *XOR, "--generations", "2", "--checkpoint-every", "1", "--out", "xor"], folder
    )
    _no_noise(done)
    assert "trial 0: best fitness" in done.stdout
    return folder


def test_a_users_task_module_that_imports_brax_leaves_the_commands_quiet(folder):
    done = _cli(["evaluate", "xor", "--episodes", "1"], folder)
    _no_noise(done)
    assert "function mean return" in done.stdout
    done = _cli(["export", "xor/champions/trial00_best.json", "--out", "xor.py"], folder)
    _no_noise(done)


def _damaged_copy(folder: Path, name: str) -> Path:
    """A copy of the XOR run whose newest checkpoint (2) has garbage for its data files."""
    copy = folder / name
    shutil.copytree(folder / "xor", copy)
    for f in (copy / "checkpoints" / "2" / "arrays").rglob("*"):
        if f.is_file() and "d" in f.parent.name:  # the OCDBT data files
            f.write_bytes(b"garbage")
    return copy


def test_resume_passes_over_a_damaged_checkpoint_with_its_warning_only(folder):
    _damaged_copy(folder, "resumed")
    done = _cli(["resume", "resumed", "--generations", "3", "--no-progress"], folder)
    _no_noise(done)
    (warning,) = done.stderr.splitlines()
    assert warning.startswith("mbeann-jax: warning: ")
    assert "the newest checkpoint 2 is damaged, resuming from checkpoint 1 instead" in warning
    assert "trial 0: best fitness" in done.stdout and "after 3 generations" in done.stdout


def test_restoring_damaged_checkpoints_prints_nothing_but_other_errors_still_show(folder):
    """Restores of a damaged checkpoint, most of which leave reads in flight, then an error of
    another kind, which Python still prints."""
    checkpoints = _damaged_copy(folder, "restored") / "checkpoints"
    script = (
        "import sys, time\n"
        "from mbeann_jax.formats import checkpoint as ckpt\n"
        "for _ in range(6):\n"
        "    try:\n"
        f"        ckpt.restore_checkpoint({str(checkpoints)!r}, 2)\n"
        "    except ckpt.CheckpointDamaged:\n"
        "        pass\n"
        "    else:\n"
        "        sys.exit('restored a damaged checkpoint')\n"
        "    time.sleep(0.2)\n"
        "class Other:\n"
        "    def __del__(self):\n"
        "        raise ValueError('still shown')\n"
        "Other()\n"
    )
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Event loop is closed" not in done.stderr
    assert "still shown" in done.stderr


def test_halfcheetah_under_the_progress_bar_prints_no_mujoco_warning(tmp_path):
    argv = ["run", "--task", "HalfCheetah-v5", "--algorithm", "mbeann", "--backend", "mujoco"]
    argv += ["--population", "4", "--generations", "1", "--episode-steps", "5", "--out", "hc"]
    done = _cli(argv, tmp_path)
    _no_noise(done)
    assert "1/1" in done.stderr  # the progress bar was drawn


def test_command_line_records_stop_at_its_own_handler(capsys):
    """A root handler (absl's ``logging.basicConfig()``, which importing orbax installs) sees
    none of the library's records inside the command line: not the quiet INFO lines, not the
    warnings again."""
    from mbeann_jax.cli import command_line_logging

    root = logging.getLogger()
    seen: list[str] = []
    handler = logging.Handler()
    handler.emit = lambda record: seen.append(record.getMessage())
    root.addHandler(handler)
    try:
        with command_line_logging():
            logging.getLogger("mbeann_jax.envs").info("MuJoCo warning: settotalmass")
            logging.getLogger("mbeann_jax.runs").warning("time limit")
        logging.getLogger("mbeann_jax.runs").warning("after the command line")
    finally:
        root.removeHandler(handler)
    assert capsys.readouterr().err == "mbeann-jax: warning: time limit\n"
    assert seen == ["after the command line"]  # propagation is restored on leaving
