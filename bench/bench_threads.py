"""ichain under a competing CPU load: `ichain learn car_game` and `ichain execute car_game --task circle` with
the libraries' default threads against one thread each (OMP/OpenBLAS/MKL_NUM_THREADS=1), while other
processes keep every core busy (issue #23: with another process on the 2 cores, learn once took 45 s with
default threads against 12 s with one). Each command runs as a user runs it, in its own process; the
ratio default / one thread is what the issue bounds (<= 1.1x). Best of --repeat, both measured in this run.

Run: .venv/bin/python bench/bench_threads.py [--repeat 2] [--load N (busy processes, default: one per core)]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ONE_THREAD = {name: "1" for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}


def busy() -> None:
    while True:
        pass


def timed(args: list[str], env: dict[str, str]) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "ichain_cli", *args], env=env, check=True, capture_output=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--load", type=int, default=len(os.sched_getaffinity(0)))
    args = parser.parse_args()
    base = {k: v for k, v in os.environ.items() if k not in ONE_THREAD}
    with tempfile.TemporaryDirectory() as tmp:
        store = Path(tmp) / "store"
        subprocess.run([sys.executable, "-m", "ichain_cli", "learn", "car_game", "--store", str(store)], check=True,
                       capture_output=True)      # for execute, learned before the load starts
        commands = {"learn car_game": lambda k: ["learn", "car_game", "--store", str(Path(tmp) / f"s{k}")],
                    "execute --task circle": lambda k: ["execute", "car_game", "--task", "circle", "--store",
                                                        str(store)]}
        load = [mp.Process(target=busy, daemon=True) for _ in range(args.load)]
        for p in load:
            p.start()
        try:
            print(f"{args.load} busy processes on {len(os.sched_getaffinity(0))} cores; best of {args.repeat}")
            print(f"{'command':<24} {'default threads':>16} {'one thread':>12} {'ratio':>7}")
            k = 0
            for name, make in commands.items():
                best = {"default": float("inf"), "one": float("inf")}
                for _ in range(args.repeat):
                    for kind, env in (("default", base), ("one", {**base, **ONE_THREAD})):
                        k += 1
                        best[kind] = min(best[kind], timed(make(k), env))
                print(f"{name:<24} {best['default']:>14.2f} s {best['one']:>10.2f} s "
                      f"{best['default'] / best['one']:>6.2f}x", flush=True)
        finally:
            for p in load:
                p.terminate()


if __name__ == "__main__":
    main()
