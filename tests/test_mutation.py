"""MBEANN mutations: invariants, reproducibility, statistics and (near-)neutrality."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reference_network import GAIN, ReferenceNetwork, reference_step

from mbeann_jax.bridge.phenotype import transform
from mbeann_jax.genomes.genome import ROLE_HIDDEN, ROLE_INPUT, ROLE_OUTPUT, Genome
from mbeann_jax.genomes.link_pairs import (
    allowed_pairs,
    free_pairs,
    n_allowed_pairs,
    nth_pair,
    operon_hidden,
)
from mbeann_jax.genomes.mutation import (
    MutationConfig,
    add_link,
    add_node,
    mutate,
    mutate_parameters,
    mutate_population,
)

GROW = MutationConfig(p_node=0.05, p_link=0.5, step_size=0.3)
STRUCTURE = ("node_id", "node_role", "node_operon", "link_id", "link_src", "link_dst")


def sigmoid(z):
    return 1.0 / (1.0 + np.exp(-z))


def grown(seed: int = 0, n: int = 120, n_in: int = 5, n_out: int = 3, config=GROW) -> Genome:
    rng = np.random.default_rng(seed)
    g = Genome.initial(n_in, n_out, rng)
    for _ in range(n):
        g = mutate(g, config, rng)
    return g


def allowed_by_rules(g: Genome, s: int, d: int) -> int | None:
    """The operon of an allowed link s -> d by docs/algorithm.md's rules, or None if forbidden."""
    rs, rd = int(g.node_role[s]), int(g.node_role[d])
    os_, od = int(g.node_operon[s]), int(g.node_operon[d])
    if rd == ROLE_INPUT:
        return None
    if rs == ROLE_OUTPUT and rd == ROLE_OUTPUT:
        return 0 if s == d else None
    if rs == ROLE_HIDDEN and rd == ROLE_HIDDEN:
        return os_ if os_ == od else None
    if rs == ROLE_HIDDEN:
        return os_
    if rd == ROLE_HIDDEN:
        return od
    return 0  # input -> output


def check_invariants(g: Genome) -> None:
    """Independent (loop-based) check of the genome invariants; does not call validate()."""
    n_io = g.n_inputs + g.n_outputs
    ids = g.node_id.tolist()
    assert ids == list(range(len(ids))) and g.next_node_id == len(ids)
    lids = g.link_id.tolist()
    assert len(set(lids)) == len(lids) and lids == sorted(lids)
    assert all(0 <= i < g.next_link_id for i in lids)
    pairs = list(zip(g.link_src.tolist(), g.link_dst.tolist(), strict=True))
    assert len(set(pairs)) == len(pairs), "duplicate link"
    for (s, d), op in zip(pairs, g.link_operon.tolist(), strict=True):
        assert 0 <= s < len(ids) and 0 <= d < len(ids), "dangling"
        assert allowed_by_rules(g, s, d) == op, f"link {s}->{d} in operon {op}"
    for i in ids:
        hidden = i >= n_io
        assert g.node_role[i] == (ROLE_HIDDEN if hidden else ROLE_INPUT if i < g.n_inputs else 2)
        assert (g.node_operon[i] >= 1) if hidden else (g.node_operon[i] == 0)
    assert set(g.node_operon[n_io:].tolist()) == set(range(1, g.next_operon_id))
    assert np.abs(g.link_weight).max(initial=0) <= 1.0
    assert np.abs(g.node_bias).max() <= 1.0


def structure(g: Genome) -> tuple:
    return tuple(getattr(g, k).tolist() for k in STRUCTURE) + (g.link_operon.tolist(),)


# ---------------------------------------------------------------- config


