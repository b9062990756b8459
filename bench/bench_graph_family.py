"""Graph tasks on simulators nobody tuned for (issue #16): per drawn dispenser, learn from demonstrations
recorded on it, run the task over several seeds, and judge each run from the simulator's true state.

Run: .venv/bin/python bench/bench_graph_family.py --sim water_dispenser --members 20 --seeds 3 --seed 0 --work DIR

Members come from bench/graph_family.py (`draw`); member i is drawn from the generator seeded by
(seed, i), so the first members of a larger run are those of a smaller one. Per member, in
DIR/<sim>-XX/: EPISODES logs of each demonstration kind recorded on that member by its own scripted
demonstrators (`logs/`), the store learned from them (`store/`) and `member.json` (the parameters and
seeds: the cache key; logs and store are reused while it matches, `--refresh` relearns). Each
(member, seed) run resets to the task's start for that seed, as `ichain execute --task` does.

`--task` picks another task of the pipeline (heat_tank, set_power) and `--method collapsed` plans it
with the graph's collapsed MDP (issue #18: `plan.collapsed_graph`, built and solved per member from its
store) instead of the sequencer.

hot_water is judged as issue #16 states it, from the true state at the end: cup temp >= 0.9, at least
90 % of the water the cup started with, the cup within 2 cm of its start (robot frame), hand open.
heat_food likewise: food temp >= 0.8, the door shut, the oven off, the food within the task's 3 cm
of its start in each coordinate, hand open.
Members run in parallel processes (`--jobs`), each with BLAS/OpenMP held to one thread.
"""

from __future__ import annotations

import argparse
import hashlib
import multiprocessing
import os
import sys
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))   # graph_family, beside this file, in every process

from bench_family import THREAD_VARS, _fmt, _limit_threads, cached_store, log_stderr, record_seed, write_json  # noqa: E402
from graph_family import FAMILIES, describe, draw  # noqa: E402

from ichain_cli.execute import reset, run, run_goal_task  # noqa: E402
from ichain_cli.plan.collapsed import TensorCache, object_grids  # noqa: E402
from ichain_cli.plan.collapsed_graph import (  # noqa: E402
    build_graph,
    check_size,
    graph_policy,
    robot_points,
    solve,
    subgraph,
)
from ichain_cli.plan.status import InteractionFilter  # noqa: E402
from ichain_cli.record import record_demonstrations  # noqa: E402
from ichain_cli.sim.microwave import DOOR_SHUT_RAD, Microwave  # noqa: E402
from ichain_cli.sim.water_dispenser import WaterDispenser  # noqa: E402
from ichain_cli.spec import Pipeline, load_pipeline  # noqa: E402
from ichain_cli.store.store import Store  # noqa: E402

EPISODES = 2            # logs of each demonstration kind per member, as the sample logs
CACHE_FORMAT = 1        # bump when what a member folder holds changes
TASKS = {"water_dispenser": "hot_water", "microwave": "heat_food"}
SIMULATORS = {"water_dispenser": WaterDispenser, "microwave": Microwave}


@dataclass(frozen=True)
class MemberJob:
    sim: str
    index: int
    seed: int
    params: dict[str, Any]
    work: Path
    seeds: tuple[int, ...]
    refresh: bool
    task: str = ""
    method: str = "sequence"


def member_key(job: MemberJob) -> dict[str, Any]:
    """What a member folder's logs and store depend on (the pipeline too, but its tasks: a changed spec
    relearns, a new task does not)."""
    spec = load_pipeline(job.sim).model_dump_json(by_alias=True, exclude={"tasks"})
    return {"format": CACHE_FORMAT, "sim": job.sim, "index": job.index, "seed": job.seed, "params": job.params,
            "record_seed": record_seed(job.seed, job.index), "episodes": EPISODES,
            "pipeline": hashlib.sha256(spec.encode()).hexdigest()}


