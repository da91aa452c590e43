"""Export a champion as one self-contained Python file that needs numpy only.

``export_numpy(champion, out)`` (``mbeann-jax export``) writes the champion's parameters, the
host network's step, the input clip and the action mapping, so that its actions equal the
library's host network's bit for bit. What the file holds: ``docs/architecture.md``
("Module notes").
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from mbeann_jax.formats.champion import load_champion
from mbeann_jax.formats.files import FileError
from mbeann_jax.formats.history_io import load_config

FORMATS = ("numpy",)
"""The export formats."""


def _run_record(champion_path: Path) -> dict[str, Any]:
    """The ``config.json`` of the run a champion file belongs to (``../config.json``), or
    ``{}``."""
    if champion_path.resolve().parent.name != "champions":
        return {}
    return load_config(champion_path.resolve().parent.parent)


def _run_settings(record: dict[str, Any]) -> dict[str, Any]:
    """The settings in a run's ``config.json`` (:func:`_run_record`), or ``{}``."""
    settings = record.get("config", record)
    return settings if isinstance(settings, dict) else {}


def task_kind(task: str, record: dict[str, Any] | None = None) -> str:
    """What a champion's task evaluated it on, which decides what its export does.

    Args:
        task: the champion's task.
        record: its run's ``config.json`` (for a name the run registered, its entry point).

    Returns:
        ``"gymnasium"`` (the paper's tasks: episodes in ``gymnasium.make``), ``"env"`` (another
        env: observations in, actions ``2 y - 1`` out, step by step) or ``"fitness"`` (a
        :class:`~mbeann_jax.problems.FitnessProblem`: its ``forward`` outputs).

    Raises:
        ValueError: when the task's module cannot be imported (a
            :class:`~mbeann_jax.envs.TaskImportError`, naming it) or the task is unknown.
    """
    # The task's kind needs its module; these import JAX, which an export does not otherwise.
    from mbeann_jax import problems
    from mbeann_jax.envs.tasks import PAPER_TASKS

    if task in PAPER_TASKS:
        return "gymnasium"
    problems.register_recorded(task, record or {})
    return "fitness" if problems.task_kind(task) == "fitness" else "env"


def _float(x: Any) -> str:
    """A float as the shortest decimal that reads back as the same float64."""
    return repr(float(x))


def _node_table(rows: list[tuple[int, float, list[tuple[int, float]]]]) -> str:
    """``(slot, bias, ((source slot, weight), ...))`` per node, one link a line."""
    lines = ["("]
    for slot, bias, links in rows:
        lines += ["    (", f"        {slot},", f"        {_float(bias)},"]
        if len(links) == 1:
            src, w = links[0]
            lines.append(f"        (({src}, {_float(w)}),),")
        elif links:
            lines.append("        (")
            lines += [f"            ({src}, {_float(w)})," for src, w in links]
            lines.append("        ),")
        else:
            lines.append("        (),")
        lines.append("    ),")
    lines.append(")")
    return "\n".join(lines)


def _vector(values: np.ndarray | None) -> str:
    if values is None:
        return "None"
    items = [f"        {_float(v)}," for v in np.asarray(values, np.float64)]
    return "\n".join(["np.array(", "    [", *items, "    ]", ")"])


def champion_network(champion: dict[str, Any]) -> dict[str, Any]:
    """The network of a loaded champion as the host network runs it.

    Args:
        champion: a champion dict (:func:`~mbeann_jax.formats.champion.load_champion`).

    Returns:
        ``{"n_inputs", "n_outputs", "n_nodes", "hidden", "outputs"}``; ``hidden`` and
        ``outputs`` are lists of ``(slot, bias, [(source slot, weight), ...])`` in slot order,
        the links in source-slot order, every weight and bias a float32 value (as a Python
        float). These are the nonzero entries of the compiled ``weights[dst, src]`` that
        :class:`~mbeann_jax.bridge.phenotype.HostNetwork` sums; a link of weight 0 adds
        nothing and is left out.
    """
    from mbeann_jax.bridge.phenotype import transform  # imports JAX: only when compiled

    genome = champion["genome"]
    pop = transform([genome])
    weights = np.asarray(pop.weights[0])
    bias = np.asarray(pop.bias[0])
    hidden_mask = np.asarray(pop.hidden_mask[0])
    i, o = genome.n_inputs, genome.n_outputs

    def node(slot: int) -> tuple[int, float, list[tuple[int, float]]]:
        sources = np.flatnonzero(weights[slot])
        return slot, float(bias[slot]), [(int(s), float(weights[slot, s])) for s in sources]

    return {
        "n_inputs": i,
        "n_outputs": o,
        "n_nodes": int(genome.n_nodes),
        "hidden": [node(int(s)) for s in np.flatnonzero(hidden_mask)],
        "outputs": [node(s) for s in range(i, i + o)],
    }


