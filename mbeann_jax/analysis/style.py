"""Names, labels and colors of the algorithms, the same in every figure and table.

The paper's algorithms come first, in :data:`ALGORITHM_ORDER`, then the OpenAI-ES baseline;
:func:`label_of` gives an algorithm's display name and :func:`color_of` its fixed color.
"""

from __future__ import annotations

__all__ = ["ALGORITHM_COLORS", "ALGORITHM_LABELS", "ALGORITHM_ORDER", "color_of", "label_of"]

ALGORITHM_ORDER: tuple[str, ...] = (
    "mbeann",
    "in-mbeann",
    "split-mbeann",
    "split-mbeann-2",
    "openai-es",
)
"""The paper's algorithms, then our fixed-topology OpenAI-ES baseline, in figure order."""

ALGORITHM_LABELS: dict[str, str] = {
    "mbeann": "MBEANN",
    "in-mbeann": "IN-MBEANN",
    "split-mbeann": "SPLIT-MBEANN",
    "split-mbeann-2": "SPLIT-MBEANN-2",
    "openai-es": "OpenAI-ES (fixed topology)",
}
"""Display names of the paper's algorithms."""

ALGORITHM_COLORS: dict[str, str] = {
    "mbeann": "tab:blue",
    "in-mbeann": "tab:orange",
    "split-mbeann": "tab:green",
    "split-mbeann-2": "tab:red",
    "openai-es": "tab:gray",
}
"""Fixed colors, so that an algorithm has the same color in every figure."""


def label_of(name: str) -> str:
    """Display name of an algorithm (``split-mbeann`` -> ``SPLIT-MBEANN``).

    Args:
        name: the algorithm's registry name.

    Returns:
        The display name (the name itself when unknown).
    """
    return ALGORITHM_LABELS.get(name, name)


def color_of(name: str, index: int = 0) -> str:
    """The fixed color of an algorithm (a color cycle entry for unknown names).

    Args:
        name: the algorithm's registry name.
        index: position of the algorithm in the figure, used for unknown names.

    Returns:
        A matplotlib color.
    """
    if name in ALGORITHM_COLORS:
        return ALGORITHM_COLORS[name]
    return f"C{(index + 4) % 10}"
