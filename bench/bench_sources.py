"""Reading ROS 2 bags through a `sources:` mapping against the plainest decode of the same bags.

Run: .venv/bin/python bench/bench_sources.py [--repeat N]
Reads the 12 water_dispenser_ros2 sample bags (about 224k CDR messages) with `read_episode` (decoding,
field paths, quaternion angles, header stamps, resampling, sidecar labels) and with mcap_ros2's
decoder alone (every message decoded, nothing else), best of N in the same run, and prints the ratio.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from bench_read import best_of  # run from the repository root: bench/ is on the path
from ichain_cli.logs.reader import read_episode
from ichain_cli.resources import data_dir
from ichain_cli.spec import load_pipeline


def baseline(paths: list[Path]) -> int:
    n = 0
    for path in paths:
        with open(path, "rb") as f:
            reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
            n += sum(1 for _ in reader.iter_decoded_messages(log_time_order=False))
    return n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    paths = sorted((data_dir("sample_logs") / "water_dispenser_ros2").glob("*.mcap"))
    p = load_pipeline("water_dispenser_ros2")
    messages = baseline(paths)
    base = best_of(lambda: baseline(paths), args.repeat)
    ours = best_of(lambda: [read_episode(path, p) for path in paths], args.repeat)
    print(f"{len(paths)} bags, {messages} messages")
    print(f"baseline (mcap_ros2 decode only): {base:.2f} s, {messages / base:,.0f} msg/s")
    print(f"ichain read_episode via sources:  {ours:.2f} s, {messages / ours:,.0f} msg/s")
    print(f"ratio ichain / baseline: {ours / base:.2f}")


if __name__ == "__main__":
    main()