def numpy_source(champion_path: str | os.PathLike[str]) -> str:
    """The text of the standalone numpy policy of a champion file (see the module docstring).

    Args:
        champion_path: a champion JSON file (``champions/trial{k:02d}_best.json`` or a
            generation's; MBEANN-family or OpenAI-ES).

    Returns:
        Python source that imports only numpy and the standard library (and Gymnasium inside
        its ``__main__`` episodes).

    Raises:
        FileError: when the file is missing, is not a champion file or is damaged (the message
            names the file).
        ValueError: when the champion's task is not a Gymnasium one and its module cannot be
            imported here (:func:`task_kind`).
    """
    import mbeann_jax
    from mbeann_jax.bridge.phenotype import GAIN  # imports JAX: only when a file is written

    path = Path(champion_path)
    champion = load_champion(path)
    for key in ("task", "algorithm"):
        if not isinstance(champion.get(key), str):
            raise FileError(path, f"is not a champion file (no {key!r} entry)")
    record = _run_record(path)
    settings = _run_settings(record)
    kind = task_kind(champion["task"], record)
    net = champion_network(champion)
    norm = champion.get("normalizer")  # unused by a FitnessProblem's (inputs as given)
    fitness = champion.get("fitness")
    env_options = settings.get("env_options") or {}
    if not isinstance(env_options, dict):
        raise FileError(path.resolve().parent.parent / "config.json", "has a bad env_options")
    episode_steps = int(settings.get("episode_steps") or 1000)
    where = path.name if path.resolve().parent.name != "champions" else f"champions/{path.name}"
    step = _STEP_EPISODES + _SIZES + _STEP_INPUTS_ACTIONS  # a step policy's constants
    usage, constants, policy, main = {
        "gymnasium": (_USAGE_GYMNASIUM + _STEP_NETWORK, step, _STEP_POLICY, _MAIN_GYMNASIUM),
        "env": (_USAGE_ENV + _STEP_NETWORK, step, _STEP_POLICY, _MAIN_OWN_TASK),
        "fitness": (_USAGE_FITNESS, _SIZES, _FITNESS_POLICY, _MAIN_OWN_TASK),
    }[kind]
    template = _HEADER + usage + _DOC_END + constants + _NETWORK + policy + main
    return template.format(
        task=champion["task"],
        algorithm=champion["algorithm"],
        trial=champion.get("trial"),
        generation=champion.get("generation"),
        fitness="None" if fitness is None else _float(fitness),
        source=where,
        version=mbeann_jax.__version__,
        task_repr=json.dumps(champion["task"]),
        kind_repr=json.dumps(kind),
        env_options=repr(dict(env_options)),
        episode_steps=episode_steps,
        n_inputs=net["n_inputs"],
        n_outputs=net["n_outputs"],
        n_nodes=net["n_nodes"],
        gain=_float(GAIN),
        mean=_vector(None if norm is None else norm["mean"]),
        std=_vector(None if norm is None else norm["std"]),
        clip=repr(champion["obs_clip"]),
        hidden=_node_table(net["hidden"]),
        outputs=_node_table(net["outputs"]),
    )


def default_output(champion_path: str | os.PathLike[str], champion: dict[str, Any]) -> Path:
    """``<algorithm>_<task>_<champion file stem>.py`` in the working directory, as a name
    Python can import (letters, digits and underscores)."""
    stem = f"{champion['algorithm']}_{champion['task']}_{Path(champion_path).stem}"
    return Path(re.sub(r"\W", "_", stem).lower() + ".py")


def export_numpy(
    champion_path: str | os.PathLike[str], out: str | os.PathLike[str] | None = None
) -> Path:
    """Write the standalone numpy policy of a champion file.

    Args:
        champion_path: a champion JSON file.
        out: the Python file to write (default :func:`default_output`); its folder must exist.

    Returns:
        The path written.

    Raises:
        FileError: a missing, non-champion or damaged champion file, or an output path that is
            a folder or in a folder that does not exist.
    """
    source = numpy_source(champion_path)
    if out is None:
        out = default_output(champion_path, load_champion(champion_path))
    out = Path(out)
    if out.is_dir():
        raise FileError(out, "is a folder; give the Python file to write")
    if not out.parent.is_dir():
        raise FileError(out.parent, "does not exist (the folder of the exported file)")
    out.write_text(source, encoding="utf-8")
    return out


# The exported file, in parts: a Gymnasium task's policy plays episodes in gymnasium.make, another
# env's policy is the same step-by-step network, and a FitnessProblem's gives the outputs that
# its fitness function's forward gave. Filled in by str.format (literal braces doubled).

_HEADER = '''"""A standalone policy that needs numpy only: a {algorithm} champion of {task}.

Trial {trial}, generation {generation}, fitness {fitness}; exported by mbeann_jax {version} from
{source}.
'''

