"""Structure discovery on random interaction graphs (issue #21): precision and recall of the edges and of
always-active vs switching, over graphs drawn at random with seeds (discover_family.py).

    python bench/bench_discover.py [--graphs 24] [--first 2000] [--json out.json]

Per graph: its kind, objects, true and found edges, the edge precision and recall, and of the true edges
found, how many have always-active right; then the distribution over graphs (min, quartiles, mean) and the
pooled figures. Seeds from --first on: the method was developed on 0-23 and checked on 1000-1023; the
default, 2000-2023, is the set the README reports, run once with the final code of issue #21's second round.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).parent))
from discover_family import draw  # noqa: E402

from ichain_cli.learn.discover import discover  # noqa: E402


def score(found: dict[tuple[str, str], bool], truth: dict[tuple[str, str], bool]) -> dict[str, float]:
    hit = [e for e in found if e in truth]
    precision = len(hit) / len(found) if found else 1.0
    recall = len(hit) / len(truth) if truth else 1.0
    flag = sum(found[e] == truth[e] for e in hit)
    return {"precision": precision, "recall": recall, "flag_right": flag, "flag_of": len(hit)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--graphs", type=int, default=24)
    ap.add_argument("--first", type=int, default=2000)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    threadpool_limits(1)
    rows = []
    start = time.perf_counter()
    for seed in range(args.first, args.first + args.graphs):
        g = draw(seed)
        t0 = time.perf_counter()
        d = discover(g.pipeline(), g.episodes)
        found = {(e.source, e.target): bool(e.always_active) for e in d.edges}
        s = score(found, g.truth)
        row = {"seed": seed, "kind": g.kind, "objects": len(g.dims), "episodes": len(g.episodes),
               "true": sorted(f"{a}/{b}{'*' if aa else ''}" for (a, b), aa in g.truth.items()),
               "found": sorted(f"{a}/{b}{'*' if aa else ''}" for (a, b), aa in found.items()),
               "shares": {e.name: e.active_share for e in d.edges},
               "seconds": round(time.perf_counter() - t0, 1), **s}
        rows.append(row)
        print(f"seed {seed} {g.kind:5s} {len(g.dims)} objects {len(g.episodes):2d} demos  P {s['precision']:.2f} "
              f"R {s['recall']:.2f}  flag {s['flag_right']}/{s['flag_of']}  {row['seconds']:5.1f} s   "
              f"true {' '.join(row['true'])}  found {' '.join(row['found'])}", flush=True)
    P = np.array([r["precision"] for r in rows])
    R = np.array([r["recall"] for r in rows])
    tp = sum(r["flag_of"] for r in rows)
    pooled_found = sum(len(r["found"]) for r in rows)
    pooled_true = sum(len(r["true"]) for r in rows)
    summary = {
        "graphs": len(rows), "seeds": [args.first, args.first + args.graphs - 1],
        "precision": {"mean": float(P.mean()), "min": float(P.min()), "q25": float(np.quantile(P, 0.25)),
                      "median": float(np.median(P)), "pooled": tp / pooled_found if pooled_found else 1.0},
        "recall": {"mean": float(R.mean()), "min": float(R.min()), "q25": float(np.quantile(R, 0.25)),
                   "median": float(np.median(R)), "pooled": tp / pooled_true if pooled_true else 1.0},
        "always_active_right": f"{sum(r['flag_right'] for r in rows)}/{tp}",
        "perfect_graphs": int(sum((r["precision"] == 1) & (r["recall"] == 1) for r in rows)),
        "seconds": round(time.perf_counter() - start, 1)}
    print(json.dumps(summary, indent=1))
    if args.json:
        args.json.write_text(json.dumps({"summary": summary, "graphs": rows}, indent=1))


if __name__ == "__main__":
    main()
