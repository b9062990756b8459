"""Reading speed of ichain's log reader against the plainest possible MCAP+JSON read of the same file.

Run: .venv/bin/python bench/bench_read.py [--minutes M]
Prints messages per second for both and their ratio (ichain / baseline), measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import Writer

from ichain_cli.logs.reader import read_episode
from ichain_cli.spec import load_pipeline


def write_log(path: Path, minutes: float) -> int:
    """A human-driving car_game log at the game's 30 Hz, car and joystick, as another recorder would write it."""
    n = int(minutes * 60 * 30)
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("ichain.episode", {"format": "ichain-log/1", "pipeline": "car_game", "source": "human"})
        ids = {}
        for obj in ("car", "joystick"):
            sid = w.register_schema(f"ichain.state.{obj}", "jsonschema", b'{"type": "object"}')
            ids[obj] = w.register_channel(f"/ichain/state/{obj}", "json", sid)
        for i in range(n):
            t = round(i * 1e9 / 30)
            w.add_message(ids["car"], log_time=t, publish_time=t,
                          data=json.dumps({"x": 400.0 + i % 300, "y": 300.0}).encode())
            w.add_message(ids["joystick"], log_time=t, publish_time=t,
                          data=json.dumps({"lr": (i % 200) / 200, "fb": 0.0}).encode())
        w.finish()
    return 2 * n


def baseline(path: Path) -> int:
    with open(path, "rb") as f:
        return sum(1 for _, _, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False)
                   if json.loads(m.data) is not None)


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    car = load_pipeline("car_game")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "drive.mcap"
        n = write_log(path, args.minutes)
        t_base = best_of(lambda: baseline(path), args.repeat)
        t_ichain = best_of(lambda: read_episode(path, car), args.repeat)
        rows = len(read_episode(path, car).frame)
    print(f"log: {n} messages ({args.minutes:g} min at 30 Hz, 2 topics) -> {rows} grid rows at 3 Hz")
    print(f"baseline  mcap + json.loads : {n / t_base:>10,.0f} msg/s  ({t_base:.3f} s)")
    print(f"ichain    read_episode      : {n / t_ichain:>10,.0f} msg/s  ({t_ichain:.3f} s)")
    print(f"ratio ichain / baseline time: {t_ichain / t_base:.2f}x")


if __name__ == "__main__":
    main()
