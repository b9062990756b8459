"""The collapsed MDP of an interaction chain (paper Sect. 3.2.1): factored value iteration, and the flat MDP.

Public API (README, "The collapsed MDP"):

    chain = ChainMDP(T=[T1, ..., Tn], R=[R1, ..., Rn])
    # T1, R1: shape (A, S1, S1)            level 1: the robot's action a, s1 -> s1'
    # Ti, Ri: shape (S_{i-1}, S_i, S_i)    level i >= 2: the predecessor's NEXT state s_{i-1}', s_i -> s_i'
    V, policy = solve_chain(chain, gamma=0.95, tol=1e-8)   # both shaped (S1, ..., Sn)
    P, R = collapse_chain(chain)   # (A, S*, S*), S* = S1 * ... * Sn in C order

The joint transition is T1[a, s1, s1'] * prod_i Ti[s_{i-1}', s_i, s_i'] and the joint reward the
sum of the levels' rewards (Eq. 3 of the paper, with the timing convention of docs/log-format.md).
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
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
    _cast: dict[type, list[Level]] = field(init=False, repr=False, default_factory=dict)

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
            _check_level(f"T{i + 1}", t, r, (lead, self.sizes[i], self.sizes[i]), reward=f"R{i + 1}")
            self.expected.append(_expected(t, r))

    @property
    def joint_size(self) -> int:
        return int(np.prod(self.sizes))

    def levels(self, dtype: type = np.float64) -> list[Level]:
        """The transitions in `dtype` (float64 as given; other types made once and kept)."""
        return _in_dtype(self.T, dtype, self._cast)


def _in_dtype(levels: list[Level], dtype: type, cache: dict[type, list[Level]]) -> list[Level]:
    """`levels` in `dtype`: as they are for float64; in another type made once and kept in `cache`."""
    if dtype is np.float64:
        return levels
    if dtype not in cache:
        cache[dtype] = [t.astype(dtype) if isinstance(t, np.ndarray) else [m.astype(dtype) for m in t] for t in levels]
    return cache[dtype]


def _level(x: Level | Sequence[object]) -> Level:
    if isinstance(x, np.ndarray) or not (len(x) and sp.issparse(x[0])):
        return np.asarray(x, dtype=np.float64)
    return [sp.csr_array(m, dtype=np.float64) for m in x]


def _shape(x: Level) -> tuple[int, ...]:
    if isinstance(x, np.ndarray):
        return x.shape
    shapes = {m.shape for m in x}
    return (len(x), *next(iter(shapes))) if len(shapes) == 1 else (len(x), -1, -1)


def _check_level(name: str, t: Level, r: Level, want: tuple[int, ...], reward: str | None = None) -> None:
    """A level's transition and reward have shape `want` and every row of the transition is a distribution."""
    for label, x in ((name, t), (reward or f"{name}'s reward", r)):
        if _shape(x) != want:
            raise ValueError(f"{label} has shape {_shape(x)}, expected {want}")
    if isinstance(t, np.ndarray):
        ok = np.allclose(t.sum(axis=2), 1.0, atol=1e-9) and not (t < 0).any()
    else:
        ok = all(np.allclose(m.sum(axis=1), 1.0, atol=1e-9) and not (m.data < 0).any() for m in t)
    if not ok:
        raise ValueError(f"{name}: every row must be a distribution over its last axis")


def _expected(t: Level, r: Level) -> np.ndarray:
    """sum over s' of T * R, per leading index and state: (lead, S)."""
    if isinstance(t, np.ndarray) and isinstance(r, np.ndarray):
        return (t * r).sum(axis=2)
    return np.stack([np.asarray(sp.csr_array(tm).multiply(r[p]).sum(axis=1)).ravel() for p, tm in enumerate(t)])


def _dense(x: Level) -> np.ndarray:
    return x if isinstance(x, np.ndarray) else np.stack([m.toarray() for m in x])


def _contract(T: Level, u: np.ndarray, out: np.ndarray) -> None:
    """out[a, p, j, s] = sum_k T[p, j, k] u[a, p, k, s]: the level's next state replaced by its state.
    A dense level is contracted without transposing an operand or the result in memory (strided
    passes over 10^7 states cost more than the products): with nothing before it (a = 1: the robot's
    level, the one above it) T[p] @ u[0, p] batched through BLAS; with nothing after it (s = 1: the
    top level) u[:, p] @ T[p]^T written into the result's own layout; with one table T[0] @ u[a] batched;
    otherwise einsum. A sparse
    level: one sparse product per leading index (`_sparse_contract`)."""
    pre, lead, size, post = u.shape
    if not isinstance(T, np.ndarray):
        _sparse_contract(T, u, out)
    elif pre == 1:
        np.matmul(T, u[0], out=out[0])
    elif post == 1:
        np.matmul(u[..., 0].transpose(1, 0, 2), T.transpose(0, 2, 1), out=out[..., 0].transpose(1, 0, 2))
    elif lead == 1:                       # one table (a graph's passive dynamics): T @ u[a] batched over a
        np.matmul(T[0], u[:, 0], out=out[:, 0])
    else:
        np.einsum("apks,pjk->apjs", u, T, out=out, optimize=True)


