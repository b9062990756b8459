"""Chain control on car games nobody tuned for (issue #15): per drawn game, learn from logs recorded on it,
then follow random tracks with each controller; the distribution of tracking error, coverage and compute.

Run: .venv/bin/python bench/bench_family.py --games 30 --tracks 5 --seed 0 --work DIR --controller follow,mpc

Games come from bench/car_family.py (`draw_game`); game i is drawn from the generator seeded by
(seed, i), so the first games of a larger run are those of a smaller one. Per game, in DIR/game-XX/:
5 self_play and 5 human_drive logs of 100 steps recorded on that game (`logs/`), the store learned
from them (`store/`), `game.json` (the parameters and seeds: the cache key; logs and store are reused
while it matches, `--refresh` relearns) and the tracks as CSV (`tracks/`, alternating smooth and
polyline). Each (game, track, controller) run starts a fresh game at reset seed = the track's index.
Games run in parallel processes (`--jobs`), each with BLAS/OpenMP held to one thread.
"""

from __future__ import annotations

import argparse
import hashlib
import inspect
import json
import math
import multiprocessing
import os
import shutil
import sys
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))   # car_family, beside this file, in every process

from car_family import describe, draw_game  # noqa: E402

from ichain_cli.execute import follow_track, load_track  # noqa: E402
from ichain_cli.learn.fit import learn  # noqa: E402
from ichain_cli.learn.segment import segment  # noqa: E402
from ichain_cli.logs.reader import iter_episodes  # noqa: E402
from ichain_cli.plan.follow import ChainController, build_levels, chain_to, chain_top  # noqa: E402
from ichain_cli.plan.tracks import KINDS, path_length, random_track, save_track  # noqa: E402
from ichain_cli.record import record_demonstrations  # noqa: E402
from ichain_cli.sim.car_game import CarGame  # noqa: E402
from ichain_cli.spec import Pipeline, load_pipeline  # noqa: E402
from ichain_cli.store.store import Store, open_store, save_store  # noqa: E402

EPISODES = 5            # logs of each demonstration kind per game
STEPS = 100             # control steps per log
CACHE_FORMAT = 1        # bump when what a game folder holds changes
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")


def known_controllers() -> tuple[str, ...]:
    """The controllers this tree can build: plan.track_control's, or only the old greedy one without it."""
    try:
        from ichain_cli.plan.track_control import CONTROLLERS
    except ImportError:
        return ("greedy",)
    return tuple(CONTROLLERS)


# -- one game: logs and store, cached ----------------------------------------------------------
@dataclass(frozen=True)
class GameJob:
    index: int
    seed: int
    params: dict[str, Any]
    work: Path
    tracks: int
    controllers: tuple[str, ...]
    step_budget: float
    refresh: bool


def game_key(job: GameJob) -> dict[str, Any]:
    """What the logs and store of a game folder depend on; they are reused while game.json says this
    (the pipeline too: a changed estimator choice relearns)."""
    spec = load_pipeline("car_game").model_dump_json(by_alias=True)
    return {"format": CACHE_FORMAT, "index": job.index, "seed": job.seed, "params": job.params,
            "record_seed": record_seed(job.seed, job.index), "episodes": EPISODES, "steps": STEPS,
            "pipeline": hashlib.sha256(spec.encode()).hexdigest()}


def record_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, index, 2]).generate_state(1)[0])


