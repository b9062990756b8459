"""Factored value iteration on a collapsed chain against flat solvers, side by side in one run:
time and peak memory (tracemalloc) of `solve_chain`, of the same factored backups contracted as they
were before issue #18 (einsum for dense levels, a Python loop of sparse products per leading index for
sparse ones: the baseline, measured in the same run, with the speed-up over it), dense value iteration
on `collapse_chain`'s flat MDP, and pymdptoolbox's `ValueIteration` (if installed: pip install
pymdptoolbox), at joint sizes from 10^3 up; the flat ones stop where their (A, S*, S*) matrices would
not fit in --flat-limit-gb. Dense three-level chains (random rows: they forget their start in a step
or two), sticky dense ones (each level keeps its state with probability --stay: slow to forget), then
sparse banded ones (--band states either side of the diagonal possible, scipy.sparse levels). Then
interaction graphs (`solve_graph`): a robot and two objects with two switching edges, robot -> 1 -> 2 as
heat_tank's hand -> button -> tank, and a third robot -> 2, banded tables given dense as the learned
models give them (with exact zeros), against the graph backup as it was before (dense einsum per bit
pattern, float64, the same stopping rule).

Run: .venv/bin/python bench/bench_mdp.py [--min 1e3] [--max 1e7] [--sparse-max 1e6] [--sticky-max 1e7] [--graph-max 1e6] [--stay 0.9] [--actions 5] [--gamma 0.9] [--tol 1e-4]
"""

from __future__ import annotations

import argparse
import time
import tracemalloc
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.sparse as sp

from ichain_cli.plan.mdp import (
    ChainMDP,
    GraphEdge,
    GraphMDP,
    _bit_factor,
    _iterate,
    collapse_chain,
    flat_value_iteration,
    solve_chain,
    solve_graph,
)


def random_chain(rng: np.random.Generator, actions: int, sizes: list[int]) -> ChainMDP:
    T, R = [], []
    for i, size in enumerate(sizes):
        lead = actions if i == 0 else sizes[i - 1]
        t = rng.random((lead, size, size))
        T.append(t / t.sum(axis=2, keepdims=True))
        R.append(rng.normal(size=(lead, size, size)))
    return ChainMDP(T=T, R=R)


def sticky_chain(rng: np.random.Generator, actions: int, sizes: list[int], stay: float) -> ChainMDP:
    """Dense levels that keep their state with probability `stay` and otherwise jump as `random_chain`'s:
    slow to forget where they started, so value iteration cannot stop early on the span of the change."""
    chain = random_chain(rng, actions, sizes)
    return ChainMDP(T=[stay * np.eye(t.shape[1])[None] + (1 - stay) * t for t in chain.T], R=chain.R)


def banded_chain(rng: np.random.Generator, actions: int, sizes: list[int], band: int) -> ChainMDP:
    """Levels whose next state lies within `band` states of the current one, as scipy.sparse matrices."""
    T, R = [], []
    for i, size in enumerate(sizes):
        lead = actions if i == 0 else sizes[i - 1]
        mats = []
        for _ in range(lead):
            m = sp.diags([rng.random(size) for _ in range(2 * band + 1)], list(range(-band, band + 1)),
                         shape=(size, size), format="csr")
            mats.append(sp.csr_array(sp.diags(1.0 / np.asarray(m.sum(axis=1)).ravel()) @ m))
        T.append(mats)
        R.append(rng.normal(size=(lead, size, size)))
    return ChainMDP(T=T, R=R)


