"""Fault injection: ``kill -9`` at random points of ``run`` and ``experiment``, and damaged files.

Kills: a command runs in a child process that is killed with ``os.kill(pid, SIGKILL)`` at a
seeded random point, either a random delay after it starts writing its run directory or the
moment a checkpoint save is under way (orbax's temporary step folder exists); the next child
resumes it and is killed in turn, and the last resume runs to the end. Every non-timing column
of every ``history.csv`` row and every champion file must then equal the uninterrupted run's.
The runs are on native MuJoCo (bitwise deterministic, nothing to compile), with networks that
grow past the first capacity buckets, so the ``capacity`` column is tested too. The children
come from a ``multiprocessing`` fork server that has imported the library once (each child
would otherwise spend seconds importing JAX and MuJoCo); the library has no hook for this.

Damage: each file the project reads back (``experiment.json``, ``config.json``,
``history.csv``, the best-champion files and every file of a checkpoint) is cut short, filled
with random bytes, emptied or has a byte flipped, and the command that reads it must fail with
one line naming it (a checkpoint: its folder and step), changing nothing. The exceptions are
what the project repairs, which must then give the undamaged result: ``history.csv`` cut
mid-row (the row is dropped with a warning and the run resumed), and orbax's bookkeeping files,
which a restore does not need (it is checked by the digest of what it does read).
"""

from __future__ import annotations

import multiprocessing
import os
import random
import shutil
import signal
import sys
import time
from pathlib import Path

import pytest
from _runfiles import results, snapshot

from mbeann_jax import cli
from mbeann_jax.formats import checkpoint as ckpt

SEED = 54

COMMON = ["--task", "Hopper-v5", "--population", "6", "--episode-steps", "10"]
COMMON += ["--backend", "mujoco", "--threads", "1", "--p-node", "1.0", "--no-progress"]
RUN = ["run", *COMMON, "--algorithm", "split-mbeann", "--trials", "2", "--seed", "3"]
RUN += ["--generations", "12", "--checkpoint-every", "2"]
EXPERIMENT = ["experiment", *COMMON, "--algorithms", "mbeann,split-mbeann", "--trials", "2"]
EXPERIMENT += ["--seed", "5", "--generations", "10", "--checkpoint-every", "1"]
EXPERIMENT += ["--keep-checkpoints", "1", "--no-report"]

KILLS_PER_COMMAND = 6
COUNTS: dict[str, int] = {"kills": 0, "mid_save": 0, "corruptions": 0, "errors": 0}


def _child(argv: list[str]) -> None:
    sys.exit(cli.main(argv))


@pytest.fixture(scope="module")
def children():
    """A fork server with the library imported: ``start(argv)`` runs the command line."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(
        ["mbeann_jax.cli", "mbeann_jax.runs.experiment", "mbeann_jax.evaluation.native", "brax"]
    )

    def start(argv: list[str]):
        p = ctx.Process(target=_child, args=(argv,))
        p.start()
        return p

    return start


def _started(out: Path, since_ns: int) -> bool:
    """Whether a child has begun writing: a history.csv written after ``since_ns``."""
    for h in (out.glob("history.csv"), out.glob("*/history.csv")):
        for p in h:
            try:
                if p.stat().st_mtime_ns >= since_ns:
                    return True
            except FileNotFoundError:
                pass
    return False


def _saves(out: Path) -> set[str]:
    """The checkpoint saves under way (or cut off): orbax's temporary step folders."""
    names = set()
    for d in (out / "checkpoints", *out.glob("*/checkpoints")):
        try:
            names |= {f"{d}/{e.name}" for e in os.scandir(d) if "tmp" in e.name}
        except FileNotFoundError:
            pass
    return names


