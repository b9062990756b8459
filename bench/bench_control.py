"""The controllers' own compute per control step down the car_game chain — p50 and p99 — against the 333 ms
control period, against the simulator's step and against each other, all measured in the same run.

Run: .venv/bin/python bench/bench_control.py [--store DIR] [--task figure_eight] [--controllers follow,mpc,greedy]
(default: learns a store from the sample logs). The compiled tables are built once, before the runs (plan time).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from ichain_cli.execute import load_track
from ichain_cli.learn.fit import learn
from ichain_cli.learn.segment import segment
from ichain_cli.logs.reader import iter_episodes
from ichain_cli.plan.follow import build_levels, chain_to, chain_top
from ichain_cli.plan.track_control import ChainModel, build_track_controller
from ichain_cli.sim.registry import make_simulator
from ichain_cli.spec import load_pipeline
from ichain_cli.store.store import open_store, save_store


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--store", type=Path)
    parser.add_argument("--task", default="figure_eight")
    parser.add_argument("--controllers", default="follow,mpc,greedy")
    args = parser.parse_args()
    p = load_pipeline("car_game")
    with tempfile.TemporaryDirectory() as tmp:
        root = args.store
        if root is None:
            root = Path(tmp) / "store"
            result = learn(p, segment(p, iter_episodes([p.resolve(s) for s in p.sample_logs], p)))
            save_store(root, result.manifest, result.blobs)
        st = open_store(root)
        levels = build_levels(p, st.manifest, chain_to(p, chain_top(p)))
        start = time.perf_counter()
        chain = ChainModel(p, levels, st.model, st.support)
        print(f"compiled the chain's models into tables in {time.perf_counter() - start:.2f} s (plan time)")
        waypoints = load_track(p.resolve(p.tasks[args.task].track), p, "car")
        rows = {}
        for kind in args.controllers.split(","):
            start = time.perf_counter()
            controller = build_track_controller(p, st.manifest, st.model, waypoints, kind, chain=chain)
            built = time.perf_counter() - start
            env = make_simulator("car_game")
            obs, _ = env.reset(seed=0)
            control, simulate = [], []
            for _ in range(1000):
                start = time.perf_counter()
                command, _ = controller.command(obs)
                middle = time.perf_counter()
                if command is None:
                    break
                obs, *_ = env.step(command)
                control.append(middle - start)
                simulate.append(time.perf_counter() - middle)
            rows[kind] = (built, 1000 * np.array(control), 1000 * np.array(simulate))
    period = 1000 / p.rate_hz
    print(f"{args.task}, seed 0; control period {period:.0f} ms")
    print(f"{'controller':<10} {'steps':>5} {'plan s':>7} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} "
          f"{'p99/period':>10} {'p50/sim step':>12}")
    for kind, (built, c, s) in rows.items():
        print(f"{kind:<10} {len(c):>5} {built:>7.2f} {np.percentile(c, 50):>8.2f} {np.percentile(c, 99):>8.2f} "
              f"{c.max():>8.2f} {np.percentile(c, 99) / period:>10.4f} {np.median(c) / np.median(s):>12.1f}")
    if "follow" in rows:
        base = np.percentile(rows["follow"][1], 50)
        for kind, (_, c, _) in rows.items():
            print(f"ratio {kind} / follow, p50: {np.percentile(c, 50) / base:.1f}x")


if __name__ == "__main__":
    main()