def test_config_validation():
    MutationConfig()
    for kwargs, msg in [
        ({"p_param": 1.5}, "p_param must be a probability"),
        ({"p_node": -0.1}, "p_node must be a probability"),
        ({"p_link": "x"}, "p_link must be a probability"),
        ({"step_size": -1.0}, "step_size must be >= 0"),
        ({"probability_mode": "genome"}, "probability_mode must be 'operon' or 'network'"),
        ({"step_mode": "sa_two"}, "step_mode must be 'fixed' or 'sa_one'"),
        ({"sa_min": 0.2}, "0 < sa_min <= sa_max"),
        ({"weight_bounds": (1.0, -1.0)}, "weight_bounds must be"),
        ({"bias_bounds": (-1.0, 0.2)}, "must contain the new-node bias 0.5"),
        ({"weight_bounds": (-0.5, 0.5)}, "must contain 0 and 1"),
    ]:
        with pytest.raises(ValueError, match=msg):
            MutationConfig(**kwargs)
    with pytest.raises(AttributeError):
        MutationConfig().p_node = 0.5  # frozen


# ---------------------------------------------------------------- invariants (hypothesis)

OPS = st.sampled_from(["mutate", "params", "node", "link", "split_param"])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    n_in=st.integers(1, 4),
    n_out=st.integers(1, 3),
    ops=st.lists(OPS, min_size=1, max_size=40),
    p_node=st.sampled_from([0.0, 0.1, 0.5, 1.0]),
    p_link=st.sampled_from([0.0, 0.3, 1.0]),
    p_param=st.sampled_from([0.0, 0.5, 1.0]),
    mode=st.sampled_from(["operon", "network"]),
    step_mode=st.sampled_from(["fixed", "sa_one"]),
)
def test_invariants_hold_after_any_mutations(
    seed, n_in, n_out, ops, p_node, p_link, p_param, mode, step_mode
):
    cfg = MutationConfig(
        p_param=p_param,
        step_size=0.5,
        p_node=p_node,
        p_link=p_link,
        probability_mode=mode,
        step_mode=step_mode,
    )
    rng = np.random.default_rng(seed)
    g = Genome.initial(n_in, n_out, rng)
    for op in ops:
        before = g.copy()
        n_ops = g.n_operons
        if op == "mutate":
            g = mutate(g, cfg, rng)
        elif op == "params":
            g = mutate_parameters(g, cfg, rng)
        elif op == "node":
            g = add_node(g, cfg, rng)
        elif op == "link":
            g = add_link(g, cfg, rng)
        else:
            g = mutate(g, cfg, rng, topology=False)
        assert before.equals(before.copy())  # sanity
        g.validate()
        check_invariants(g)
        assert g.n_operons <= n_ops + 1, "at most one new operon per call"
        assert g.n_nodes >= before.n_nodes and g.next_link_id >= before.next_link_id
        if op in ("params", "split_param"):
            assert structure(g) == structure(before)


def test_allowed_pairs_match_the_rules():
    for seed in range(3):
        g = grown(seed, 150)
        assert g.n_operons >= 3
        every = {(s, d) for s in range(g.n_nodes) for d in range(g.n_nodes)}
        for op in range(g.n_operons):
            src, dst = allowed_pairs(g, op)
            pairs = list(zip(src.tolist(), dst.tolist(), strict=True))
            assert len(set(pairs)) == len(pairs)
            expected = {(s, d) for s, d in every if allowed_by_rules(g, s, d) == op}
            assert set(pairs) == expected
            hidden = operon_hidden(g, op)
            n_allowed = n_allowed_pairs(g.n_inputs, g.n_outputs, hidden.shape[0])
            assert n_allowed == len(pairs)
            # The scalar pair numbering agrees with the vector one.
            assert [
                nth_pair(k, g.n_inputs, g.n_outputs, hidden.tolist()) for k in range(n_allowed)
            ] == pairs
            # The enumerated free pairs are exactly the allowed, unlinked pairs.
            linked = set(zip(g.link_src.tolist(), g.link_dst.tolist(), strict=True))
            keys = g.link_src * g.next_node_id + g.link_dst
            src, dst = free_pairs(g, op, hidden, g.next_node_id, keys)
            free = list(zip(src.tolist(), dst.tolist(), strict=True))
            assert set(free) == expected - linked and len(free) == len(set(free))
            assert free == [pq for pq in pairs if pq not in linked]  # in pair-number order
    with pytest.raises(ValueError, match="operon 99 does not exist"):
        allowed_pairs(g, 99)


