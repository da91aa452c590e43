"""What an algorithm is: pure ``init`` / ``ask`` / ``tell`` functions over an explicit state.

Every algorithm (:data:`mbeann_jax.algorithms.mbeann.MBEANN`,
:data:`mbeann_jax.algorithms.openai_es.OpenAIES`) is one :class:`Algorithm`; the driver
(``mbeann_jax.runs.driver``) runs any of them, and owns the history, the best-ever records,
the champion files and the timing columns::

    state = algorithm.init(config, seed, sizes=(I, O), trials=K)
    batch = algorithm.ask(state)                      # an EvalBatch
    state, metrics = algorithm.tell(state, evaluate_batch(evaluator, batch, steps))
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import numpy as np

from mbeann_jax.evaluation.interface import EvalBatch, EvalResult
from mbeann_jax.formats.champion import Champion

State = Any
"""An algorithm's state: a frozen value with ``generation`` (the next one) and ``done``."""


class Metrics(NamedTuple):
    """What one ``tell`` reports, one entry per trial that advanced.

    Attributes:
        rows: the generation's history rows (the evolution's columns: ``generation``,
            ``trial``, ``seed``, the fitness summary, the sizes, ``env_steps``, ...).
        champions: each trial's best individual of the generation (its fitness -inf when no
            episode of the trial had a finite one).
    """

    rows: list[dict[str, Any]]
    champions: list[Champion]


class InitFn(Protocol):
    """``init(config, seed, *, sizes, trials) -> state``: the state before generation 0."""

    def __call__(
        self, config: Any, seed: int, *, sizes: tuple[int, int], trials: int = 1
    ) -> State: ...


class AskFn(Protocol):
    """``ask(state) -> EvalBatch``: the episodes of the state's generation."""

    def __call__(self, state: State) -> EvalBatch: ...


class TellFn(Protocol):
    """``tell(state, result) -> (state, metrics)``: the next state and the generation's metrics."""

    def __call__(self, state: State, result: EvalResult) -> tuple[State, Metrics]: ...


class Algorithm(NamedTuple):
    """An algorithm as pure functions over its state (``ask`` and ``tell`` never change the
    state they are given).

    Attributes:
        name: its name in run directories (``"mbeann"`` stands for the four variants, whose
            configs name them; ``"openai-es"``).
        init: see :class:`InitFn`.
        ask: see :class:`AskFn`.
        tell: see :class:`TellFn`.
        columns: history columns of its own, after the common ones (``HISTORY_COLUMNS``).
    """

    name: str
    init: InitFn
    ask: AskFn
    tell: TellFn
    columns: tuple[str, ...] = ()


def check_trials_seed(trials: Any, seed: Any) -> None:
    """Reject a trial count that is not an integer >= 1 or a seed that is not one >= 0.

    Raises:
        ValueError: naming the value.
    """
    if isinstance(trials, bool) or not isinstance(trials, int | np.integer) or trials < 1:
        raise ValueError(f"trials must be an integer >= 1, got {trials!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
