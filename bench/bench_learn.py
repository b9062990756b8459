"""`ichain learn` on the sample logs, as a user runs it (its own process, imports included): one process
(`--jobs 1`, the baseline) against the default (a forked worker process per core: whole units of models, and
the folds of the slow families, fitted there), best of --repeat, both measured in this run, with the issue
#20 targets (car_game <= 5 s, water_dispenser <= 6 s) and a check that both stores are the same, byte for
byte.

Run: .venv/bin/python bench/bench_learn.py [--repeat 3] [--pipelines car_game water_dispenser]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGETS_S = {"car_game": 5.0, "water_dispenser": 6.0}


def timed(args: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "ichain_cli", *args], check=True, capture_output=True)
    return time.perf_counter() - start


def store_bytes(root: Path) -> dict[str, bytes]:
    return {str(f.relative_to(root)): f.read_bytes() for f in sorted(root.rglob("*")) if f.is_file()
            and "cache" not in f.parts and not f.name.startswith(".")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--pipelines", nargs="+", default=list(TARGETS_S))
    args = parser.parse_args()
    cores = len(os.sched_getaffinity(0))
    print(f"{cores} cores; best of {args.repeat}; each store learned from scratch")
    print(f"{'pipeline':<18} {'--jobs 1':>9} {'default':>9} {'ratio':>7} {'target':>7}  same store")
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.pipelines:
            best = {"one": float("inf"), "default": float("inf")}
            stores: dict[str, Path] = {}
            for k in range(args.repeat):
                for kind, extra in (("one", ["--jobs", "1"]), ("default", [])):
                    stores[kind] = Path(tmp) / f"{name}-{kind}-{k}"
                    best[kind] = min(best[kind], timed(["learn", name, "--store", str(stores[kind]), *extra]))
            same = store_bytes(stores["one"]) == store_bytes(stores["default"])
            target = TARGETS_S.get(name)
            meets = "" if target is None else ("meets" if best["default"] <= target else "misses")
            print(f"{name:<18} {best['one']:>7.2f} s {best['default']:>7.2f} s {best['default'] / best['one']:>6.2f}x "
                  f"{'' if target is None else f'{target:.0f} s':>7} {meets:<6} {same}", flush=True)


if __name__ == "__main__":
    main()
