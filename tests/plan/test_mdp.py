"""The collapsed MDP: factored value iteration against flat value iteration, and known optimal values."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ichain_cli.plan import mdp
from ichain_cli.plan.mdp import ChainMDP, collapse_chain, flat_value_iteration, q_values, solve_chain


def random_chain(rng: np.random.Generator, actions: int, sizes: list[int], sparse: bool = False) -> ChainMDP:
    T, R = [], []
    for i, size in enumerate(sizes):
        lead = actions if i == 0 else sizes[i - 1]
        t = rng.random((lead, size, size)) ** 3
        if sparse:  # most transitions impossible, one always possible
            t *= rng.random(t.shape) < 0.3
            t[..., 0] += 1e-3
        T.append(t / t.sum(axis=2, keepdims=True))
        R.append(rng.normal(size=(lead, size, size)))
    return ChainMDP(T=T, R=R)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), actions=st.integers(1, 3),
       sizes=st.lists(st.integers(1, 4), min_size=1, max_size=4), gamma=st.sampled_from([0.0, 0.5, 0.9, 0.95]),
       sparse=st.booleans())
def test_factored_value_iteration_agrees_with_the_flat_mdp(seed, actions, sizes, gamma, sparse):
    chain = random_chain(np.random.default_rng(seed), actions, sizes, sparse)
    V, policy = solve_chain(chain, gamma=gamma, tol=1e-9)
    P, R = collapse_chain(chain)
    assert P.shape == (actions, chain.joint_size, chain.joint_size)
    np.testing.assert_allclose(P.sum(axis=2), 1.0, atol=1e-12)
    flat_V, _ = flat_value_iteration(P, R, gamma, tol=1e-9)
    assert V.shape == tuple(sizes) and policy.shape == tuple(sizes)
    np.testing.assert_allclose(V.ravel(), flat_V, atol=1e-6)
    # the policy is greedy in the flat MDP too (ties allowed)
    flat_Q = (P * R).sum(axis=2) + gamma * P @ flat_V
    chosen = flat_Q[policy.ravel(), np.arange(chain.joint_size)]
    np.testing.assert_allclose(chosen, flat_Q.max(axis=0), atol=1e-6)


def test_one_backup_is_the_joint_expectation_by_hand():
    """Two levels of two states; one backup from V = 0 is the expected summed reward of one step."""
    T1 = np.array([[[1.0, 0.0], [0.0, 1.0]], [[0.0, 1.0], [1.0, 0.0]]])  # a=0 stay, a=1 flip
    T2 = np.array([[[0.5, 0.5], [0.5, 0.5]], [[1.0, 0.0], [0.0, 1.0]]])  # s1'=0 mixes s2, s1'=1 holds it
    R1 = np.zeros((2, 2, 2))
    R2 = np.zeros((2, 2, 2))
    R2[:, :, 1] = 1.0                                                   # reward 1 for s2' = 1
    chain = ChainMDP(T=[T1, T2], R=[R1, R2])
    Q = q_values(chain, np.zeros((2, 2)), gamma=0.9)
    # from (s1=0, s2=1): staying keeps s1'=0 -> s2' mixed -> 0.5; flipping makes s1'=1 -> s2 held at 1 -> 1
    assert Q[0, 0, 1] == pytest.approx(0.5) and Q[1, 0, 1] == pytest.approx(1.0)
    # from (s1=1, s2=0): staying holds s2=0 -> 0; flipping mixes -> 0.5
    assert Q[0, 1, 0] == pytest.approx(0.0) and Q[1, 1, 0] == pytest.approx(0.5)


def _forest(r1=4.0, r2=2.0, p=0.1):
    """pymdptoolbox's forest() (S=3): wait (0) or cut (1); rewards per state and action."""
    P = np.array([[[p, 1 - p, 0], [p, 0, 1 - p], [p, 0, 1 - p]], [[1, 0, 0], [1, 0, 0], [1, 0, 0]]], dtype=float)
    Rsa = np.array([[0, 0], [0, 1], [r1, r2]], dtype=float)
    R = np.repeat(Rsa.T[:, :, None], 3, axis=2)  # (A, S, S'): the state-action reward whatever s'
    return ChainMDP(T=[P], R=[R])


@pytest.mark.parametrize("gamma, values", [(0.96, (74.6496, 78.1056, 82.1056)), (0.9, (26.244, 29.484, 33.484))])
def test_known_optimal_values_of_a_one_level_chain(gamma, values):
    V, policy = solve_chain(_forest(), gamma=gamma, tol=1e-10)
    np.testing.assert_allclose(V, values, atol=1e-4)
    if gamma == 0.96:
        assert policy.tolist() == [0, 0, 0]


