"""Lockstep batch against the episode queue, on episodes of realistic, mixed lengths.

Hopper-v5 and Walker2d-v5 episodes end when the robot falls, some after 20 steps, some after
1000. Through the evaluator a run uses (``MJXEvaluator``; ``EvalSpec.slots`` >= the batch is the
lockstep batch, fewer the queue), on the same networks, reset seeds and device, this measures
both on ``initial`` genomes (a run's generation 0: nearly every episode falls early) and on
``evolved`` ones (the best-ever champions of the committed pilot records,
``docs/results/cpu_<task>/record``, with their normalizers and clips: 20 to 1000 steps).

For each (task, set, evaluator, slots) it reports the env steps taken and executed per second
(``taken_env_steps_per_s``, ``executed_env_steps_per_s``), their ratio and the compile time
apart (the timed figure is the fastest of ``--repeats`` calls), and checks the queue's
episodes against the lockstep's (lengths, divergence, returns to float32 rounding). Writes
``benchmarks/results/mixed_lengths_<tag>.json`` (``rows`` of ``{task, set, evaluator, slots,
episodes, taken_env_steps_per_s, executed_env_steps_per_s, physics, ...}``) and ``.md``, both
rewritten after every row, so a run stopped part-way keeps what it measured.

Run (GPU, the four algorithms' joint batch of Hopper's paper settings)::

    python benchmarks/mixed_lengths.py --episodes 60000 --slots 8192,16384,32768 --tag gpu

Run (a small CPU)::

    python benchmarks/mixed_lengths.py --tasks Hopper-v5,Walker2d-v5 --episodes 64 --slots 16
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from machine_info import cpu_model, physics_of  # noqa: E402

from mbeann_jax.bridge.phenotype import capacity_bucket, transform  # noqa: E402
from mbeann_jax.evaluation.mjx import MJXEvaluator  # noqa: E402
from mbeann_jax.evaluation.spec import EvalSpec  # noqa: E402
from mbeann_jax.evaluation.types import EvalBatch, evaluate_batch  # noqa: E402
from mbeann_jax.formats.history_io import load_champion  # noqa: E402
from mbeann_jax.genomes.genome import Genome  # noqa: E402

RECORDS = {
    "Hopper-v5": ROOT / "docs/results/cpu_hopper/record",
    "Walker2d-v5": ROOT / "docs/results/cpu_walker2d/record",
    "HalfCheetah-v5": ROOT / "docs/results/cpu_halfcheetah/record",
}
OBS_CLIP = 5.0


def genome_set(task: str, which: str, n: int, n_in: int, n_out: int, seed: int):
    """``(members, source)``: ``n`` (genome, mean, std, clip) of the named set, in a fixed
    order, and a description of where they come from."""
    rng = np.random.default_rng(seed)
    if which == "initial":
        members = [(Genome.initial(n_in, n_out, rng), None, None, np.inf) for _ in range(n)]
        return members, f"Genome.initial({n_in}, {n_out}), seed {seed}"
    if which != "evolved":
        raise ValueError(f"unknown genome set {which!r}; choose initial or evolved")
    if task not in RECORDS:
        raise ValueError(f"{task} has no committed pilot record; use the initial set")
    paths = sorted(RECORDS[task].glob("*/*/champions/trial*_best.json"))
    paths = [p for p in paths if p.parent.parent.name != "openai-es"]
    if not paths:
        raise ValueError(f"no champions under {RECORDS[task]}")
    pool = []
    for p in paths:
        c = load_champion(p)
        norm = c.get("normalizer")
        if norm is None:
            pool.append((c["genome"], None, None, np.inf))
        else:
            clip = float(c.get("obs_clip") or OBS_CLIP)
            pool.append((c["genome"], np.asarray(norm["mean"]), np.asarray(norm["std"]), clip))
    source = (
        f"best-ever champions of {RECORDS[task].relative_to(ROOT)} (the four MBEANN "
        f"algorithms, {len(paths)} trials), tiled"
    )
    return [pool[i % len(pool)] for i in range(n)], source


def eval_batch(members, n_in: int, capacity: int, seed: int) -> EvalBatch:
    """The evaluator's batch of ``members`` (reset seeds ``seed + i``, nothing recorded)."""
    n = len(members)
    mean = np.zeros((n, n_in), np.float32)
    std = np.ones((n, n_in), np.float32)
    for i, (_, m, s, _) in enumerate(members):
        if m is not None:
            mean[i], std[i] = m, s
    return EvalBatch(
        population=transform([m[0] for m in members], capacity=capacity),
        norm_mean=mean,
        norm_std=std,
        reset_seeds=(seed + np.arange(n)).astype(np.uint32),
        record_mask=np.zeros(n, bool),
        input_clip=np.asarray([m[3] for m in members], np.float32),
    )


