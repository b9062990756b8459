"""`ichain plan` and `ichain execute`: trajectory following down the learned chain, against a simulator."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import typer

from ichain_cli.cli.collapsed import execute_collapsed, plan_collapsed
from ichain_cli.cli.common import (
    JsonOption,
    emit_json,
    err_console,
    handles_errors,
    out_console,
    serve_until_interrupted,
)
from ichain_cli.cli.learning import fit_store
from ichain_cli.cli.sim import simulator_for
from ichain_cli.errors import EXIT_FAILED, PlanError, UsageError, did_you_mean
from ichain_cli.execute import (
    RunResult,
    follow_track,
    load_track,
    outline_goal_task,
    record_run,
    run_goal_task,
)
from ichain_cli.plan.collapsed import TensorCache
from ichain_cli.plan.follow import Level, build_levels, chain_to, chain_top
from ichain_cli.plan.planfile import (
    CollapsedPlan,
    Plan,
    PlanStep,
    SequencePlan,
    check_plan_models,
    load_plan,
    plan_levels,
    save_plan,
)
from ichain_cli.plan.track_control import (
    CONTROLLERS,
    DEFAULT_CONTROLLER,
    MARGIN,
    ChainModel,
    build_track_controller,
    check_controller,
)
from ichain_cli.spec import DEFAULT_MAX_STEPS, Pipeline, load_pipeline
from ichain_cli.store.store import Store, open_store
from ichain_cli.trace.target import (
    RerunTarget,
    check_display,
    check_listening,
    parse_target,
)

if TYPE_CHECKING:
    from ichain_cli.trace.sink import ExecutionTrace



def resolve_track(spec: Pipeline, track: str | None, task: str | None) -> Path:
    """The track file of --track, or of a --task that names one."""
    if (track is None) == (task is None):
        raise UsageError("give exactly one of --track CSV or --task NAME", where="--track/--task")
    if task is None:
        return Path(track)  # type: ignore[arg-type]
    if task not in spec.tasks:
        raise UsageError(f"pipeline {spec.name} has no task '{task}' ({did_you_mean(task, spec.tasks)})", where="--task")
    if spec.tasks[task].track is None:
        raise UsageError(f"task '{task}' is a goal task, not a track; trajectory following needs a track",
                         where="--task")
    return spec.resolve(spec.tasks[task].track)  # type: ignore[arg-type]


def open_chain(spec: Pipeline, store: Path) -> tuple[Store, list[Level]]:
    st = open_store(store, spec.name)
    return st, build_levels(spec, st.manifest, chain_to(spec, chain_top(spec)))


TrackOption = typer.Option(None, "--track", help="CSV of waypoints (header x,y) for the chain's last object.")
TaskOption = typer.Option(None, "--task", help="A task of the pipeline that names a track.")
StoreOption = typer.Option(..., "--store", "-s", help="Model store learned for this pipeline.")
ControllerOption = typer.Option(
    DEFAULT_CONTROLLER, "--controller", metavar="|".join(CONTROLLERS),
    help="Track following: follow (Algorithm 1 kept within what the levels below can reach, with a speed "
         "profile; the default), mpc (sampling model-predictive control over the robot's next states, horizon "
         "4), greedy (Algorithm 1 with per-level step boxes, as before).")
RerunOption = typer.Option(
    None, "--rerun", metavar="none|save:PATH|spawn|serve|connect:URL",
    help="Stream the run to Rerun: save an .rrd, spawn a viewer, serve one, or connect to one "
         "(default: save next to --record, none with --json or without --record).")


def rerun_target(text: str | None, record: Path | None, json_out: bool) -> RerunTarget:
    if text is not None:
        target = parse_target(text)
        if target.kind == "spawn":
            check_display("--rerun spawn")  # before any work: rerun itself would retry for ~20 s
        elif target.kind == "connect":
            check_listening(target.arg)  # type: ignore[arg-type]
        return target
    if record is None or json_out:
        return RerunTarget("none")
    return RerunTarget("save", str(record.with_suffix(".rrd")))


@contextlib.contextmanager
def traced(target: RerunTarget, spec: Pipeline, st: Store, variables: dict[str, list[str]], *, seed: int, name: str,
           start: str, waypoints: np.ndarray | None = None, path_object: str | None = None
           ) -> Iterator[ExecutionTrace | None]:
    """The Rerun trace of one run, closed (and a saved file completed) even when the run fails midway.
    `variables`: the planned state's order per object the controller plans for."""
    if target.kind == "none":
        yield None
        return
    from ichain_cli.trace.layout import (
        blueprint,  # rerun is imported only when a run is traced
    )
    from ichain_cli.trace.sink import ExecutionTrace, Recording, log_path

    recording = Recording(target, name=name, default_blueprint=blueprint(spec, path_object),
                          properties={"pipeline": spec.name, "store": str(st.root),
                                      "store_fingerprint": st.manifest.checksum, "seed": seed, "run": name})
    try:
        if waypoints is not None:
            log_path(recording.rec, waypoints)
        trace = ExecutionTrace(recording, spec, variables)
        trace.start(start)
        yield trace
    finally:
        recording.close()
    if target.kind == "save":
        err_console.print(f"trace saved to {target.arg} (open it with: ichain inspect {target.arg})")