def baseline_q_values(chain: ChainMDP, V: np.ndarray, gamma: float) -> np.ndarray:
    """The factored backup as `q_values` did it before issue #18: einsum per dense level, one sparse
    product per leading index in a Python loop."""
    def contract(T, u: np.ndarray) -> np.ndarray:
        if isinstance(T, np.ndarray):
            return np.einsum("apks,pjk->apjs", u, T, optimize=True)
        pre, lead, size, post = u.shape
        out = np.empty((pre, lead, T[0].shape[0], post))
        for p, m in enumerate(T):
            block = u[:, p].transpose(1, 0, 2).reshape(size, pre * post)
            out[:, p] = (m @ block).reshape(-1, pre, post).transpose(1, 0, 2)
        return out

    sizes = chain.sizes
    U = gamma * np.asarray(V, dtype=np.float64).reshape(sizes)
    for i in range(len(sizes) - 1, 0, -1):
        pre, post = int(np.prod(sizes[: i - 1])), int(np.prod(sizes[i + 1:]))
        u = U.reshape(pre, sizes[i - 1], sizes[i], post)
        U = (contract(chain.T[i], u) + chain.expected[i][None, :, :, None]).reshape(sizes)
    u = U.reshape(1, 1, sizes[0], -1)
    Q = contract(chain.T[0], np.broadcast_to(u, (1, chain.actions, sizes[0], u.shape[3])))[0]
    return (Q + chain.expected[0][:, :, None]).reshape((chain.actions, *sizes))


def baseline_solve(chain: ChainMDP, gamma: float, tol: float) -> tuple[np.ndarray, int]:
    """Value iteration as it was before issue #18: `baseline_q_values`, stopping on the sup-norm bound
    gamma / (1 - gamma) |V_k - V_{k-1}| < tol, one more backup at the end. (V, sweeps)."""
    V = np.zeros(chain.sizes)
    for k in range(1, 100_001):
        new = baseline_q_values(chain, V, gamma).max(axis=0)
        change = float(np.abs(new - V).max())
        V = new
        if change == 0.0 or gamma * change / (1.0 - gamma) < tol:
            break
    return baseline_q_values(chain, V, gamma).max(axis=0), k


def banded_graph(rng: np.random.Generator, actions: int, sizes: list[int], band: int) -> GraphMDP:
    """A robot and two objects, edges 0 -> 1, 1 -> 2 and 0 -> 2, all switching (random classifiers), banded
    tables given dense, a random landing reward."""
    def banded(lead: int, size: int) -> np.ndarray:
        near = np.abs(np.subtract.outer(np.arange(size), np.arange(size))) <= band
        t = (rng.random((lead, size, size)) + 0.1) * near
        return t / t.sum(axis=2, keepdims=True)
    T = [banded(actions, sizes[0])] + [banded(1, s)[0] for s in sizes[1:]]
    R = [np.zeros_like(t) for t in T]
    edges = [GraphEdge(src, dst, banded(sizes[src], sizes[dst]), np.zeros((sizes[src], sizes[dst], sizes[dst])),
                       rng.random((sizes[src], sizes[dst])), rng.random((sizes[src], sizes[dst])))
             for src, dst in ((0, 1), (1, 2), (0, 2))]
    return GraphMDP(T=T, R=R, edges=edges, landing=rng.normal(size=tuple(sizes)))


_LETTERS = "abcdefghijklmnopqrstuvwx"