def row(task, which, source, evaluator, result, seconds, compile_s) -> dict[str, Any]:
    """One result row of a timed evaluation."""
    taken, executed = int(result.env_steps), int(result.executed_steps)
    lengths = result.lengths
    return {
        "task": task,
        "set": which,
        "genome_source": source,
        "evaluator": evaluator.name,
        "slots": int(evaluator.slots),
        "env_options": evaluator.ev.spec.env_options,
        "episodes": len(lengths),
        "taken_env_steps": taken,
        "executed_env_steps": executed,
        "taken_over_executed": taken / executed if executed else None,
        "steps_run": int(result.steps_run),
        "seconds": seconds,
        "compile_seconds": compile_s,
        "taken_env_steps_per_s": taken / seconds,
        "executed_env_steps_per_s": executed / seconds,
        "episode_length_mean": float(np.mean(lengths)),
        "episode_length_quartiles": [float(q) for q in np.percentile(lengths, [25, 50, 75])],
        "diverged": int(np.sum(result.diverged)),
    }


class _Way:
    """One evaluator of the comparison: its name, its slots and the ``MJXEvaluator``."""

    def __init__(self, name: str, slots: int, spec: EvalSpec) -> None:
        self.name, self.slots = name, slots
        self.ev = MJXEvaluator(spec)


