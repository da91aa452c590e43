"""Multi-host runs: ``jax.distributed`` processes that each run their share of the trials.

Trials are independent, so each process runs a contiguous block of them (:func:`trial_share`)
into its own run directory, with the seeds they have in a one-process run; :func:`gather_rows`
reads the processes' histories back with global trial numbers. How to launch: ``docs/scaling.md``.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any

ENV_COORDINATOR = "JAX_COORDINATOR_ADDRESS"
ENV_NUM_PROCESSES = "JAX_NUM_PROCESSES"
ENV_PROCESS_ID = "JAX_PROCESS_ID"


def _env_int(name: str, environ: dict[str, str]) -> int:
    value = environ[name]
    try:
        return int(value)
    except ValueError:
        raise ValueError(f"{name} must be an integer, got {value!r}") from None


def initialize_from_env(
    environ: dict[str, str] | None = None, auto: bool = False
) -> tuple[int, int]:
    """Start ``jax.distributed`` from environment variables (or not at all).

    * ``JAX_NUM_PROCESSES`` set: ``jax.distributed.initialize(JAX_COORDINATOR_ADDRESS,
      JAX_NUM_PROCESSES, JAX_PROCESS_ID)`` (all three are needed; ``host:port`` of process 0);
      with ``JAX_NUM_PROCESSES=1`` nothing is started;
    * otherwise, with ``auto``: ``jax.distributed.initialize()``, JAX's own detection of
      SLURM, Open MPI, Kubernetes or TPU pods;
    * otherwise: a single process, nothing is started.

    Must be called before anything else uses JAX devices.

    Args:
        environ: the environment (default ``os.environ``).
        auto: let JAX detect the cluster when ``JAX_NUM_PROCESSES`` is not set.

    Returns:
        ``(process_id, num_processes)``.

    Raises:
        ValueError: on missing or malformed variables.
    """
    env = dict(os.environ if environ is None else environ)
    if ENV_NUM_PROCESSES in env:
        num = _env_int(ENV_NUM_PROCESSES, env)
        if num < 1:
            raise ValueError(f"{ENV_NUM_PROCESSES} must be >= 1, got {num}")
        if num == 1:
            return 0, 1
        missing = [n for n in (ENV_COORDINATOR, ENV_PROCESS_ID) if n not in env]
        if missing:
            raise ValueError(
                f"{ENV_NUM_PROCESSES}={num} also needs {' and '.join(missing)} to be set"
            )
        pid = _env_int(ENV_PROCESS_ID, env)
        if not 0 <= pid < num:
            raise ValueError(f"{ENV_PROCESS_ID}={pid} must be in [0, {num})")
        import jax  # this module is imported before JAX may be: the launcher reads it first

        jax.distributed.initialize(
            coordinator_address=env[ENV_COORDINATOR], num_processes=num, process_id=pid
        )
        return jax.process_index(), jax.process_count()
    if auto:
        import jax

        jax.distributed.initialize()
        return jax.process_index(), jax.process_count()
    return 0, 1


def trial_share(trials: int, process_id: int, num_processes: int) -> range:
    """The global trials that a process owns (module docstring: contiguous, balanced blocks).

    Args:
        trials: K, all trials of the run.
        process_id: p.
        num_processes: P.

    Returns:
        ``range(start_p, start_p + n_p)`` (empty when ``p >= K``).

    Examples:
        >>> [list(trial_share(5, p, 2)) for p in range(2)]
        [[0, 1, 2], [3, 4]]
    """
    for name, v, lo in (("trials", trials, 1), ("num_processes", num_processes, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    if isinstance(process_id, bool) or not isinstance(process_id, int):
        raise ValueError(f"process_id must be an integer, got {process_id!r}")
    if not 0 <= process_id < num_processes:
        raise ValueError(f"process_id {process_id} must be in [0, {num_processes})")
    base, extra = divmod(trials, num_processes)
    start = process_id * base + min(process_id, extra)
    return range(start, start + base + (process_id < extra))


def process_dir(out: str | os.PathLike[str], process_id: int) -> Path:
    """The run directory of one process: ``out/process{p}``.

    Args:
        out: the run's top directory.
        process_id: p.

    Returns:
        The path.
    """
    return Path(out) / f"process{process_id}"


def run_share(
    config: Any,
    trials: int,
    seed: int = 0,
    out: str | os.PathLike[str] | None = None,
    process_id: int | None = None,
    num_processes: int | None = None,
    **kwargs: Any,
):
    """Run this process's share of a K-trial run (``evolution.run`` on its block of trials).

    Args:
        config: the configuration.
        trials: K, all trials of the run.
        seed: the run seed (global trial k has seed ``seed + k``).
        out: the run's top directory (this process writes ``out/process{p}``); None: memory.
        process_id: p (default ``jax.process_index()``).
        num_processes: P (default ``jax.process_count()``).
        **kwargs: passed to ``evolution.run`` (``progress``, ``resume``, ...).

    Returns:
        ``(share, history)``: the global trials run (a range) and the local
        :class:`~mbeann_jax.runs.evolution.History` (local trial j is global trial
        ``share[j]``), or None when the share is empty.
    """
    import jax

    from mbeann_jax.runs.evolution import run

    p = jax.process_index() if process_id is None else process_id
    n = jax.process_count() if num_processes is None else num_processes
    share = trial_share(trials, p, n)
    if len(share) == 0:
        return share, None
    path = None if out is None else process_dir(out, p)
    return share, run(config, trials=len(share), seed=seed + share.start, out=path, **kwargs)


def gather_rows(out: str | os.PathLike[str]) -> list[dict[str, str]]:
    """All processes' ``history.csv`` rows, with global trial numbers.

    Global trial = local trial + the process's first trial, recovered as
    ``seed - run seed`` from each row's ``seed`` column and the process's ``config.json``.

    Args:
        out: the run's top directory (holding ``process*/``).

    Returns:
        The rows (strings, as in the CSV files) sorted by generation, then trial.

    Raises:
        ValueError: if ``out`` holds no process directories.
    """
    from mbeann_jax.runs.run_dir import read_run  # imports JAX, which this module does not

    dirs = sorted(Path(out).glob("process*"), key=lambda d: int(d.name[len("process") :]))
    if not dirs:
        raise ValueError(f"{out} holds no process*/ run directories")
    rows = []
    base_seed = None
    for d in dirs:
        local_seed = read_run(d).seed
        with open(d / "history.csv", newline="") as f:
            for r in csv.DictReader(f):
                rows.append(r)
        if base_seed is None or local_seed < base_seed:
            base_seed = local_seed
    for r in rows:
        r["trial"] = str(int(r["seed"]) - base_seed)
    rows.sort(key=lambda r: (int(r["generation"]), int(r["trial"])))
    return rows
