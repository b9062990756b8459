"""GraphMDP (Sect. 4.2.1): factored value iteration against the flat MDP, chains as graphs, and classifiers."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ichain_cli.plan import mdp
from ichain_cli.plan.mdp import (
    ChainMDP,
    GraphEdge,
    GraphMDP,
    collapse_graph,
    flat_value_iteration,
    graph_q_values,
    solve_chain,
    solve_graph,
)


def _rows(rng: np.random.Generator, *shape: int) -> np.ndarray:
    t = rng.random(shape) ** 3 + 1e-6
    return t / t.sum(axis=-1, keepdims=True)


def random_graph(rng: np.random.Generator, actions: int, sizes: list[int], n_edges: int, hard: bool) -> GraphMDP:
    T = [_rows(rng, actions, sizes[0], sizes[0])] + [_rows(rng, s, s) for s in sizes[1:]]
    R = [rng.normal(size=t.shape) for t in T]
    edges = []
    for _ in range(n_edges):
        dst = int(rng.integers(1, len(sizes)))
        src = int(rng.choice([i for i in range(len(sizes)) if i != dst]))
        shape = (sizes[src], sizes[dst])
        alpha, delta = rng.random(shape), rng.random(shape)
        if hard:
            alpha, delta = alpha < 0.5, delta < 0.5
        edges.append(GraphEdge(src, dst, _rows(rng, *shape, sizes[dst]), rng.normal(size=(*shape, sizes[dst])),
                               alpha, delta))
    return GraphMDP(T=T, R=R, edges=edges)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), actions=st.integers(1, 3),
       sizes=st.lists(st.integers(1, 3), min_size=2, max_size=4), n_edges=st.integers(0, 3),
       gamma=st.sampled_from([0.0, 0.5, 0.9]), hard=st.booleans())
def test_factored_graph_value_iteration_agrees_with_the_flat_mdp(seed, actions, sizes, n_edges, gamma, hard):
    """Random graphs of 2-4 objects and up to 3 edges (cycles, several edges into one object, edges from
    later objects; hard and soft classifiers)."""
    graph = random_graph(np.random.default_rng(seed), actions, sizes, n_edges, hard)
    V, policy = solve_graph(graph, gamma=gamma, tol=1e-9)
    assert V.shape == (*sizes, *(2,) * n_edges) == policy.shape
    P, R = collapse_graph(graph)
    np.testing.assert_allclose(P.sum(axis=2), 1.0, atol=1e-12)
    flat_V, _ = flat_value_iteration(P, R, gamma, tol=1e-9)
    np.testing.assert_allclose(V.ravel(), flat_V, atol=1e-6)
    flat_Q = (P * R).sum(axis=2) + gamma * P @ flat_V
    chosen = flat_Q[policy.ravel(), np.arange(graph.joint_size)]
    np.testing.assert_allclose(chosen, flat_Q.max(axis=0), atol=1e-6)


def test_a_chain_is_a_graph_of_always_active_edges():
    """With activate = 1, deactivate = 0 and the bits on, the graph's values are the chain's."""
    rng = np.random.default_rng(3)
    sizes, actions = [3, 4, 2], 2
    chain_T = [_rows(rng, actions, 3, 3), _rows(rng, 3, 4, 4), _rows(rng, 4, 2, 2)]
    chain_R = [rng.normal(size=t.shape) for t in chain_T]
    V_chain, pol_chain = solve_chain(ChainMDP(T=chain_T, R=chain_R), gamma=0.9, tol=1e-10)
    passive = [_rows(rng, s, s) for s in sizes[1:]]   # never used: the edges are always on
    edges = [GraphEdge(i, i + 1, chain_T[i + 1], chain_R[i + 1], np.ones((sizes[i], sizes[i + 1])),
                       np.zeros((sizes[i], sizes[i + 1]))) for i in range(2)]
    graph = GraphMDP(T=[chain_T[0], *passive], R=[chain_R[0], *(rng.normal(size=p.shape) for p in passive)],
                     edges=edges)
    V, policy = solve_graph(graph, gamma=0.9, tol=1e-10)
    np.testing.assert_allclose(V[..., 1, 1], V_chain, atol=1e-8)
    assert (policy[..., 1, 1] == pol_chain).all()


def test_the_classifiers_gate_the_active_transition():
    """A hand (2 cells) and a switch (off/on). The edge activates only when the hand is at cell 1 and the
    switch off; active, the switch turns on; passive, it holds. Reward 1 per step with the switch on."""
    T0 = np.array([np.eye(2)[[0, 0]], np.eye(2)[[1, 1]]])       # action a moves the hand to cell a
    R0 = np.zeros((2, 2, 2))
    passive, passive_R = np.eye(2), np.zeros((2, 2))
    passive_R[:, 1] = 1.0
    on = np.array([[0.0, 1.0], [0.0, 1.0]])[None].repeat(2, 0)  # active: the switch goes on whatever it was
    alpha = np.array([[0.0, 0.0], [1.0, 0.0]])                   # hand at 1, switch off -> active next step
    delta = np.ones((2, 2))                                      # one active step, then off again
    graph = GraphMDP(T=[T0, passive], R=[R0, passive_R],
                     edges=[GraphEdge(0, 1, on, passive_R[None].repeat(2, 0), alpha, delta)])
    Q = graph_q_values(graph, np.zeros(graph.sizes), gamma=0.9)
    # from hand 1, switch off, edge inactive: the bit goes on (alpha), the switch turns on: reward 1
    assert Q[0, 1, 0, 0] == pytest.approx(1.0) and Q[1, 1, 0, 0] == pytest.approx(1.0)
    # from hand 0: alpha says no, the switch stays off (passive): reward 0 whatever the action
    assert Q[:, 0, 0, 0].tolist() == [0.0, 0.0]
    V, policy = solve_graph(graph, gamma=0.9, tol=1e-10)
    assert V[0, 0, 0] == pytest.approx(0.9 / (1 - 0.9))          # one step to reach cell 1, then on forever
    assert policy[0, 0, 0] == 1


def test_bad_tables_are_refused_with_their_name():
    rng = np.random.default_rng(0)
    g = random_graph(rng, 2, [2, 2], 1, True)
    with pytest.raises(ValueError, match="edge 0 activate"):
        GraphMDP(T=g.T, R=g.R, edges=[GraphEdge(0, 1, g.edges[0].T, g.edges[0].R, np.ones((3, 2)), np.zeros((2, 2)))])
    with pytest.raises(ValueError, match="into the robot"):
        GraphMDP(T=g.T, R=g.R, edges=[GraphEdge(1, 0, g.edges[0].T, g.edges[0].R, np.ones((2, 2)), np.zeros((2, 2)))])


def _banded(rng: np.random.Generator, lead: int, size: int, band: int) -> np.ndarray:
    """Rows with their mass within `band` cells of the diagonal: exact zeros elsewhere, as a learned model's
    Gaussian noise over a grid gives."""
    t = rng.random((lead, size, size)) + 0.1
    near = np.abs(np.subtract.outer(np.arange(size), np.arange(size))) <= band
    t = t * near
    return t / t.sum(axis=-1, keepdims=True)


def sparse_graph(rng: np.random.Generator, sizes: list[int], edges: list[tuple[int, int]], given_sparse: bool,
                 actions: int = 3) -> GraphMDP:
    """A graph whose tables are banded (so multiplied as scipy.sparse), given dense or as scipy.sparse."""
    def table(t: np.ndarray, one: bool):
        if not given_sparse:
            return t[0] if one else t
        return sp.csr_array(t[0]) if one else [sp.csr_array(m) for m in t]
    T = [table(_banded(rng, actions, sizes[0], 0), False)] + [table(_banded(rng, 1, s, 1), True) for s in sizes[1:]]
    R = [rng.normal(size=(actions, sizes[0], sizes[0]))] + [rng.normal(size=(s, s)) for s in sizes[1:]]
    graph_edges = [GraphEdge(src, dst, table(_banded(rng, sizes[src], sizes[dst], 1), False),
                             rng.normal(size=(sizes[src], sizes[dst], sizes[dst])),
                             rng.random((sizes[src], sizes[dst])), rng.random((sizes[src], sizes[dst])))
                   for src, dst in edges]
    return GraphMDP(T=T, R=R, edges=graph_edges, landing=rng.normal(size=tuple(sizes)))


@pytest.mark.parametrize("given_sparse", [False, True])
def test_sparse_tables_give_the_flat_mdps_backup(given_sparse, monkeypatch):
    """Banded tables stay sparse in the backups (given as scipy.sparse, or dense with few non-zeros), and
    every kind of contraction — passive, an edge from the object just before, from an earlier object (its
    axis moved next to the successor's and back), from a later one — gives the flat MDP's Q, in float64 to
    1e-10 and in float32 (the linear part only, as `_iterate`'s fast sweeps use it) to float32's rounding."""
    monkeypatch.setattr(mdp, "SPARSE_SHARE", 0.8)     # tables small enough for the flat MDP are not a quarter zeros
    rng = np.random.default_rng(7)
    graph = sparse_graph(rng, [3, 3, 3, 3], [(0, 2), (1, 2), (3, 1)], given_sparse)
    assert all(not isinstance(op, np.ndarray) for op in graph.levels())      # every table banded: all sparse
    P, R = collapse_graph(graph)
    V = rng.normal(size=graph.sizes)
    flat = ((P * R).sum(axis=2) + 0.9 * P @ V.ravel()).reshape(graph.actions, *graph.sizes)
    np.testing.assert_allclose(graph_q_values(graph, V, 0.9), flat, atol=1e-10)
    linear = graph_q_values(graph, V.astype(np.float32), 0.9, rewards=False, dtype=np.float32)
    assert linear.dtype == np.float32
    np.testing.assert_allclose(linear, (0.9 * P @ V.ravel()).reshape(linear.shape), atol=1e-5)
    V_star, policy = solve_graph(graph, gamma=0.9, tol=1e-9)
    flat_V, _ = flat_value_iteration(P, R, 0.9, tol=1e-10)
    np.testing.assert_allclose(V_star.ravel(), flat_V, atol=1e-8)