_STEP_USAGE = """
    policy = Policy()
    policy.reset()              # at the start of every episode
    action = policy(obs)        # one environment step
"""

_USAGE_GYMNASIUM = (
    _STEP_USAGE
    + """
    python this_file.py --episodes 10    # plays them in gymnasium.make(TASK) (needs gymnasium)
"""
)

_USAGE_ENV = (
    _STEP_USAGE
    + """
TASK is an environment of its own, not a Gymnasium one: ``python this_file.py`` prints the
first action for an observation (``--input``, default zeros).
"""
)

_STEP_NETWORK = """
The network (MBEANN's, float64 arithmetic over float32 parameters):

* inputs ``x = clip((obs - OBS_MEAN) / OBS_STD, -OBS_CLIP, OBS_CLIP)``, or the raw observation
  when OBS_MEAN is None;
* every node's value is 0 at the start of an episode; per step, the N_INPUTS input slots take
  ``x``, then every hidden node updates at once from the current inputs and the previous
  step's hidden and output values, then every output updates at once from the current inputs,
  the new hidden values and the previous outputs: ``v = sigmoid(GAIN * (sum - bias))`` with
  ``sum`` the node's weighted links summed in the listed order, ``sigmoid(u) = 1 / (1 +
  exp(-u))``;
* the action is ``y * (ACTION_HIGH - ACTION_LOW) + ACTION_LOW`` of the outputs ``y`` in
  [0, 1].
"""

_USAGE_FITNESS = """
    policy = Policy()
    y = policy(x)               # the outputs, in [0, 1], for inputs x of shape (..., N_INPUTS)

TASK is a fitness function of its own (a FitnessProblem), not an environment: ``policy(x)`` is
what the fitness function's ``forward(params, x)`` gave it (to float32 rounding: the library
computed in float32), and ``python this_file.py --input 0,1`` prints it for one input.

The network (MBEANN's, float64 arithmetic over float32 parameters), per row of ``x``:

* the N_INPUTS input slots take the row as given (no normalization), every other node's value
  is 0;
* every hidden node updates at once from the inputs and the zero hidden and output values, then
  every output updates at once from the inputs, the new hidden values and the zero outputs:
  ``v = sigmoid(GAIN * (sum - bias))`` with ``sum`` the node's weighted links summed in the
  listed order, ``sigmoid(u) = 1 / (1 + exp(-u))``; recurrent links add nothing;
* the result is the outputs ``y`` in [0, 1].
"""

_DOC_END = '''
HIDDEN and OUTPUTS list ``(slot, bias, ((source slot, weight), ...))``; slots 0 .. N_INPUTS - 1
are the inputs, the next N_OUTPUTS the outputs, then the hidden nodes. The values are float32
numbers written exactly.
"""

import math
import sys

import numpy as np

TASK = {task_repr}
KIND = {kind_repr}
'''

_STEP_EPISODES = """ENV_OPTIONS = {env_options}
EPISODE_STEPS = {episode_steps}
"""

_SIZES = """N_INPUTS = {n_inputs}
N_OUTPUTS = {n_outputs}
N_NODES = {n_nodes}
GAIN = {gain}
"""

_STEP_INPUTS_ACTIONS = """ACTION_LOW = -1.0
ACTION_HIGH = 1.0
OBS_MEAN = {mean}
OBS_STD = {std}
OBS_CLIP = {clip}
"""

_NETWORK = '''
HIDDEN = {hidden}

OUTPUTS = {outputs}


def sigmoid(u):
    """``1 / (1 + exp(-u))`` (0 where ``exp(-u)`` overflows)."""
    try:
        return 1.0 / (1.0 + math.exp(-u))
    except OverflowError:
        return 0.0


def _update(nodes, values):
    """The new values of ``nodes``, all from the same ``values``."""
    out = []
    for _slot, bias, links in nodes:
        total = 0.0
        for src, weight in links:
            total += weight * values[src]
        out.append(sigmoid(GAIN * (total - bias)))
    return out


def _step(values, x):
    """One two-phase update: the new node values and the outputs, from ``values`` and the
    inputs ``x``."""
    values = list(values)
    values[:N_INPUTS] = x
    new_hidden = _update(HIDDEN, values)
    for k, (slot, _, _) in enumerate(HIDDEN):
        values[slot] = new_hidden[k]
    y = _update(OUTPUTS, values)
    values[N_INPUTS : N_INPUTS + N_OUTPUTS] = y
    return values, y
'''

