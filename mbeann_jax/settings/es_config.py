"""The OpenAI-ES baseline's settings (``OpenAIESConfig``) and its presets.

Frozen and validated, in the groups of ``mbeann_jax.settings.base``: the strategy's
hyperparameters and its fixed network's size and initialization (:class:`ESSettings`), the
task and its evaluation (shared with MBEANN: ``TaskSettings``, which
:meth:`OpenAIESConfig.eval_spec` turns into the evaluation spec) and the run's files
(``OutputSettings``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from mbeann_jax.settings.base import (
    Bundle,
    check_bool,
    check_int,
    check_number,
    check_probability,
    setting,
)
from mbeann_jax.settings.presets import GENERIC_SETTINGS, TASK_SETTINGS
from mbeann_jax.settings.task import OutputSettings, TaskSettings

ALGORITHM = "openai-es"
"""The algorithm name written into ``config.json`` and champion files."""

# ---------------------------------------------------------------------- configuration


@dataclasses.dataclass(frozen=True)
class ESSettings:
    """The strategy's settings (defaults: Salimans et al. 2017) and its fixed network."""

    pairs: int = setting(help="antithetic pairs per generation (2 x pairs episodes)")
    generations: int = setting(help="generations to run (without an env-step budget)")
    n_hidden: int = setting(8, "hidden nodes of the fixed network")
    sigma: float = setting(0.02, "perturbation standard deviation")
    learning_rate: float = setting(0.01, "Adam step size")
    l2_coeff: float = setting(0.005, "L2 coefficient")
    adam_b1: float = setting(0.9, "Adam beta1")
    adam_b2: float = setting(0.999, "Adam beta2")
    adam_eps: float = setting(1e-8, "Adam epsilon")
    hidden_init_scale: float = setting(0.5, "normc norm of the input -> hidden weight rows")
    output_init_std: float = setting(0.01, "initial std of the output weights and biases")
    eval_center: bool = setting(True, "also run one episode of the unperturbed parameters")
    common_reset: bool = setting(True, "both members of a pair start from the same reset seed")
    normalize: bool = setting(True, "OpenAI-ES input normalization")
    calc_obstat_prob: float = setting(0.01, "probability of recording an episode's observations")

    def __post_init__(self) -> None:
        check_int("pairs", self.pairs, 1)
        check_int("generations", self.generations, 1)
        check_int("n_hidden", self.n_hidden, 0)
        for name in ("sigma", "learning_rate", "hidden_init_scale", "adam_eps"):
            check_number(name, getattr(self, name), positive=True)
        for name in ("l2_coeff", "output_init_std"):
            check_number(name, getattr(self, name), positive=False)
        for name in ("adam_b1", "adam_b2", "calc_obstat_prob"):
            check_probability(name, getattr(self, name))
        for name in ("eval_center", "common_reset", "normalize"):
            check_bool(name, getattr(self, name))


@dataclasses.dataclass(frozen=True, init=False)
class OpenAIESConfig(Bundle):
    """Every setting of an OpenAI-ES run: the strategy, the evaluation and the output groups.

    Built and read by setting name like :class:`~mbeann_jax.settings.config.Config`
    (``OpenAIESConfig(task="Hopper-v5", pairs=10, generations=5)``, ``cfg.sigma``).

    Attributes:
        search: the strategy's settings (:class:`ESSettings`).
        evaluation: the task and its evaluation (:class:`~mbeann_jax.settings.task.TaskSettings`).
        output: the run directory's files (:class:`~mbeann_jax.settings.task.OutputSettings`).
    """

    search: ESSettings
    evaluation: TaskSettings
    output: OutputSettings

    NESTED = {"evaluation": ("spec",)}
    REQUIRED = ("task", "pairs", "generations")
    KIND = "OpenAI-ES"

    @property
    def algorithm(self) -> str:
        """``"openai-es"``."""
        return ALGORITHM

    @property
    def episodes_per_generation(self) -> int:
        """``2 * pairs`` (+ 1 with ``eval_center``)."""
        return 2 * self.pairs + int(self.eval_center)

    def to_json(self) -> dict[str, Any]:
        """All settings plus ``"algorithm": "openai-es"`` as a flat JSON-serialisable dict.

        Returns:
            The dict.
        """
        return {"algorithm": ALGORITHM, **super().to_json()}

    @classmethod
    def from_json(cls, data: Any) -> OpenAIESConfig:
        """Rebuild from :meth:`to_json` output (``algorithm`` must be ``"openai-es"``).

        Args:
            data: the dict; keys that are not settings (trials, seed, versions, ...) are ignored.

        Returns:
            The config.
        """
        if not isinstance(data, dict):
            raise ValueError(f"OpenAI-ES config JSON must be an object, got {type(data).__name__}")
        if data.get("algorithm", ALGORITHM) != ALGORITHM:
            raise ValueError(f"not an OpenAI-ES config: algorithm is {data.get('algorithm')!r}")
        names = set(cls.setting_names())
        return super().from_json({k: v for k, v in data.items() if k in names})


