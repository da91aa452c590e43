"""Problems of your own (``mbeann_jax.problems``): a brax env and a fitness function as tasks.

The problem module is the one ``docs/problems.md`` shows (read from the page, so the page's code
is what runs): XOR as a ``FitnessProblem`` and ``PointMass``, a plain brax env without a
divergence flag. The fitness evaluator is checked against a float64 per-network evaluation
(``HostNetwork``), for batch invariance and for its keys; the env against the episode contract;
a run of each kind resumes in a new process from its run directory, like an uninterrupted run.
"""

from __future__ import annotations

import csv
import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import grow_genomes

from mbeann_jax import envs, presets, run
from mbeann_jax.bridge.phenotype import HostNetwork, transform
from mbeann_jax.evaluation.function import FunctionEvaluator
from mbeann_jax.evaluation.registry import make_evaluator
from mbeann_jax.evaluation.spec import EvalSpec
from mbeann_jax.evaluation.types import EvalBatch
from mbeann_jax.problems import FitnessProblem, entry_point_of, task_kind

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "problems.md"
TIMING = {"time_eval", "time_host", "time_compile", "time_transfer", "compiles"}


def doc_module() -> str:
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    (module,) = [b for b in blocks if b.startswith('"""my_problems.py')]
    return module


def doc_commands() -> list[str]:
    blocks = re.findall(r"```bash\n(.*?)```", DOC.read_text(), flags=re.S)
    return [line for b in blocks for line in b.splitlines() if line.startswith("mbeann-jax ")]


@pytest.fixture(scope="module")
def problem_dir(tmp_path_factory) -> Path:
    """A folder holding the page's ``my_problems.py``, importable in this process."""
    folder = tmp_path_factory.mktemp("problems")
    (folder / "my_problems.py").write_text(doc_module())
    sys.path.insert(0, str(folder))
    yield folder
    sys.path.remove(str(folder))
    sys.modules.pop("my_problems", None)


@pytest.fixture(scope="module")
def mine(problem_dir):
    import my_problems

    return my_problems


def _extra_problems(mine) -> None:
    """Two more fitness problems in the module: its key's value, and NaN for some networks."""

    def keyed(forward, params, key):
        return jax.random.uniform(key) + 0.0 * forward(params, jnp.zeros(2))[0]

    def nan_above_half(forward, params, key):
        y = forward(params, jnp.ones(2))[0]
        return jnp.where(y > 0.5, jnp.nan, y)

    mine.KEYED = FitnessProblem(keyed, 2, 1)
    mine.NAN_ABOVE_HALF = FitnessProblem(nan_above_half, 2, 1)


def _batch(population, seeds: np.ndarray) -> EvalBatch:
    return EvalBatch.of(population, seeds, record_mask=np.ones(len(seeds), bool))


def test_fitness_evaluator_matches_a_float64_evaluation_and_ignores_the_batch(mine):
    genomes = grow_genomes(2, 1, count=20, rounds=6, seed=3)
    population = transform(genomes)
    ev = make_evaluator(EvalSpec("my_problems:XOR"))
    assert isinstance(ev, FunctionEvaluator) and ev.backend == "function"
    assert (ev.observation_size, ev.action_size) == (2, 1)
    res = ev.evaluate(_batch(population, np.arange(20)), 1)

    host = HostNetwork(population)
    cases = np.array([[0, 0], [0, 1], [1, 0], [1, 1]], float)
    ys = np.stack(  # per case, one two-phase update of every network from the zero state
        [host.step(host.initial_values(), np.tile(x, (20, 1)))[1][:, 0] for x in cases], axis=1
    )
    want = 4.0 - np.sum((ys - [0, 1, 1, 0]) ** 2, axis=1)
    np.testing.assert_allclose(res.returns, want, rtol=0, atol=2e-5)
    assert len(set(np.round(want, 6))) > 5  # the networks differ, so the check has teeth
    assert (res.lengths == 1).all() and not res.diverged.any() and (res.obs_count == 0).all()

    alone = ev.evaluate(
        _batch(transform(genomes[:5], capacity=population.capacity), np.arange(5)), 1
    )
    np.testing.assert_array_equal(alone.returns, res.returns[:5])  # bitwise, batch of 5 vs 20


def test_fitness_keys_and_non_finite_fitness(mine):
    _extra_problems(mine)
    population = transform(grow_genomes(2, 1, count=12, rounds=4, seed=1))
    seeds = np.array([7, 3, 7, 9, 3, 1, 2, 2, 5, 8, 7, 0])
    keyed = make_evaluator(EvalSpec("my_problems:KEYED")).evaluate(_batch(population, seeds), 1)
    want = [float(jax.random.uniform(jax.random.PRNGKey(s))) for s in seeds]
    np.testing.assert_allclose(keyed.returns, want, rtol=1e-6)

    res = make_evaluator(EvalSpec("my_problems:NAN_ABOVE_HALF")).evaluate(
        _batch(population, seeds), 1
    )
    host = HostNetwork(population)
    _, y = host.step(host.initial_values(), np.ones((12, 2)))
    above = y[:, 0] > 0.5
    assert above.any() and (~above).any()
    np.testing.assert_array_equal(res.diverged, above)
    assert np.isfinite(res.returns).all() and (res.returns[above] == 0).all()