def prepare_member(job: MemberJob, p: Pipeline) -> tuple[Store, bool, float]:
    """(the member's store, whether it came from the cache, seconds spent): record and learn unless
    member.json matches."""
    return cached_store(job.work / f"{job.sim}-{job.index:02d}", "member.json", member_key(job), p, job.refresh,
                        lambda logs: record_demonstrations(SIMULATORS[job.sim](**job.params), p, logs,
                                                           episodes=EPISODES, seed=record_seed(job.seed, job.index)),
                        lambda text: log_stderr(f"{job.sim} {job.index:02d}: {text}"))


def judge_hot_water(start: Any, end: Any) -> dict[str, Any]:
    """Issue #16's judgement of hot_water from the dispenser's true states at the start and the end."""
    moved = float(np.linalg.norm(end.cup - start.cup))
    checks = {"hot": end.cup_temp >= 0.9, "full": end.cup_water >= 0.9 * start.cup_water,
              "back": moved <= 0.02, "open": not end.hand_closed}
    return {"judged": all(checks.values()), "checks": checks, "cup_temp": end.cup_temp, "cup_water": end.cup_water,
            "cup_water_start": start.cup_water, "cup_moved_m": moved}


def judge_heat_food(start: Any, end: Any) -> dict[str, Any]:
    """heat_food judged from the oven's true states at the start and the end."""
    moved = float(np.max(np.abs(end.food - start.food)))   # the task's tolerance is per coordinate
    checks = {"hot": end.temp >= 0.8, "shut": end.door <= DOOR_SHUT_RAD, "off": not end.running,
              "back": moved <= 0.03, "open": not end.hand_closed}
    return {"judged": all(checks.values()), "checks": checks, "food_temp": end.temp, "food_moved_m": moved}


def judge_heat_tank(start: Any, end: Any) -> dict[str, Any]:
    """heat_tank from the dispenser's true state at the end: the tank hot, both buttons let go."""
    checks = {"hot": end.tank_temp >= 0.9, "power off": end.power == 0, "dispense off": end.dispense == 0}
    return {"judged": all(checks.values()), "checks": checks, "tank_temp": end.tank_temp}


def judge_set_power(start: Any, end: Any) -> dict[str, Any]:
    """set_power from the oven's true state at the end: the knob at 3 or more, the hand open."""
    checks = {"level": end.level >= 3, "open": not end.hand_closed}
    return {"judged": all(checks.values()), "checks": checks, "level": end.level}


JUDGES = {"hot_water": judge_hot_water, "heat_food": judge_heat_food, "heat_tank": judge_heat_tank,
          "set_power": judge_set_power}


def collapsed_policy(p: Pipeline, task: str, st: Store) -> tuple[Callable[[], Any], dict[str, Any]]:
    """The task's collapsed graph MDP from the member's store, solved: a maker of its policy, and the sizes."""
    objects, edges = subgraph(p, task)
    cells = [robot_points(p, st.manifest, st.support, edges), *object_grids(p, objects[1:], dict(p.tasks[task].bins))]
    joint, actions = check_size(cells, objects, len(edges), where="bench")
    start = time.perf_counter()
    built = build_graph(p, task, objects, edges, st.manifest, st.model, st.support, cells, TensorCache(None))
    solved = solve(built, p.tasks[task].discount)
    info = {"joint_states": joint, "actions": actions, "sweeps": solved.sweeps, "plan_s": time.perf_counter() - start}
    return (lambda: graph_policy(p, task, st.manifest, st.model, objects, built.edges, cells, solved.policy)), info


def run_task(env: Any, p: Pipeline, task: str, st: Store, seed: int, make: Callable[[], Any] | None) -> Any:
    """One run from the task's start for `seed`: the sequencer, or the collapsed policy `make` gives."""
    if make is None:
        return run_goal_task(env, p, task, st.manifest, st.model, st.support, seed=seed)
    spec = p.tasks[task]
    obs, info = reset(env, p, seed, spec)
    return run(env, p, make(), obs, info, status=InteractionFilter(p, st.manifest, st.model, st.support),
               max_steps=spec.step_limit())


