"""The experiments' runs: demonstrations recorded per data budget and seed, each method learned from them and run
on the same tracks in the same closed loop (`execute.run`), one row per (method, budget, seed, track).

The claims measured (paper Sect. 1, 3.1, 5.1, 7): a factored chain needs less data than a model of the whole
chain ("models that are unaware of intermediate objects must represent — and therefore learn — the compound
interaction of the robot monolithically"), and a changed game is relearned in its own edge alone ("the robot
need only re-learn the interaction between the joystick and the new game").

Methods, each from its own kind of demonstration on the same budget of control steps:

- factored: the store `ichain learn` makes from half robot self-play (hand -> joystick) and half human
  driving (joystick -> car), as the paper's Sect. 5.1; the `follow` controller (`plan.track_control`).
- monolithic: one inverse of the whole chain from end-to-end logs (the robot babbling while the car moves),
  ichain's estimator families chosen by cross-validation (`learn.monolithic.MonolithicInverse`).
- bc: a behaviour-cloning policy from the same end-to-end logs (`learn.monolithic.BehaviourCloning`).

Both baselines head along the path as Algorithm 1's greedy controller does (`plan.monolithic`).
"""

from __future__ import annotations

import math
import multiprocessing
import shutil
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ichain_cli.errors import UsageError, did_you_mean
from ichain_cli.execute import TrackPolicy, load_track, reset, run
from ichain_cli.learn.fit import learn
from ichain_cli.learn.monolithic import (
    BehaviourCloning,
    EndToEnd,
    MonolithicInverse,
    cloning_features,
    command_types,
    monolithic_features,
)
from ichain_cli.learn.segment import segment
from ichain_cli.logs.reader import iter_episodes
from ichain_cli.plan.follow import build_levels, chain_to, chain_top
from ichain_cli.plan.monolithic import PolicyController, learned_reach
from ichain_cli.plan.track_control import ChainModel, FollowController, TrackController
from ichain_cli.plan.tracks import KINDS, path_length, random_track
from ichain_cli.record import record_demonstrations
from ichain_cli.sim.car_game import CarGame
from ichain_cli.sim.registry import make_simulator, simulator_pipeline
from ichain_cli.spec import DEFAULT_MAX_STEPS, Pipeline
from ichain_cli.store.store import Store, open_store, save_store

METHODS = ("factored", "monolithic", "bc")
SAMPLE_STEPS = (50, 100, 200, 500, 1000, 2000)
QUICK_STEPS = (100, 500)
TRANSFER_LOGS = (0, 1, 2, 5, 10)
QUICK_TRANSFER_LOGS = (0, 2)
LOG_STEPS = 100                 # control steps per demonstration log, as `ichain record` writes them
BASE_STEPS = 1000               # the transfer's first game: the paper's 500 steps per edge
PAPER_ERROR_PX = 0.790          # Sect. 5.1, its first trajectory (1.248 and 1.866 px on the other two)
COVERED = 0.99                  # of the path: a run that got this far finished it
DEMONSTRATIONS = ("self_play", "human_drive", "end_to_end")   # the kinds the methods learn from
# the changed games of the transfer experiment, from the game as it was: the same joystick, another vehicle
CHANGES: dict[str, Callable[[Any], dict[str, Any]]] = {
    "rotated": lambda game: {"rotation_deg": game.rotation_deg + 90.0},    # at right angles to the stick
    "mirrored": lambda game: {"rotation_deg": game.rotation_deg + 180.0},  # both axes reversed
    "half_speed": lambda game: {"max_speed_px": game.max_speed_px / 2},
}