def traced_track(target: RerunTarget, spec: Pipeline, st: Store, levels: list[Level], waypoints: np.ndarray, *,
                 seed: int, name: str) -> contextlib.AbstractContextManager[ExecutionTrace | None]:
    return traced(target, spec, st, {lv.obj: lv.variables for lv in levels}, seed=seed, name=name,
                  start=f"start: {name}, {len(waypoints)} waypoints, chain {' -> '.join(lv.obj for lv in levels)}",
                  waypoints=waypoints, path_object=levels[-1].obj)


@handles_errors
def plan(
    pipeline: str = typer.Argument(..., help="Pipeline spec: a YAML path or a built-in name."),
    track: str = TrackOption,
    task: str = TaskOption,
    store: Path = StoreOption,
    method: str = typer.Option(None, "--method", help="follow: successive trajectory following (Algorithm 1), the "
                               "default for tracks; collapsed: the optimal policy of the collapsed MDP; sequence: "
                               "a goal task's interaction sequence (Sect. 4.2.2), the default for goal tasks."),
    seed: int = typer.Option(0, "--seed", min=0, help="sequence: the simulator reset whose start state is planned from."),
    out: Path = typer.Option(..., "--out", "-o", help="Plan file to write (JSON, schemas/plan.schema.json)."),
    bins: list[str] = typer.Option([], "--bins", help="collapsed: grid cells per variable, e.g. car.x=20,car.y=15 "
                                                      "(command.x for the robot command; default: the task's, else 10)."),
    collapse_top: int = typer.Option(None, "--collapse-top", min=1, help="collapsed: solve only the top K levels and "
                                     "follow the policy with the trajectory follower below them (Algorithm 2)."),
    cache: Path = typer.Option(None, "--cache", help="collapsed: level-tensor cache (default: STORE/cache/levels)."),
    json_out: bool = JsonOption,
) -> None:
    """Make a trajectory-following plan file for a track.

    The plan holds the path, the chain from the robot to the controlled object, each level's learned
    one-step limits and the fingerprints of the models it relies on. `ichain execute --plan` runs it
    and refuses it once those models change.

    With `--method collapsed` the task's goal region is rewarded in the collapsed MDP of the chain
    (Sect. 3.2.1): level tensors from the learned models on a grid (cached by model fingerprint),
    levels meeting the removal condition dropped, the top K levels solved by factored value
    iteration; the policy goes beside the plan as PLAN.policy.npy.

    Example: ichain plan car_game --task square --store stores/car --out plans/square.json

    A goal task (`goal:` in the pipeline) gets its interaction sequence: the regression from each unmet
    goal through the learned effects, from the start state a reset of the simulator shows (nothing is
    stepped) — what is switched on, moved and driven, and for what. Exit 1 with "no plan: ..." when
    nothing learned can reach a goal. `ichain execute --plan` runs the task, re-deriving each step
    from what it observes.

    Example: ichain plan car_game --task reach_corner --store stores/car --method collapsed --out plans/corner.json

    Example: ichain plan water_dispenser --task hot_water --store stores/water --out plans/hot_water.json
    """
    spec = load_pipeline(pipeline)
    if method is None:
        method = "sequence" if task in spec.tasks and spec.tasks[task].goal and track is None else "follow"
    if method == "sequence":
        plan_sequence(spec, task, open_store(store, spec.name), seed, out, json_out)
        return
    if method == "collapsed":
        if track is not None:
            raise UsageError("--method collapsed plans for a --task with a goal region, not a --track", where="--track")
        st, levels = open_chain(spec, store)
        plan_collapsed(spec, task, st, levels, store, bins=bins, collapse_top=collapse_top, cache=cache, out=out,
                       json_out=json_out, margin=MARGIN)
        return
    if method != "follow":
        raise UsageError(f"unknown method '{method}' (available: follow, collapsed, sequence)", where="--method")
    track_path = resolve_track(spec, track, task)
    _, levels = open_chain(spec, store)
    waypoints = load_track(track_path, spec, levels[-1].obj)
    made = Plan(pipeline=spec.name, task=task, track=str(track_path), waypoints=[tuple(w) for w in waypoints],
                chain=[lv.obj for lv in levels], levels=plan_levels(levels), margin=MARGIN, store=str(store))
    save_plan(out, made)
    if json_out:
        emit_json({"plan": str(out), **made.model_dump(mode="json", exclude={"waypoints"}),
                   "waypoints": len(made.waypoints)})
        return
    out_console.print(f"wrote {out}: follow {len(made.waypoints)} waypoints of {track_path.name} with "
                      + " -> ".join(made.chain))
    for lv in made.levels:
        limits = ", ".join(f"{v} {x:.3g}" for v, x in lv.step_limits.items())
        out_console.print(f"  {lv.object:<10} via {lv.edge:<16} one step at most: {limits}")