def baseline_graph_q_values(graph: GraphMDP, V: np.ndarray, gamma: float) -> np.ndarray:
    """The graph backup as it was before this bench's graph rows: for each next-bit pattern, a dense float64
    einsum per object and active edge, then the bits' probabilities computed anew."""
    n, E = len(graph.objects), len(graph.edges)
    dense = graph.dense()
    V = np.asarray(V, dtype=np.float64).reshape(graph.sizes)
    Q = np.zeros((graph.actions, *graph.sizes))
    axes = _LETTERS[:n]
    for bits in np.ndindex(*(2,) * E):
        U = gamma * V[(Ellipsis, *bits)]
        U = U if graph.landing is None else U + graph.landing
        for j in range(n - 1, 0, -1):
            active = graph.active_edges(bits, j)
            out = axes.replace(axes[j], "z")
            if not active:
                U = np.einsum(f"{axes},z{axes[j]}->{out}", U, dense.T[j], optimize=True)
                U = U + graph.expected[j].reshape([len(graph.expected[j]) if i == j else 1 for i in range(n)])
                continue
            for k in reversed(active):
                e = dense.edges[k]
                U = np.einsum(f"{axes},{axes[e.src]}z{axes[j]}->{out}", U, e.T, optimize=True)
                x, a, b = (graph.edge_expected[k], e.src, j) if e.src < j else (graph.edge_expected[k].T, j, e.src)
                U = U + x.reshape([x.shape[0] if i == a else x.shape[1] if i == b else 1 for i in range(n)])
        W = np.einsum(f"{axes},yz{axes[0]}->y{axes.replace(axes[0], 'z')}", U, dense.T[0], optimize=True)
        W = W + graph.expected[0].reshape(graph.actions, graph.objects[0], *([1] * (n - 1)))
        Q += W.reshape(W.shape + (1,) * E) * _bit_factor(graph, bits)[None]
    return Q


def measured(fn: Callable[[], Any]) -> tuple[Any, float, float]:
    """(result, seconds, peak MiB of Python/numpy allocations)."""
    tracemalloc.start()
    start = time.perf_counter()
    out = fn()
    seconds = time.perf_counter() - start
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    return out, seconds, peak


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--min", type=float, default=1e3, help="smallest joint state count")
    parser.add_argument("--max", type=float, default=1e7, help="largest joint state count")
    parser.add_argument("--actions", type=int, default=5)
    parser.add_argument("--gamma", type=float, default=0.9)
    parser.add_argument("--tol", type=float, default=1e-4)
    parser.add_argument("--flat-limit-gb", type=float, default=4.0)
    parser.add_argument("--sparse-max", type=float, default=1e6, help="largest joint state count, banded chains")
    parser.add_argument("--sticky-max", type=float, default=1e7, help="largest joint state count, sticky chains")
    parser.add_argument("--graph-max", type=float, default=1e6, help="largest joint state count, graphs")
    parser.add_argument("--stay", type=float, default=0.9, help="sticky chains: probability a level keeps its state")
    parser.add_argument("--band", type=int, default=5, help="banded chains: next states within this many either side")
    args = parser.parse_args()
    try:
        import mdptoolbox.mdp as toolbox
    except ImportError:
        toolbox = None
        print("pymdptoolbox not installed (pip install pymdptoolbox): its column is skipped")
    rng = np.random.default_rng(0)
    print(f"3-level chains, {args.actions} actions, gamma {args.gamma}, tol {args.tol}")
    print(f"{'joint S*':>10} {'levels':>14} | {'solve_chain':>20} | {'before #18':>20} {'speed-up':>8} | "
          f"{'flat dense VI':>20} | {'pymdptoolbox VI':>20}")
    for kind, largest in (("dense", args.max), (f"sticky {args.stay}", args.sticky_max),
                          (f"banded {args.band}", args.sparse_max)):
        target = args.min
        while target <= largest * 1.0001:
            side = int(np.ceil(target ** (1 / 3) - 1e-9))  # at least the target
            row(args, toolbox, kind, rng, [side, side, side])
            target *= np.sqrt(10)
    print(f"\ninteraction graphs (robot + 2 objects, 3 switching edges: x 2^3 bit states), banded {args.band}, "
          f"{args.actions} actions")
    print(f"{'joint':>10} {'objects':>14} | {'solve_graph':>20} | {'before':>20} {'speed-up':>8}")
    target = args.min
    while target <= args.graph_max * 1.0001:
        side = int(np.ceil((target / 8) ** (1 / 3) - 1e-9))
        graph_row(args, rng, [side, side, side])
        target *= np.sqrt(10)