@dataclass(frozen=True)
class Game:
    """The car game a point runs on, made afresh for every recording and run: the built-in CarGame, or a
    simulator of the car_game pipeline named as `ichain --sim` names one (`package.module:Class`), with
    keyword `params` (a changed game). Plain data, so it crosses into worker processes."""

    sim: str | None = None
    params: tuple[tuple[str, Any], ...] = ()

    def __call__(self) -> Any:
        kwargs = dict(self.params)
        if self.sim is None:
            return CarGame(**kwargs)
        cls = type(make_simulator(self.sim).unwrapped)
        try:
            return cls(**kwargs)
        except TypeError as err:
            raise UsageError(f"{cls.__name__} does not take the changed game's parameters {sorted(kwargs)}: {err}",
                             where="--sim", hint="the transfer experiment changes a CarGame's rotation_deg or "
                                                 "max_speed_px; give a CarGame subclass") from err

    def changed(self, change: str) -> Game:
        """This game with the vehicle changed by CHANGES[change] (a UsageError naming the changes if unknown)."""
        if change not in CHANGES:
            raise UsageError(f"unknown change '{change}' ({did_you_mean(change, CHANGES)})", where="--change")
        try:
            new = CHANGES[change](self())
        except AttributeError as err:
            raise UsageError(f"the simulator has no {err.name}: the transfer experiment changes a CarGame's "
                             "rotation_deg or max_speed_px", where="--sim", hint="give a CarGame subclass") from err
        return Game(self.sim, tuple({**dict(self.params), **new}.items()))


def check_game(p: Pipeline, game: Game) -> None:
    """A UsageError unless the game follows the car_game pipeline and records the demonstrations the methods
    learn from (self_play, human_drive, end_to_end)."""
    env = game()
    declared = simulator_pipeline(env, game.sim or "CarGame")
    if not p.names_this_domain(declared):
        raise UsageError(f"the experiments run on the car game; this simulator is for pipeline '{declared}'",
                         where="--sim", hint="a simulator of the car_game pipeline (a CarGame subclass)")
    kinds = {d.kind for d in getattr(env.unwrapped, "demonstrations", ()) or ()}
    missing = [k for k in DEMONSTRATIONS if k not in kinds]
    if missing:
        raise UsageError(f"the simulator records no {', '.join(missing)} demonstrations (it has: "
                         f"{', '.join(sorted(kinds)) or 'none'})", where="--sim",
                         hint="subclass ichain_cli.sim.car_game.CarGame, whose demonstrators record them")


@dataclass(frozen=True)
class Track:
    """A track the methods follow: a bundled task's, or one drawn from the random family (`plan.tracks`)."""

    name: str
    waypoints: np.ndarray
    bundled: bool


def experiment_tracks(p: Pipeline, random_tracks: int, seed: int = 0) -> list[Track]:
    """The pipeline's track tasks, then `random_tracks` random ones (smooth and polyline in turn), track j drawn
    from the generator seeded by (seed, j): the same tracks for every method, budget and seed."""
    tracks = [Track(name, load_track(p.resolve(task.track), p, chain_top(p)), True)   # type: ignore[arg-type]
              for name, task in p.tasks.items() if task.track]
    for j in range(random_tracks):
        kind = KINDS[j % len(KINDS)]
        tracks.append(Track(f"random-{j}-{kind}", random_track(np.random.default_rng([seed, j]), kind), False))
    return tracks


def check_methods(methods: Iterable[str]) -> tuple[str, ...]:
    out = tuple(methods)
    for m in out:
        if m not in METHODS:
            raise UsageError(f"unknown method '{m}' ({did_you_mean(m, METHODS)})", where="--method")
    return out


def split_budget(steps: int) -> tuple[int, int]:
    """(logs, control steps per log) for a budget of `steps`: logs of at most LOG_STEPS steps, as few as hold it."""
    if steps < 1:
        raise UsageError(f"a data budget is a positive number of control steps, got {steps}", where="--steps")
    logs = math.ceil(steps / LOG_STEPS)
    return logs, math.ceil(steps / logs)


@dataclass
class Method:
    """A method learned from its data, ready to follow tracks: `make(waypoints)` gives a fresh controller."""

    name: str
    make: Callable[[np.ndarray], TrackController]
    data_steps: int
    info: dict[str, Any] = field(default_factory=dict)


# -- learning each method ------------------------------------------------------------------------
def record(game: Game, p: Pipeline, out: Path, kinds: list[str], steps: int, seed: int) -> int:
    """Record `steps` control steps of each of `kinds` into `out` (replacing what is there); the transitions written."""
    logs, per_log = split_budget(steps)
    written = record_demonstrations(game(), p, out, episodes=logs, seed=seed, kinds=kinds, steps=per_log,
                                    overwrite=True)
    return sum(w.steps - 1 for w in written)   # a log of n steps holds n + 1 states