def measure(
    task: str,
    sets: Sequence[str],
    episodes: int,
    slots_list: Sequence[int],
    steps: int,
    chunk: int,
    seed: int,
    repeats: int,
    verbose: bool = True,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    physics: str = "auto",
    env_options: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """The rows of one task: for every set, the lockstep batch, then the queue per slot count.

    ``on_row`` is called with each row as soon as it is measured (the record is written row by
    row, so a run stopped part-way keeps every row it measured).
    """
    base = EvalSpec(
        task,
        backend="mjx",
        episode_steps=steps,
        obs_clip=None,
        chunk_steps=chunk,
        physics=physics,
        env_options=dict(env_options or {}),
    )
    lock = _Way("lockstep", 0, base.replace(slots=episodes))
    lock.slots = lock.ev.padded_batch(episodes)
    ways = [lock]
    for s in slots_list:
        way = _Way("queue", 0, base.replace(slots=s))
        way.slots = way.ev.slots_for(episodes)
        if way.slots is None:
            raise ValueError(f"slots={s} is not fewer than the padded batch of {episodes}")
        ways.append(way)
    n_in, n_out = lock.ev.observation_size, lock.ev.action_size
    chosen = {w: genome_set(task, w, episodes, n_in, n_out, seed) for w in sets}
    capacity = capacity_bucket(max(m[0].n_nodes for ms, _ in chosen.values() for m in ms))
    rows = []
    for which, (members, source) in chosen.items():
        batch = eval_batch(members, n_in, capacity, seed)
        reference = None
        for way in ways:
            results = [evaluate_batch(way.ev, batch, steps) for _ in range(repeats)]
            first, best = results[0], min(results, key=lambda r: r.eval_seconds)
            r = row(task, which, source, way, best, best.eval_seconds, first.compile_seconds)
            r.update(max_steps=steps, chunk_steps=chunk, **physics_of(way.ev))
            if reference is None:
                reference = best
            else:
                ok = ~reference.diverged & ~best.diverged
                r["lengths_equal_fraction"] = float(np.mean(best.lengths == reference.lengths))
                r["diverged_equal"] = bool(np.array_equal(best.diverged, reference.diverged))
                r["max_abs_return_difference"] = float(
                    np.max(np.abs(best.returns - reference.returns)[ok], initial=0.0)
                )
            rows.append(r)
            if on_row is not None:
                on_row(r)
            if verbose:
                print(fmt(r), flush=True)
    return rows


def fmt(r) -> str:
    return (
        f"{r['task']:15s} {r['set']:8s} {r['evaluator']:8s} S={r['slots']:6d} "
        f"taken {r['taken_env_steps_per_s']:10.0f}/s "
        f"executed {r['executed_env_steps_per_s']:10.0f}/s"
        f" ratio {r['taken_over_executed']:.3f} ({r['seconds']:.2f} s, compile "
        f"{r['compile_seconds']:.1f} s)"
    )


def table(rows) -> str:
    lines = [
        "| task | set | evaluator | slots | episodes | step limit | mean length "
        "| taken env-steps/s | executed env-steps/s | taken / executed | speed-up (taken/s) "
        "| ms per loop step | compile s | equal lengths | max return diff |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: "
        "| ---: | ---: |",
    ]
    base = {}
    for r in rows:
        key = (r["task"], r["set"], r["episodes"])
        if r["evaluator"] == "lockstep":
            base[key] = r["taken_env_steps_per_s"]
        speed = r["taken_env_steps_per_s"] / base[key] if key in base else float("nan")
        equal = r.get("lengths_equal_fraction")
        diff = r.get("max_abs_return_difference")
        lines.append(
            f"| {r['task']} | {r['set']} | {r['evaluator']} | {r['slots']} | {r['episodes']} "
            f"| {r['max_steps']} | {r['episode_length_mean']:.0f} "
            f"| {r['taken_env_steps_per_s']:,.0f} "
            f"| {r['executed_env_steps_per_s']:,.0f} | {r['taken_over_executed']:.3f} "
            f"| {speed:.2f}x | {1000 * r['seconds'] / max(r['steps_run'], 1):.1f} "
            f"| {r['compile_seconds']:.1f} "
            f"| {'-' if equal is None else f'{equal:.3f}'} "
            f"| {'-' if diff is None else f'{diff:.3g}'} |"
        )
    return "\n".join(lines)


def run(
    tasks: Sequence[str] = ("Hopper-v5", "Walker2d-v5", "HalfCheetah-v5"),
    sets: Sequence[str] = ("initial", "evolved"),
    episodes: int = 64,
    slots: Sequence[int] = (16,),
    steps: int = 1000,
    chunk_steps: int = 10,
    seed: int = 0,
    repeats: int = 2,
    tag: str | None = None,
    out_dir: str | os.PathLike[str] | None = None,
    command: str | None = None,
    verbose: bool = True,
    append: bool = False,
    physics: str = "auto",
    env_options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Measure every task and write the JSON record and the markdown table (after each task).

    Args:
        tasks: task names.
        sets: genome sets (``initial``, ``evolved``).
        episodes: episodes per batch.
        slots: the queue's slot counts S (each fewer than the padded batch).
        steps: episode length limit.
        chunk_steps: steps per chunk (the queue refills between chunks).
        seed: genome and reset seed.
        repeats: timed calls (the first compiles, outside its timing); the fastest counts.
        tag: result name (default ``cpu`` or the device kind).
        out_dir: where the files go (default ``benchmarks/results``).
        command: the command line to record.
        verbose: print every row.
        append: add the rows to those of an existing record of the same tag (its command
            becomes one of ``commands``), e.g. a task measured at another size.
        physics: the MJX physics (``"auto"``, ``"jax"``, ``"warp"``).
        env_options: further ``envs.make`` options of every evaluator (e.g. Warp's
            ``graph_mode``).

    Returns:
        The record written.
    """
    if episodes < 1 or repeats < 1 or any(s < 1 for s in slots):
        raise ValueError("episodes, repeats and every slot count must be >= 1")
    device = jax.devices()[0]
    tag = tag or ("cpu" if device.platform == "cpu" else device.device_kind)
    tag = "".join(ch if ch.isalnum() else "_" for ch in tag.lower())
    out = Path(out_dir) if out_dir is not None else ROOT / "benchmarks/results"
    record: dict[str, Any] = {
        "command": command or "python benchmarks/mixed_lengths.py",
        "device": device.device_kind,
        "platform": device.platform,
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "load_average_start": os.getloadavg(),
        "versions": {"jax": jax.__version__},
        "chunk_steps": chunk_steps,
        "max_steps": steps,
        "definitions": {
            "taken_env_steps": "steps the episodes took (the sum of their lengths)",
            "executed_env_steps": "steps the device computed: lockstep, the padded batch x "
            "the steps its loop ran; queue, S x the steps its loop ran",
            "slots": "the queue's S; for lockstep the padded batch (every episode at once)",
            "seconds": "the fastest of the repeats' rollout seconds (reset included, host "
            "transfers and compilation not)",
        },
        "rows": [],
    }
    path = out / f"mixed_lengths_{tag}.json"
    if append and path.exists():
        old = json.loads(path.read_text())
        record["commands"] = old.get("commands", [old["command"]]) + [record["command"]]
        record["load_average_start"] = old.get("load_average_start", record["load_average_start"])
        record["rows"] = old["rows"]
    record.setdefault("commands", [record["command"]])

    def save(new_row: dict[str, Any]) -> None:
        record["rows"].append(new_row)
        record["load_average_end"] = os.getloadavg()
        out.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(record, indent=2))
        la0, la1 = record["load_average_start"][0], record["load_average_end"][0]
        commands = " + ".join(f"`{c}`" for c in record["commands"])
        md = (
            f"# Lockstep batch vs episode queue, mixed episode lengths ({device.device_kind})"
            f"\n\n{commands}; CPU {record['cpu']} ({record['cpu_count']} cores), "
            f"load average {la0:.1f} at the start, {la1:.1f} at the end; chunk {chunk_steps} "
            f"steps. Lockstep's slots are its padded batch; "
            f"speed-up is taken env-steps/s against the lockstep row of the same task, set and "
            f"episode count; ms per loop step is the rollout's seconds over the steps its loop "
            f"ran (every slot steps once per loop step); "
            f"equal lengths and max return diff compare each queue row's episodes with the "
            f"lockstep row's.\n\n{table(record['rows'])}\n"
        )
        (out / f"mixed_lengths_{tag}.md").write_text(md)

    for task in tasks:
        measure(
            task,
            sets,
            episodes,
            slots,
            steps,
            chunk_steps,
            seed,
            repeats,
            verbose,
            save,
            physics=physics,
            env_options=env_options,
        )
    if verbose:
        print(table(record["rows"]))
    return record


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default="Hopper-v5,Walker2d-v5,HalfCheetah-v5")
    ap.add_argument("--sets", default="initial,evolved")
    ap.add_argument("--episodes", type=int, default=64)
    ap.add_argument("--slots", default="16", help="comma-separated queue slot counts S")
    ap.add_argument("--steps", type=int, default=1000, help="episode length limit")
    ap.add_argument("--chunk-steps", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=2, help="timed calls; the fastest counts")
    ap.add_argument("--tag", default=None, help="result name (default: cpu or the device kind)")
    ap.add_argument("--out-dir", default=None, help="default benchmarks/results")
    ap.add_argument("--append", action="store_true", help="add rows to the existing record")
    ap.add_argument("--physics", default="auto", help="MJX physics: auto, jax or warp")
    ap.add_argument("--env-options", default="{}", help="JSON envs.make options")
    args = ap.parse_args()
    try:
        run(
            tasks=[t for t in args.tasks.split(",") if t],
            sets=[s for s in args.sets.split(",") if s],
            episodes=args.episodes,
            slots=[int(s) for s in args.slots.split(",") if s],
            steps=args.steps,
            chunk_steps=args.chunk_steps,
            seed=args.seed,
            repeats=args.repeats,
            tag=args.tag,
            out_dir=args.out_dir,
            command="python benchmarks/mixed_lengths.py " + " ".join(sys.argv[1:]),
            append=args.append,
            physics=args.physics,
            env_options=json.loads(args.env_options),
        )
    except ValueError as e:
        ap.error(str(e))


if __name__ == "__main__":
    main()