# ---------------------------------------------------------------- reproducibility


def test_same_seed_same_genomes_and_batch_equals_loop():
    def evolve(seed):
        rng = np.random.default_rng(seed)
        pop = [Genome.initial(4, 2, rng) for _ in range(6)]
        for _ in range(30):
            pop = mutate_population(pop, GROW, rng, [True, False] * 3)
        return pop

    a, b = evolve(3), evolve(3)
    assert all(x.equals(y) for x, y in zip(a, b, strict=True))
    assert not all(x.equals(y) for x, y in zip(a, evolve(4), strict=True))
    parents = a
    r1, r2 = np.random.default_rng(11), np.random.default_rng(11)
    batch = mutate_population(parents, GROW, r1, [True, False, True, True, False, False])
    loop = [mutate(g, GROW, r2, t) for g, t in zip(parents, [1, 0, 1, 1, 0, 0], strict=True)]
    assert all(x.equals(y) for x, y in zip(batch, loop, strict=True))
    with pytest.raises(ValueError, match="topology mask has 2 entries for 6 genomes"):
        mutate_population(parents, GROW, r1, [True, False])


def test_parent_is_never_modified():
    g = grown(1, 80)
    keep = g.copy()
    rng = np.random.default_rng(0)
    cfg = MutationConfig(p_node=1.0, p_link=1.0, step_size=0.5, step_mode="sa_one")
    for fn in (mutate, mutate_parameters, add_node, add_link):
        child = fn(g, cfg, rng)
        assert g.equals(keep)
        assert not child.equals(g)
        for name in ("link_weight", "node_bias", "link_src", "node_id"):
            assert not np.shares_memory(getattr(child, name), getattr(g, name))


def test_split_group_never_changes_topology():
    g = grown(2, 100)
    rng = np.random.default_rng(5)
    cfg = MutationConfig(p_node=1.0, p_link=1.0)
    c = g
    for _ in range(50):
        c = mutate(c, cfg, rng, topology=False)
    assert structure(c) == structure(g)
    assert (c.next_node_id, c.next_link_id, c.next_operon_id) == (
        g.next_node_id,
        g.next_link_id,
        g.next_operon_id,
    )
    assert not np.array_equal(c.link_weight, g.link_weight)


# ---------------------------------------------------------------- parameter mutation


def test_parameter_mutation_statistics():
    rng = np.random.default_rng(0)
    gs = [Genome.initial(17, 6, rng) for _ in range(20)]
    cfg = MutationConfig(step_size=0.01)
    kids = [mutate_parameters(g, cfg, rng) for g in gs]
    dw = np.concatenate([k.link_weight - g.link_weight for g, k in zip(gs, kids, strict=True)])
    db = np.concatenate([k.node_bias - g.node_bias for g, k in zip(gs, kids, strict=True)])
    assert (db.reshape(20, 23)[:, :17] == 0).all(), "inputs have no bias"
    d = np.concatenate([dw, db.reshape(20, 23)[:, 17:].ravel()]) / 0.01
    assert (d != 0).all(), "p_param = 1 mutates every parameter"
    assert abs(d.mean()) < 0.07 and abs(d.std() - 1.0) < 0.05
    # p_param = 0.3: about 30 % of the parameters move.
    cfg = MutationConfig(p_param=0.3)
    kids = [mutate_parameters(g, cfg, rng) for g in gs]
    moved = np.concatenate([k.link_weight != g.link_weight for g, k in zip(gs, kids, strict=True)])
    assert abs(moved.mean() - 0.3) < 0.03
    # p_param = 0: nothing moves.
    k = mutate_parameters(gs[0], MutationConfig(p_param=0.0), rng)
    assert k.equals(gs[0])