def learn_store(p: Pipeline, logs: list[Path], store: Path, previous: Store | None = None) -> Store:
    """What `ichain learn` does: segment the logs and fit every model into `store`, reusing `previous`'s models
    where their data is unchanged (`previous` must be the store at `store` itself, as in `ichain learn`)."""
    seg = segment(p, iter_episodes(logs, p))
    result = learn(p, seg, previous=previous.manifest if previous else None,
                   exists=previous.has if previous else (lambda e: False),
                   load=previous.model if previous else None, logs=[str(log) for log in logs])
    return save_store(store, result.manifest, result.blobs)


def factored(p: Pipeline, st: Store, data_steps: int) -> Method:
    """The chain's store driven by the `follow` controller, its compiled models shared across tracks."""
    levels = build_levels(p, st.manifest, chain_to(p, chain_top(p)), inverses=False)
    chain = ChainModel(p, levels, st.model, st.support)
    info = {"reused": sorted(name for name, e in st.manifest.edges.items() if e.reused),
            "estimators": {name: e.models["forward"].estimator for name, e in st.manifest.edges.items()
                           if "forward" in e.models}}
    return Method("factored", lambda waypoints: FollowController(chain, waypoints), data_steps, info)


def end_to_end(p: Pipeline, logs: list[Path], methods: tuple[str, ...]) -> list[Method]:
    """The monolithic baselines asked for, fitted from the end-to-end logs."""
    chain = chain_to(p, chain_top(p))
    data = EndToEnd.of(p, chain, iter_episodes(logs, p))
    reach = _top_reach(p, chain, data)
    out = []
    if "monolithic" in methods:
        inverse = MonolithicInverse(types=command_types(p)).fit(*data.inverse_rows())
        out.append(Method("monolithic", _controller(p, chain, lambda s, w: inverse.predict(monolithic_features(s, w)),
                                                    reach), data.n,
                          {"estimator": inverse.estimator_, "params": inverse.params_, "reach_px": reach}))
    if "bc" in methods:
        policy = BehaviourCloning(types=command_types(p)).fit(*data.cloning_rows())
        out.append(Method("bc", _controller(p, chain, lambda s, w: policy.predict(cloning_features(s, w)), reach),
                          data.n, {"hidden": list(policy.hidden), "reach_px": reach}))
    return out


def _top_reach(p: Pipeline, chain: list[str], data: EndToEnd) -> float:
    variables = list(p.objects[chain[-1]].variables)
    xy = [variables.index("x"), variables.index("y")]
    return learned_reach(data.next_states[-1][:, xy] - data.states[-1][:, xy])


def _controller(p: Pipeline, chain: list[str], policy: Callable[[list[np.ndarray], np.ndarray], np.ndarray],
                reach: float) -> Callable[[np.ndarray], TrackController]:
    return lambda waypoints: PolicyController(p, chain, policy, waypoints, reach)


# -- running -------------------------------------------------------------------------------------
def max_steps_for(game: Any, waypoints: np.ndarray) -> int:
    """Control steps a run of the track gets: three times what it takes at the game's full speed, plus 20
    (DEFAULT_MAX_STEPS for a game that does not say its speed). The harness knows the game it runs; no
    method sees this beyond being stopped by it."""
    speed, ticks = getattr(game, "max_speed_px", None), getattr(game, "ticks", None)
    if not speed or not ticks:
        return DEFAULT_MAX_STEPS
    return int(math.ceil(3.0 * path_length(waypoints) / (speed * ticks))) + 20


def follow(p: Pipeline, method: Method, track: Track, game: Any, seed: int) -> dict[str, Any]:
    """One run of a method on a track from the game's reset for `seed`: the row's metrics."""
    start = time.perf_counter()
    row: dict[str, Any] = {"track": track.name, "bundled": track.bundled}
    try:
        controller = method.make(track.waypoints)
        obs, info = reset(game, p, seed)
        result = run(game, p, TrackPolicy(controller), obs, info, max_steps=max_steps_for(game, track.waypoints))
        m = result.metrics
        row.update(mean_error_px=float(m["mean_error_px"]), max_error_px=float(m["max_error_px"]),
                   coverage=float(m["coverage"]), success=bool(m["success"]), run_steps=int(m["steps"]))
        if result.failure:
            row["failure"] = result.failure
    except Exception as err:   # a method that cannot follow a track with this little data is a result, not a crash
        row.update(mean_error_px=None, max_error_px=None, coverage=0.0, success=False, run_steps=0,
                   error=f"{type(err).__name__}: {err}")
    row["wall_s"] = time.perf_counter() - start
    return row