@handles_errors
def execute(
    pipeline: str = typer.Argument(..., help="Pipeline spec: a YAML path or a built-in name."),
    track: str = TrackOption,
    task: str = TaskOption,
    plan_file: Path = typer.Option(None, "--plan", help="A plan from ichain plan (instead of --track/--task)."),
    store: Path = StoreOption,
    sim: str = typer.Option(None, "--sim", help="Simulator: registered id, pipeline name or package.module:Class "
                                                "(default: the pipeline's)."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the simulator's reset."),
    steps: int = typer.Option(None, "--steps", min=1, help="Give up after this many control steps "
                                                           "(default: the task's max_steps, else 1000)."),
    record: Path = typer.Option(None, "--record", help="Write the run as an ichain-log/1 log (learnable)."),
    rerun: str = RerunOption,
    step_timeout: float = typer.Option(None, "--step-timeout", min=0.001, help="Give up on a simulator step that "
                                       "has not returned after this many seconds (the run so far is kept)."),
    controller_kind: str = ControllerOption,
    json_out: bool = JsonOption,
) -> None:
    """Follow a track, or reach a task's goal, against a simulator with the learned models; record the run.

    Goal tasks (a `goal:` in the pipeline, e.g. water_dispenser's hot_water): each step the sequencer
    regresses from the first unmet goal through the learned effects to one thing the robot does now —
    switch an interaction on or off, move what it holds, or drive an interaction while it works (paper
    Sect. 4.2.2) — so a slip or a button let go early is noticed and put right. Prints each goal's
    final value; exit 1 if a goal does not hold, or when nothing learned can reach it ("no plan: ...").

    Tracks: successive trajectory following (paper Algorithm 1, Sect. 3.2.2): each control step re-reads
    the state and plans the car's next position along the path within what the levels below can reach
    from where they are now (the learned models compiled into tables at plan time; a speed profile slows
    the car before bends the hand cannot turn through in time), down to the robot hand's target.
    `--controller mpc` runs a sampling model-predictive controller instead, `greedy` the per-level
    step boxes of before.

    Prints the paper's tracking error (mean distance of executed positions to the discretised
    path), its maximum, path coverage, steps and the controller's compute per step (mean and 99th
    percentile). Exit 1 if the path was not finished within --steps.

    The run streams to Rerun (`--rerun`; by default saved beside `--record` as an .rrd):
    world, state series, command, interactions, the planned next state per level, events.

    A `--plan` from `--method collapsed` runs its policy instead: each step the discretised state's
    action, realised down the chain; exit 1 if the goal region was not reached (within --steps and the
    task's max_steps).

    Example: ichain execute car_game --task figure_eight --store stores/car --record runs/fig8.mcap

    Example: ichain execute water_dispenser --task hot_water --store stores/water --seed 3 --record runs/hot.mcap
    """
    check_controller(controller_kind, "--controller")
    spec = load_pipeline(pipeline)
    target = rerun_target(rerun, record, json_out)
    if task is not None and task in spec.tasks and spec.tasks[task].goal and plan_file is None:
        if track is not None:
            raise UsageError("give --track or --task, not both", where="--track/--task")
        execute_goal_task(spec, task, open_store(store, spec.name), sim, seed, steps, record, target, json_out,
                          step_timeout)
        return
    if plan_file is not None and track is None and task is None:
        made = load_plan(plan_file)
        if isinstance(made, SequencePlan):
            if made.pipeline != spec.name:
                raise UsageError(f"plan is for pipeline '{made.pipeline}', not '{spec.name}'", where=str(plan_file))
            st = open_store(store, spec.name)
            if made.store_fingerprint != st.manifest.checksum:
                raise PlanError("the store changed since the plan was made", file=str(plan_file),
                                hint="make the plan again with ichain plan")
            execute_goal_task(spec, made.task, st, sim, seed, steps, record, target, json_out, step_timeout)
            return
    st, levels = open_chain(spec, store)
    if plan_file is not None:
        if track is not None or task is not None:
            raise UsageError("give --plan or --track/--task, not both", where="--plan")
        made = load_plan(plan_file)
        if made.pipeline != spec.name:
            raise UsageError(f"plan is for pipeline '{made.pipeline}', not '{spec.name}'", where=str(plan_file))
        if isinstance(made, CollapsedPlan):
            if rerun not in (None, "none"):
                raise UsageError("--rerun is not available for collapsed plans yet", where="--rerun")
            execute_collapsed(spec, made, plan_file, st, levels, sim=sim, seed=seed, steps=steps, record=record,
                              json_out=json_out)
            return
        check_plan_models(made, levels, str(plan_file))
        waypoints, track_name = np.array(made.waypoints), Path(made.track or plan_file).name
    else:
        track_path = resolve_track(spec, track, task)
        waypoints, track_name = load_track(track_path, spec, levels[-1].obj), track_path.name
    env = simulator_for(spec, sim)
    controller = build_track_controller(spec, st.manifest, st.model, waypoints, controller_kind, support=st.support,
                                        cache=TensorCache(st.root / "cache" / "tables"))
    with traced_track(target, spec, st, levels, waypoints, seed=seed, name=f"execute {track_name} seed {seed}") as trace:
        result = follow_track(env, spec, controller, seed=seed, max_steps=steps or DEFAULT_MAX_STEPS,
                              observer=trace, step_timeout=step_timeout)
        if trace is not None:
            if result.failure is not None:
                trace.on_event(result.failure)
            trace.finish(result.metrics)
    if record is not None:
        record_run(record, spec, result, seed, f"execute {track_name} with {store}")
    m = result.metrics
    if json_out:
        emit_json({"pipeline": spec.name, "track": track_name, "store": str(store), "seed": seed,
                   "controller": controller_kind,
                   "record": str(record) if record else None, "failure": result.failure,
                   "rerun": str(target.arg) if target.kind == "save" else str(target), **m})
    else:
        out_console.print(f"{track_name}: {m['steps']} steps, mean error {m['mean_error_px']:.3f} px "
                          f"(max {m['max_error_px']:.2f}), coverage {100 * m['coverage']:.1f} %, "
                          f"{controller_kind} controller {m['compute_ms_per_step']:.2f} ms/step "
                          f"(p99 {m['compute_ms_p99']:.2f})"
                          + ("" if m["success"] or result.failure
                             else f" — not finished within {steps or DEFAULT_MAX_STEPS} steps"))
    end_run(result, record, trace, json_out)


def end_run(result: RunResult, record: Path | None, trace: ExecutionTrace | None, json_out: bool) -> None:
    """After a run is reported: where it was recorded, its failure, a served trace kept up; exit 1 (or the
    failure's code) unless it succeeded."""
    if record is not None and not json_out:
        err_console.print(f"recorded the run in {record}")
    if result.failure is not None:
        err_console.print(f"error: {result.failure}", markup=False)
    if trace is not None and trace.recording.target.kind == "serve":
        serve_until_interrupted(trace.recording.url, "the trace")
    if not result.metrics["success"]:
        raise typer.Exit(result.failure_code if result.failure else EXIT_FAILED)


def plan_sequence(spec: Pipeline, task: str | None, st: Store, seed: int, out: Path, json_out: bool) -> None:
    """`ichain plan --task` for a goal task: its interaction sequence, regressed from the start state."""
    if task is None or task not in spec.tasks or not spec.tasks[task].goal:
        goal_tasks = [n for n, t in spec.tasks.items() if t.goal]
        raise UsageError(f"--method sequence needs a goal task ({did_you_mean(task or '', goal_tasks)})",
                         where="--task")
    env = simulator_for(spec)
    goals, steps = outline_goal_task(env, spec, task, st.manifest, st.model, st.support, seed=seed)
    made = SequencePlan(pipeline=spec.name, task=task, seed=seed, store=str(st.root),
                        store_fingerprint=st.manifest.checksum, goals=[g.text() for g in goals],
                        steps=[PlanStep.model_validate(s) for s in steps])
    save_plan(out, made)
    if json_out:
        emit_json({"plan": str(out), **made.model_dump(mode="json", by_alias=True)})
        return
    out_console.print(f"wrote {out}: {task} in {len(steps)} steps from the start of seed {seed}", markup=False)
    for k, step in enumerate(made.steps, 1):
        purpose = f"to {step.why[1]}" if len(step.why) > 2 else f"for {step.for_}"
        out_console.print(f"  {k:>2}. {step.do:<46} {purpose}", markup=False)


def execute_goal_task(spec: Pipeline, task: str, st: Store, sim: str | None, seed: int, steps: int | None,
                      record: Path | None, target: RerunTarget, json_out: bool, step_timeout: float | None = None
                      ) -> None:
    """`ichain execute --task` for a goal task: sequence it with the store's models against the simulator."""
    env = simulator_for(spec, sim)
    name = f"execute {task} seed {seed}"
    variables = {obj: list(o.variables) for obj, o in spec.objects.items()}
    with traced(target, spec, st, variables, seed=seed, name=name,
                start=f"start: {name}, goal: " + "; ".join(spec.tasks[task].goal)) as trace:
        result = run_goal_task(env, spec, task, st.manifest, st.model, st.support, seed=seed, max_steps=steps,
                               observer=trace, step_timeout=step_timeout)
        if trace is not None:
            trace.finish(result.metrics)
    if record is not None:
        record_run(record, spec, result, seed, f"execute {task} with {st.root}")
    m = result.metrics
    if json_out:
        emit_json({"pipeline": spec.name, "task": task, "store": str(st.root), "seed": seed,
                   "record": str(record) if record else None, "failure": result.failure,
                   "rerun": str(target.arg) if target.kind == "save" else str(target), **m})
    else:
        for row in m["goals"]:
            value = ", ".join(f"{v} = {x:.3g}" for v, x in row["value"].items())
            out_console.print(f"  {'ok ' if row['holds'] else 'NOT'} {row['goal']:<32} ({value}"
                              + (f"; {100 * row['distance']:.1f} cm away" if "distance" in row else "") + ")",
                              markup=False)
        out_console.print(f"{task}: {'succeeded' if m['success'] else 'failed'} in {m['steps']} steps, "
                          f"controller {m['compute_ms_per_step']:.1f} ms/step", markup=False)
    end_run(result, record, trace, json_out)


PAPER_ERRORS_PX = (0.790, 1.248, 1.866)  # Sect. 5.1, its three "complex trajectories"


@handles_errors
def demo(
    out: Path = typer.Option(Path("out/demo"), "--out", "-o", help="Folder for the store, plans and recorded runs."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the simulator's resets."),
    controller_kind: str = ControllerOption,
    json_out: bool = JsonOption,
) -> None:
    """The paper's car game end to end on the bundled sample logs.

    Learn hand->joystick from robot self-play and joystick->car from human driving, plan and execute
    every bundled track, record the runs, and print the tracking errors next to the paper's (0.790,
    1.248, 1.866 px on its three trajectories).

    Example: ichain demo --out out/demo
    """
    check_controller(controller_kind, "--controller")
    spec = load_pipeline("car_game")
    store = out / "store"
    _, learned, _ = fit_store(spec, None, store, refit=False, quiet=json_out)
    if not json_out:
        err_console.print(f"learned {store}: fitted {len(learned.fitted)} models, reused {len(learned.reused)}")
    st, levels = open_chain(spec, store)
    chain = ChainModel(spec, levels, st.model, st.support, TensorCache(st.root / "cache" / "tables")) \
        if controller_kind != "greedy" else None
    env = simulator_for(spec)
    rows = []
    for name, task in ((n, t) for n, t in spec.tasks.items() if t.track):
        track_path = spec.resolve(task.track)  # type: ignore[arg-type]
        waypoints = load_track(track_path, spec, levels[-1].obj)
        save_plan(out / "plans" / f"{name}.json",
                  Plan(pipeline=spec.name, task=name, track=str(track_path), waypoints=[tuple(w) for w in waypoints],
                       chain=[lv.obj for lv in levels], levels=plan_levels(levels), margin=MARGIN, store=str(store)))
        trace_file = out / "runs" / f"{name}.rrd"
        with traced_track(RerunTarget("save", str(trace_file)), spec, st, levels, waypoints, seed=seed,
                          name=f"demo {name} seed {seed}") as trace:
            controller = build_track_controller(spec, st.manifest, st.model, waypoints, controller_kind, chain=chain)
            result = follow_track(env, spec, controller, seed=seed, observer=trace)
            if trace is not None:
                trace.finish(result.metrics)
        record_run(out / "runs" / f"{name}.mcap", spec, result, seed, f"demo: {name}")
        rows.append({"task": name, "record": str(out / "runs" / f"{name}.mcap"), "rerun": str(trace_file),
                     **result.metrics})
    ok = all(r["success"] for r in rows)
    if json_out:
        emit_json({"store": str(store), "controller": controller_kind, "runs": rows, "paper_errors_px": list(PAPER_ERRORS_PX), "ok": ok})
    else:
        out_console.print(f"{'track':<14} {'mean error':>11} {'max':>7} {'coverage':>9} {'steps':>6} {'ms/step p99':>12}")
        for r in rows:
            out_console.print(f"{r['task']:<14} {r['mean_error_px']:>8.3f} px {r['max_error_px']:>7.2f} "
                              f"{100 * r['coverage']:>8.1f}% {r['steps']:>6} {r['compute_ms_p99']:>12.2f}")
        out_console.print("paper (Sect. 5.1, its three trajectories): "
                          + ", ".join(f"{e:.3f}" for e in PAPER_ERRORS_PX) + " px")
        out_console.print(f"runs recorded in {out / 'runs'} (see them with: ichain logs info {out / 'runs'}; "
                          f"watch one with: ichain inspect {out / 'runs' / 'circle.rrd'})")
    if not ok:
        raise typer.Exit(EXIT_FAILED)