def test_parameter_clipping():
    g = Genome.initial(17, 6, np.random.default_rng(0))
    g.link_weight[:] = 0.999
    g.node_bias[17:] = -0.999
    k = mutate_parameters(g, MutationConfig(step_size=0.5), np.random.default_rng(1))
    assert k.link_weight.max() == 1.0 and k.link_weight.min() >= -1.0
    assert k.node_bias.min() == -1.0 and k.node_bias.max() <= 1.0
    assert 0.3 < (k.link_weight == 1.0).mean() < 0.7
    k = mutate_parameters(
        g, MutationConfig(step_size=0.5, weight_bounds=(-2.0, 2.0)), np.random.default_rng(1)
    )
    assert k.link_weight.max() > 1.0


def test_sa_one_step_size():
    cfg = MutationConfig(step_mode="sa_one")
    g = grown(0, 60)
    tau = 1.0 / math.sqrt(g.next_link_id + g.next_node_id - g.n_inputs)
    rng = np.random.default_rng(0)
    z, ratio = [], []
    for _ in range(400):
        k = mutate_parameters(g, cfg, rng)
        z.append(math.log(k.step_size / g.step_size) / tau)
        # Parameters move with the NEW step size (updated first); measure away from the bounds.
        inner = np.abs(g.link_weight) < 0.5
        ratio.append(np.std((k.link_weight - g.link_weight)[inner]) / k.step_size)
    z = np.array(z)
    assert abs(z.mean()) < 0.15 and abs(z.std() - 1.0) < 0.1
    assert abs(np.mean(ratio) - 1.0) < 0.05
    # The step size stays in [0.001, 0.1] whatever happens.
    c = g
    for _ in range(300):
        c = mutate(c, MutationConfig(step_mode="sa_one", p_node=0.0, p_link=0.0), rng)
        assert 0.001 <= c.step_size <= 0.1
    hi = MutationConfig(step_mode="sa_one", sa_min=0.09, sa_max=0.1)
    assert mutate_parameters(g, hi, rng).step_size >= 0.09
    # The fixed step mode leaves the genome's step size alone.
    assert mutate(g, MutationConfig(), rng).step_size == g.step_size


# ---------------------------------------------------------------- probabilities


def test_network_probability_mode():
    op = MutationConfig(p_node=0.03, p_link=0.3)
    net = MutationConfig(p_node=0.03, p_link=0.3, probability_mode="network")
    assert op.node_probability(7) == 0.03 and op.link_probability(7) == 0.3
    assert net.node_probability(1) == pytest.approx(0.03) and net.link_probability(
        1
    ) == pytest.approx(0.3)
    assert net.node_probability(5) == 0.01  # floored: 1 - 0.97 ** 0.2 = 0.0061
    assert net.link_probability(5) == 0.1  # floored: 1 - 0.7 ** 0.2 = 0.069
    net9 = MutationConfig(p_node=0.5, p_link=0.9, probability_mode="network")
    assert net9.node_probability(4) == pytest.approx(1 - 0.5**0.25)
    assert net9.link_probability(5) == pytest.approx(1 - 0.1**0.2)
    # Empirically: the chance that a given operon (one with free pairs) gets a new link.
    g = grown(4, 100)
    n_ops = g.n_operons
    assert n_ops >= 3
    counts = np.bincount(g.link_operon, minlength=n_ops)
    free = [
        n_allowed_pairs(g.n_inputs, g.n_outputs, operon_hidden(g, op).shape[0]) - counts[op]
        for op in range(n_ops)
    ]
    target = int(np.argmax(free))
    assert free[target] > 0
    for cfg, p in ((net9, net9.link_probability(n_ops)), (MutationConfig(p_link=0.3), 0.3)):
        rng = np.random.default_rng(1)
        hits = 0
        n = 3000
        for _ in range(n):
            k = add_link(g, cfg, rng)
            hits += int((k.link_operon[g.n_links :] == target).any())
        assert abs(hits / n - p) < 4 * math.sqrt(p * (1 - p) / n)


# ---------------------------------------------------------------- add-node