def write_json(path: Path, data: Any) -> None:
    """Atomically (temp file + rename): a folder whose game.json is there is complete."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1, default=_json_default) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def prepare_game(job: GameJob, p: Pipeline, log: Callable[[str], None]) -> tuple[Store, bool, float]:
    """(the game's store, whether it came from the cache, seconds spent): record and learn unless game.json
    matches. Recording runs on the drawn game itself (its own demonstrators, as `ichain record` does)."""
    return cached_store(job.work / f"game-{job.index:02d}", "game.json", game_key(job), p, job.refresh,
                        lambda logs: record_demonstrations(CarGame(**job.params), p, logs, episodes=EPISODES,
                                                           seed=record_seed(job.seed, job.index), steps=STEPS),
                        lambda text: log(f"game {job.index:02d}: {text}"))


def cached_store(folder: Path, key_name: str, key: dict[str, Any], p: Pipeline, refresh: bool,
                 record: Callable[[Path], Any], log: Callable[[str], None]) -> tuple[Store, bool, float]:
    """(the folder's store, whether it came from the cache, seconds spent): `record` logs into folder/logs and
    learn them into folder/store, unless folder/`key_name` holds `key` (written last: a folder whose key file
    is there is complete)."""
    key_file, logs, store = folder / key_name, folder / "logs", folder / "store"
    start = time.perf_counter()
    if not refresh and key_file.exists():
        try:
            if json.loads(key_file.read_text(encoding="utf-8")) == json.loads(json.dumps(key)):
                return open_store(store), True, time.perf_counter() - start
        except Exception as err:  # a damaged cache is redone, not trusted
            log(f"cache unusable ({type(err).__name__}: {err}); relearning")
    key_file.unlink(missing_ok=True)            # until the store is saved, the folder is not a cache
    for old in (logs, store):
        shutil.rmtree(old, ignore_errors=True)
    folder.mkdir(parents=True, exist_ok=True)
    record(logs)
    result = learn(p, segment(p, iter_episodes([logs], p)))
    st = save_store(store, result.manifest, result.blobs)
    write_json(key_file, key)
    return st, False, time.perf_counter() - start


def draw_tracks(job: GameJob, p: Pipeline) -> list[tuple[str, Path, np.ndarray]]:
    """The game's tracks (kind, CSV path, waypoints as read back from the CSV), alternating smooth and polyline."""
    folder = job.work / f"game-{job.index:02d}" / "tracks"
    out = []
    for j in range(job.tracks):
        kind = KINDS[j % len(KINDS)]
        points = random_track(np.random.default_rng([job.seed, job.index, 1, j]), kind)
        path = save_track(folder / f"track-{j}-{kind}.csv", points)
        out.append((kind, path, load_track(path, p, "car")))    # what `ichain execute --track` would follow
    return out


# -- controllers, across the controller rewrite ------------------------------------------------
def controller_factory(p: Pipeline, st: Store, kind: str) -> Callable[[np.ndarray], Any]:
    """waypoints -> a fresh controller of `kind`. With plan.track_control (and its follow_track), its
    build_track_controller, the compiled chain shared across the game's tracks as `ichain demo` does;
    before it, kind greedy is the old ChainController that follow_track(env, p, c, waypoints) drives."""
    if takes_waypoints():
        if kind != "greedy":
            raise ValueError(f"controller {kind!r} needs ichain_cli.plan.track_control; this tree has only greedy")
        levels = build_levels(p, st.manifest, chain_to(p, chain_top(p)))
        return lambda waypoints: ChainController(p, levels, st.model, margin=0.9)
    from ichain_cli.plan import track_control
    accepts = inspect.signature(track_control.build_track_controller).parameters
    extra: dict[str, Any] = {}
    if kind != "greedy" and "chain" in accepts and hasattr(track_control, "ChainModel"):
        levels = build_levels(p, st.manifest, chain_to(p, chain_top(p)), inverses=False)
        extra["chain"] = track_control.ChainModel(p, levels, st.model, st.support)
    elif "support" in accepts:
        extra["support"] = st.support
    return lambda waypoints: track_control.build_track_controller(p, st.manifest, st.model, waypoints, kind, **extra)


def takes_waypoints() -> bool:
    """Whether follow_track is the old one, which takes the waypoints beside a ChainController."""
    return "waypoints" in inspect.signature(follow_track).parameters


def run_track(env: CarGame, p: Pipeline, controller: Any, waypoints: np.ndarray, seed: int, max_steps: int) -> Any:
    if takes_waypoints():
        return follow_track(env, p, controller, waypoints, seed=seed, max_steps=max_steps)
    return follow_track(env, p, controller, seed=seed, max_steps=max_steps)


# -- the worker ----------------------------------------------------------------------------------
def _limit_threads() -> None:
    """Pool initializer: one BLAS/OpenMP thread per process, so --jobs processes share the cores without
    oversubscribing them (the OpenMP runtime of the boosted trees is loaded first, so the limit reaches it)."""
    import sklearn.ensemble  # noqa: F401
    from threadpoolctl import threadpool_limits
    threadpool_limits(limits=1)


def log_stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def run_game(job: GameJob) -> dict[str, Any]:
    """Prepare one game and run every (track, controller); the rows and the game's own record."""
    p = load_pipeline("car_game")
    game: dict[str, Any] = {"game": job.index, "params": job.params}
    rows: list[dict[str, Any]] = []
    start = time.perf_counter()
    try:
        st, cached, prepare_s = prepare_game(job, p, log_stderr)
        game.update(cached=cached, prepare_s=prepare_s)
        log_stderr(f"game {job.index:02d}: {'store reused' if cached else 'recorded and learned'} in {prepare_s:.1f} s "
                   f"({describe(job.params)})")
        tracks = draw_tracks(job, p)
    except Exception as err:  # one broken game is reported, the others go on
        game["error"] = f"{type(err).__name__}: {err}"
        game["traceback"] = traceback.format_exc()
        return {"game": game, "rows": rows, "wall_s": time.perf_counter() - start}
    speed = job.params["max_speed_px"] * job.params["ticks"]      # px per control step at full deflection
    for kind_name in job.controllers:
        setup = time.perf_counter()
        try:
            make = controller_factory(p, st, kind_name)
        except Exception as err:
            game.setdefault("controller_errors", {})[kind_name] = f"{type(err).__name__}: {err}"
            make = None
        game.setdefault("setup_s", {})[kind_name] = time.perf_counter() - setup
        for j, (track_kind, path, waypoints) in enumerate(tracks):
            length = path_length(waypoints)
            row: dict[str, Any] = {"game": job.index, "track": j, "track_kind": track_kind, "track_file": str(path),
                                   "track_length_px": length, "controller": kind_name, "reset_seed": j,
                                   "params": job.params}
            # a budget of step_budget times the steps the track takes at the game's full speed
            max_steps = int(math.ceil(job.step_budget * length / speed)) + 20
            run_start = time.perf_counter()
            try:
                if make is None:
                    raise RuntimeError(game["controller_errors"][kind_name])
                result = run_track(CarGame(**job.params), p, make(waypoints), waypoints, j, max_steps)
                row.update(result.metrics)
                if result.failure:
                    row["failure"] = result.failure
            except Exception as err:
                row["error"] = f"{type(err).__name__}: {err}"
                row["success"] = False
            row["wall_s"] = time.perf_counter() - run_start
            row["max_steps"] = max_steps
            rows.append(row)
    return {"game": game, "rows": rows, "wall_s": time.perf_counter() - start}


# -- the report ----------------------------------------------------------------------------------
def _fmt(value: float | None, digits: int = 3) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def summarise(rows: list[dict[str, Any]], controller: str) -> dict[str, Any]:
    mine = [r for r in rows if r["controller"] == controller]
    ran = [r for r in mine if "error" not in r]
    mean = np.array([r["mean_error_px"] for r in ran], dtype=float)
    worst = np.array([r["max_error_px"] for r in ran], dtype=float)
    cover = np.array([r["coverage"] for r in ran], dtype=float)
    p50 = [r.get("compute_ms_p50", r.get("compute_ms_per_step")) for r in ran]
    p99 = [r.get("compute_ms_p99") for r in ran]
    p50 = np.array([v for v in p50 if v is not None], dtype=float)
    p99 = np.array([v for v in p99 if v is not None], dtype=float)
    stat = (lambda a, f: float(f(a)) if a.size else None)
    return {
        "controller": controller, "runs": len(mine), "errors": len(mine) - len(ran),
        "mean_error_median": stat(mean, np.median), "mean_error_p90": stat(mean, lambda a: np.percentile(a, 90)),
        "mean_error_worst": stat(mean, np.max), "max_error_worst": stat(worst, np.max),
        "coverage_min": stat(cover, np.min), "coverage_below_099": int(np.sum(cover < 0.99)) + len(mine) - len(ran),
        "success": int(sum(bool(r.get("success")) for r in mine)),
        "compute_ms_p50": stat(p50, np.median), "compute_ms_p99": stat(p99, np.median),
        "compute_ms_p99_worst": stat(p99, np.max),
        "compute_p50_is_mean": any("compute_ms_p50" not in r and "compute_ms_per_step" in r for r in ran),
        "wall_s_median": stat(np.array([r["wall_s"] for r in mine]), np.median),
    }


def table(summaries: list[dict[str, Any]]) -> str:
    lines = ["| controller | runs | mean err median | p90 | worst | max err worst | coverage min | runs < 0.99 "
             "| success | ms/step p50 | p99 (median run) | p99 (worst run) | wall s/run |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in summaries:
        runs = f"{s['runs']}" + (f" ({s['errors']} errors)" if s["errors"] else "")
        p50 = _fmt(s["compute_ms_p50"], 1) + (" (mean)" if s["compute_p50_is_mean"] and s["compute_ms_p50"] else "")
        lines.append(f"| {s['controller']} | {runs} | {_fmt(s['mean_error_median'])} px | {_fmt(s['mean_error_p90'])} px "
                     f"| {_fmt(s['mean_error_worst'])} px | {_fmt(s['max_error_worst'], 2)} px | {_fmt(s['coverage_min'], 4)} "
                     f"| {s['coverage_below_099']} | {s['success']}/{s['runs']} | {p50} | {_fmt(s['compute_ms_p99'], 1)} "
                     f"| {_fmt(s['compute_ms_p99_worst'], 1)} | {_fmt(s['wall_s_median'], 1)} |")
    return "\n".join(lines)


def badness(row: dict[str, Any]) -> tuple:
    """Runs that errored, then unfinished ones (least covered first), then by mean tracking error."""
    if "error" in row:
        return (0, 0.0, 0.0)
    finished = bool(row.get("success")) and row.get("coverage", 0.0) >= 0.99
    return (2 if finished else 1, row.get("coverage", 0.0) if not finished else 0.0, -row["mean_error_px"])


def worst_runs(rows: list[dict[str, Any]], controller: str, n: int = 5) -> list[str]:
    out = []
    for r in sorted((r for r in rows if r["controller"] == controller), key=badness)[:n]:
        if "error" in r:
            what = f"ERROR {r['error']}"
        else:
            what = (f"mean {r['mean_error_px']:.3f} px, max {r['max_error_px']:.2f} px, coverage {r['coverage']:.4f}, "
                    f"{'ok' if r.get('success') else 'UNFINISHED'}, {r['steps']} steps")
            if r.get("failure"):
                what += f", {r['failure']}"
        out.append(f"- {controller} game {r['game']:02d} track {r['track']} ({r['track_kind']}, "
                   f"{r['track_length_px']:.0f} px): {what}\n    game: {describe(r['params'])}")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--games", type=int, default=30, help="games drawn from the family (default 30)")
    parser.add_argument("--tracks", type=int, default=5, help="random tracks per game, alternating smooth/polyline")
    parser.add_argument("--seed", type=int, default=0, help="draws the games, their logs and their tracks")
    parser.add_argument("--work", type=Path, required=True, help="folder for each game's logs, store and tracks")
    parser.add_argument("--controller", default="follow,mpc",
                        help=f"comma-separated controllers (this tree: {', '.join(known_controllers())})")
    parser.add_argument("--jobs", type=int, default=2, help="games run in parallel processes (default 2)")
    parser.add_argument("--step-budget", type=float, default=4.0,
                        help="a run may take this many times the steps its track needs at full speed (default 4)")
    parser.add_argument("--refresh", action="store_true", help="record and learn again even where game.json matches")
    parser.add_argument("--json", type=Path, dest="json_out", help="write every run's row to this JSON file")
    args = parser.parse_args(argv)
    controllers = tuple(c.strip() for c in args.controller.split(",") if c.strip())
    unknown = [c for c in controllers if c not in known_controllers()]
    if not controllers or unknown:
        parser.error(f"unknown controller(s) {unknown or controllers}: this tree has {', '.join(known_controllers())}")
    if args.games < 1 or args.tracks < 1 or args.jobs < 1 or args.seed < 0 or not args.step_budget > 0:
        parser.error("--games, --tracks and --jobs must be >= 1, --seed >= 0, --step-budget > 0")
    args.work.mkdir(parents=True, exist_ok=True)
    jobs = [GameJob(i, args.seed, draw_game(np.random.default_rng([args.seed, i, 0])), args.work.resolve(),
                    args.tracks, controllers, args.step_budget, args.refresh) for i in range(args.games)]
    for var in THREAD_VARS:     # read by the BLAS/OpenMP runtimes as the workers load them
        os.environ[var] = "1"
    start = time.perf_counter()
    results: list[dict[str, Any]] = []
    with ProcessPoolExecutor(max_workers=min(args.jobs, len(jobs)), mp_context=multiprocessing.get_context("spawn"),
                             initializer=_limit_threads) as pool:
        futures = {pool.submit(run_game, job): job for job in jobs}
        for n, future in enumerate(as_completed(futures), 1):
            result = future.result()
            results.append(result)
            game, rows = result["game"], result["rows"]
            if "error" in game:
                log_stderr(f"[{n}/{len(jobs)}] game {game['game']:02d} FAILED: {game['error']}")
                continue
            parts = []
            for c in controllers:
                mine = [r for r in rows if r["controller"] == c]
                errs = [r["mean_error_px"] for r in mine if "mean_error_px" in r]
                ok = sum(bool(r.get("success")) for r in mine)
                parts.append(f"{c} mean err {_fmt(float(np.mean(errs)) if errs else None)} px, {ok}/{len(mine)} done")
            log_stderr(f"[{n}/{len(jobs)}] game {game['game']:02d} in {result['wall_s']:.1f} s: " + "; ".join(parts))
    wall = time.perf_counter() - start
    results.sort(key=lambda r: r["game"]["game"])
    rows = [row for r in results for row in r["rows"]]
    summaries = [summarise(rows, c) for c in controllers]
    print(f"{args.games} games x {args.tracks} tracks, seed {args.seed}, {len(rows)} runs, {wall:.1f} s wall "
          f"({args.jobs} jobs)\n")
    print(table(summaries))
    if any(s["compute_p50_is_mean"] for s in summaries):
        print("\n(mean): this tree's follow_track reports the mean compute per step, not its median")
    failed = [r["game"] for r in results if "error" in r["game"]]
    for game in failed:
        print(f"\ngame {game['game']:02d} failed: {game['error']}")
    for c in controllers:
        print(f"\nworst runs of {c}:")
        print("\n".join(worst_runs(rows, c)) or "- none")
    if args.json_out:
        write_json(args.json_out, {"seed": args.seed, "games": [r["game"] for r in results], "controllers": list(controllers),
                                   "wall_s": wall, "summary": summaries, "runs": rows})
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
