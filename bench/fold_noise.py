"""Learning noise: where the metrics learned from the ROS 2 sample bags fall in the spread of the native logs'.

Run: .venv/bin/python bench/fold_noise.py [--splits N]
Learns water_dispenser from its 12 native sample logs N times with N cross-validation fold splits (the
fold seed), learns water_dispenser_ros2 from the same demonstrations as ROS 2 bags once, and prints how
many of the bags' cross-validated metrics lie inside the native range, and the ones that do not.
Not a speed benchmark: the measurement behind "learns the same models (metrics within noise)".
"""

from __future__ import annotations

import argparse

import numpy as np
import ichain_cli.learn.estimators as est
from ichain_cli.learn.fit import learn
from ichain_cli.learn.segment import segment
from ichain_cli.logs.reader import iter_episodes
from ichain_cli.resources import data_dir
from ichain_cli.spec import Pipeline, load_pipeline

def metrics(p: Pipeline, folder: str, seed: int) -> dict[str, float]:
    """Every numeric cross-validated metric of a learn with fold seed `seed` (estimators' SEED)."""
    est.SEED = seed
    seg = segment(p, iter_episodes([data_dir("sample_logs") / folder], p))
    man = learn(p, seg).manifest
    out = {}
    for name, e in man.edges.items():
        for role, m in e.models.items():
            for key, v in (m.metrics or {}).items():
                if isinstance(v, dict):
                    for k2, v2 in v.items():
                        if isinstance(v2, (int, float)) and not isinstance(v2, bool):
                            out[f"{name} {role} {key} {k2}"] = v2
                elif isinstance(v, (int, float)) and not isinstance(v, bool) and key == "balanced_accuracy":
                    out[f"{name} {role} {key}"] = v
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--splits", type=int, default=20)
    args = parser.parse_args()
    native, ros = load_pipeline("water_dispenser"), load_pipeline("water_dispenser_ros2")
    spread = [metrics(native, "water_dispenser", s) for s in range(args.splits)]
    bag = metrics(ros, "water_dispenser_ros2", 0)
    outside = []
    for key, value in bag.items():
        values = np.array([s[key] for s in spread if key in s])
        lo, hi = values.min(), values.max()
        tol = 1e-9 + 1e-6 * abs(hi)
        if not lo - tol <= value <= hi + tol:
            outside.append((max(lo - value, value - hi) / max(abs(hi), 1e-9), key, value, lo, hi))
    print(f"{len(bag) - len(outside)} of {len(bag)} metrics from the bags inside the native logs' range over "
          f"{args.splits} fold splits; outside:")
    for _, key, value, lo, hi in sorted(outside, reverse=True):
        print(f"  {key}: bags {value:.4g}, native [{lo:.4g}, {hi:.4g}]")


if __name__ == "__main__":
    main()