def test_add_node_on_the_initial_genome():
    g = Genome.initial(17, 6, np.random.default_rng(0))
    k = add_node(g, MutationConfig(p_node=1.0), np.random.default_rng(3))
    assert (k.n_hidden, k.n_operons, k.n_links) == (1, 2, 103)
    new = 23
    assert k.node_role[new] == ROLE_HIDDEN and k.node_operon[new] == 1 and k.node_bias[new] == 0.5
    removed = sorted(set(g.link_id.tolist()) - set(k.link_id.tolist()))
    assert len(removed) == 1
    r = removed[0]
    s, d, w = int(g.link_src[r]), int(g.link_dst[r]), float(g.link_weight[r])
    # New ids in pyMBEANN's order: new -> target (old weight), then source -> new (weight 1).
    assert k.link_id[-2:].tolist() == [102, 103]
    assert (k.link_src[-2], k.link_dst[-2], k.link_weight[-2]) == (new, d, w)
    assert (k.link_src[-1], k.link_dst[-1], k.link_weight[-1]) == (s, new, 1.0)
    assert k.link_operon[-2:].tolist() == [1, 1]
    assert (k.next_node_id, k.next_link_id, k.next_operon_id) == (24, 104, 2)


def test_add_node_in_every_operon_makes_one_new_operon():
    g = grown(6, 150)
    n_ops = g.n_operons
    k = add_node(g, MutationConfig(p_node=1.0), np.random.default_rng(0))
    new = np.arange(g.n_nodes, k.n_nodes)
    assert new.size == n_ops, "every operon has links, so every operon is split once"
    assert k.n_operons == n_ops + 1
    # The node created in operon 0 founds the new operon; the others join their operon.
    assert sorted(k.node_operon[new].tolist()) == list(range(1, n_ops + 1))
    k.validate()


def test_add_node_continues_past_operons_without_links():
    """pyMBEANN stops at the first link-less operon ("break"); we continue (docs/algorithm.md)."""
    g = Genome.initial(1, 1, np.random.default_rng(0))
    cfg = MutationConfig(p_node=1.0)
    g = add_node(g, cfg, np.random.default_rng(0))
    assert (g.link_operon == 0).sum() == 0 and g.n_operons == 2
    k = add_node(g, cfg, np.random.default_rng(1))
    assert k.n_hidden == 2 and k.n_operons == 2 and k.node_operon[-1] == 1


def test_add_node_is_only_nearly_neutral():
    """Splitting w: s -> d changes d's pre-activation by w * (sigmoid(g (y - 0.5)) - y).

    y is the source value that the old link carried. For y in [0, 1] this is at most
    sigmoid(-g / 2) = 0.0899 |w| (at y = 0 and y = 1), 0.0172 |w| for y in [0.25, 0.75];
    outside [0, 1] (an input carrying an observation) it grows without bound (|y| - ...).
    """
    ys = np.linspace(0.0, 1.0, 10001)
    err = np.abs(sigmoid(GAIN * (ys - 0.5)) - ys)
    assert err.max() == pytest.approx(sigmoid(-GAIN / 2), abs=1e-12)
    assert 0.0898 < err.max() < 0.0900 and err[0] == pytest.approx(err.max(), abs=1e-15)
    assert err[(ys >= 0.25) & (ys <= 0.75)].max() < 0.0173
    assert abs(sigmoid(GAIN * (3.0 - 0.5)) - 3.0) > 2.0  # an input at 3: error 2 |w|

    # Genomes with operon 0 only (input->output links and output self-loops), so that a
    # p_node = 1 add-node makes exactly one split; then compare pre-activations one step on.
    rng = np.random.default_rng(0)
    links_cfg = MutationConfig(p_node=0.0, p_link=1.0, step_size=0.5)
    seen_sources = set()
    for trial in range(40):
        g = Genome.initial(3, 2, rng)
        for _ in range(4):
            g = mutate(g, links_cfg, rng)
        k = add_node(g, MutationConfig(p_node=1.0), rng)
        (r,) = np.flatnonzero(~np.isin(g.link_id, k.link_id))
        s, d, w = int(g.link_src[r]), int(g.link_dst[r]), float(g.link_weight[r])
        seen_sources.add(int(g.node_role[s]))
        prev = {i: float(v) for i, v in enumerate(rng.uniform(0, 1, g.n_nodes))}
        x = rng.uniform(0, 1, 3) if trial % 2 else rng.normal(0, 2, 3)
        _, _, pre_g = reference_step(g, prev, x)
        prev_k = dict(prev)
        prev_k[k.n_nodes - 1] = 0.0
        _, _, pre_k = reference_step(k, prev_k, x)
        y = float(x[s]) if s < 3 else prev[s]  # input: current value; output: previous value
        change = pre_k[d] - pre_g[d]
        assert change == pytest.approx(w * (sigmoid(GAIN * (y - 0.5)) - y), abs=1e-12)
        if 0.0 <= y <= 1.0:
            assert abs(change) <= 0.0899 * abs(w) + 1e-12
        for node in pre_g:
            if node != d:
                assert pre_k[node] == pytest.approx(pre_g[node], abs=1e-12)
    assert seen_sources == {ROLE_INPUT, ROLE_OUTPUT}