def test_grid_world_of_sutton_and_barto():
    """Fig. 3.5: 5x5, moves off the grid cost 1 and stay; A -> A' pays 10, B -> B' pays 5."""
    n, moves = 5, [(-1, 0), (1, 0), (0, -1), (0, 1)]
    T = np.zeros((4, n * n, n * n))
    R = np.zeros((4, n * n, n * n))
    for s in range(n * n):
        r, c = divmod(s, n)
        for a, (dr, dc) in enumerate(moves):
            if (r, c) == (0, 1):
                nxt, rew = (4, 1), 10.0
            elif (r, c) == (0, 3):
                nxt, rew = (2, 3), 5.0
            elif 0 <= r + dr < n and 0 <= c + dc < n:
                nxt, rew = (r + dr, c + dc), 0.0
            else:
                nxt, rew = (r, c), -1.0
            T[a, s, nxt[0] * n + nxt[1]] = 1.0
            R[a, s, :] = rew
    V, _ = solve_chain(ChainMDP(T=[T], R=[R]), gamma=0.9, tol=1e-8)
    np.testing.assert_allclose(V[:5], [22.0, 24.4, 22.0, 19.4, 17.5], atol=0.05)


def test_bad_chains_say_which_level():
    rng = np.random.default_rng(0)
    good = random_chain(rng, 2, [3, 2])
    with pytest.raises(ValueError, match="T2 has shape"):
        ChainMDP(T=[good.T[0], good.T[1][:2]], R=good.R)
    with pytest.raises(ValueError, match="T1: every row must be a distribution"):
        ChainMDP(T=[good.T[0] * 2, good.T[1]], R=good.R)
    with pytest.raises(ValueError, match="gamma"):
        solve_chain(good, gamma=1.0)


def test_sparse_levels_stay_sparse_and_give_the_dense_answer():
    import scipy.sparse as sp

    rng = np.random.default_rng(3)
    dense = random_chain(rng, 3, [4, 5, 3], sparse=True)
    as_sparse = ChainMDP(T=[[sp.csr_array(m) for m in t] for t in dense.T],
                         R=[[sp.csr_array(m) for m in r] if k == 1 else r for k, r in enumerate(dense.R)])
    assert all(sp.issparse(m) for m in as_sparse.T[1])
    V, policy = solve_chain(dense, gamma=0.9, tol=1e-10)
    Vs, policy_s = solve_chain(as_sparse, gamma=0.9, tol=1e-10)
    np.testing.assert_allclose(Vs, V, atol=1e-9)
    assert (policy_s == policy).all()
    P, R = collapse_chain(as_sparse)
    np.testing.assert_allclose(flat_value_iteration(P, R, 0.9, tol=1e-10)[0], V.ravel(), atol=1e-6)