def test_a_plain_brax_env_gets_the_divergence_flag(mine):
    from mbeann_jax.envs.adapt import WithDivergenceFlag, adapt_env

    env = envs.make("my_problems:PointMass", dt=0.2)
    assert isinstance(env, WithDivergenceFlag) and env.env.dt == 0.2
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    assert float(state.info["diverged"]) == 0.0
    step = jax.jit(env.step)
    assert float(step(state, jnp.array([0.5])).info["diverged"]) == 0.0
    assert float(step(state, jnp.array([jnp.nan])).info["diverged"]) == 1.0
    flagged = env  # an env whose states have the flag is taken as it is
    assert adapt_env(flagged) is flagged

    with pytest.raises(ValueError, match="PointMass has no option.*its options are: dt"):
        envs.make("my_problems:PointMass", gravity=1.0)
    with pytest.raises(ValueError, match="not a brax env: int has no reset, step"):
        adapt_env(3, "three")

    class DictObs(mine.PointMass):
        @property
        def observation_size(self):
            return {"state": 2}

    with pytest.raises(ValueError, match="observation_size must be a positive integer"):
        adapt_env(DictObs())


def test_task_strings_objects_and_their_errors(mine):
    assert task_kind("my_problems:XOR") == "fitness" and task_kind("Hopper-v5") == "env"
    assert task_kind("my_problems:PointMass") == "env"
    assert entry_point_of(mine.XOR) == "my_problems:XOR"
    assert entry_point_of(mine.PointMass) == "my_problems:PointMass"
    config = presets.for_task(mine.XOR, "in-mbeann", population=10)
    assert config.task == "my_problems:XOR" and config.population == 10
    assert config.tournament_size == 2 and config.generations == 100  # the generic preset
    assert presets.for_task("Hopper-v5", "mbeann").population == 500  # the paper's
    with pytest.raises(ValueError, match="has no preset.*for_task"):
        presets.paper("my_problems:XOR", "mbeann")
    with pytest.raises(ValueError, match="cannot import task 'no_such_module:X'"):
        presets.for_task("no_such_module:X")
    with pytest.raises(ValueError, match="my_problems has no attribute 'Nope'"):
        EvalSpec("my_problems:Nope")
    with pytest.raises(ValueError, match="unknown task 'Nope-v0'.*or an entry point"):
        EvalSpec("Nope-v0")
    with pytest.raises(ValueError, match="is a FitnessProblem.*not by 'mjx'"):
        make_evaluator(EvalSpec("my_problems:XOR", backend="mjx"))
    with pytest.raises(ValueError, match="backend 'function' evaluates FitnessProblems"):
        make_evaluator(EvalSpec("my_problems:PointMass", backend="function"))
    local = FitnessProblem(mine.xor_fitness, 2, 1)  # no module-level name refers to it
    with pytest.raises(ValueError, match="define it at the top level of a module"):
        entry_point_of(local)
    assert envs.env_options_problem("my_problems:XOR", {"dt": 1}) == (
        "my_problems:XOR takes no env_options, got dt"
    )
    assert "its options are: dt" in envs.env_options_problem("my_problems:PointMass", {"x": 1})


def test_an_entry_point_is_also_looked_for_in_the_working_directory(tmp_path, monkeypatch):
    (tmp_path / "beside_me.py").write_text("VALUE = 42\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    assert envs.load_entry_point("beside_me:VALUE") == 42
    assert str(tmp_path) in sys.path
    with pytest.raises(ValueError, match="cannot import task 'not_here:X'.*working directory"):
        envs.load_entry_point("not_here:X")
    sys.modules.pop("beside_me", None)


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path) as f:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(f)]


def _cli(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    # This checkout's library; the problem module is found in the working directory.
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    done = subprocess.run(
        [sys.executable, "-m", "mbeann_jax.cli", *args]
        + (["--no-progress"] if args[0] in ("run", "resume") else []),
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def test_runs_resume_in_a_new_process_like_uninterrupted_runs(mine, problem_dir):
    # A fitness problem named by its object, and an env under a registered name.
    envs.register("MyPointMass-v0", "my_problems:PointMass")
    xor = presets.for_task(mine.XOR, "in-mbeann", population=16, generations=5, step_size=0.2)
    point = presets.for_task(
        "MyPointMass-v0",
        "split-mbeann",
        population=16,
        generations=4,
        episode_steps=30,
        chunk_steps=10,
        env_options={"dt": 0.05},
    )
    cases = [(xor, 5, "xor"), (point, 4, "point")]
    for config, _, name in cases:
        run(config, trials=2, seed=4, out=problem_dir / f"{name}-whole", progress=False)
        short = config.replace(generations=2, checkpoint_every=1)
        run(short, trials=2, seed=4, out=problem_dir / f"{name}-part", progress=False)
    record = json.loads((problem_dir / "point-part" / "config.json").read_text())
    assert record["task_entry_point"] == "my_problems:PointMass"
    assert record["config"]["task"] == "MyPointMass-v0"

    for _, generations, name in cases:
        _cli(["resume", f"{name}-part", "--generations", str(generations)], problem_dir)
        whole = _rows(problem_dir / f"{name}-whole" / "history.csv")
        assert len(whole) == 2 * generations
        assert _rows(problem_dir / f"{name}-part" / "history.csv") == whole
    done = _cli(["evaluate", "xor-part", "--episodes", "2"], problem_dir)
    assert "no Gymnasium counterpart" in done.stdout and "function mean return" in done.stdout


def test_the_pages_commands_run(problem_dir):
    """The command lines of ``docs/problems.md``, as written, in the module's folder."""
    commands = doc_commands()
    assert any("--task my_problems:XOR" in c for c in commands)
    assert any("--task my_problems:PointMass" in c for c in commands)
    for line in commands:
        _cli(shlex.split(line)[1:], problem_dir)
    config = json.loads((problem_dir / "runs" / "pointmass" / "config.json").read_text())
    assert config["config"]["env_options"] == {"dt": 0.05}
    rows = _rows(problem_dir / "runs" / "xor" / "history.csv")
    assert max(int(r["generation"]) for r in rows) == 9  # resumed to 10 generations