# ---------------------------------------------------------------- add-link


def test_add_link_is_exactly_neutral():
    rng = np.random.default_rng(0)
    xs = rng.normal(0.0, 1.5, (30, 5))
    for seed in range(3):
        g = grown(seed, 100)
        k = add_link(g, MutationConfig(p_link=1.0), np.random.default_rng(seed))
        assert k.n_links > g.n_links and (k.link_weight[g.n_links :] == 0.0).all()
        np.testing.assert_array_equal(
            ReferenceNetwork(k).rollout(xs), ReferenceNetwork(g).rollout(xs)
        )
        # And in float32 through the compiled arrays: same weights matrix exactly.
        np.testing.assert_array_equal(transform([k], 64).weights, transform([g], 64).weights)


def test_add_link_skips_full_operons():
    g = Genome.initial(2, 2, np.random.default_rng(0))
    cfg = MutationConfig(p_link=1.0)
    g = add_link(add_link(g, cfg, np.random.default_rng(0)), cfg, np.random.default_rng(1))
    assert g.n_links == 6  # 4 input->output + 2 output self-loops: operon 0 is full
    k = add_link(g, cfg, np.random.default_rng(2))
    assert k.equals(g)


def _pick_counts(g: Genome, cfg: MutationConfig, n: int, operon: int) -> dict[tuple, int]:
    """How often add-link picked each pair of ``operon`` in ``n`` calls."""
    rng = np.random.default_rng(123)
    counts: dict[tuple[int, int], int] = {}
    for _ in range(n):
        k = add_link(g, cfg, rng)
        (new,) = np.flatnonzero(k.link_operon[g.n_links :] == operon) + g.n_links
        pair = (int(k.link_src[new]), int(k.link_dst[new]))
        counts[pair] = counts.get(pair, 0) + 1
    return counts


def test_add_link_is_uniform_over_free_pairs():
    cfg = MutationConfig(p_link=1.0)
    # Enumeration path (< 1/8 free): operon 0 of the initial genome, only 6 self-loops free.
    g = Genome.initial(17, 6, np.random.default_rng(0))
    counts = _pick_counts(g, cfg, 1800, 0)
    assert set(counts) == {(o, o) for o in range(17, 23)}
    chi2 = sum((c - 300) ** 2 / 300 for c in counts.values())
    assert chi2 < 20.5  # 5 dof, p = 0.001
    # Rejection path: a hidden operon with 5 of its 7 allowed pairs free.
    g = Genome.initial(2, 2, np.random.default_rng(0))
    g = add_node(g, MutationConfig(p_node=1.0), np.random.default_rng(0))
    src, dst = allowed_pairs(g, 1)
    linked = set(zip(g.link_src.tolist(), g.link_dst.tolist(), strict=True))
    free = set(zip(src.tolist(), dst.tolist(), strict=True)) - linked
    assert len(src) == 7 and len(free) == 5
    counts = _pick_counts(g, cfg, 2000, 1)
    assert set(counts) == free
    chi2 = sum((c - 400) ** 2 / 400 for c in counts.values())
    assert chi2 < 18.5  # 4 dof, p = 0.001


# ---------------------------------------------------------------- real observations