def from_mbeann_config(config: Any, **overrides: Any) -> OpenAIESConfig:
    """The OpenAI-ES settings matching a resolved MBEANN
    :class:`~mbeann_jax.settings.config.Config`.

    Copies what both algorithms share: the evaluation and output groups (task, episode
    length, input clip, environment, backend, hardware, checkpoints, champions),
    ``pairs = population // 2``, generations and ``calc_obstat_prob`` (``normalize`` stays on:
    OpenAI-ES always uses it). The MBEANN-only settings (mutation, selection, split) have no
    counterpart and are dropped.

    Args:
        config: an MBEANN config, e.g. ``presets.paper(task, "in-mbeann", **overrides)``.
        **overrides: OpenAI-ES settings (None values are ignored).

    Returns:
        The validated config.

    Example:
        >>> from mbeann_jax import presets
        >>> from_mbeann_config(presets.paper("Hopper-v5", "in-mbeann", generations=5)).pairs
        250
    """
    shared = [f.name for g, _, f in OpenAIESConfig._layout() if g in ("evaluation", "output")]
    settings: dict[str, Any] = {
        **{name: getattr(config, name) for name in shared},
        "pairs": max(1, int(config.population) // 2),
        "generations": int(config.generations),
        "calc_obstat_prob": float(config.calc_obstat_prob),
    }
    settings["env_options"] = dict(config.env_options)
    overrides = {k: v for k, v in overrides.items() if v is not None}
    settings.update(overrides)
    return OpenAIESConfig(**settings)


def preset(task: str, **overrides: Any) -> OpenAIESConfig:
    """The OpenAI-ES settings matching the paper's MBEANN settings of ``task``.

    ``pairs = population // 2`` (so ``2 * pairs`` episodes per generation equal MBEANN's
    population), the same generations, episode length and evaluator chunking as
    ``presets.TASK_SETTINGS[task]`` (``presets.GENERIC_SETTINGS`` for a task without one);
    Salimans et al.'s ES hyperparameters.

    Args:
        task: any task (e.g. ``"HalfCheetah-v5"``, ``"PointReach-v0"``, ``"module:attr"``).
        **overrides: any :class:`OpenAIESConfig` field (None values are ignored); giving
            ``population`` sets ``pairs = population // 2``.

    Returns:
        The validated config.

    Example:
        >>> preset("HalfCheetah-v5").pairs
        100
    """
    base = TASK_SETTINGS.get(task, GENERIC_SETTINGS)
    overrides = {k: v for k, v in overrides.items() if v is not None}
    population = overrides.pop("population", base["population"])
    settings: dict[str, Any] = {
        "task": task,
        "pairs": max(1, int(population) // 2),
        "generations": int(base["generations"]),
    }
    for name in ("episode_steps", "chunk_steps"):
        if name in base:
            settings[name] = base[name]
    settings.update(overrides)
    return OpenAIESConfig(**settings)
