"""The collapsed MDP of an interaction chain (paper Sect. 3.2.1): factored value iteration, and the flat MDP.

Public API (README, "The collapsed MDP"):

    chain = ChainMDP(T=[T1, ..., Tn], R=[R1, ..., Rn])
    # T1, R1: shape (A, S1, S1)            level 1: the robot's action a, s1 -> s1'
    # Ti, Ri: shape (S_{i-1}, S_i, S_i)    level i >= 2: the predecessor's NEXT state s_{i-1}', s_i -> s_i'
    V, policy = solve_chain(chain, gamma=0.95, tol=1e-8)   # both shaped (S1, ..., Sn)
    P, R = collapse_chain(chain)   # (A, S*, S*), S* = S1 * ... * Sn in C order

The joint transition is T1[a, s1, s1'] * prod_i Ti[s_{i-1}', s_i, s_i'] and the joint reward the
sum of the levels' rewards (Eq. 3 of the paper, with the timing convention of DESIGN.md §3).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

Level = np.ndarray | list[sp.csr_array]  # dense (lead, S, S), or one sparse S x S matrix per leading index


@dataclass
class ChainMDP:
    """A chain of MDPs, level by level (paper Fig. 2): `T[0]` is driven by the robot's action, each
    later level by its predecessor's next state. Rewards have the shapes of their transitions.

    A level may be sparse: a sequence of scipy.sparse S x S matrices, one per leading index (action,
    or the predecessor's next state), with its reward in the same form or dense. It stays sparse:
    backups multiply by it matrix by matrix, and only its expected reward per row is kept dense.
    """

    T: list[Level]
    R: list[Level]
    sizes: tuple[int, ...] = field(init=False)
    actions: int = field(init=False)
    expected: list[np.ndarray] = field(init=False, repr=False)   # per level, sum over s' of T * R: (lead, S)

    def __post_init__(self) -> None:
        if not self.T or len(self.T) != len(self.R):
            raise ValueError(f"need one reward per level: {len(self.T)} transitions, {len(self.R)} rewards")
        self.T = [_level(t) for t in self.T]
        self.R = [_level(r) for r in self.R]
        self.actions = len(self.T[0])
        self.sizes = tuple(int(t[0].shape[0]) for t in self.T)
        self.expected = []
        for i, (t, r) in enumerate(zip(self.T, self.R)):
            lead = self.actions if i == 0 else self.sizes[i - 1]
            want = (lead, self.sizes[i], self.sizes[i])
            for name, x in ((f"T{i + 1}", t), (f"R{i + 1}", r)):
                if _shape(x) != want:
                    raise ValueError(f"{name} has shape {_shape(x)}, expected {want}")
            if isinstance(t, np.ndarray):
                ok = np.allclose(t.sum(axis=2), 1.0, atol=1e-9) and not (t < 0).any()
            else:
                ok = all(np.allclose(m.sum(axis=1), 1.0, atol=1e-9) and not (m.data < 0).any() for m in t)
            if not ok:
                raise ValueError(f"T{i + 1}: every row must be a distribution over its last axis")
            if isinstance(t, np.ndarray) and isinstance(r, np.ndarray):
                self.expected.append((t * r).sum(axis=2))
            else:
                self.expected.append(np.stack([np.asarray(tm.multiply(r[p]).sum(axis=1)).ravel()
                                               for p, tm in enumerate(t)]))

    @property
    def joint_size(self) -> int:
        return int(np.prod(self.sizes))


def _level(x: Level | Sequence[object]) -> Level:
    if isinstance(x, np.ndarray) or not (len(x) and sp.issparse(x[0])):
        return np.asarray(x, dtype=np.float64)
    return [sp.csr_array(m, dtype=np.float64) for m in x]


def _shape(x: Level) -> tuple[int, ...]:
    if isinstance(x, np.ndarray):
        return x.shape
    shapes = {m.shape for m in x}
    return (len(x), *next(iter(shapes))) if len(shapes) == 1 else (len(x), -1, -1)


def _dense(x: Level) -> np.ndarray:
    return x if isinstance(x, np.ndarray) else np.stack([m.toarray() for m in x])


def _contract(T: Level, u: np.ndarray) -> np.ndarray:
    """sum_k T[p, j, k] u[a, p, k, s] -> (a, p, j, s): the level's next state replaced by its state."""
    if isinstance(T, np.ndarray):
        return np.einsum("apks,pjk->apjs", u, T, optimize=True)
    pre, lead, size, post = u.shape
    out = np.empty((pre, lead, T[0].shape[0], post))
    for p, m in enumerate(T):  # one sparse product per leading index
        block = u[:, p].transpose(1, 0, 2).reshape(size, pre * post)
        out[:, p] = (m @ block).reshape(-1, pre, post).transpose(1, 0, 2)
    return out


def q_values(chain: ChainMDP, V: np.ndarray, gamma: float) -> np.ndarray:
    """Q(a, s1, ..., sn) by one factored Bellman backup: contract the levels from the top down to the
    robot, one at a time (Fig. 2), never building the joint transition; memory ~ A x S*.

    U starts as gamma V(s1', ..., sn'); contracting level i replaces its next state s_i' by its state
    s_i, adding the level's expected reward on the way (its rows sum to 1, so the expectation of
    a reward added inside a later sum is unchanged).
    """
    sizes = chain.sizes
    n = len(sizes)
    U = gamma * np.asarray(V, dtype=np.float64).reshape(sizes)
    for i in range(n - 1, 0, -1):
        pre = int(np.prod(sizes[: i - 1]))
        post = int(np.prod(sizes[i + 1:]))
        u = U.reshape(pre, sizes[i - 1], sizes[i], post)            # axes: s'_<i-1, s'_{i-1}, s'_i, s_>i
        out = _contract(chain.T[i], u) + chain.expected[i][None, :, :, None]
        U = out.reshape(sizes)                                      # s'_i is now s_i
    u = U.reshape(1, 1, sizes[0], -1)                               # the robot's level: lead axis = action
    Q = _contract(chain.T[0], np.broadcast_to(u, (1, chain.actions, sizes[0], u.shape[3])))[0]
    Q = Q + chain.expected[0][:, :, None]
    return Q.reshape((chain.actions, *sizes))


def solve_chain(chain: ChainMDP, gamma: float = 0.95, tol: float = 1e-8, max_iter: int = 100_000,
                progress: Callable[[int, float], None] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Value iteration by factored backups (`q_values`). Stops when the value change bounds the error:
    |V_k - V*| <= gamma / (1 - gamma) |V_k - V_{k-1}| < tol (a true bound, not a policy criterion).
    Returns V and the greedy policy, both shaped (S1, ..., Sn)."""
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1), got {gamma}")
    V = np.zeros(chain.sizes)
    for k in range(1, max_iter + 1):
        Q = q_values(chain, V, gamma)
        new = Q.max(axis=0)
        change = float(np.abs(new - V).max())
        V = new
        if progress is not None:
            progress(k, change)
        if change == 0.0 or gamma * change / (1.0 - gamma) < tol:
            break
    Q = q_values(chain, V, gamma)
    return Q.max(axis=0), Q.argmax(axis=0)


def collapse_chain(chain: ChainMDP) -> tuple[np.ndarray, np.ndarray]:
    """The flat MDP: P[a, s, s'] and R[a, s, s'] over joint states in C order. Size A x S*^2: for
    checking against other solvers on small chains, not for solving large ones."""
    P, R = _dense(chain.T[0]), _dense(chain.R[0])              # axes (a, s1, s1')
    for T, Ri in zip(chain.T[1:], chain.R[1:]):  # the last axis so far is s'_{i-1}, which drives level i
        P = P[..., None, None] * _dense(T)                      # (..., s'_{i-1}, s_i, s'_i)
        R = R[..., None, None] + _dense(Ri)
    n = len(chain.sizes)
    order = [0] + [1 + 2 * k for k in range(n)] + [2 + 2 * k for k in range(n)]  # a, s_1..s_n, s'_1..s'_n
    S = chain.joint_size
    return (np.ascontiguousarray(P.transpose(order)).reshape(chain.actions, S, S),
            np.ascontiguousarray(R.transpose(order)).reshape(chain.actions, S, S))


def flat_value_iteration(P: np.ndarray, R: np.ndarray, gamma: float, tol: float = 1e-8,
                         max_iter: int = 100_000) -> tuple[np.ndarray, np.ndarray]:
    """Plain dense value iteration on a flat MDP (P, R shaped (A, S, S)), with the same stopping bound."""
    V = np.zeros(P.shape[1])
    expected = (P * R).sum(axis=2)
    for _ in range(max_iter):
        Q = expected + gamma * P @ V
        new = Q.max(axis=0)
        change = float(np.abs(new - V).max())
        V = new
        if change == 0.0 or gamma * change / (1.0 - gamma) < tol:
            break
    Q = expected + gamma * P @ V
    return Q.max(axis=0), Q.argmax(axis=0)
