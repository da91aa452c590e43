"""``mbeann-jax export --format numpy``: the standalone policy plays like the library.

The exported file repeats the host network's float64 operations in the host network's order
(each weighted sum over a node's links in source-slot order from 0.0, ``1 / (1 + exp(-u))``
with the C library's ``exp``, as ``scipy.special.expit`` computes it), so its actions and its
returns in ``gymnasium.make`` are compared for equality, with no tolerance: any difference in
a parameter, the slot order, the update order, the gain, the input clip or the action mapping
changes the trajectory of these chaotic tasks.
"""

from __future__ import annotations

import ast
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mbeann_jax import cli
from mbeann_jax.analysis.export import export_numpy
from mbeann_jax.analysis.replay import gymnasium_returns
from mbeann_jax.bridge.phenotype import HostNetwork, network_inputs, outputs_to_actions, transform
from mbeann_jax.formats.files import FileError
from mbeann_jax.formats.history_io import load_champion, load_config

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"
HOPPER = RESULTS / "cpu_hopper" / "record"
CHAMPIONS = {
    # no normalizer, 5 hidden nodes, recurrent links (hidden -> hidden, output -> output)
    "mbeann": HOPPER / "hopper-cpu-s20" / "mbeann" / "champions" / "trial05_best.json",
    # normalized inputs (clip 5), 5 hidden nodes, recurrent links
    "split-mbeann-2": HOPPER
    / "hopper-cpu-s0"
    / "split-mbeann-2"
    / "champions"
    / "trial17_best.json",
    # the OpenAI-ES baseline's fixed network: its file has a normalizer and no obs_clip
    "openai-es": HOPPER / "hopper-cpu-s0" / "openai-es" / "champions" / "trial00_best.json",
}
LARGE = (
    RESULTS
    / "gpu_halfcheetah_s0"
    / "record"
    / "halfcheetah-gpu-s0"
    / "in-mbeann"
    / "champions"
    / "trial09_best.json"
)  # 41 hidden nodes, 449 links


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("algorithm", list(CHAMPIONS))
def test_exported_policy_plays_the_library_replay_episode_for_episode(algorithm, tmp_path):
    champion_path = CHAMPIONS[algorithm]
    out = tmp_path / "policy.py"
    assert cli.main(["export", str(champion_path), "--format", "numpy", "--out", str(out)]) == 0
    policy = _load(out, f"policy_{algorithm.replace('-', '_')}")
    champion = load_champion(champion_path)
    settings = load_config(champion_path.parents[1])["config"]
    assert policy.TASK == champion["task"] == "Hopper-v5"
    assert policy.EPISODE_STEPS == settings["episode_steps"] == 1000
    assert (policy.OBS_MEAN is None) == (champion["normalizer"] is None)
    returns = policy.run_episodes(3, seed=0)
    replayed = gymnasium_returns(champion, episodes=3, max_steps=1000, seed=0)
    assert returns == replayed.tolist()
    assert len(set(returns)) == 3  # three different episodes, not one repeated


@pytest.mark.parametrize("path", [LARGE, CHAMPIONS["mbeann"]], ids=["halfcheetah", "raw"])
def test_actions_equal_the_host_network_step_by_step(path, tmp_path):
    """Random observations, some far outside the clip, over an episode of 40 steps."""
    champion = load_champion(path)
    policy = _load(export_numpy(path, tmp_path / "p.py"), "policy_steps").Policy()
    net = HostNetwork(transform([champion["genome"]]))
    norm = champion["normalizer"]
    rng = np.random.default_rng(5)
    for _episode in range(2):
        policy.reset()
        values = net.initial_values()
        for _ in range(40):
            obs = rng.normal(0.0, 2.0, champion["genome"].n_inputs) * rng.choice([1, 30], 1)
            x = obs if norm is None else network_inputs(obs, norm["mean"], norm["std"], 5.0)
            values, y = net.step(values, x[None])
            expected = outputs_to_actions(y[0])
            action = policy(obs)
            assert action.dtype == np.float64
            np.testing.assert_array_equal(action, expected)
    with pytest.raises(ValueError, match=r"shape \(17,\)"):
        _load(export_numpy(LARGE, tmp_path / "q.py"), "policy_shape").Policy()(np.zeros(3))


