"""Factored value iteration on a collapsed chain against flat solvers, side by side in one run:
time and peak memory (tracemalloc) of `solve_chain`, dense value iteration on `collapse_chain`'s flat
MDP, and pymdptoolbox's `ValueIteration` (if installed: pip install pymdptoolbox), at joint sizes
from 10^3 up; the flat ones stop where their (A, S*, S*) matrices would not fit in --flat-limit-gb.

Run: .venv/bin/python bench/bench_mdp.py [--max 1e7] [--actions 5] [--gamma 0.9] [--tol 1e-4]
"""

from __future__ import annotations

import argparse
import time
import tracemalloc
from collections.abc import Callable
from typing import Any

import numpy as np

from ichain_cli.plan.mdp import ChainMDP, collapse_chain, flat_value_iteration, solve_chain


def random_chain(rng: np.random.Generator, actions: int, sizes: list[int]) -> ChainMDP:
    T, R = [], []
    for i, size in enumerate(sizes):
        lead = actions if i == 0 else sizes[i - 1]
        t = rng.random((lead, size, size))
        T.append(t / t.sum(axis=2, keepdims=True))
        R.append(rng.normal(size=(lead, size, size)))
    return ChainMDP(T=T, R=R)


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
    parser.add_argument("--max", type=float, default=1e7, help="largest joint state count")
    parser.add_argument("--actions", type=int, default=5)
    parser.add_argument("--gamma", type=float, default=0.9)
    parser.add_argument("--tol", type=float, default=1e-4)
    parser.add_argument("--flat-limit-gb", type=float, default=4.0)
    args = parser.parse_args()
    try:
        import mdptoolbox.mdp as toolbox
    except ImportError:
        toolbox = None
        print("pymdptoolbox not installed (pip install pymdptoolbox): its column is skipped")
    rng = np.random.default_rng(0)
    print(f"3-level chains, {args.actions} actions, gamma {args.gamma}, tol {args.tol}")
    print(f"{'joint S*':>10} {'levels':>14} | {'solve_chain':>20} | {'flat dense VI':>20} | {'pymdptoolbox VI':>20}")
    target = 1e3
    while target <= args.max * 1.0001:
        side = int(np.ceil(target ** (1 / 3) - 1e-9))  # at least the target
        sizes = [side, side, side]
        chain = random_chain(rng, args.actions, sizes)
        (V, _), t_chain, m_chain = measured(lambda: solve_chain(chain, gamma=args.gamma, tol=args.tol))
        cells = [f"{t_chain:8.2f} s {m_chain:8.1f} MiB"]
        flat_bytes = 2 * args.actions * chain.joint_size ** 2 * 8
        if flat_bytes / 2**30 <= args.flat_limit_gb:
            (P, R), t_collapse, m_collapse = measured(lambda: collapse_chain(chain))
            (flat_V, _), t_flat, m_flat = measured(lambda: flat_value_iteration(P, R, args.gamma, tol=args.tol))
            agree = float(np.abs(flat_V - V.ravel()).max())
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
            note = f"  (max |V - V_flat| {agree:.1e})"
        else:
            cells += [f"{'needs %.0f GB' % (flat_bytes / 2**30):>20}"] * 2
            note = ""
        print(f"{chain.joint_size:>10,} {'x'.join(map(str, sizes)):>14} | " + " | ".join(cells) + note, flush=True)
        target *= np.sqrt(10)


if __name__ == "__main__":
    main()