_STEP_POLICY = '''

class Policy:
    """The champion's network: ``reset()`` at each episode start, ``policy(obs) -> action``."""

    def __init__(self):
        self.values = [0.0] * N_NODES

    def reset(self):
        """Every node's value to 0 (the start of an episode)."""
        self.values = [0.0] * N_NODES

    def inputs(self, obs):
        """The network input of an observation."""
        x = np.asarray(obs, dtype=np.float64)
        if x.shape != (N_INPUTS,):
            raise ValueError(f"expected an observation of shape ({{N_INPUTS}},), got {{x.shape}}")
        if OBS_MEAN is None:
            return x
        x = (x - OBS_MEAN) / OBS_STD
        return x if OBS_CLIP is None else x.clip(-OBS_CLIP, OBS_CLIP)

    def __call__(self, obs):
        """One step: the action (float64 array of N_OUTPUTS) for the observation ``obs``."""
        self.values, y = _step(self.values, self.inputs(obs).tolist())
        return np.array(y) * (ACTION_HIGH - ACTION_LOW) + ACTION_LOW
'''

_FITNESS_POLICY = '''

class Policy:
    """The champion's network as its fitness function saw it: ``policy(x)`` gives the outputs
    of one update from the zero state for each row of ``x`` (shape ``(..., N_INPUTS)``)."""

    def reset(self):
        """Nothing to do: every call starts from the zero state."""

    def __call__(self, x):
        """The outputs (float64, shape ``(..., N_OUTPUTS)``, in [0, 1]) for inputs ``x``."""
        x = np.asarray(x, dtype=np.float64)
        if x.shape[-1:] != (N_INPUTS,):
            raise ValueError(f"expected inputs of shape (..., {{N_INPUTS}}), got {{x.shape}}")
        rows = x.reshape(-1, N_INPUTS)
        y = [_step([0.0] * N_NODES, row.tolist())[1] for row in rows]
        return np.array(y, dtype=np.float64).reshape(*x.shape[:-1], N_OUTPUTS)
'''

_MAIN_GYMNASIUM = '''

def run_episodes(episodes=10, seed=0, max_steps=EPISODE_STEPS, env_options=None):
    """Returns of ``episodes`` episodes in ``gymnasium.make(TASK)``; episode i resets with
    ``seed + i`` and lasts at most ``max_steps`` steps."""
    import gymnasium

    options = ENV_OPTIONS if env_options is None else env_options
    env = gymnasium.make(TASK, max_episode_steps=int(max_steps), **options)
    policy = Policy()
    returns = []
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=seed + i)
            policy.reset()
            total = 0.0
            for _ in range(int(max_steps)):
                obs, reward, terminated, truncated, _ = env.step(policy(obs))
                total += float(reward)
                if terminated or truncated:
                    break
            returns.append(total)
    finally:
        env.close()
    return returns


def main(argv=None):
    """``python this_file.py [--episodes N] [--seed S] [--max-steps T]``."""
    import argparse

    parser = argparse.ArgumentParser(description=f"play this {{TASK}} champion in gymnasium")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0, help="reset seed of the first episode")
    parser.add_argument("--max-steps", type=int, default=EPISODE_STEPS)
    args = parser.parse_args(argv)
    try:
        import gymnasium  # noqa: F401
    except ImportError:
        print("playing episodes needs gymnasium (pip install gymnasium[mujoco])", file=sys.stderr)
        return 2
    returns = run_episodes(args.episodes, args.seed, args.max_steps)
    for i, r in enumerate(returns):
        print(f"episode {{i}} (seed {{args.seed + i}}): return {{r!r}}")
    print(f"mean return {{sum(returns) / len(returns)!r}} over {{len(returns)}} episodes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
'''

_MAIN_OWN_TASK = '''

def main(argv=None):
    """``python this_file.py [--input X1,X2,...]``: the policy's output for one input."""
    import argparse

    fitness = KIND == "fitness"
    what = "outputs" if fitness else "first action"
    parser = argparse.ArgumentParser(description=f"the {{what}} of this {{TASK}} champion")
    parser.add_argument(
        "--input", default=None, metavar="X1,X2,...", help=f"{{N_INPUTS}} numbers (default all 0)"
    )
    args = parser.parse_args(argv)
    try:
        x = [0.0] * N_INPUTS if args.input is None else [float(v) for v in args.input.split(",")]
    except ValueError:
        x = None
    if x is None or len(x) != N_INPUTS:
        parser.error(f"--input takes {{N_INPUTS}} comma-separated numbers, got {{args.input!r}}")
    if fitness:
        print(f"{{TASK}} is a fitness function of its own, not an environment: Policy()(x)")
        print("is what its forward(params, x) gave: the outputs for inputs x (..., N_INPUTS).")
    else:
        print(f"{{TASK}} is an environment of its own, not a Gymnasium one: play it with")
        print("policy = Policy(), policy.reset() at each episode start, action = policy(obs).")
    print(f"{{what}} for the input {{x}}: {{Policy()(x).tolist()}}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
'''