@pytest.mark.slow
def test_a_sparse_level_too_big_to_hold_densely():
    """S = 2000 per level: dense, the second level alone would be 2000^3 floats (64 GB)."""
    import scipy.sparse as sp

    n, actions = 2000, 2

    def moves(k):  # from each state to a few neighbours (a random walk on a ring, biased by k)
        rows = np.repeat(np.arange(n), 3)
        cols = (rows + np.tile([-1, 0, 1], n) + k) % n
        return sp.csr_array((np.tile([0.2, 0.6, 0.2], n), (rows, cols)), shape=(n, n))

    T1 = [moves(0), moves(1)]                             # the robot: stay or step right
    T2 = [moves(p % 3 - 1) for p in range(n)]             # the second drifts as the first's next state says
    R1 = [sp.csr_array((n, n)) for _ in range(actions)]
    R2 = [sp.csr_array(([1.0], ([0], [0])), shape=(n, n)) for _ in range(n)]  # reward: the second stays at 0
    chain = ChainMDP(T=[T1, T2], R=[R1, R2])
    V, policy = solve_chain(chain, gamma=0.5, tol=1e-6)
    assert V.shape == (n, n) and policy.shape == (n, n)
    assert V[:, 0].min() > V[:, n // 2].max()  # next to the rewarded state is worth more than far away


def _sticky(rng: np.random.Generator, actions: int, sizes: list[int], stay: float) -> ChainMDP:
    """random_chain's levels, each keeping its state with probability `stay`: slow to forget its start."""
    chain = random_chain(rng, actions, sizes)
    return ChainMDP(T=[stay * np.eye(t.shape[1])[None] + (1 - stay) * t for t in chain.T], R=chain.R)


def _sup_norm_sweeps(P: np.ndarray, R: np.ndarray, gamma: float, tol: float) -> int:
    """Sweeps of plain value iteration stopping on gamma / (1 - gamma) |V_k - V_{k-1}| < tol."""
    V, expected = np.zeros(P.shape[1]), (P * R).sum(axis=2)
    for k in range(1, 100_000):
        new = (expected + gamma * P @ V).max(axis=0)
        change, V = np.abs(new - V).max(), new
        if gamma * change / (1 - gamma) < tol:
            return k
    raise AssertionError("no convergence")


@pytest.mark.parametrize("stay, at_most", [(0.0, 0.35), (0.9, 1.0)])
def test_the_span_bound_holds_and_stops_no_later_than_the_sup_norm_bound(stay, at_most):
    """MacQueen's bounds: the returned V is within tol of V* (the flat MDP solved to 1e-12), the bound that
    stopped is the first under tol (or the float64 sweep confirming a float32 one), and a chain that forgets its start stops in a third of the sweeps."""
    chain = _sticky(np.random.default_rng(5), 3, [4, 5, 3], stay)
    P, R = collapse_chain(chain)
    exact, _ = flat_value_iteration(P, R, 0.9, tol=1e-12)
    bounds: list[float] = []
    V, _ = solve_chain(chain, gamma=0.9, tol=1e-4, progress=lambda k, bound: bounds.append(bound))
    assert np.abs(V.ravel() - exact).max() < 1e-4
    assert bounds[-1] < 1e-4 and sum(b < 1e-4 for b in bounds[:-1]) <= 1   # a float32 sweep's, then confirmed
    assert len(bounds) <= at_most * _sup_norm_sweeps(P, R, 0.9, 1e-4)


def test_float32_sweeps_give_the_float64_answer_and_a_wrong_one_cannot_stop_the_solve(monkeypatch):
    chain = _sticky(np.random.default_rng(6), 3, [6, 5, 4], 0.9)
    P, R = collapse_chain(chain)
    exact, _ = flat_value_iteration(P, R, 0.9, tol=1e-12)
    used: list[str] = []
    real = mdp.q_values
    monkeypatch.setattr(mdp, "q_values", lambda *a, **k: used.append(np.dtype(k.get("dtype", np.float64)).name)
                        or real(*a, **k))
    V, policy = solve_chain(chain, gamma=0.9, tol=1e-9)
    assert np.abs(V.ravel() - exact).max() < 1e-9
    assert used.count("float32") > 3 * used.count("float64") and used[-1] == "float64"   # the stopping sweep
    # a float32 part off by 1e-3: its sweeps stop lowering the bound, float64 takes over, the answer holds
    noise = np.random.default_rng(7)
    wrong = lambda W: real(chain, W, 0.9, rewards=False, dtype=np.float32) + noise.normal(0, 1e-3, (3, 6, 5, 4))
    V2, _ = mdp._iterate(lambda V: real(chain, V, 0.9), chain.sizes, 0.9, 1e-9, 100_000, None, linear=wrong)
    assert np.abs(V2.ravel() - exact).max() < 1e-9


def test_greedy_is_max_and_first_argmax_over_actions():
    Q = np.array([[1.0, 2.0, 2.0], [1.0, 3.0, 2.0], [0.0, 3.0, 5.0]])
    best, choice = mdp._greedy(Q)
    assert best.tolist() == [1.0, 3.0, 5.0] and choice.tolist() == [0, 1, 2]
    assert (mdp._greedy(Q[:, ::-1])[1] == Q[:, ::-1].argmax(axis=0)).all()


@pytest.mark.parametrize("shape", [(1, 5, 7, 3000), (3000, 5, 7, 1), (3, 4, 7, 5), (1, 1, 7, 1)])
def test_sparse_products_on_all_cores_equal_the_dense_contraction(shape):
    """Split by leading index and, where one slice of u holds them, by columns: every piece written once."""
    import scipy.sparse as sp

    rng = np.random.default_rng(8)
    pre, lead, size, post = shape
    T = rng.random((lead, size, size)) * (rng.random((lead, size, size)) < 0.4)
    u = rng.random(shape)
    out = np.full(shape, np.nan)
    mdp._sparse_contract([sp.csr_array(m) for m in T], u, out)
    np.testing.assert_allclose(out, np.einsum("apks,pjk->apjs", u, T), atol=1e-12)
