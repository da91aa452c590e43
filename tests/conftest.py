"""Set-up of the test suite, and shared fixtures (grown genomes).

What keeps the suite's CPU time low and its wall time near it on a small machine:

* One persistent JAX compilation cache for the test run, in a fresh temporary directory that
  every test process shares (the pytest process, CLI subprocesses, notebook kernels, the
  environment jobs): a program that several processes compile, such as a toy task's rollout
  in each CLI run of the same shape, is compiled once. A fresh directory per test run means no
  test ever reads a program compiled by an earlier version of the code.
* One MuJoCo Warp kernel cache for the test run (`WARP_CACHE_PATH`), fresh like the JAX cache,
  so a run here compiles Warp's kernels once, as a run on a new machine does.
* The environment jobs (`tests/_envs_jobs.py`: MJX compiles of the three tasks, minutes of CPU)
  start as soon as collection selects a test that needs one, at the lowest CPU priority, and
  those tests run last: the jobs use the CPU the other tests leave idle, and the other tests,
  some of which wait on subprocesses with deadlines, run at full speed.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile

import numpy as np
import pytest

from mbeann_jax.genomes.genome import Genome
from mbeann_jax.genomes.mutation import MutationConfig, mutate

_CACHE_DIR = tempfile.mkdtemp(prefix="mbeann-jax-tests-xla-")
for _name in ("MBEANN_JAX_CACHE_DIR", "JAX_COMPILATION_CACHE_DIR"):
    os.environ[_name] = _CACHE_DIR
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.5"
_WARP_CACHE_DIR = tempfile.mkdtemp(prefix="mbeann-jax-tests-warp-")
os.environ["WARP_CACHE_PATH"] = _WARP_CACHE_DIR
if "jax" in sys.modules:  # imported before this file (a plugin): configure it directly
    sys.modules["jax"].config.update("jax_compilation_cache_dir", _CACHE_DIR)
    sys.modules["jax"].config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def _uses_env_jobs(item: pytest.Item) -> bool:
    return bool(getattr(item.module, "USES_ENV_JOBS", False))


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Move the tests of modules that wait for environment jobs to the end (order kept)."""
    items[:] = [it for it in items if not _uses_env_jobs(it)] + [
        it for it in items if _uses_env_jobs(it)
    ]


def pytest_collection_finish(session: pytest.Session) -> None:
    """Start the environment jobs when a selected test needs them."""
    if any(_uses_env_jobs(it) for it in session.items):
        import _envs_jobs

        _envs_jobs.start_all()


def pytest_unconfigure(config: pytest.Config) -> None:
    if "_envs_jobs" in sys.modules:  # a run that ended early leaves no job running
        sys.modules["_envs_jobs"].stop_all()
    for path in (_CACHE_DIR, _WARP_CACHE_DIR):
        shutil.rmtree(path, ignore_errors=True)


def grow_genomes(
    n_inputs: int, n_outputs: int, count: int, rounds: int, seed: int = 0
) -> list[Genome]:
    """Genomes grown by ``rounds`` strong topology mutations (hidden nodes, recurrent links).

    Args:
        n_inputs: inputs per genome.
        n_outputs: outputs per genome.
        count: number of genomes.
        rounds: mutation rounds; genome i gets ``i % (rounds + 1)`` of them, so sizes differ.
        seed: generator seed.

    Returns:
        The genomes.
    """
    rng = np.random.default_rng(seed)
    config = MutationConfig(p_param=1.0, step_size=0.3, p_node=0.5, p_link=0.9)
    out = []
    for i in range(count):
        g = Genome.initial(n_inputs, n_outputs, rng, std=0.5)
        for _ in range(i % (rounds + 1)):
            g = mutate(g, config, rng)
        out.append(g)
    return out


@pytest.fixture(scope="session")
def grown_toy_genomes() -> list[Genome]:
    """Twelve PointReach-sized genomes (6 inputs, 2 outputs) of different sizes."""
    return grow_genomes(6, 2, 12, rounds=8)


@pytest.fixture(scope="session")
def genome_grower():
    """The :func:`grow_genomes` helper, for tests that need other sizes."""
    return grow_genomes
