"""One genome drawn as a network (matplotlib).

:func:`draw_network`: nodes placed by role (inputs left, outputs right, hidden nodes in
between, grouped by operon, :func:`network_layout`) and colored by operon
(:func:`operon_color`); link width grows with ``|weight|``, color gives the sign, recurrent
(one-step-delayed) links are curved and dashed. Importing it selects the Agg backend where
:mod:`mbeann_jax.analysis.plot` does (no display and no Jupyter kernel).

Example:
    >>> from mbeann_jax.analysis.replay import load_best_champion          # doctest: +SKIP
    >>> draw_network(load_best_champion("runs/x/split-mbeann").genome)     # doctest: +SKIP
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, FancyArrowPatch, Patch
from matplotlib.transforms import ScaledTranslation

from mbeann_jax.analysis.plot import plt
from mbeann_jax.genomes.genome import ROLE_HIDDEN, ROLE_INPUT, ROLE_OUTPUT

POSITIVE_COLOR = "tab:red"
NEGATIVE_COLOR = "tab:blue"


def operon_color(operon: int) -> Any:
    """The color of a hidden operon (operon 0, the inputs and outputs, is gray).

    Args:
        operon: operon id.

    Returns:
        A matplotlib color.
    """
    if operon <= 0:
        return "0.55"
    return plt.get_cmap("tab10")((operon - 1) % 10)


def network_layout(genome: Any) -> dict[int, tuple[float, float]]:
    """Node positions for :func:`draw_network`.

    Inputs sit at ``x = 0`` and outputs at ``x = 1``, top to bottom in id order. Hidden nodes
    fill ``0.25 <= x <= 0.75``: each operon gets a horizontal band (height proportional to its
    node count, operons in id order from the top), and its nodes a small grid in that band.

    Args:
        genome: a ``Genome``.

    Returns:
        node id -> (x, y) with y in [0, 1].
    """
    ids = np.asarray(genome.node_id)
    role = np.asarray(genome.node_role)
    operon = np.asarray(genome.node_operon)
    pos: dict[int, tuple[float, float]] = {}

    def column(nodes: np.ndarray, x: float) -> None:
        n = nodes.size
        ys = np.linspace(1.0, 0.0, n) if n > 1 else np.array([0.5])
        for nid, y in zip(nodes, ys, strict=True):
            pos[int(nid)] = (x, float(y))

    column(ids[role == ROLE_INPUT], 0.0)
    column(ids[role == ROLE_OUTPUT], 1.0)
    hid = role == ROLE_HIDDEN
    ops = np.unique(operon[hid])
    counts = [int(np.sum(operon[hid] == o)) for o in ops]
    rows_of = [max(1, math.ceil(c / max(1, math.ceil(math.sqrt(c / 2))))) for c in counts]
    gap = 0.6
    total = sum(rows_of) + gap * max(0, len(ops) - 1)
    top = 0.0
    for o, c, rows in zip(ops, counts, rows_of, strict=True):
        nodes = ids[hid & (operon == o)]
        cols = max(1, math.ceil(c / rows))
        xs = np.linspace(0.3, 0.7, cols) if cols > 1 else np.array([0.5])
        for k, nid in enumerate(nodes):
            r, q = divmod(k, cols)
            row_pos = top + r + 0.5
            y = 1.0 - row_pos / total if total > 0 else 0.5
            # Stagger alternate rows a little so that links between neighbours stay visible.
            x = xs[q] + (0.03 if r % 2 else 0.0)
            pos[int(nid)] = (float(x), float(y))
        top += rows + gap
    return pos


def _is_delayed(src_role: int, dst_role: int) -> bool:
    """True for links that act with one step of delay (two-phase update, docs/algorithm.md)."""
    if dst_role == ROLE_HIDDEN:
        return src_role in (ROLE_HIDDEN, ROLE_OUTPUT)
    return src_role == ROLE_OUTPUT and dst_role == ROLE_OUTPUT


def draw_network(
    genome: Any,
    ax: Axes | None = None,
    input_names: Sequence[str] | None = None,
    output_names: Sequence[str] | None = None,
    title: str | None = None,
    max_width: float = 3.0,
    weight_scale: float | None = None,
    legend: bool = True,
) -> Axes:
    """Draw one MBEANN network.

    Nodes sit as :func:`network_layout` places them, hidden nodes colored by operon, inputs
    and outputs gray. A link's width is ``0.25 + max_width * min(|w| / scale, 1)`` and its
    opacity grows with it; red for ``w > 0``, blue for ``w < 0``, light gray for ``w == 0`` (a
    fresh add-link). Links that act one step later (hidden -> hidden, output -> hidden, output
    self-loops) are dashed and curved; a self-loop is a small circle beside its node.

    Args:
        genome: a ``Genome`` (``mbeann_jax.genomes.genome``).
        ax: the axes (a new figure sized to the network if None).
        input_names: optional labels of the inputs (default ``x0, x1, ...``).
        output_names: optional labels of the outputs (default ``y0, y1, ...``).
        title: the axes title (default: the network's size).
        max_width: line width added at ``|w| = scale``.
        weight_scale: the ``|w|`` drawn at full width, ``scale``; by default the 95th
            percentile of the network's nonzero ``|w|`` (evolved weights are often far below
            their bound 1, and add-node's weight-1 links would flatten the rest); pass 1.0 to
            compare networks on the weights' bound.
        legend: draw a legend of the operons and the link styles.

    Returns:
        The axes.

    Example:
        >>> g = Genome.initial(17, 6, np.random.default_rng(0))  # doctest: +SKIP
        >>> draw_network(g)                                       # doctest: +SKIP
    """
    n_in, n_out = int(genome.n_inputs), int(genome.n_outputs)
    if input_names is not None and len(input_names) != n_in:
        raise ValueError(f"input_names has {len(input_names)} names for {n_in} inputs")
    if output_names is not None and len(output_names) != n_out:
        raise ValueError(f"output_names has {len(output_names)} names for {n_out} outputs")
    if ax is None:
        height = max(4.0, 0.3 * max(n_in, n_out, 1) + 1.0)
        _, ax = plt.subplots(figsize=(8.0, height))
    pos = network_layout(genome)
    ids = np.asarray(genome.node_id).tolist()
    role = dict(zip(ids, np.asarray(genome.node_role).tolist(), strict=True))
    operon = dict(zip(ids, np.asarray(genome.node_operon).tolist(), strict=True))
    ax.set_xlim(-0.18, 1.18)
    ax.set_ylim(-0.06, 1.08)
    scale = _weight_scale(np.asarray(genome.link_weight, dtype=np.float64), weight_scale)
    _draw_links(ax, genome, pos, role, scale, max_width)  # first: below the nodes
    _draw_nodes(ax, pos, role, operon, input_names, output_names, n_in, n_out)
    ax.set_xlim(-0.18, 1.18)
    ax.set_ylim(-0.06, 1.08)
    ax.set_axis_off()
    n_hidden = int(np.sum(np.asarray(genome.node_role) == ROLE_HIDDEN))
    n_links = int(np.asarray(genome.link_id).shape[0])
    n_operons = int(genome.next_operon_id)
    ax.set_title(
        title
        or f"{n_in} inputs, {n_out} outputs, {n_hidden} hidden, {n_links} links, "
        f"{n_operons} operons; full width at |w| = {scale:.3g}",
        fontsize=9,
    )
    if legend:
        _draw_legend(ax, sorted({operon[n] for n in pos if role[n] == ROLE_HIDDEN}))
    return ax


def _weight_scale(weights: np.ndarray, weight_scale: float | None) -> float:
    """The ``|w|`` drawn at full width: ``weight_scale``, or the 95th percentile of the nonzero."""
    if weight_scale is None:
        nonzero = np.abs(weights[weights != 0])
        scale = float(np.quantile(nonzero, 0.95)) if nonzero.size else 1.0
    else:
        scale = float(weight_scale)
        if not scale > 0:
            raise ValueError(f"weight_scale must be > 0, got {weight_scale}")
    return scale if scale > 0 else 1.0


def _draw_links(
    ax: Axes,
    genome: Any,
    pos: dict[int, tuple[float, float]],
    role: dict[int, int],
    scale: float,
    max_width: float,
) -> None:
    """Every link as an arrow (curved and dashed when delayed), a self-loop as a small circle."""
    fig = ax.get_figure()
    loop_r = 0.07  # self-loop radius in inches (round whatever the axes aspect)
    for s, d, w in zip(
        np.asarray(genome.link_src).tolist(),
        np.asarray(genome.link_dst).tolist(),
        np.asarray(genome.link_weight).tolist(),
        strict=True,
    ):
        aw = min(abs(w) / scale, 1.0)
        color = POSITIVE_COLOR if w > 0 else NEGATIVE_COLOR if w < 0 else "0.7"
        lw = 0.25 + max_width * aw
        alpha = 0.3 + 0.7 * aw if w != 0 else 0.6
        delayed = _is_delayed(role[s], role[d])
        ls = (0, (3, 2)) if delayed else "solid"
        (x0, y0), (x1, y1) = pos[s], pos[d]
        if s == d:
            # A small circle touching the node: above-right of outputs, above hidden nodes.
            dx = loop_r * 0.9 if role[s] == ROLE_OUTPUT else 0.0
            trans = fig.dpi_scale_trans + ScaledTranslation(x0, y0, ax.transData)
            ax.add_patch(
                Circle(
                    (dx, loop_r * 1.1),
                    loop_r,
                    transform=trans,
                    fill=False,
                    ec=color,
                    lw=lw,
                    ls=ls,
                    alpha=alpha,
                    zorder=1,
                )
            )
            continue
        rad = 0.0
        if delayed:
            rad = 0.35
        elif x1 <= x0:
            rad = 0.25
        ax.add_patch(
            FancyArrowPatch(
                (x0, y0),
                (x1, y1),
                arrowstyle="-|>",
                mutation_scale=6 + 2 * aw,
                connectionstyle=f"arc3,rad={rad}",
                color=color,
                lw=lw,
                ls=ls,
                alpha=alpha,
                shrinkA=4,
                shrinkB=5,
                zorder=1,
            )
        )


def _draw_nodes(
    ax: Axes,
    pos: dict[int, tuple[float, float]],
    role: dict[int, int],
    operon: dict[int, int],
    input_names: Sequence[str] | None,
    output_names: Sequence[str] | None,
    n_in: int,
    n_out: int,
) -> None:
    """The nodes, colored by role and operon, with input, output and hidden-node labels."""
    for nid, (x, y) in pos.items():
        r = role[nid]
        if r == ROLE_INPUT:
            fc, ec = "white", "0.3"
        elif r == ROLE_OUTPUT:
            fc, ec = "0.45", "0.1"
        else:
            fc, ec = operon_color(operon[nid]), "0.1"
        ax.scatter([x], [y], s=110, c=[fc], edgecolors=ec, linewidths=1.0, zorder=3)
    for k in range(n_in):
        name = input_names[k] if input_names is not None else f"x{k}"
        x, y = pos[k]
        ax.text(x - 0.03, y, name, ha="right", va="center", fontsize=7)
    for k in range(n_out):
        name = output_names[k] if output_names is not None else f"y{k}"
        x, y = pos[n_in + k]
        ax.text(x + 0.035, y, name, ha="left", va="center", fontsize=7)
    for nid, (x, y) in pos.items():
        if role[nid] == ROLE_HIDDEN:
            ax.text(x, y, str(nid), ha="center", va="center", fontsize=5, zorder=4)


def _draw_legend(ax: Axes, hidden_operons: list[int]) -> None:
    """The link styles, the node roles and the first ten hidden operons, below the network."""
    handles: list[Any] = [
        Line2D([], [], color=POSITIVE_COLOR, lw=2, label="w > 0"),
        Line2D([], [], color=NEGATIVE_COLOR, lw=2, label="w < 0"),
        Line2D([], [], color="0.4", lw=1.5, ls=(0, (3, 2)), label="delayed (recurrent)"),
        Patch(fc="white", ec="0.3", label="input"),
        Patch(fc="0.45", ec="0.1", label="output"),
    ]
    for o in hidden_operons[:10]:
        handles.append(Patch(fc=operon_color(o), ec="0.1", label=f"operon {o}"))
    if len(hidden_operons) > 10:
        handles.append(Patch(fc="white", ec="white", label=f"+{len(hidden_operons) - 10} more"))
    ax.legend(
        handles=handles,
        loc="upper center",
        bbox_to_anchor=(0.5, 0.0),
        ncol=min(len(handles), 6),
        fontsize=7,
        frameon=False,
    )