def graph_row(args: argparse.Namespace, rng: np.random.Generator, sizes: list[int]) -> None:
    graph = banded_graph(rng, args.actions, sizes, args.band)
    sweeps: list[list[int]] = [[], []]
    (V, _), t_new, m_new = measured(lambda: solve_graph(graph, gamma=args.gamma, tol=args.tol,
                                                        progress=lambda k, bound: sweeps[0].append(k)))
    (V0, _), t_base, m_base = measured(lambda: _iterate(lambda V: baseline_graph_q_values(graph, V, args.gamma),
                                                        graph.sizes, args.gamma, args.tol, 100_000,
                                                        lambda k, bound: sweeps[1].append(k)))
    exact, _ = solve_graph(graph, gamma=args.gamma, tol=args.tol * 1e-4)
    print(f"{graph.joint_size:>10,} {'x'.join(map(str, sizes)) + ' x 2^3':>14} | {t_new:8.2f} s {m_new:8.1f} MiB | "
          f"{t_base:8.2f} s {m_base:8.1f} MiB {t_base / t_new:7.1f}x  (sweeps {sweeps[0][-1]} against {sweeps[1][-1]}; "
          f"max |V - V*| {float(np.abs(V - exact).max()):.1e} against {float(np.abs(V0 - exact).max()):.1e}; "
          f"max |V - V_before| {float(np.abs(V - V0).max()):.1e})", flush=True)


def row(args: argparse.Namespace, toolbox: Any, kind: str, rng: np.random.Generator, sizes: list[int]) -> None:
    chain = random_chain(rng, args.actions, sizes) if kind == "dense" else \
        sticky_chain(rng, args.actions, sizes, args.stay) if kind.startswith("sticky") else \
        banded_chain(rng, args.actions, sizes, args.band)
    sweeps: list[int] = []
    (V, _), t_chain, m_chain = measured(lambda: solve_chain(chain, gamma=args.gamma, tol=args.tol,
                                                            progress=lambda k, bound: sweeps.append(k)))
    (V0, sweeps0), t_base, m_base = measured(lambda: baseline_solve(chain, args.gamma, args.tol))
    cells = [f"{t_chain:8.2f} s {m_chain:8.1f} MiB", f"{t_base:8.2f} s {m_base:8.1f} MiB {t_base / t_chain:7.1f}x"]
    exact, _ = solve_chain(chain, gamma=args.gamma, tol=args.tol * 1e-4)   # V* to well below either's error
    notes = [f"sweeps {sweeps[-1]} against {sweeps0}", f"max |V - V*| {float(np.abs(V - exact).max()):.1e}"
             f" against {float(np.abs(V0 - exact).max()):.1e}", f"max |V - V_before| {float(np.abs(V - V0).max()):.1e}"]
    flat_bytes = 2 * args.actions * chain.joint_size ** 2 * 8
    if flat_bytes / 2**30 <= args.flat_limit_gb:
        (P, R), t_collapse, m_collapse = measured(lambda: collapse_chain(chain))
        (flat_V, _), t_flat, m_flat = measured(lambda: flat_value_iteration(P, R, args.gamma, tol=args.tol))
        notes.append(f"max |V_flat - V*| {float(np.abs(flat_V - exact.ravel()).max()):.1e}")
        cells.append(f"{t_collapse + t_flat:8.2f} s {max(m_collapse, m_flat):8.1f} MiB")
        if toolbox is not None:
            def run_toolbox():
                vi = toolbox.ValueIteration(P, R, args.gamma, epsilon=args.tol)
                vi.run()
                return vi
            _, t_tb, m_tb = measured(run_toolbox)
            cells.append(f"{t_collapse + t_tb:8.2f} s {max(m_collapse, m_tb):8.1f} MiB")
        else:
            cells.append(f"{'-':>20}")
    else:
        cells += [f"{'needs %.0f GB' % (flat_bytes / 2**30):>20}"] * 2
    print(f"{chain.joint_size:>10,} {kind + ' ' + 'x'.join(map(str, sizes)):>14} | " + " | ".join(cells)
          + f"  ({'; '.join(notes)})", flush=True)


if __name__ == "__main__":
    main()
