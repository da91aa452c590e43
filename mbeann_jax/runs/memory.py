"""Whether a run's batch fits the machine: a cheap estimate, checked before generation 0.

:func:`check_batch_fits` estimates the host (and device) memory of an MBEANN run's
``trials x population`` genomes, networks and episode arrays at generation 0 (a lower bound:
networks grow) and refuses a run that cannot fit; what it counts:
``docs/architecture.md`` ("Module notes").
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

from mbeann_jax.bridge.phenotype import capacity_bucket

__all__ = ["BatchMemory", "check_batch_fits", "estimate", "host_memory_bytes"]

GENOME_BYTES = (1400, 21, 36)
"""Host bytes of one genome: fixed (its Python objects and nine arrays), per node (id, role,
operon, bias: 8 + 1 + 4 + 8) and per link (id, source, target, weight, operon:
8 + 8 + 8 + 8 + 4); measured with ``tracemalloc`` on initial genomes."""

GIB = 2**30


@dataclasses.dataclass(frozen=True)
class BatchMemory:
    """The memory estimate of a run's batch at generation 0.

    Attributes:
        genomes: ``trials x population``.
        host_bytes: host memory of the genomes, their networks and the episode arrays.
        device_bytes: accelerator memory of the batch on a JAX backend (0 on the native one,
            and on a CPU, where it counts as host memory).
        per_genome: ``host_bytes / genomes``.
    """

    genomes: int
    host_bytes: int
    device_bytes: int

    @property
    def per_genome(self) -> float:
        return self.host_bytes / max(self.genomes, 1)


def task_sizes(task: str, env_options: dict[str, Any]) -> tuple[int, int]:
    """``(observation size, action size)`` of a task where they are known without making it.

    The Gymnasium tasks (from their rules) and a ``FitnessProblem`` (its sizes); any other
    env gives ``(1, 1)``, the smallest network, so the estimate stays a lower bound.
    """
    from mbeann_jax.envs import tasks  # the tasks' rules: only for a task's sizes

    if task in tasks.TASK_NAMES:
        known = tasks.task_options(task)
        rules = tasks.TaskRules(task, **{k: v for k, v in env_options.items() if k in known})
        return rules.observation_size, rules.spec.action_size
    from mbeann_jax.problems import FitnessProblem, load  # loads the user's task module

    try:
        obj = load(task)
    except ValueError:
        return 1, 1
    if isinstance(obj, FitnessProblem):
        return obj.n_inputs, obj.n_outputs
    return 1, 1


def estimate(config: Any, trials: int, sizes: tuple[int, int] | None = None) -> BatchMemory:
    """The memory of a run's batch at generation 0 (see the module docstring).

    Args:
        config: the run's :class:`~mbeann_jax.settings.config.Config`.
        trials: K.
        sizes: ``(observation size, action size)``; None: :func:`task_sizes`.

    Returns:
        The :class:`BatchMemory`.
    """
    n_in, n_out = task_sizes(config.task, config.env_kwargs()) if sizes is None else sizes
    fixed, per_node, per_link = GENOME_BYTES
    genome = fixed + per_node * (n_in + n_out) + per_link * n_in * n_out
    n = capacity_bucket(n_in + n_out)
    network = 4 * n * n + 5 * n  # weights, bias (float32), hidden mask (bool)
    # normalizer mean and std (float32), observation sum and sum of squares (float64), reset
    # seed, record mask, input clip, return, length, divergence flag, observation count
    episode = 8 * n_in + 16 * n_in + 4 + 1 + 4 + 8 + 8 + 1 + 8
    genomes = int(trials) * int(config.population)
    host = genomes * (2 * genome + 2 * network + episode)
    device = 0
    if config.eval_spec().resolved_backend in ("mjx", "function"):  # the JAX evaluators
        import jax

        device = genomes * (network + 4 * n + episode)  # with the node values
        if jax.default_backend() == "cpu":  # JAX's arrays are host memory too
            host, device = host + device, 0
    return BatchMemory(genomes, host, device)


def host_memory_bytes() -> int | None:
    """The host memory this process may use: the physical memory, or a smaller cgroup limit.

    Returns:
        Bytes, or None where unknown.
    """
    sizes = []
    try:
        sizes.append(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, OSError, ValueError):  # pragma: no cover - not a POSIX system
        pass
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path) as f:
                text = f.read().strip()
        except OSError:
            continue
        if text.isdigit() and 0 < int(text) < 2**60:
            sizes.append(int(text))
    return min(sizes) if sizes else None


def _device_memory_bytes() -> tuple[str, int] | None:
    """``(name, bytes)`` of the first accelerator's memory, or None (a CPU, or unknown)."""
    import jax

    device = jax.local_devices()[0]
    if device.platform == "cpu":
        return None
    try:
        limit = (device.memory_stats() or {}).get("bytes_limit")
    except Exception:  # noqa: BLE001  (backends without memory statistics)
        return None
    return (str(device.device_kind), int(limit)) if limit else None


def check_batch_fits(
    config: Any,
    trials: int,
    sizes: tuple[int, int] | None = None,
    *,
    host_bytes: int | None = None,
    device: tuple[str, int] | None = None,
) -> BatchMemory:
    """Refuse a run whose batch cannot fit in this machine's memory (see the module).

    Args:
        config: the run's configuration.
        trials: K.
        sizes: ``(observation size, action size)``; None: :func:`task_sizes`.
        host_bytes: the host memory (None: :func:`host_memory_bytes`).
        device: ``(name, bytes)`` of the accelerator's memory (None: asked of JAX when the
            batch runs on one).

    Returns:
        The estimate, when it fits.

    Raises:
        ValueError: ``"population x trials = ... genomes need about X GiB of host memory ...;
            this machine has Y GiB"`` (or the same for the device).
    """
    est = estimate(config, trials, sizes)
    count = (
        f"population x trials = {int(config.population):,} x {int(trials):,} = "
        f"{est.genomes:,} genomes"
    )
    advice = "use a smaller population or fewer trials (or spread the trials over several runs)"
    host = host_memory_bytes() if host_bytes is None else host_bytes
    if host is not None and est.host_bytes > host:
        raise ValueError(
            f"{count} need about {est.host_bytes / GIB:,.1f} GiB of host memory (about "
            f"{est.per_genome / 1024:,.1f} KiB each at generation 0, more as the networks "
            f"grow); this machine has {host / GIB:,.1f} GiB: {advice}"
        )
    if est.device_bytes:
        if device is None:
            device = _device_memory_bytes()
        if device is not None and est.device_bytes > device[1]:
            raise ValueError(
                f"{count} need about {est.device_bytes / GIB:,.1f} GiB of device memory for "
                f"their networks and episodes; the {device[0]} has "
                f"{device[1] / GIB:,.1f} GiB: {advice}"
            )
    return est
