"""The settings of an MBEANN-family run: :class:`Config`, validated and JSON-serialisable.

A config holds one settings group per concern: ``search`` (:class:`MBEANNSettings`, with the
mutation rules in ``search.mutation``), ``evaluation`` (``settings.task.TaskSettings``: the
task, the physics, the backend and the hardware) and ``output`` (checkpoints, champions). The
four algorithms (``mbeann``, ``in-mbeann``, ``split-mbeann``, ``split-mbeann-2``) differ only
in settings: the algorithm name decides the split, the presets fill in normalization and the
topology probabilities (``docs/algorithm.md``).
"""

from __future__ import annotations

import dataclasses
import math

from mbeann_jax.envs import TOY_TASKS, known_tasks  # noqa: F401  (re-exported)
from mbeann_jax.envs.tasks import PAPER_TASKS  # noqa: F401  (re-exported)
from mbeann_jax.genomes.mutation import MutationConfig
from mbeann_jax.settings.base import (
    Bundle,
    check_bool,
    check_choice,
    check_int,
    check_probability,
    setting,
)
from mbeann_jax.settings.task import OutputSettings, TaskSettings

ALGORITHMS: tuple[str, ...] = ("mbeann", "in-mbeann", "split-mbeann", "split-mbeann-2")
"""The algorithm names (lower case, as on the command line)."""

SPLIT_ALGORITHMS: tuple[str, ...] = ("split-mbeann", "split-mbeann-2")


@dataclasses.dataclass(frozen=True)
class MBEANNSettings:
    """The algorithm's settings: what to evolve and how (see the module docstring).

    ``mutation`` holds the mutation rules; its settings (``p_param``, ``step_size``,
    ``p_node``, ``p_link``, ``probability_mode``, ``step_mode``) are declared there once.
    """

    algorithm: str = setting(help="the algorithm", choices=ALGORITHMS)
    population: int = setting(help="individuals per trial (lambda)")
    generations: int = setting(help="generations to run (G_max)")
    split_ratio: float = setting(
        0.5, "SPLIT: share of the non-elite children in the topology group"
    )
    tournament_size: int = setting(2, "tournament size (the presets: population / 10)")
    elitism: int = setting(0, "best individuals copied unchanged into the next generation")
    normalize: bool = setting(True, "OpenAI-ES input normalization")
    calc_obstat_prob: float = setting(0.01, "probability of recording an episode's observations")
    mutation: MutationConfig = dataclasses.field(default_factory=MutationConfig)

    def __post_init__(self) -> None:
        check_choice("algorithm", self.algorithm, ALGORITHMS)
        check_int("population", self.population, 1)
        check_int("generations", self.generations, 1)
        check_int("tournament_size", self.tournament_size, 1)
        check_int("elitism", self.elitism, 0)
        check_probability("split_ratio", self.split_ratio)
        check_probability("calc_obstat_prob", self.calc_obstat_prob)
        check_bool("normalize", self.normalize)
        if not isinstance(self.mutation, MutationConfig):
            raise ValueError(f"mutation must be a MutationConfig, got {self.mutation!r}")
        if self.tournament_size > self.population:
            raise ValueError(
                f"tournament_size {self.tournament_size} is larger than the population "
                f"{self.population}"
            )
        if self.elitism >= self.population:
            raise ValueError(
                f"elitism {self.elitism} must be smaller than the population {self.population}"
            )
        if self.split:
            _, n_t, n_p = self.group_sizes
            if n_t == 0 or n_p == 0:
                raise ValueError(
                    f"split_ratio {self.split_ratio} with population {self.population} and "
                    f"elitism {self.elitism} leaves the "
                    f"{'topology' if n_t == 0 else 'parameter-only'} group empty "
                    f"(sizes {n_t} and {n_p})"
                )

    @property
    def split(self) -> bool:
        """Whether the algorithm splits the children into a topology and a parameter group."""
        return self.algorithm in SPLIT_ALGORITHMS

    @property
    def group_sizes(self) -> tuple[int, int, int]:
        """``(elites, topology group, parameter-only group)`` sizes of a new generation.

        Without SPLIT every non-elite child is in the topology group (it gets all mutations).
        """
        rest = self.population - self.elitism
        if not self.split:
            return self.elitism, rest, 0
        n_topology = int(math.floor(self.split_ratio * rest + 0.5))
        return self.elitism, n_topology, rest - n_topology


@dataclasses.dataclass(frozen=True, init=False)
class Config(Bundle):
    """Every setting of an MBEANN-family run: algorithm, evaluation and output groups.

    Build it by setting name (``Config(task="Hopper-v5", algorithm="mbeann", population=20,
    generations=5)``; ``presets.paper`` fills in the paper's values) or from its groups
    (``Config(search=..., evaluation=..., output=...)``). Every setting reads as an attribute
    (``cfg.p_node``); :meth:`setting_names` lists them.

    Attributes:
        search: the algorithm's settings (:class:`MBEANNSettings`).
        evaluation: the task and its evaluation (:class:`~mbeann_jax.settings.task.TaskSettings`).
        output: the run directory's files (:class:`~mbeann_jax.settings.task.OutputSettings`).
    """

    search: MBEANNSettings
    evaluation: TaskSettings
    output: OutputSettings

    NESTED = {"search": ("mutation",), "evaluation": ("spec",)}
    REQUIRED = ("task", "algorithm", "population", "generations")

    @property
    def split(self) -> bool:
        """Whether the algorithm splits the children into a topology and a parameter group."""
        return self.search.split

    @property
    def group_sizes(self) -> tuple[int, int, int]:
        """``(elites, topology group, parameter-only group)`` sizes of a new generation."""
        return self.search.group_sizes

    def mutation_config(self) -> MutationConfig:
        """The mutation rules of this run (``search.mutation``).

        Returns:
            The :class:`~mbeann_jax.genomes.mutation.MutationConfig`.
        """
        return self.search.mutation
