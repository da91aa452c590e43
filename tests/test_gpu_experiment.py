"""``benchmarks/gpu_experiment.sh``: a time-limited experiment step that always packs its run.

The experiment's ``--time-limit`` is soft (the next generation is judged by the last, and one
that recompiles takes longer), so the script also kills it at a hard deadline and packs the run
directory anyway: a job with a wall-clock limit would otherwise lose the whole step's work.
These tests replace ``python`` by a stub that writes a marker into the run directory and then
either returns or hangs, and check the archive (whole or split into pieces) and its restore.
"""

from __future__ import annotations

import os
import subprocess
import tarfile
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "benchmarks" / "gpu_experiment.sh"
NAME = "run-y"

STUB = """#!/usr/bin/env bash
# Stands in for `python -m mbeann_jax.cli experiment --out runs/NAME ...`.
mkdir -p runs/{name}
echo checkpointed > runs/{name}/marker.txt
echo "stub experiment: $*"
{tail}
"""


def _workdir(tmp_path: Path, hang: bool) -> tuple[Path, dict[str, str]]:
    """A checkout with the script and a stub ``python`` first on PATH."""
    work = tmp_path / "work"
    (work / "benchmarks").mkdir(parents=True)
    for script in ("gpu_experiment.sh", "gpu_archive.sh"):
        (work / "benchmarks" / script).write_bytes((SCRIPT.parent / script).read_bytes())
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    stub = bin_dir / "python"
    stub.write_text(STUB.format(name=NAME, tail="exec sleep 60" if hang else "exit 0"))
    stub.chmod(0o755)
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}"}
    env.pop("MBEANN_SETUP", None)
    return work, env


def _call(work: Path, env: dict[str, str], seconds: str, *args: str) -> subprocess.CompletedProcess:
    out = work.parent / "out"
    return subprocess.run(
        ["bash", "benchmarks/gpu_experiment.sh", NAME, seconds, str(out), *args],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
    )


def _archived_marker(out: Path) -> str:
    with tarfile.open(out / f"{NAME}.tar.gz") as tar:
        return tar.extractfile(f"{NAME}/marker.txt").read().decode().strip()


def test_a_hung_experiment_is_killed_at_the_deadline_and_still_archived(tmp_path):
    work, env = _workdir(tmp_path, hang=True)
    started = time.perf_counter()
    done = _call(work, {**env, "MBEANN_GRACE": "1"}, "1", "--trials", "2")
    took = time.perf_counter() - started
    assert done.returncode == 3, done.stderr  # not 124, which a caller's timeout would give
    assert took < 30  # killed at 1 + 1 s, not after the stub's 60 s
    out = tmp_path / "out"
    assert _archived_marker(out) == "checkpointed"
    log = (out / f"{NAME}.log").read_text()
    assert "hard deadline: the experiment was killed at 2 s" in log
    assert "--time-limit 1 --trials 2" in log


def test_an_experiment_that_ends_in_time_is_archived_without_a_kill(tmp_path):
    work, env = _workdir(tmp_path, hang=False)
    done = _call(work, env, "30")
    assert done.returncode == 0, done.stderr
    out = tmp_path / "out"
    assert _archived_marker(out) == "checkpointed"
    log = (out / f"{NAME}.log").read_text()
    assert "hard deadline" not in log
    assert "experiment step:" in log and "exit 0" in log


def test_a_large_archive_is_split_into_pieces_and_restored_by_the_next_step(tmp_path):
    work, env = _workdir(tmp_path, hang=False)
    run = work / "runs" / NAME
    run.mkdir(parents=True)
    (run / "payload.bin").write_bytes(os.urandom(3 * 1024 * 1024))  # incompressible
    done = _call(work, {**env, "MBEANN_PIECE_MIB": "1"}, "30")
    assert done.returncode == 0, done.stderr
    out = tmp_path / "out"
    pieces = sorted(out.glob(f"{NAME}.tar.gz.part*"))
    assert len(pieces) == 4 and not (out / f"{NAME}.tar.gz").exists()
    # The next step, on a machine without runs/NAME, restores the pieces from gpu_runs/.
    (work / "gpu_runs").mkdir()
    for piece in pieces:
        (work / "gpu_runs" / piece.name).write_bytes(piece.read_bytes())
    payload = (run / "payload.bin").read_bytes()
    subprocess.run(["rm", "-rf", str(work / "runs")], check=True)
    for piece in pieces:
        piece.unlink()
    stub = tmp_path / "bin" / "python"
    stub.write_text(f"#!/usr/bin/env bash\ncmp runs/{NAME}/payload.bin payload.copy || exit 7\n")
    (work / "payload.copy").write_bytes(payload)
    again = _call(work, env, "30")
    assert again.returncode == 0, again.stdout + again.stderr


@pytest.mark.parametrize(("seconds", "grace"), [("9.5", "15"), ("600", "ten")])
def test_seconds_and_grace_must_be_whole_numbers(tmp_path, seconds, grace):
    work, env = _workdir(tmp_path, hang=False)
    done = _call(work, {**env, "MBEANN_GRACE": grace}, seconds)
    assert done.returncode == 2
    assert "must be whole seconds" in done.stderr
    assert not (tmp_path / "out" / f"{NAME}.tar.gz").exists()


def test_a_setup_file_is_sourced_first(tmp_path):
    work, env = _workdir(tmp_path, hang=False)
    setup = tmp_path / "setup.sh"
    setup.write_text("echo environment ready\n")
    done = _call(work, {**env, "MBEANN_SETUP": str(setup)}, "30")
    assert done.returncode == 0, done.stderr
    assert "environment ready" in (tmp_path / "out" / f"{NAME}.log").read_text()