def _kill(proc, out: Path, trigger: tuple[str, float], since_ns: int) -> str:
    """Kill ``proc`` at ``trigger``: ``("delay", s)`` after it starts writing, or
    ``("saving", j)`` during its j-th checkpoint save. Returns what happened."""
    old = _saves(out)  # left over by earlier kills
    deadline = time.monotonic() + 120
    while proc.is_alive() and not _started(out, since_ns) and time.monotonic() < deadline:
        time.sleep(0.002)
    if trigger[0] == "delay":
        end = time.monotonic() + trigger[1]
        while proc.is_alive() and time.monotonic() < end:
            time.sleep(0.002)
    else:
        seen: set[str] = set()
        while proc.is_alive() and len(seen) < trigger[1] and time.monotonic() < deadline:
            seen |= _saves(out) - old
            time.sleep(0.0005)
    if not proc.is_alive():
        proc.join()
        return "finished"
    os.kill(proc.pid, signal.SIGKILL)
    proc.join()
    if proc.exitcode == 0:  # it finished between the check and the signal
        return "finished"
    assert proc.exitcode == -signal.SIGKILL
    COUNTS["kills"] += 1
    if _saves(out) - old:  # the kill left a save of this child unfinished
        COUNTS["mid_save"] += 1
        return "killed mid-save"
    return "killed"


def _triggers(rng: random.Random) -> list[tuple[str, float]]:
    # At least two kills during a checkpoint save (the 1st to 3rd of the child's); the
    # others after a random delay.
    kinds = ["saving", "saving"]
    kinds += [rng.choice(["saving", "delay"]) for _ in range(KILLS_PER_COMMAND - 2)]
    rng.shuffle(kinds)
    return [(k, rng.uniform(0.0, 0.6) if k == "delay" else rng.randint(1, 3)) for k in kinds]


def _run_resume_argv(out: Path) -> list[str]:
    """How a killed ``run`` continues: ``resume``, or, killed before its first complete
    checkpoint (the plain resume refuses, changing nothing), ``--from-generation 0``."""
    if ckpt.all_steps(out / "checkpoints"):
        return ["resume", str(out), "--no-progress"]
    before = snapshot(out)
    with pytest.raises(ckpt.CheckpointError, match="--from-generation 0"):
        from mbeann_jax import resume

        resume(out, progress=False)
    assert snapshot(out) == before
    return ["resume", str(out), "--from-generation", "0", "--no-progress"]


def test_kill_9_anywhere_in_run_resumes_to_the_uninterrupted_result(tmp_path, children):
    ref, out = tmp_path / "ref", tmp_path / "killed"
    assert cli.main([*RUN, "--out", str(ref)]) == 0
    rng = random.Random(SEED)
    argv, outcomes = [*RUN, "--out", str(out)], []
    for trigger in _triggers(rng):
        since = time.time_ns()
        outcomes.append(_kill(children(argv), out, trigger, since))
        argv = _run_resume_argv(out)
    assert cli.main(argv) == 0
    assert results(out) == results(ref), outcomes
    assert outcomes.count("killed mid-save") >= 1, outcomes


def test_kill_9_anywhere_in_an_experiment_resumes_to_the_uninterrupted_result(tmp_path, children):
    ref, out = tmp_path / "ref", tmp_path / "killed"
    assert cli.main([*EXPERIMENT, "--out", str(ref)]) == 0
    rng = random.Random(SEED + 1)
    argv, outcomes = [*EXPERIMENT, "--out", str(out)], []
    for trigger in _triggers(rng):
        since = time.time_ns()
        outcomes.append(_kill(children(argv), out, trigger, since))
    assert cli.main(argv) == 0  # (a run killed before its first checkpoint starts again)
    assert results(out) == results(ref), outcomes
    # The MBEANN run's networks outgrow SPLIT-MBEANN's: their capacity columns differ.
    caps = {name: [r["capacity"] for r in run["history"]] for name, run in results(ref).items()}
    assert caps["mbeann"] != caps["split-mbeann"]
    assert outcomes.count("killed mid-save") >= 1, outcomes


# ---------------------------------------------------------------------- damaged files