def _halfcheetah_observations(steps: int) -> np.ndarray:
    import gymnasium

    env = gymnasium.make("HalfCheetah-v5")
    obs, _ = env.reset(seed=0)
    env.action_space.seed(0)
    out = [obs]
    for _ in range(steps - 1):
        obs, *_ = env.step(env.action_space.sample())
        out.append(obs)
    env.close()
    return np.asarray(out, np.float64)


def _dense_rollout(genome: Genome, xs: np.ndarray) -> np.ndarray:
    """float64 two-phase rollout through the compiled arrays (fast stand-in for the reference)."""
    pop = transform([genome], capacity=genome.n_nodes)
    w = pop.weights[0].astype(np.float64)
    w[:] = 0.0
    w[genome.link_dst, genome.link_src] = genome.link_weight
    b = genome.node_bias
    n_in, n_io = genome.n_inputs, genome.n_inputs + genome.n_outputs
    v = np.zeros(genome.n_nodes)
    ys = []
    for x in xs:
        v[:n_in] = x
        v[n_io:] = sigmoid(GAIN * (w[n_io:] @ v - b[n_io:]))
        v[n_in:n_io] = sigmoid(GAIN * (w[n_in:n_io] @ v - b[n_in:n_io]))
        ys.append(v[n_in:n_io].copy())
    return np.asarray(ys)


def measure_add_node_output_change(
    n_genomes: int = 20, steps: int = 200, generations: int = 100, seed: int = 0
) -> dict[str, dict[str, float]]:
    """Output change max_o |y'_o - y_o| per step caused by one paper-setting add-node event.

    Genomes are grown by ``generations`` paper mutations (p_node 0.03, p_link 0.3, s = 0.01);
    each is then mutated by add-node (p_node 0.03 per operon) until a split happens, and both
    networks are run on the observations of a random-action HalfCheetah-v5 episode, raw and
    normalized (``clip((obs - mean) / std, -5, 5)`` with the episode's own statistics).

    Returns:
      For "raw" and "normalized": mean, median, p95 and max over steps (and genomes) of the
      step's largest output change (actions change by twice as much).
    """
    obs = _halfcheetah_observations(steps)
    norm = np.clip((obs - obs.mean(0)) / np.maximum(obs.std(0), 0.1), -5.0, 5.0)
    rng = np.random.default_rng(seed)
    paper = MutationConfig()
    diffs: dict[str, list[np.ndarray]] = {"raw": [], "normalized": []}
    for _ in range(n_genomes):
        g = grown(int(rng.integers(1 << 30)), generations, 17, 6, paper)
        while True:
            k = add_node(g, paper, rng)
            if k.n_nodes > g.n_nodes:
                break
        for name, xs in (("raw", obs), ("normalized", norm)):
            dy = np.abs(_dense_rollout(k, xs) - _dense_rollout(g, xs))
            diffs[name].append(dy.max(axis=1))  # the largest output change of each step
    out = {}
    for name, d in diffs.items():
        d = np.concatenate(d)
        out[name] = {
            "mean": float(d.mean()),
            "median": float(np.median(d)),
            "p95": float(np.quantile(d, 0.95)),
            "max": float(d.max()),
        }
    return out


def test_add_node_output_change_on_halfcheetah_observations():
    """Typical output change of one add-node event on real observations (printed with -s)."""
    g = grown(0, 40, 17, 6)
    xs = np.random.default_rng(0).normal(size=(20, 17))
    np.testing.assert_allclose(_dense_rollout(g, xs), ReferenceNetwork(g).rollout(xs), atol=1e-12)
    stats = measure_add_node_output_change(n_genomes=6, steps=100, generations=60)
    print("add-node |dy| on HalfCheetah-v5 observations:", stats)
    for name in ("raw", "normalized"):
        assert 0.0 < stats[name]["median"] <= stats[name]["p95"] <= stats[name]["max"] <= 1.0
    # Mostly small on normalized inputs, but not zero: add-node is not neutral.
    assert stats["normalized"]["median"] < 0.05 < stats["raw"]["max"]
