"""The controller's own compute per control step (Algorithm 1 down the car_game chain), against the
333 ms control period and against the simulator's step, measured in the same run.

Run: .venv/bin/python bench/bench_control.py [--store DIR]   (default: learns a store from the sample logs)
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
from ichain_cli.plan.follow import ChainController, PathTracker, build_levels, chain_to, chain_top
from ichain_cli.sim.registry import make_simulator
from ichain_cli.spec import load_pipeline
from ichain_cli.store.store import open_store, save_store


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--store", type=Path)
    parser.add_argument("--task", default="figure_eight")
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
        controller = ChainController(p, levels, st.model)
        waypoints = load_track(p.resolve(p.tasks[args.task].track), p, "car")
        tracker = PathTracker(waypoints, float(np.min(levels[-1].limits)) * controller.margin)
        env = make_simulator("car_game")
        obs, _ = env.reset(seed=0)
        control, simulate = [], []
        for _ in range(1000):
            start = time.perf_counter()
            goal, done = tracker.target(np.array([obs["car"]["x"], obs["car"]["y"]]))
            if done:
                break
            command, _ = controller.command(obs, goal)
            middle = time.perf_counter()
            obs, *_ = env.step(command)
            control.append(middle - start)
            simulate.append(time.perf_counter() - middle)
    period = 1000 / p.rate_hz
    c, s = 1000 * np.median(control), 1000 * np.median(simulate)
    print(f"{args.task}: {len(control)} control steps")
    print(f"controller  median {c:8.2f} ms/step  (p95 {1000 * np.percentile(control, 95):.2f} ms)")
    print(f"simulator   median {s:8.2f} ms/step")
    print(f"ratio controller / control period ({period:.0f} ms): {c / period:.3f}")
    print(f"ratio controller / simulator step: {c / s:.1f}x")


if __name__ == "__main__":
    main()
