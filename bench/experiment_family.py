"""`ichain experiment` on car games nobody tuned for: games drawn at random from bench/car_family.py, each run
through the same command a user types (`--sim car_family:FamilyCarGame`), and the answers gathered.

Run: .venv/bin/python bench/experiment_family.py --games 3 --seed 3 --out DIR [--experiment sample-efficiency]
         [-- extra ichain experiment options, e.g. --steps 100,200,500,1000 --seeds 3 --jobs 2]

Game i is `draw_game` of the generator seeded by (seed, i), as bench_family.py draws them. Per game, DIR/game-XX/
holds game.json (its parameters) and the experiment's results; DIR/summary.json the answer per game and method
(the budget at which it reaches 0.79 px on every bundled track, and its median error at the largest budget).
A game whose folder already holds its results for the same parameters and options is not run again (so
`--games 5` after `--games 3` runs two more).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from car_family import describe, draw_game  # noqa: E402

HERE = Path(__file__).resolve().parent


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--games", type=int, default=3)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--experiment", default="sample-efficiency", choices=("sample-efficiency", "transfer"))
    args, extra = parser.parse_known_args(argv)
    extra = [a for a in extra if a != "--"]
    ichain = Path(sys.executable).with_name("ichain")
    summary = []
    for i in range(args.games):
        params = draw_game(np.random.default_rng([args.seed, i]))
        folder = args.out / f"game-{i:02d}"
        folder.mkdir(parents=True, exist_ok=True)
        key = {"params": params, "experiment": args.experiment, "options": extra}
        answer = folder / "answer.json"
        start = time.perf_counter()
        if answer.exists() and json.loads(answer.read_text(encoding="utf-8"))["key"] == key:
            out = json.loads(answer.read_text(encoding="utf-8"))["out"]
        else:
            (folder / "game.json").write_text(json.dumps({"params": params}, indent=1) + "\n", encoding="utf-8")
            env = {**os.environ, "CAR_FAMILY_GAME": str(folder / "game.json"),
                   "PYTHONPATH": os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")])}
            done = subprocess.run([str(ichain), "experiment", args.experiment, "--sim", "car_family:FamilyCarGame",
                                   "--out", str(folder), "--json", *extra], env=env, capture_output=True, text=True)
            if done.returncode != 0:
                print(f"game {i:02d}: failed ({done.returncode}): {done.stderr.strip().splitlines()[-1:]}",
                      file=sys.stderr)
                summary.append({"game": i, "params": params, "error": done.stderr.strip()[-2000:]})
                continue
            out = json.loads(done.stdout)
            answer.write_text(json.dumps({"key": key, "out": out}) + "\n", encoding="utf-8")
        budget = "logs" if args.experiment == "transfer" else "steps"
        last = max(r[budget] for r in out["rows"])
        medians = {}
        for method in dict.fromkeys(r["method"] for r in out["rows"]):
            per_seed = []
            for seed in sorted({r["seed"] for r in out["rows"]}):
                runs = [r for r in out["rows"] if r["method"] == method and r[budget] == last and r["seed"] == seed
                        and r["bundled"]]
                ok = all(r["mean_error_px"] is not None and r["coverage"] >= 0.99 for r in runs)
                per_seed.append(float(np.mean([r["mean_error_px"] for r in runs])) if ok else float("inf"))
            medians[method] = float(np.median(per_seed))
        summary.append({"game": i, "params": params, "reach": out["reach"], f"median_error_px_at_{last}": medians,
                        "wall_s": time.perf_counter() - start})
        print(f"game {i:02d} ({describe(params)}): reach {out['reach']}; at {last} {budget}: "
              + ", ".join(f"{m} {v:.3f} px" for m, v in medians.items()) + f" [{time.perf_counter() - start:.0f} s]",
              flush=True)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