@functools.cache
def _workers() -> ThreadPoolExecutor:
    return ThreadPoolExecutor(max_workers=len(os.sched_getaffinity(0)), thread_name_prefix="ichain-mdp")


def _sparse_contract(T: list[sp.csr_array], u: np.ndarray, out: np.ndarray) -> None:
    """The sparse form of `_contract`: one scipy.sparse product per leading index p, T[p] @ u[:, p] with
    u's other axes as columns. scipy runs a product on one core and releases the GIL, so the products —
    split by columns where there are fewer of them than cores — run on all cores at once, each writing
    its own slice of the result."""
    pre, lead, size, post = u.shape
    threads = _workers()._max_workers
    columns = pre * post
    # a few jobs per core, for balance; pieces of columns only where they are one slice of u (pre or post is 1)
    pieces = max(1, min(-(-4 * threads // lead), columns // 1024)) if pre == 1 or post == 1 else 1
    cuts = np.linspace(0, columns, pieces + 1).astype(int)

    def product(job: tuple[int, int]) -> None:
        p, piece = job
        lo, hi = cuts[piece], cuts[piece + 1]
        if pre == 1:                      # columns are the states after the level
            out[0, p, :, lo:hi] = T[p] @ u[0, p, :, lo:hi]
        elif post == 1:                   # columns are the states before it
            out[lo:hi, p, :, 0] = (T[p] @ u[lo:hi, p, :, 0].T).T
        else:                             # u[:, p] as (size, pre * post) columns
            block = u[:, p].transpose(1, 0, 2).reshape(size, columns)
            out[:, p] = (T[p] @ block).reshape(-1, pre, post).transpose(1, 0, 2)
    jobs = [(p, piece) for p in range(lead) for piece in range(pieces)]
    shares = [jobs[i::threads] for i in range(min(threads, len(jobs)))]   # one share per core: a task each costs ~50 us
    def run(share: list[tuple[int, int]]) -> None:
        for job in share:
            product(job)
    if len(shares) == 1:
        run(shares[0])
    else:
        list(_workers().map(run, shares))


class _Pool:
    """Arrays reused from sweep to sweep, by shape and dtype. At 10^7 states every fresh array is fresh
    memory from the system (glibc maps blocks over 32 MiB anew each time), and faulting its pages in
    cost a quarter of the solve in a measured run. `take` an array, `give` it back when nothing uses it."""

    def __init__(self) -> None:
        self._free: dict[tuple[tuple[int, ...], str], list[np.ndarray]] = {}

    def take(self, shape: tuple[int, ...], dtype: type = np.float64) -> np.ndarray:
        stack = self._free.get((tuple(shape), np.dtype(dtype).str))
        return stack.pop() if stack else np.empty(shape, dtype)

    def give(self, *arrays: np.ndarray | None) -> None:
        for x in arrays:
            if x is not None:
                stack = self._free.setdefault((x.shape, x.dtype.str), [])
                if len(stack) < 4:          # more than a sweep ever holds at once: a caller not taking them back
                    stack.append(x)


def q_values(chain: ChainMDP, V: np.ndarray, gamma: float, rewards: bool = True,
             dtype: type = np.float64, pool: _Pool | None = None) -> np.ndarray:
    """Q(a, s1, ..., sn) by one factored Bellman backup: contract the levels from the top down to the
    robot, one at a time (Fig. 2), never building the joint transition; memory ~ A x S*.

    U starts as gamma V(s1', ..., sn'); contracting level i replaces its next state s_i' by its state
    s_i, adding the level's expected reward on the way (its rows sum to 1, so the expectation of
    a reward added inside a later sum is unchanged). With rewards=False only the linear part,
    gamma P_a V, in `dtype` (float32 for `_iterate`'s fast sweeps). Working arrays come from `pool`
    and go back to it; the result is the caller's (give it back when done).
    """
    pool = pool or _Pool()
    sizes = chain.sizes
    n = len(sizes)
    levels = chain.levels(dtype)
    U = pool.take(sizes, dtype)
    np.multiply(np.asarray(V).reshape(sizes), gamma, out=U)
    for i in range(n - 1, 0, -1):
        shape = (int(np.prod(sizes[: i - 1])), sizes[i - 1], sizes[i], int(np.prod(sizes[i + 1:])))
        out = pool.take(sizes, dtype)
        o = out.reshape(shape)
        _contract(levels[i], U.reshape(shape), o)                   # axes: s'_<i-1, s'_{i-1}, s'_i, s_>i
        if rewards:
            o += chain.expected[i][None, :, :, None]                # in place: a fresh array costs more
        pool.give(U)
        U = out                                                     # s'_i is now s_i
    Q = pool.take((chain.actions, *sizes), dtype)
    flat = Q.reshape(chain.actions, sizes[0], -1)
    _robot(levels[0], U, chain.actions, flat)
    pool.give(U)
    if rewards:
        flat += chain.expected[0][:, :, None]
    return Q


def _robot(level: Level, U: np.ndarray, actions: int, flat: np.ndarray) -> None:
    """flat[a, s, rest] = sum_k T[a, s, k] U[k, rest]: the robot's level for every action at once — one
    BLAS product when dense, one sparse product per action (lead axis = action) when sparse."""
    size = flat.shape[1]
    if isinstance(level, np.ndarray):
        np.matmul(level.reshape(-1, size), U.reshape(size, -1), out=flat.reshape(-1, flat.shape[2]))
    else:
        u = U.reshape(1, 1, size, -1)
        _contract(level, np.broadcast_to(u, (1, actions, size, u.shape[3])), flat[None])


def solve_chain(chain: ChainMDP, gamma: float = 0.95, tol: float = 1e-8, max_iter: int = 100_000,
                progress: Callable[[int, float], None] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Value iteration by factored backups (`q_values`). Stops when the error is bounded by `tol`:
    |V - V*| < tol in every state (MacQueen's bounds, `_iterate`: a true bound, not a policy criterion).
    Returns V and the greedy policy, both shaped (S1, ..., Sn)."""
    pool = _Pool()
    return _iterate(lambda V: q_values(chain, V, gamma, pool=pool), chain.sizes, gamma, tol, max_iter, progress,
                    linear=lambda W: q_values(chain, W, gamma, rewards=False, dtype=np.float32, pool=pool),
                    pool=pool)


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
    """Plain dense value iteration on a flat MDP (P, R shaped (A, S, S)): a reference for checks, stopping on
    the plain sup-norm bound gamma / (1 - gamma) |V_k - V_{k-1}| < tol, independent of `_iterate`."""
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


# --- Interaction graphs (paper Sect. 4.2.1) ---------------------------------------------------------

SPARSE_SHARE = 0.25         # a dense table with at most this share of non-zero entries is multiplied as scipy.sparse
FACTOR_CACHE_BYTES = 1 << 30   # the bits' probabilities (`_bit_factor`) are kept between sweeps up to this size


@dataclass
class GraphEdge:
    """An edge src -> dst of an interaction graph with its tabular models (Sect. 4): the active
    transition T_ij[s_src, s_dst, s_dst'] (dense, or one scipy.sparse S_dst x S_dst matrix per source
    state) and its reward in either form, and the classifiers over (s_src, s_dst):
    `activate[s_src, s_dst]` the probability that an inactive edge is active at the next step
    (alpha_ij; booleans for a hard classifier), `deactivate[s_src, s_dst]` that an active one is not
    (delta_ij). An always-active edge is activate = 1, deactivate = 0."""

    src: int
    dst: int
    T: Level
    R: Level
    activate: np.ndarray
    deactivate: np.ndarray


@dataclass
class GraphMDP:
    """An interaction graph as a tabular MDP (paper Sect. 4.2.1). Object 0 is the robot:
    `T[0]`, `R[0]` shaped (A, S0, S0) (or one sparse matrix per action), driven by the action. Object
    j >= 1: `T[j]`, `R[j]` its passive dynamics T'_j shaped (S_j, S_j) (dense or one sparse matrix),
    what it does when no edge into it is active.

    The joint state is (s_0, ..., s_{n-1}, I_1, ..., I_E), one activation bit per edge in edge
    order, in C order (`sizes` = (S0, ..., S_{n-1}, 2, ..., 2)). One step from (s, I) under a:
    the bits move first, each by its classifiers on the current states (docs/log-format.md: the label at
    t+1 says whether the edge drove t -> t+1) — Q_ij of the paper, 0 for a bit the classifiers do
    not allow; then the objects move in index order, each by T_true: its passive dynamics if none
    of its edges is active at t+1, else its active edges' transitions one after another in edge
    order. An edge from a lower-numbered object is driven by that object's NEXT state (the timing
    convention of chains), one from a higher-numbered object by its current state (it has not moved
    yet this step) — so cycles such as cup -> tank -> cup are allowed. The reward is the sum of
    the rewards of the transitions taken, plus `landing[s']` where given: a reward of the joint next
    state of all objects (shaped `objects`), for goals that are a conjunction over several objects
    (the tank hot AND the button let go), which no sum of per-object rewards expresses. With at most
    one active edge per object this is the paper's T_* = prod T_true_ij Q_ij.

    Tables given dense with few non-zero entries (at most SPARSE_SHARE: a learned model's Gaussian noise
    over a grid is exactly zero a few widths away) are multiplied as scipy.sparse in backups; their
    values are the same.
    """

    T: list[Level]
    R: list[Level]
    edges: list[GraphEdge]
    landing: np.ndarray | None = None
    objects: tuple[int, ...] = field(init=False)
    actions: int = field(init=False)
    expected: list[np.ndarray] = field(init=False, repr=False)       # per object: (A, S0) or (S_j,)
    edge_expected: list[np.ndarray] = field(init=False, repr=False)  # per edge: (S_src, S_dst)
    _ops: list[Level] = field(init=False, repr=False)   # the robot's, each object's passive, each edge's: (lead, S, S)
    _cast: dict[type, list[Level]] = field(init=False, repr=False, default_factory=dict)
    _factors: dict[str, np.ndarray] = field(init=False, repr=False, default_factory=dict)

    def __post_init__(self) -> None:
        if not self.T or len(self.T) != len(self.R):
            raise ValueError(f"need one reward per object: {len(self.T)} transitions, {len(self.R)} rewards")
        self.T = [_level(t) if j == 0 else _matrix(t) for j, t in enumerate(self.T)]
        self.R = [_level(r) if j == 0 else _matrix(r) for j, r in enumerate(self.R)]
        self.actions = len(self.T[0])
        self.objects = tuple(int(_shape(_as_level(t))[-1]) for t in self.T)
        ops, rewards = [_as_level(t) for t in self.T], [_as_level(r) for r in self.R]
        for j, (t, r) in enumerate(zip(ops, rewards)):
            lead = self.actions if j == 0 else 1
            _check_level(f"T{j}", t, r, (lead, self.objects[j], self.objects[j]))
        n = len(self.objects)
        for k, e in enumerate(self.edges):
            if not (0 <= e.src < n and 1 <= e.dst < n) or e.src == e.dst:
                raise ValueError(f"edge {k}: {e.src} -> {e.dst} must join two objects of 0..{n - 1}, "
                                 "not into the robot (0) nor onto itself")
            e.T, e.R = _level(e.T), _level(e.R)
            _check_level(f"edge {k} T", e.T, e.R, (self.objects[e.src], self.objects[e.dst], self.objects[e.dst]))
            ops.append(e.T)
            rewards.append(e.R)
            for name in ("activate", "deactivate"):
                x = np.asarray(getattr(e, name), dtype=np.float64)
                if x.shape != (self.objects[e.src], self.objects[e.dst]) or (x < 0).any() or (x > 1).any():
                    raise ValueError(f"edge {k} {name}: shape {x.shape}, expected "
                                     f"{(self.objects[e.src], self.objects[e.dst])} with values in [0, 1]")
                setattr(e, name, x)
        if self.landing is not None:
            self.landing = np.asarray(self.landing, dtype=np.float64)
            if self.landing.shape != self.objects:
                raise ValueError(f"landing has shape {self.landing.shape}, expected the objects' {self.objects}")
        means = [_expected(t, r) for t, r in zip(ops, rewards)]
        self.expected = [means[0]] + [m[0] for m in means[1:n]]
        self.edge_expected = means[n:]
        self._ops = [_sparsified(t) for t in ops]

    @property
    def sizes(self) -> tuple[int, ...]:
        return self.objects + (2,) * len(self.edges)

    @property
    def joint_size(self) -> int:
        return int(np.prod(self.sizes))

    def active_edges(self, bits: Sequence[int], obj: int) -> list[int]:
        """The edges into `obj` that are active under `bits`, in edge order."""
        return [k for k, e in enumerate(self.edges) if e.dst == obj and bits[k]]

    def levels(self, dtype: type = np.float64) -> list[Level]:
        """The backups' tables in `dtype` (the robot's, each object's passive, each edge's; float32 made once)."""
        return _in_dtype(self._ops, dtype, self._cast)

    def steps(self, bits: tuple[int, ...]) -> list[tuple[int, int, int | None, np.ndarray]]:
        """The contractions of one backup under next bits `bits`, in order: (object, its table's index in
        `levels`, the axis of the table's leading index — the edge's source — or None for passive dynamics,
        the expected reward laid along the objects' axes). Objects from the last down to the robot's
        successor; an object's active edges from the last applied to the first."""
        n = len(self.objects)
        out: list[tuple[int, int, int | None, np.ndarray]] = []
        for j in range(n - 1, 0, -1):
            active = self.active_edges(bits, j)
            if not active:
                out.append((j, j, None, _along(self.expected[j], j, n)))
            out += [(j, n + k, self.edges[k].src, _along2(self.edge_expected[k], self.edges[k].src, j, n))
                    for k in reversed(active)]
        return out

    def bit_factors(self, dtype: type = np.float64) -> np.ndarray:
        """`_bit_factor` of every next-bit pattern I' (C order), stacked: (2^E, S0, ..., S_{n-1}, 2^E) over
        (I', s, I), in `dtype`; kept between calls while it fits in FACTOR_CACHE_BYTES."""
        key = np.dtype(dtype).str
        got = self._factors.get(key)
        if got is None:
            B = 2 ** len(self.edges)
            got = np.empty((B, *self.objects, B), dtype)
            for i, bits in enumerate(np.ndindex(*(2,) * len(self.edges))):
                got[i] = _bit_factor(self, bits).reshape(*self.objects, B)
            if got.nbytes <= FACTOR_CACHE_BYTES:
                self._factors[key] = got
        return got

    def dense(self) -> GraphMDP:
        """The same graph with every table dense (for `collapse_graph`'s state-by-state walk)."""
        def plain(x: Level | sp.csr_array) -> np.ndarray:
            return x.toarray() if sp.issparse(x) else _dense(x)
        return GraphMDP(T=[plain(t) for t in self.T], R=[plain(r) for r in self.R],
                        edges=[GraphEdge(e.src, e.dst, _dense(e.T), _dense(e.R), e.activate, e.deactivate)
                               for e in self.edges], landing=self.landing)


def _matrix(x: object) -> np.ndarray | sp.csr_array:
    """An object's passive table: one S x S matrix, dense or scipy.sparse."""
    return sp.csr_array(x, dtype=np.float64) if sp.issparse(x) else np.asarray(x, dtype=np.float64)


def _as_level(x: Level | sp.csr_array) -> Level:
    """A table as a level (lead, S, S): an S x S matrix gets a leading axis of one."""
    if sp.issparse(x):
        return [x]
    return x[None] if isinstance(x, np.ndarray) and x.ndim == 2 else x


def _sparsified(t: Level) -> Level:
    """A dense level with at most SPARSE_SHARE of its entries non-zero as one csr matrix per leading index."""
    if isinstance(t, np.ndarray) and t.size and np.count_nonzero(t) <= SPARSE_SHARE * t.size:
        return [sp.csr_array(m) for m in t]
    return t


def _along(x: np.ndarray, axis: int, n: int) -> np.ndarray:
    shape = [1] * n
    shape[axis] = len(x)
    return x.reshape(shape)


def _along2(x: np.ndarray, a: int, b: int, n: int) -> np.ndarray:
    """x[s_a, s_b] laid along axes a and b of an n-axis array."""
    if a > b:
        x, a, b = x.T, b, a
    shape = [1] * n
    shape[a], shape[b] = x.shape
    return x.reshape(shape)


def _apply(op: Level, U: np.ndarray, obj: int, lead: int | None, pool: _Pool) -> np.ndarray:
    """U with axis `obj` (a next state k) contracted by op[p, m, k] into the state m, p the index on axis
    `lead` (None: a table of its own, p = 0). Through `_contract` (BLAS, or threaded sparse products)
    where the lead's axis is just before obj's; otherwise the lead's axis is moved there and back. The
    result comes from `pool`; U goes back to it."""
    sizes = U.shape
    if lead is None or lead == obj - 1:
        first = obj if lead is None else lead
        shape = (int(np.prod(sizes[:first])), 1 if lead is None else sizes[lead], sizes[obj], int(np.prod(sizes[obj + 1:])))
        out = pool.take(sizes, U.dtype)
        _contract(op, U.reshape(shape), out.reshape(shape))
        pool.give(U)
        return out
    to = obj - 1 if lead < obj else obj             # where the lead's axis lands, just before obj's
    moved = pool.take(np.moveaxis(U, lead, to).shape, U.dtype)
    np.copyto(moved, np.moveaxis(U, lead, to))
    pool.give(U)
    done = _apply(op, moved, to + 1, to, pool)
    out = pool.take(sizes, U.dtype)
    np.copyto(out, np.moveaxis(done, to, lead))
    pool.give(done)
    return out


def _bit_factor(graph: GraphMDP, bits: tuple[int, ...]) -> np.ndarray:
    """Q_ij of the paper for next bits I' = `bits`: the probability, shaped (S0, ..., S_{n-1}, 2, ..., 2)
    over the current (s, I), that every bit moves to I' under its classifiers."""
    n, E = len(graph.objects), len(graph.edges)
    F = np.ones(graph.objects + (1,) * E)
    for k, (e, b) in enumerate(zip(graph.edges, bits)):
        on = np.stack([e.activate, 1.0 - e.deactivate])          # P(I'=1 | I = 0, 1): (2, S_src, S_dst)
        p = on if b else 1.0 - on
        shape = [1] * (n + E)
        shape[n + k] = 2
        shape[e.src], shape[e.dst] = graph.objects[e.src], graph.objects[e.dst]
        lay = p if e.src < e.dst else p.transpose(0, 2, 1)        # axes (I_k, s_low, s_high)
        order = np.argsort([n + k, min(e.src, e.dst), max(e.src, e.dst)])
        F = F * lay.transpose(order).reshape(shape)
    return F


def graph_q_values(graph: GraphMDP, V: np.ndarray, gamma: float, rewards: bool = True,
                   dtype: type = np.float64, pool: _Pool | None = None) -> np.ndarray:
    """Q(a, s, I) by one factored backup: for each of the 2^E next-bit patterns I', contract the objects
    one at a time (as for chains: `GraphMDP.steps`, `_apply`) with the transitions I' selects; then
    weight each by the probability of I' under the classifiers (`bit_factors`) and sum, all patterns in
    one contraction (a pass per pattern cost 8x more at 10^6 states). Never builds the joint transition;
    memory ~ 2 x A x (joint states). With rewards=False only gamma P_a V, in `dtype` (`_iterate`'s float32
    sweeps); arrays from `pool` as in `q_values`."""
    pool = pool or _Pool()
    E, objects, A = len(graph.edges), graph.objects, graph.actions
    levels = graph.levels(dtype)
    V = np.asarray(V).reshape(graph.sizes)
    B, S = 2 ** E, int(np.prod(objects))
    W = pool.take((B, A, *objects), dtype)      # per next-bit pattern, the objects' backup
    for i, bits in enumerate(np.ndindex(*(2,) * E)):
        U = pool.take(objects, dtype)
        np.multiply(V[(Ellipsis, *bits)], gamma, out=U)
        if rewards and graph.landing is not None:
            U += graph.landing
        for obj, op, lead, reward in graph.steps(bits):
            U = _apply(levels[op], U, obj, lead, pool)
            if rewards:
                U += reward
        _robot(levels[0], U, A, W[i].reshape(A, objects[0], -1))
        pool.give(U)
    if rewards:
        W += graph.expected[0].reshape(1, A, objects[0], *([1] * (len(objects) - 1)))
    Q = pool.take((A, *graph.sizes), dtype)
    _mix(graph.bit_factors(dtype).reshape(B, S, B), W.reshape(B, A, S), Q.reshape(A, S, B))
    pool.give(W)
    return Q


def _mix(F: np.ndarray, W: np.ndarray, Q: np.ndarray) -> None:
    """Q[a, s, I] = sum_b F[b, s, I] W[b, a, s], in blocks of CHUNK states shared between the cores (numpy
    releases the GIL in einsum's loops; a block's operands stay in cache: half the time of one call)."""
    S = F.shape[1]
    threads = _workers()._max_workers

    def run(first: int) -> None:
        for lo in range(first * CHUNK, S, threads * CHUNK):
            block = slice(lo, lo + CHUNK)
            np.einsum("bsi,bas->asi", F[:, block], W[:, :, block], out=Q[:, block])
    if S <= CHUNK or threads == 1:
        np.einsum("bsi,bas->asi", F, W, out=Q)
    else:
        list(_workers().map(run, range(threads)))


def solve_graph(graph: GraphMDP, gamma: float = 0.95, tol: float = 1e-8, max_iter: int = 100_000,
                progress: Callable[[int, float], None] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Value iteration by factored backups (`graph_q_values`), with solve_chain's stopping bound and
    float32 sweeps (`_iterate`). Returns V and the greedy policy, both shaped graph.sizes =
    (S0, ..., S_{n-1}, 2, ..., 2)."""
    pool = _Pool()
    return _iterate(lambda V: graph_q_values(graph, V, gamma, pool=pool), graph.sizes, gamma, tol, max_iter, progress,
                    linear=lambda W: graph_q_values(graph, W, gamma, rewards=False, dtype=np.float32, pool=pool),
                    pool=pool)


FLOAT32_NOISE = 2.0**-12   # a float32 product's rounding relative to its operand's largest value, with margin


def _iterate(backup: Callable[[np.ndarray], np.ndarray], sizes: tuple[int, ...], gamma: float, tol: float,
             max_iter: int, progress: Callable[[int, float], None] | None,
             linear: Callable[[np.ndarray], np.ndarray] | None = None,
             pool: _Pool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Value iteration with MacQueen's bounds (Puterman 1994, Sect. 6.6.3): after a sweep V_k = T V_{k-1}
    with change d = V_k - V_{k-1}, V* lies between V_k + c min(d) and V_k + c max(d), c = gamma / (1 - gamma),
    in every state. The midpoint is returned, within c (max d - min d) / 2 of V*: that half-width is the
    bound reported to `progress` and compared with `tol`; it is never more than the sup-norm bound
    c max|d| (so it stops no later), and far less where the values move together — a chain that forgets
    its start in a few steps converges in span long before it converges in value. The policy is greedy
    to V_{k-1}; its value is within twice the bound of V* (the same bounds, for its own evaluation).
    Actions whose Q differ by less than float32 rounding could have put between them (at most `tol`)
    are a tie, and ties go to the first action, as exact ties do in float64 (a task's grid has many:
    robot points that lead to the same cells), so float32 sweeps do not change which of equal actions
    is taken.

    `linear` (gamma P_a W for every action, without rewards, in float32) makes most sweeps float32 with
    float64's answer: the backup is affine, Q(B + W) = Q(B) + gamma P W exactly, so with a base B whose
    float64 Q(B) is kept a sweep needs only the float32 product of W = V - B, which rounds by ~eps32 |W|
    — and |W| shrinks as V settles (W is centred first: P's rows sum to 1, so a constant passes through
    exactly and only W's spread is rounded). A sweep is float64 (a new base) at the start, when that rounding
    (FLOAT32_NOISE, with margin) would be a quarter of the bound, and to confirm a bound under `tol`:
    the sweep that stops is always float64. A float32 sweep that does not lower the bound ends them."""
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1), got {gamma}")
    shared, pool = pool is not None, pool or _Pool()          # shared: backup's results come from `pool`
    c = gamma / (1.0 - gamma)
    V = np.zeros(sizes)
    Q: np.ndarray | None = None    # the last float64 backup, Q(B)
    B: np.ndarray | None = None    # its input, the base of float32 sweeps (None without `linear`)
    fast, last, spread = False, np.inf, (0.0, 0.0)           # spread: the range of V - B
    noise = 0.0                    # a bound on V's float32 rounding, beyond a constant (for the policy's ties)
    for k in range(1, max_iter + 1):
        before = noise
        if not fast:
            pool.give(Q if shared else None, None if B is V else B)
            Q, B = backup(V), V if linear is not None else None
            new = Q.max(axis=0, out=pool.take(sizes))
            d = np.subtract(new, V, out=pool.take(sizes))
            lo, hi = float(d.min()), float(d.max())
            pool.give(d)
            spread = (lo, hi)                                 # V - B of the next sweep is this d
            noise = gamma * noise
        else:
            new, (lo, hi), next_spread = _float32_sweep(linear, B, Q, V, gamma, spread, pool)
            noise = gamma * (noise + FLOAT32_NOISE * (spread[1] - spread[0]) / 2.0)
        bound = c * (hi - lo) / 2.0
        if progress is not None:
            progress(k, bound)
        if not fast and bound < tol:
            break
        if fast:
            if bound >= last:               # no progress (a bound falls by gamma a sweep): float32 is done
                linear = None
            fast = not (linear is None or bound < tol or c * FLOAT32_NOISE * (spread[1] - spread[0]) / 2.0 > bound / 4)
            spread = next_spread
        else:
            fast = linear is not None
        last = bound
        if V is not B:
            pool.give(V)
        V = new
    new += c * (lo + hi) / 2.0
    # Q is the backup of a V rounded by up to `before`: actions within twice that of the best (and within
    # tol: the values' own precision, all that can tell actions apart) are a tie, broken as float64 breaks
    # an exact one (the first), not by rounding
    return new, _greedy(Q, slack=min(2.0 * gamma * before, tol))[1]


CHUNK = 1 << 13   # states per block in `_float32_sweep`: the block's A rows of Q(B) and of the product stay in cache


def _float32_sweep(linear: Callable[[np.ndarray], np.ndarray], B: np.ndarray, QB: np.ndarray, V: np.ndarray,
                   gamma: float, spread: tuple[float, float], pool: _Pool
                   ) -> tuple[np.ndarray, tuple[float, float], tuple[float, float]]:
    """One float32 sweep of `_iterate`: new = max_a Q(B)[a] + gamma P_a (V - B), with V - B centred on the
    middle of its range `spread` (from the sweep before) and rounded to float32 for `linear`. Everything
    else is float64 and goes a block of states at a time — three passes over memory where whole-array
    operations take a dozen. Returns new, the range of new - V, and the range of new - B."""
    A = len(QB)
    n = V.size
    v, b, qb = V.reshape(-1), B.reshape(-1), QB.reshape(A, -1)
    middle = (spread[0] + spread[1]) / 2.0       # P's rows sum to 1: P (W - m) = P W - m exactly
    W = pool.take(V.shape, np.float32)
    w = W.reshape(-1)
    scratch = np.empty(min(CHUNK, n))
    blocks = range(0, n, CHUNK)
    for lo in blocks:
        t = scratch[: min(CHUNK, n - lo)]
        np.subtract(v[lo:lo + CHUNK], b[lo:lo + CHUNK], out=t)   # in float64: V and B agree to many digits
        t -= middle
        w[lo:lo + CHUNK] = t
    L = linear(W)
    pool.give(W)
    product = L.reshape(A, -1)
    new = pool.take(V.shape)
    flat = new.reshape(-1)
    rows = np.empty((A, min(CHUNK, n)))
    change, moved = [np.inf, -np.inf], [np.inf, -np.inf]
    for lo in blocks:
        r, t, out = rows[:, : min(CHUNK, n - lo)], scratch[: min(CHUNK, n - lo)], flat[lo:lo + CHUNK]
        np.add(qb[:, lo:lo + CHUNK], product[:, lo:lo + CHUNK], out=r)
        r.max(axis=0, out=out)
        out += gamma * middle
        for x, extent in ((v, change), (b, moved)):
            np.subtract(out, x[lo:lo + CHUNK], out=t)
            extent[0], extent[1] = min(extent[0], float(t.min())), max(extent[1], float(t.max()))
    pool.give(L)
    return new, (change[0], change[1]), (moved[0], moved[1])


def _greedy(Q: np.ndarray, slack: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(max over axis 0, the first action within `slack` of it: first argmax when 0) a slice at a time:
    numpy's argmax along a leading axis copies Q transposed first (seconds for 5 x 10^7 values, against
    0.1 s here)."""
    best = Q[0].copy()
    for a in range(1, len(Q)):
        np.maximum(best, Q[a], out=best)
    floor = best - slack
    choice = np.full(best.shape, len(Q) - 1, dtype=np.intp)
    for a in range(len(Q) - 2, -1, -1):             # the last write is the first action that qualifies
        choice[Q[a] >= floor] = a
    return best, choice


def collapse_graph(graph: GraphMDP) -> tuple[np.ndarray, np.ndarray]:
    """The flat MDP of a graph: P[a, x, x'] over joint states x = (s, I) in C order, built forward, state
    by state (an independent route from the backward contraction of `graph_q_values`), and R[a, x, x']
    the expected reward of (a, x) whatever x' (a composed transition's reward depends on its
    intermediate state, so only its expectation is a function of x and a). For small graphs."""
    graph = graph.dense()
    n, E = len(graph.objects), len(graph.edges)
    X = graph.joint_size
    P = np.zeros((graph.actions, X, X))
    r = np.zeros((graph.actions, X))
    for x, state in enumerate(np.ndindex(*graph.sizes)):
        s, I = state[:n], state[n:]
        for bits in np.ndindex(*(2,) * E):
            q = 1.0
            for e, b, i in zip(graph.edges, bits, I):
                on = e.activate[s[e.src], s[e.dst]] if i == 0 else 1.0 - e.deactivate[s[e.src], s[e.dst]]
                q *= on if b else 1.0 - on
            if q == 0.0:
                continue
            for a in range(graph.actions):
                D = graph.T[0][a, s[0]]                   # distribution over s_0'
                gain = graph.expected[0][a, s[0]]
                for j in range(1, n):                     # D: axes s_0', ..., s_{j-1}'
                    row, rew = _object_row(graph, bits, j, s)   # (sources.., S_j) over the next states it needs
                    D = D[..., None] * row
                    gain += float((D.sum(axis=-1) * rew).sum()) if rew.ndim else float(D.sum() * rew)
                if graph.landing is not None:
                    gain += float((D * graph.landing).sum())
                target = np.arange(D.size) * 2 ** E + (int(np.ravel_multi_index(bits, (2,) * E)) if E else 0)
                np.add.at(P[a, x], target, q * D.ravel())
                r[a, x] += q * gain
    return P, np.repeat(r[:, :, None], X, axis=2)


def _object_row(graph: GraphMDP, bits: tuple[int, ...], j: int, s: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Object j's next-state distribution and the expected reward of getting there, laid over the next
    states of objects 0..j-1 (axes that do not matter have length 1): (S_0'|1, ..., S_{j-1}'|1, S_j)."""
    shape = [1] * j
    active = graph.active_edges(bits, j)
    if not active:
        return graph.T[j][s[j]].reshape(shape + [-1]), np.asarray(graph.expected[j][s[j]])
    row = np.zeros(graph.objects[j])
    row[s[j]] = 1.0                                       # a point mass at s_j, moved edge by edge
    row = row.reshape(shape + [-1])
    rew = np.zeros(shape)
    for k in active:
        e = graph.edges[k]
        if e.src < j:                                     # driven by the source's next state: a new axis
            lay = [1] * (j + 1)
            lay[e.src] = graph.objects[e.src]
            lay[j] = graph.objects[j]
            T = e.T.reshape([graph.objects[e.src] if i == e.src else 1 for i in range(j)] + [graph.objects[j]] * 2)
            G = graph.edge_expected[k].reshape(lay)
        else:                                             # by its current state: fixed
            T = e.T[s[e.src]].reshape(shape + [graph.objects[j]] * 2)
            G = graph.edge_expected[k][s[e.src]].reshape(shape + [-1])
        rew = rew + (row * G).sum(axis=-1)
        row = (row[..., :, None] * T).sum(axis=-2)
    return row, rew