BASE = ["experiment", *COMMON, "--algorithms", "mbeann", "--trials", "2", "--seed", "1"]
BASE += ["--generations", "3", "--checkpoint-every", "1", "--keep-checkpoints", "1"]
BASE += ["--no-report"]
ORBAX_BOOKKEEPING = ("commit_success.txt", "_CHECKPOINT_METADATA", "ocdbt.process_0")
"""Files of a checkpoint that orbax writes but a restore does not need."""


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("base") / "exp"
    assert cli.main([*BASE, "--out", str(out)]) == 0
    return out


def _damage(path: Path, kind: str, rng: random.Random) -> None:
    data = path.read_bytes()
    if kind == "truncate":
        path.write_bytes(data[: rng.randrange(1, len(data))])
    elif kind == "garbage":
        path.write_bytes(bytes(rng.randrange(256) for _ in range(len(data))))
    elif kind == "empty":
        path.write_bytes(b"")
    else:  # flip one byte
        i = rng.randrange(len(data))
        path.write_bytes(data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1 :])


def _command(rel: str, work: Path) -> list[str]:
    """The command that reads the file ``rel`` of the experiment ``work``."""
    if rel.startswith("mbeann/champions/"):
        return ["evaluate", str(work / "mbeann"), "--no-gymnasium", "--no-native", "--no-mjx"]
    if rel in ("experiment.json", "mbeann/history.csv"):
        return [*BASE, "--out", str(work)]
    return ["resume", str(work / "mbeann"), "--no-progress"]


def _cases(finished: Path) -> list[tuple[str, str]]:
    """(file, damage) pairs: every damage of the JSON and CSV files, one random damage of
    each checkpoint file."""
    rng = random.Random(SEED)
    kinds = ["truncate", "garbage", "empty", "flip"]
    read = ["experiment.json", "mbeann/config.json", "mbeann/history.csv"]
    read += ["mbeann/champions/trial00_best.json", "mbeann/champions/trial01_best.json"]
    cases = [(rel, k) for rel in read for k in kinds]
    step = finished / "mbeann" / "checkpoints" / "3"
    for p in sorted(step.rglob("*")):
        if p.is_file():
            cases.append((str(p.relative_to(finished)), rng.choice(kinds)))
    return cases


def test_every_damaged_file_is_named_and_nothing_else_changes(finished, tmp_path, capsys):
    rng = random.Random(SEED)
    undamaged = results(finished)
    cases = _cases(finished)
    assert sum("checkpoints" in rel for rel, _ in cases) >= 10
    for n, (rel, kind) in enumerate(cases):
        work = tmp_path / f"case{n}"
        shutil.copytree(finished, work)
        _damage(work / rel, kind, rng)
        before = snapshot(work)
        capsys.readouterr()
        repaired = rel.endswith("history.csv") and kind == "truncate"
        rc = cli.main(_command(rel, work))
        err = capsys.readouterr().err
        errors = [line for line in err.splitlines() if line.startswith("mbeann-jax: error: ")]
        COUNTS["corruptions"] += 1
        what = f"{rel} ({kind}): rc {rc}, {err[-500:]}"
        if rc == 2:
            COUNTS["errors"] += 1
            assert len(errors) == 1, what
            if "/checkpoints/" in rel:
                assert f"checkpoint 3 in {work / 'mbeann' / 'checkpoints'}" in errors[0], what
            else:
                assert str(work / rel) in errors[0], what
            assert snapshot(work) == before, what
        else:
            # Only what the project repairs, or does not need, may pass; it must change
            # nothing but the repair, and give the undamaged result.
            assert repaired or any(b in rel for b in ORBAX_BOOKKEEPING), what
            assert rc == 0 and not errors, what
            assert results(work) == undamaged, what
            if repaired:
                assert f"mbeann-jax: warning: {work / rel}: its last row ends without" in err
            else:
                assert snapshot(work) == before, what
        shutil.rmtree(work)
    print(
        f"\nfault injection: {COUNTS['kills']} kills ({COUNTS['mid_save']} during a checkpoint "
        f"save), {COUNTS['corruptions']} damaged files ({COUNTS['errors']} refused with an error "
        "naming the file, the others repaired or not needed), all passed"
    )