def run_member(job: MemberJob) -> dict[str, Any]:
    """Prepare one member and run the task from every seed; the rows and the member's own record."""
    p = load_pipeline(job.sim)
    task = job.task
    member: dict[str, Any] = {"sim": job.sim, "member": job.index, "params": job.params, "method": job.method}
    rows: list[dict[str, Any]] = []
    start = time.perf_counter()
    try:
        st, cached, prepare_s = prepare_member(job, p)
        member.update(cached=cached, prepare_s=prepare_s)
        log_stderr(f"{job.sim} {job.index:02d}: {'store reused' if cached else 'recorded and learned'} in "
                   f"{prepare_s:.1f} s ({describe(job.sim, job.params)})")
        make = None
        if job.method == "collapsed":
            make, sizes = collapsed_policy(p, task, st)
            member.update(sizes)
    except Exception as err:  # one broken member is reported, the others go on
        member["error"] = f"{type(err).__name__}: {err}"
        member["traceback"] = traceback.format_exc()
        return {"member": member, "rows": rows, "wall_s": time.perf_counter() - start}
    for seed in job.seeds:
        row: dict[str, Any] = {"sim": job.sim, "member": job.index, "seed": seed, "task": task}
        run_start = time.perf_counter()
        try:
            env = SIMULATORS[job.sim](**job.params)
            result = run_task(env, p, task, st, seed, make)
            begin = SIMULATORS[job.sim](**job.params)   # the same reset again, for the true start state
            begin.reset(seed=seed, options={"state": p.tasks[task].reset_state(seed)})
            row.update(steps=result.metrics["steps"], success_observed=bool(result.metrics["success"]),
                       compute_ms_per_step=result.metrics["compute_ms_per_step"],
                       compute_ms=[float(c) for c in result.compute_ms],
                       **JUDGES[task](begin.true_state, env.unwrapped.true_state))
            if result.failure:
                row["failure"] = result.failure
        except Exception as err:
            row.update(error=f"{type(err).__name__}: {err}", judged=False, traceback=traceback.format_exc())
        row["wall_s"] = time.perf_counter() - run_start
        rows.append(row)
    return {"member": member, "rows": rows, "wall_s": time.perf_counter() - start}


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in rows if r.get("judged")]
    ms = np.array([c for r in rows for c in r.get("compute_ms", [])], dtype=float)
    steps = np.array([r["steps"] for r in ok], dtype=float)
    return {"runs": len(rows), "success": len(ok), "rate": len(ok) / len(rows) if rows else 0.0,
            "errors": sum("error" in r for r in rows),
            "steps_median": float(np.median(steps)) if steps.size else None,
            "steps_max": float(steps.max()) if steps.size else None,
            "compute_ms_p50": float(np.percentile(ms, 50)) if ms.size else None,
            "compute_ms_p99": float(np.percentile(ms, 99)) if ms.size else None,
            "compute_ms_mean": float(np.mean([r["compute_ms_per_step"] for r in rows if "compute_ms_per_step" in r]))
            if any("compute_ms_per_step" in r for r in rows) else None}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sim", default="water_dispenser", choices=sorted(FAMILIES), help="which family")
    parser.add_argument("--members", type=int, default=20, help="simulators drawn from the family (default 20)")
    parser.add_argument("--seeds", type=int, default=3, help="task seeds (reset draws) per member (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="draws the members and their logs")
    parser.add_argument("--work", type=Path, required=True, help="folder for each member's logs and store")
    parser.add_argument("--jobs", type=int, default=2, help="members run in parallel processes (default 2)")
    parser.add_argument("--refresh", action="store_true", help="record and learn again even where member.json matches")
    parser.add_argument("--json", type=Path, dest="json_out", help="write every run's row to this JSON file")
    parser.add_argument("--task", help="the task to run (default: hot_water, heat_food)")
    parser.add_argument("--method", choices=("sequence", "collapsed"), default="sequence",
                        help="the graph planner (default), or the collapsed MDP of the task's sub-graph")
    args = parser.parse_args(argv)
    task = args.task or TASKS[args.sim]
    if task not in JUDGES or task not in load_pipeline(args.sim).tasks:
        parser.error(f"--task: {args.sim} tasks judged here: "
                     + ", ".join(t for t in JUDGES if t in load_pipeline(args.sim).tasks))
    if args.members < 1 or args.seeds < 1 or args.jobs < 1 or args.seed < 0:
        parser.error("--members, --seeds and --jobs must be >= 1, --seed >= 0")
    args.work.mkdir(parents=True, exist_ok=True)
    jobs = [MemberJob(args.sim, i, args.seed, draw(args.sim, np.random.default_rng([args.seed, i, 0])),
                      args.work.resolve(), tuple(range(args.seeds)), args.refresh, task, args.method)
            for i in range(args.members)]
    for var in THREAD_VARS:
        os.environ[var] = "1"
    start = time.perf_counter()
    results: list[dict[str, Any]] = []
    with ProcessPoolExecutor(max_workers=min(args.jobs, len(jobs)), mp_context=multiprocessing.get_context("spawn"),
                             initializer=_limit_threads) as pool:
        futures = [pool.submit(run_member, job) for job in jobs]
        for n, future in enumerate(as_completed(futures), 1):
            result = future.result()
            results.append(result)
            member, rows = result["member"], result["rows"]
            if "error" in member:
                log_stderr(f"[{n}/{len(jobs)}] {args.sim} {member['member']:02d} FAILED: {member['error']}")
                continue
            marks = " ".join(("ok" if r.get("judged") else "FAIL") + f"@{r.get('steps', '-')}" for r in rows)
            log_stderr(f"[{n}/{len(jobs)}] {args.sim} {member['member']:02d} in {result['wall_s']:.1f} s: {marks}")
    wall = time.perf_counter() - start
    results.sort(key=lambda r: r["member"]["member"])
    rows = [row for r in results for row in r["rows"]]
    s = summarise(rows)
    print(f"{args.sim} family, {task} by {args.method}: {args.members} members x {args.seeds} seeds, seed {args.seed}, "
          f"{wall:.1f} s wall ({args.jobs} jobs)\n")
    print("| runs | success | rate | errors | steps median (successes) | steps max | ms/step p50 | p99 | mean |")
    print("|---|---|---|---|---|---|---|---|---|")
    print(f"| {s['runs']} | {s['success']} | {100 * s['rate']:.0f} % | {s['errors']} | {_fmt(s['steps_median'], 0)} "
          f"| {_fmt(s['steps_max'], 0)} | {_fmt(s['compute_ms_p50'], 1)} | {_fmt(s['compute_ms_p99'], 1)} "
          f"| {_fmt(s['compute_ms_mean'], 1)} |")
    failed = [r for r in rows if not r.get("judged")]
    if failed:
        print("\nfailed runs:")
    for r in failed:
        what = r.get("error") or r.get("failure") or ", ".join(k for k, v in r.get("checks", {}).items() if not v)
        end = "; ".join(f"{k.replace('_', ' ')} {_fmt(r[k], 2)}" for k in ("cup_temp", "cup_water", "food_temp",
                                                                             "food_moved_m", "tank_temp", "level")
                        if k in r)
        print(f"- {r['sim']} {r['member']:02d} seed {r['seed']}: {what} ({r.get('steps', '-')} steps"
              f"{'; ' + end if end else ''})\n    {describe(r['sim'], results[r['member']]['member']['params'])}")
    broken = [r["member"] for r in results if "error" in r["member"]]
    for m in broken:
        print(f"\n{m['sim']} {m['member']:02d} failed: {m['error']}")
    if args.json_out:
        write_json(args.json_out, {"sim": args.sim, "seed": args.seed, "members": [r["member"] for r in results],
                                   "wall_s": wall, "summary": s, "runs": rows})
    return 1 if broken else 0


if __name__ == "__main__":
    sys.exit(main())