def test_the_exported_file_needs_numpy_only(tmp_path):
    out = export_numpy(CHAMPIONS["split-mbeann-2"], tmp_path / "policy.py")
    tree = ast.parse(out.read_text())
    top, inner = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import | ast.ImportFrom):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module]
            (top if node in tree.body else inner).update(n.split(".")[0] for n in names)
    assert top == {"math", "sys", "numpy"}
    assert inner == {"argparse", "gymnasium"}  # in main() and run_episodes() only
    # Isolated interpreter: load the file, act once, and list what that imported.
    probe = (
        "import json, runpy, sys\n"
        "before = set(sys.modules)\n"
        f"ns = runpy.run_path({str(out)!r})\n"
        "policy = ns['Policy']()\n"
        "action = policy([0.5] * ns['N_INPUTS'])\n"
        "names = {m.split('.')[0] for m in set(sys.modules) - before}\n"
        "print(json.dumps({'action': action.tolist(), 'numpy': 'numpy' in names,\n"
        "                  'other': sorted(names - set(sys.stdlib_module_names) - {'numpy'})}))\n"
    )
    done = subprocess.run(
        [sys.executable, "-I", "-c", probe], capture_output=True, text=True, cwd=tmp_path
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["other"] == [] and result["numpy"]
    here = _load(out, "policy_probe").Policy()
    assert result["action"] == here([0.5] * 11).tolist()


def test_its_main_plays_episodes(tmp_path):
    out = export_numpy(CHAMPIONS["openai-es"], tmp_path / "es.py")
    done = subprocess.run(
        [sys.executable, str(out), "--episodes", "1", "--max-steps", "30"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr
    replayed = gymnasium_returns(load_champion(CHAMPIONS["openai-es"]), episodes=1, max_steps=30)
    assert f"episode 0 (seed 0): return {float(replayed[0])!r}" in done.stdout


def test_bad_input_names_the_file(tmp_path, capsys):
    missing = tmp_path / "nothing.json"
    with pytest.raises(FileError, match="nothing.json does not exist"):
        export_numpy(missing, tmp_path / "p.py")
    config = CHAMPIONS["mbeann"].parents[1] / "config.json"
    with pytest.raises(FileError, match=r"config.json is not a champion file"):
        export_numpy(config, tmp_path / "p.py")
    with pytest.raises(FileError, match="no_such_folder does not exist"):
        export_numpy(CHAMPIONS["mbeann"], tmp_path / "no_such_folder" / "p.py")
    assert cli.main(["export", str(missing)]) == 2
    assert "nothing.json does not exist" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.py"))


def test_default_output_name_is_importable(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = export_numpy(CHAMPIONS["openai-es"])
    assert out == Path("openai_es_hopper_v5_trial00_best.py") and out.is_file()


# ------------------------------------------------------------ tasks that are not Gymnasium's


@pytest.fixture
def problems_module(tmp_path, monkeypatch):
    """The page's ``my_problems.py`` (``docs/problems.md``), importable for the export."""
    from test_problems import doc_module

    (tmp_path / "my_problems.py").write_text(doc_module())
    sys.modules.pop("my_problems", None)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield importlib.import_module("my_problems")
    sys.modules.pop("my_problems", None)


def _champion_file(folder: Path, task: str, genome, normalizer=None) -> Path:
    from mbeann_jax import presets
    from mbeann_jax.formats.champion import Champion, write_champion

    config = presets.for_task(task, "in-mbeann")
    path = folder / "run" / "champions" / "trial00_best.json"
    path.parent.mkdir(parents=True)
    champion = Champion(0, 3, 2.5, genome, normalizer)
    write_champion(path, champion, config.task, config.algorithm, config.obs_clip)
    return path


def _main(path: Path, *args: str) -> subprocess.CompletedProcess:
    """The exported file's ``__main__`` in an isolated interpreter (numpy only)."""
    done = subprocess.run(
        [sys.executable, "-I", str(path), *args], capture_output=True, text=True, cwd=path.parent
    )
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    return done


def test_a_fitness_problems_policy_returns_what_its_fitness_function_saw(
    problems_module, tmp_path, genome_grower
):
    import jax

    from mbeann_jax.evaluation.function import network_forward

    genome = genome_grower(2, 1, 4, rounds=3, seed=2)[3]  # hidden nodes, recurrent links
    assert genome.n_nodes > 3
    # An XOR run normalizes by default: its champion's normalizer is the identity, clip 5
    # (nothing is observed), and the function backend passes the inputs as given anyway.
    identity = {"mean": [0.0, 0.0], "std": [1.0, 1.0], "count": 0.01}
    champion_path = _champion_file(tmp_path, "my_problems:XOR", genome, identity)
    out = export_numpy(champion_path, tmp_path / "xor_policy.py")
    module = _load(out, "policy_xor")
    assert (module.TASK, module.KIND) == ("my_problems:XOR", "fitness")
    assert not hasattr(module, "ACTION_LOW") and not hasattr(module, "OBS_MEAN")
    policy = module.Policy()

    x = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0], [1.0, 1.0], [30.0, -40.0]])
    y = policy(x)
    assert y.shape == (5, 1) and y.dtype == np.float64
    net = transform([genome])
    host = HostNetwork(net)
    for row, expected in zip(x, y, strict=True):  # each row from the zero state, bit for bit
        np.testing.assert_array_equal(host.step(host.initial_values(), row[None])[1][0], expected)
    device = np.asarray(network_forward(net.take(0), x))  # what `forward` gave, in float32
    np.testing.assert_allclose(y, device, rtol=1e-5, atol=1e-6)
    assert policy(x[1]).shape == (1,) and policy(x.reshape(5, 1, 2)).shape == (5, 1, 1)
    fitness = problems_module.xor_fitness(network_forward, net.take(0), jax.random.PRNGKey(0))
    cases, targets = np.asarray(problems_module.CASES), np.asarray(problems_module.TARGETS)
    mine = 4.0 - np.sum((policy(cases)[:, 0] - targets) ** 2)
    assert float(fitness) == pytest.approx(mine, abs=1e-5)

    said = _main(out).stdout  # no Gymnasium episodes of a task of the user's
    assert "my_problems:XOR is a fitness function of its own" in said
    assert f"outputs for the input [0.0, 0.0]: {policy([0.0, 0.0]).tolist()}" in said
    said = _main(out, "--input", "1,0").stdout
    assert f"outputs for the input [1.0, 0.0]: {policy([1.0, 0.0]).tolist()}" in said


def test_an_own_envs_policy_acts_step_by_step_and_its_main_says_how(tmp_path, genome_grower):
    genome = genome_grower(6, 2, 3, rounds=2, seed=4)[2]
    rng = np.random.default_rng(0)
    norm = {"mean": rng.normal(size=6), "std": rng.uniform(0.5, 2.0, 6), "count": 50.0}
    as_json = {k: np.asarray(v).tolist() for k, v in norm.items()}
    out = export_numpy(
        _champion_file(tmp_path, "PointReach-v0", genome, as_json), tmp_path / "p.py"
    )
    module = _load(out, "policy_point_reach")
    assert module.KIND == "env"
    policy, host = module.Policy(), HostNetwork(transform([genome]))
    values = host.initial_values()
    for _ in range(5):  # the normalized, clipped inputs and the actions 2 y - 1, with state
        obs = rng.normal(0.0, 20.0, 6)
        values, y = host.step(values, network_inputs(obs, norm["mean"], norm["std"], 5.0)[None])
        np.testing.assert_array_equal(policy(obs), outputs_to_actions(y[0]))
    said = _main(out).stdout
    assert "PointReach-v0 is an environment of its own, not a Gymnasium one" in said
    first = module.Policy()([0.0] * 6).tolist()
    assert f"first action for the input {[0.0] * 6}: {first}" in said
