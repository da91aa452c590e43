"""Figures: the curves' numbers, the box plot's samples, and the network drawing's layout."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402
from matplotlib.patches import Circle, FancyArrowPatch  # noqa: E402

from mbeann_jax.analysis import curves, network_plot, plot  # noqa: E402
from mbeann_jax.formats.history_io import load_run, read_history, write_history  # noqa: E402
from mbeann_jax.genomes.genome import ROLE_HIDDEN, ROLE_INPUT, ROLE_OUTPUT, Genome  # noqa: E402
from mbeann_jax.genomes.mutation import MutationConfig, mutate  # noqa: E402


def synthetic_history(n_trials: int, n_gens: int, shift: float, seed: int) -> dict:
    """A history dict with the documented columns and random but known values."""
    rng = np.random.default_rng(seed)
    rows: dict[str, list] = {c: [] for c in ("generation", "trial", "seed", "best")}
    rows.update({c: [] for c in ("best_hidden", "best_links", "best_operons")})
    for t in range(n_trials):
        best = np.cumsum(rng.exponential(1.0 + shift, n_gens))
        hidden = np.cumsum(rng.random(n_gens) < 0.3)
        for g in range(n_gens):
            rows["generation"].append(g)
            rows["trial"].append(t)
            rows["seed"].append(t)
            rows["best"].append(float(best[g]))
            rows["best_hidden"].append(int(hidden[g]))
            rows["best_links"].append(int(33 + 2 * hidden[g]))
            rows["best_operons"].append(int(1 + hidden[g] // 2))
    return {k: np.asarray(v) for k, v in rows.items()}


@pytest.fixture(scope="module")
def histories() -> dict[str, dict]:
    return {
        "mbeann": synthetic_history(4, 6, 0.0, 1),
        "split-mbeann": synthetic_history(5, 6, 1.0, 2),
    }


def test_curve_stats_mean_std(histories: dict[str, dict]) -> None:
    s = curves.curve_stats(histories, "best")
    assert list(s) == ["mbeann", "split-mbeann"]
    for alg, h in histories.items():
        m = h["best"].reshape(-1, 6)  # rows are trial-major
        np.testing.assert_allclose(s[alg]["mean"], m.mean(axis=0))
        np.testing.assert_allclose(s[alg]["std"], m.std(axis=0))
        np.testing.assert_array_equal(s[alg]["generation"], np.arange(6))
        np.testing.assert_array_equal(s[alg]["n"], np.full(6, m.shape[0]))


def test_pooling_runs_and_missing_generations(histories: dict[str, dict]) -> None:
    a = histories["mbeann"]
    b = histories["split-mbeann"]
    short = {k: v[b["generation"] < 3] for k, v in b.items()}
    s = curves.curve_stats({"mix": [a, short]}, "best")["mix"]
    np.testing.assert_array_equal(s["n"], [9, 9, 9, 4, 4, 4])
    np.testing.assert_allclose(s["mean"][3:], a["best"].reshape(4, 6)[:, 3:].mean(axis=0))
    final = curves.final_samples({"mix": [a, short]})["mix"]
    assert final.size == 9
    np.testing.assert_allclose(final[:4], a["best"].reshape(4, 6)[:, -1])
    np.testing.assert_allclose(final[4:], short["best"].reshape(5, 3)[:, -1])


def test_group_runs_from_directories(tmp_path: Path, histories: dict[str, dict]) -> None:
    dirs = []
    for alg in ("split-mbeann", "mbeann"):  # out of the paper's order on purpose
        d = tmp_path / alg
        d.mkdir()
        (d / "config.json").write_text(json.dumps({"task": "Hopper-v5", "algorithm": alg}))
        write_history(d / "history.csv", histories[alg])
        dirs.append(d)
    groups = curves.group_runs(dirs)
    assert list(groups) == ["mbeann", "split-mbeann"]
    np.testing.assert_allclose(groups["mbeann"][0]["best"], histories["mbeann"]["best"])
    assert load_run(dirs[0]).task == "Hopper-v5"


def test_plot_figures(tmp_path: Path, histories: dict[str, dict]) -> None:
    fig, axes = plt.subplots(1, 3)
    plot.plot_fitness(histories, ax=axes[0])
    assert len(axes[0].get_lines()) == 2
    assert sum(isinstance(c, PolyCollection) for c in axes[0].collections) == 2  # std bands
    np.testing.assert_allclose(
        axes[0].get_lines()[1].get_ydata(), histories["split-mbeann"]["best"].reshape(5, 6).mean(0)
    )
    plot.plot_topology(histories, "best_links", ax=axes[1])
    assert axes[1].get_ylabel() == "links of the best"
    plot.plot_final(histories, ax=axes[2])
    points = [c for c in axes[2].collections if not isinstance(c, PolyCollection)]
    assert [len(c.get_offsets()) for c in points] == [4, 5]
    np.testing.assert_allclose(
        np.sort(points[1].get_offsets()[:, 1]),
        np.sort(histories["split-mbeann"]["best"].reshape(5, 6)[:, -1]),
    )
    assert [t.get_text() for t in axes[2].get_xticklabels()] == ["MBEANN", "SPLIT-MBEANN"]
    summary = plot.plot_run_summary(histories, title="T")
    assert [ax.get_ylabel() for ax in summary.axes] == [
        "best fitness",
        "hidden nodes of the best",
        "links of the best",
        "final best fitness",
    ]
    plt.close(summary)
    path = plot.save_figure(fig, tmp_path / "sub" / "fig.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="column"):
        plot.plot_topology(histories, "best")
    with pytest.raises(ValueError, match="no column"):
        curves.curve_stats(histories, "nope")


def test_plot_reevaluation_places_every_champion() -> None:
    replays = {
        "mbeann": [
            {"fitness": 100.0, "gym_mean": 80.0},
            {"fitness": 120.0, "gym_mean": 40.0},
            {"fitness": None, "gym_mean": 10.0},  # in the box plot, not the scatter
        ],
        "split-mbeann": [{"fitness": 150.0, "gym_mean": 150.0}],
        "in-mbeann": [],  # no champion yet: left out
    }
    fig = plot.plot_reevaluation(replays, episodes=7, title="T")
    left, right = fig.axes
    scatter = [c for c in left.collections if len(c.get_offsets())]
    np.testing.assert_allclose(scatter[0].get_offsets(), [[100, 80], [120, 40]])
    np.testing.assert_allclose(scatter[1].get_offsets(), [[150, 150]])
    (diagonal,) = left.get_lines()
    np.testing.assert_allclose(diagonal.get_xdata(), [40, 150])
    np.testing.assert_allclose(diagonal.get_ydata(), [40, 150])
    assert left.get_ylabel() == right.get_ylabel() == "mean return over 7 episodes"
    points = [c for c in right.collections if len(c.get_offsets())]
    np.testing.assert_allclose(np.sort(points[0].get_offsets()[:, 1]), [10, 40, 80])
    assert [t.get_text() for t in right.get_xticklabels()] == ["MBEANN", "SPLIT-MBEANN"]
    plt.close(fig)
    with pytest.raises(ValueError, match="at least one"):
        plot.plot_reevaluation({"mbeann": []}, episodes=7)


@pytest.fixture(scope="module")
def grown() -> Genome:
    rng = np.random.default_rng(5)
    g = Genome.initial(6, 2, rng, std=0.5)
    cfg = MutationConfig(p_param=1.0, step_size=0.3, p_node=0.5, p_link=0.9)
    for _ in range(10):
        g = mutate(g, cfg, rng)
    assert g.n_hidden >= 3 and g.n_operons >= 3
    return g


def test_network_layout(grown: Genome) -> None:
    pos = network_plot.network_layout(grown)
    assert set(pos) == set(grown.node_id.tolist())
    xs = {r: [pos[int(n)][0] for n in grown.node_id[grown.node_role == r]] for r in (0, 1, 2)}
    assert set(xs[ROLE_INPUT]) == {0.0} and set(xs[ROLE_OUTPUT]) == {1.0}
    assert all(0.25 <= x <= 0.75 for x in xs[ROLE_HIDDEN])
    # Operons occupy disjoint vertical bands, in operon order from the top.
    hid = grown.node_role == ROLE_HIDDEN
    bands = []
    for o in np.unique(grown.node_operon[hid]):
        ys = [pos[int(n)][1] for n in grown.node_id[hid & (grown.node_operon == o)]]
        bands.append((min(ys), max(ys)))
    for (lo_a, _), (_, hi_b) in zip(bands, bands[1:], strict=False):
        assert hi_b < lo_a


def test_draw_network_patches(grown: Genome) -> None:
    ax = network_plot.draw_network(grown)
    self_loops = int(np.sum(grown.link_src == grown.link_dst))
    arrows = [p for p in ax.patches if isinstance(p, FancyArrowPatch)]
    circles = [p for p in ax.patches if isinstance(p, Circle)]
    assert len(arrows) == grown.n_links - self_loops
    assert len(circles) == self_loops
    # Width grows with |w|, color gives the sign.
    order = np.argsort(grown.link_id)
    w = grown.link_weight[order][grown.link_src[order] != grown.link_dst[order]]
    widths = np.array([a.get_linewidth() for a in arrows])
    aw = np.abs(grown.link_weight)
    scale = np.quantile(aw[aw > 0], 0.95)
    np.testing.assert_allclose(widths, 0.25 + 3.0 * np.minimum(np.abs(w) / scale, 1.0))
    reds = np.array([a.get_edgecolor()[0] > a.get_edgecolor()[2] for a in arrows])
    np.testing.assert_array_equal(reds[w != 0], (w > 0)[w != 0])
    # Delayed (recurrent) links are dashed and curved.
    roles = dict(zip(grown.node_id.tolist(), grown.node_role.tolist(), strict=True))
    src = grown.link_src[order][grown.link_src[order] != grown.link_dst[order]]
    dst = grown.link_dst[order][grown.link_src[order] != grown.link_dst[order]]
    delayed = np.array(
        [
            roles[int(d)] == ROLE_HIDDEN and roles[int(s)] != ROLE_INPUT
            for s, d in zip(src, dst, strict=True)
        ]
    )
    assert delayed.any()
    dashed = np.array([a.get_linestyle() not in ("-", "solid") for a in arrows])
    np.testing.assert_array_equal(dashed, delayed)
    # One node marker per node; hidden nodes colored by operon.
    assert len(ax.collections) == grown.n_nodes
    plt.close(ax.figure)
    # Small evolved weights: full width at the network's largest |w|, or at a fixed scale.
    small = grown.copy()
    small.link_weight = grown.link_weight * 0.05
    expected_default = np.minimum(np.abs(w) / scale, 1.0)  # the percentile scales too
    for weight_scale, expected in ((None, expected_default), (1.0, np.abs(w) * 0.05)):
        ax = network_plot.draw_network(small, weight_scale=weight_scale, legend=False)
        widths = [a.get_linewidth() for a in ax.patches if isinstance(a, FancyArrowPatch)]
        np.testing.assert_allclose(widths, 0.25 + 3.0 * expected)
        plt.close(ax.figure)
    with pytest.raises(ValueError, match="weight_scale"):
        network_plot.draw_network(small, weight_scale=0.0)


def test_draw_network_names_and_errors() -> None:
    g = Genome.initial(3, 2, np.random.default_rng(0))
    ax = network_plot.draw_network(
        g, input_names=["a", "b", "c"], output_names=["u", "v"], legend=False
    )
    texts = {t.get_text() for t in ax.texts}
    assert {"a", "b", "c", "u", "v"} <= texts
    assert "0 hidden, 6 links" in ax.get_title()
    plt.close(ax.figure)
    with pytest.raises(ValueError, match="input_names"):
        network_plot.draw_network(g, input_names=["a"])


def test_engine_history_object_and_nan_rows(tmp_path: Path) -> None:
    from mbeann_jax.runs.evolution import History

    rows = [
        {"generation": g, "trial": t, "seed": t, "best": float(g + t) if g != 1 else np.nan}
        for t in range(2)
        for g in range(3)
    ]
    s = curves.curve_stats({"split-mbeann": History(rows)}, "best")["split-mbeann"]
    np.testing.assert_array_equal(s["n"], [2, 0, 2])
    np.testing.assert_allclose(s["mean"][[0, 2]], [0.5, 2.5])
    assert np.isnan(s["mean"][1])
    # The same rows through a CSV file ("nan" and empty cells both read as NaN).
    path = tmp_path / "history.csv"
    path.write_text(
        "generation,trial,seed,best\n0,0,0,0.0\n1,0,0,nan\n2,0,0,2.0\n"
        "0,1,1,1.0\n1,1,1,\n2,1,1,3.0\n"
    )
    h = read_history(path)
    assert h["generation"].dtype == np.int64 and np.isnan(h["best"][[1, 4]]).all()
    np.testing.assert_allclose(curves.final_samples({"a": h})["a"], [2.0, 3.0])
    assert list(curves.curve_stats(h)) == ["run"]  # a single, unlabelled history
    assert list(curves.curve_stats(History(rows))) == ["run"]
    with pytest.raises(ValueError, match="run directories or RunData"):
        curves.group_runs([h])


def test_env_step_curves_follow_cumulative_steps() -> None:
    h = {
        "generation": np.array([0, 1, 2, 0, 1]),
        "trial": np.array([0, 0, 0, 1, 1]),
        "best": np.array([1.0, 3.0, 2.0, 5.0, 4.0]),
        "env_steps": np.array([10, 10, 10, 20, 20]),
    }
    c = curves.env_step_curves({"split-mbeann": h}, points=5)["split-mbeann"]
    # trial 0: 10, 20, 30 steps -> best so far 1, 3, 3; trial 1: 20, 40 steps -> 5, 5.
    np.testing.assert_array_equal(c["steps"], [0, 10, 20, 30, 40])
    np.testing.assert_array_equal(c["n"], [0, 1, 2, 2, 1])
    # The mean and std only where both trials have a value.
    np.testing.assert_allclose(c["mean"], [np.nan, np.nan, 4.0, 4.0, np.nan])
    np.testing.assert_allclose(c["std"], [np.nan, np.nan, 1.0, 1.0, np.nan])
    ax = plot.plot_fitness_by_env_steps({"split-mbeann": h})
    assert ax.get_xlabel() == "environment steps per trial"
    plt.close(ax.figure)
    with pytest.raises(ValueError, match="points must be >= 2"):
        curves.env_step_curves({"a": h}, points=1)