# -- the experiments -----------------------------------------------------------------------------
Progress = Callable[[str, list[dict[str, Any]]], None]   # (the point done, its rows)


def sample_efficiency(p: Pipeline, *, steps: Iterable[int], seeds: Iterable[int], tracks: list[Track], work: Path,
                      methods: tuple[str, ...] = METHODS, game: Game = Game(), jobs: int = 1,
                      progress: Progress = lambda text, rows: None) -> list[dict[str, Any]]:
    """Tracking error against the number of demonstration steps, per method (module docstring). Budget n, seed s:
    the factored method learns from n/2 self-play and n/2 human-driving steps, the baselines from n
    end-to-end steps, each recorded with seed s (a larger budget's logs begin with a smaller one's); every
    run resets the game with seed s. Points (n, s) run in `jobs` processes."""
    points = [(p, int(n), int(seed), tracks, work, methods, game) for n in steps for seed in seeds]
    return run_points(_sample_point, points, jobs, progress, lambda point: f"{point[1]} steps, seed {point[2]}")


def _sample_point(p: Pipeline, n: int, seed: int, tracks: list[Track], work: Path, methods: tuple[str, ...],
                  game: Game) -> list[dict[str, Any]]:
    head = {"steps": n}
    folder = work / f"steps-{n}" / f"seed-{seed}"
    rows: list[dict[str, Any]] = []
    if "factored" in methods:
        def build_factored() -> list[Method]:
            written = record(game, p, folder / "factored-logs", ["self_play", "human_drive"], n // 2, seed)
            st = learn_store(p, [folder / "factored-logs"], _fresh(folder / "store"))
            return [factored(p, st, written)]
        rows += learned_runs(p, build_factored, ("factored",), tracks, game, head, seed)
    baselines = tuple(m for m in methods if m != "factored")
    if baselines:
        def build_baselines() -> list[Method]:
            record(game, p, folder / "end-to-end-logs", ["end_to_end"], n, seed)
            return end_to_end(p, [folder / "end-to-end-logs"], baselines)
        rows += learned_runs(p, build_baselines, baselines, tracks, game, head, seed)
    return rows


def transfer(p: Pipeline, *, change: str, logs: Iterable[int], seeds: Iterable[int], tracks: list[Track], work: Path,
             methods: tuple[str, ...] = METHODS, base_steps: int = BASE_STEPS, game: Game = Game(), jobs: int = 1,
             progress: Progress = lambda text, rows: None) -> list[dict[str, Any]]:
    """Tracking error on a changed game against the number of new logs (module docstring). Per seed, every
    method first learns the sample game from `base_steps` steps (as in `sample_efficiency`); then on the game
    changed by CHANGES[change], with N new logs of LOG_STEPS steps: the factored store relearns joystick -> car
    from N human-driving logs, its hand -> joystick reused from the store (the same self-play logs: unchanged
    data); the baselines relearn from N end-to-end logs (their models hold the whole chain: nothing of the old
    one can be kept apart from the changed part). N = 0 runs the first game's methods on the changed game.
    Seeds run in `jobs` processes."""
    game.changed(change)    # an unknown change is refused before any work
    points = [(p, change, tuple(int(n) for n in logs), int(seed), tracks, work, methods, base_steps, game)
              for seed in seeds]
    return run_points(_transfer_point, points, jobs, progress, lambda point: f"{change}, seed {point[3]}")


def _transfer_point(p: Pipeline, change: str, logs: tuple[int, ...], seed: int, tracks: list[Track], work: Path,
                    methods: tuple[str, ...], base_steps: int, game: Game) -> list[dict[str, Any]]:
    changed = game.changed(change)
    folder = work / change / f"seed-{seed}"
    base_logs, base = folder / "base-factored-logs", folder / "base-store"
    rows: list[dict[str, Any]] = []
    baselines = tuple(m for m in methods if m != "factored")
    for n in logs:
        head = {"steps": n * LOG_STEPS, "logs": n, "change": change}
        if "factored" in methods:
            def build_factored(n: int = n) -> list[Method]:
                if not (base / "manifest.json").exists():
                    record(game, p, base_logs, ["self_play", "human_drive"], base_steps // 2, seed)
                    learn_store(p, [base_logs], _fresh(base))
                if n == 0:
                    return [factored(p, open_store(base), 0)]
                new_logs = folder / f"new-{n}-human-logs"
                written = record(changed, p, new_logs, ["human_drive"], n * LOG_STEPS, 1000 + seed)
                store = _fresh(folder / f"store-{n}")
                shutil.copytree(base, store)     # relearned in place, as `ichain learn` on the same store
                self_play = sorted(base_logs.glob("self_play-*.mcap"))
                return [factored(p, learn_store(p, self_play + [new_logs], store, previous=open_store(store)), written)]
            rows += learned_runs(p, build_factored, ("factored",), tracks, changed, head, seed)
        if baselines:
            def build_baselines(n: int = n) -> list[Method]:
                if n == 0:
                    logs_dir = folder / "base-end-to-end-logs"
                    record(game, p, logs_dir, ["end_to_end"], base_steps, seed)
                else:
                    logs_dir = folder / f"new-{n}-end-to-end-logs"
                    record(changed, p, logs_dir, ["end_to_end"], n * LOG_STEPS, 1000 + seed)
                return end_to_end(p, [logs_dir], baselines)
            rows += learned_runs(p, build_baselines, baselines, tracks, changed, head, seed)
    return rows


def learned_runs(p: Pipeline, build: Callable[[], list[Method]], names: tuple[str, ...], tracks: list[Track],
                 game: Game, head: dict[str, Any], seed: int) -> list[dict[str, Any]]:
    """The rows of the methods `build` learns, each run on every track; where it cannot learn them (too little
    data for a model at all), rows that say so."""
    try:
        methods = build()
    except Exception as err:
        return [{"method": name, **head, "seed": seed, "data_steps": 0, "track": t.name, "bundled": t.bundled,
                 "mean_error_px": None, "max_error_px": None, "coverage": 0.0, "success": False, "run_steps": 0,
                 "error": f"{type(err).__name__}: {err}", "wall_s": 0.0} for name in names for t in tracks]
    rows = []
    for method in methods:
        for track in tracks:
            rows.append({"method": method.name, **head, "seed": seed, "data_steps": method.data_steps,
                         **follow(p, method, track, game(), seed), "info": method.info})
    return rows


def run_points(fn: Callable[..., list[dict[str, Any]]], points: list[tuple[Any, ...]], jobs: int,
               progress: Progress, name: Callable[[tuple[Any, ...]], str]) -> list[dict[str, Any]]:
    """fn(*point) for every point, in `jobs` processes (each with one BLAS/OpenMP thread), rows in the points'
    order whatever order they finish in; `progress` hears of each point done, with its rows (so that a run
    cut short keeps what it did)."""
    if jobs <= 1 or len(points) <= 1:
        out = []
        for point in points:
            out.append(fn(*point))
            progress(name(point), out[-1])
        return [row for rows in out for row in rows]
    results: dict[int, list[dict[str, Any]]] = {}
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_one_thread)
    try:
        futures = {pool.submit(fn, *point): k for k, point in enumerate(points)}
        for future in as_completed(futures):
            k = futures[future]
            results[k] = future.result()
            progress(name(points[k]), results[k])
    except BaseException:
        # interrupted (Ctrl-C, SIGTERM) or a point failed: the workers' points in flight are dropped, not left
        # running on their own after this process ends
        for process in list(getattr(pool, "_processes", {}).values()):
            process.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()
    return [row for k in range(len(points)) for row in results[k]]


def _one_thread() -> None:
    from threadpoolctl import threadpool_limits
    threadpool_limits(1)


def _fresh(folder: Path) -> Path:
    shutil.rmtree(folder, ignore_errors=True)
    return folder


__all__ = ["BASE_STEPS", "CHANGES", "COVERED", "DEMONSTRATIONS", "Game", "LOG_STEPS", "METHODS", "Method", "PAPER_ERROR_PX", "QUICK_STEPS",
           "QUICK_TRANSFER_LOGS", "SAMPLE_STEPS", "TRANSFER_LOGS", "Track", "check_game", "check_methods", "experiment_tracks",
           "sample_efficiency", "split_budget", "transfer"]
