"""`ichain execute`: a track followed, a goal task sequenced or a collapsed plan's policy run, against a
simulator, in the one closed loop (execute.run)."""

from __future__ import annotations

from pathlib import Path
import numpy as np
import typer

from ichain_cli.cli.collapsed import collapsed_policy
from ichain_cli.cli.collapsed_graph import graph_job
from ichain_cli.cli.common import JsonOption, handles_errors, out_console
from ichain_cli.cli.runs import (
    ControllerOption,
    Job,
    RerunOption,
    StoreOption,
    TaskOption,
    TrackOption,
    execute_job,
    open_chain,
    rerun_target,
    resolve_track,
    track_job,
)
from ichain_cli.cli.sim import simulator_for
from ichain_cli.errors import PlanError, UsageError
from ichain_cli.execute import GoalPolicy, RunResult, check_waypoints, load_track
from ichain_cli.plan.collapsed import TensorCache
from ichain_cli.plan.follow import Level, check_plan_models
from ichain_cli.plan.planfile import CollapsedPlan, GraphCollapsedPlan, SequencePlan, load_plan
from ichain_cli.plan.status import InteractionFilter
from ichain_cli.plan.track_control import build_track_controller, check_controller
from ichain_cli.spec import DEFAULT_MAX_STEPS, Pipeline, load_pipeline
from ichain_cli.store.store import Store, open_store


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
    task's max_steps). Every method runs in the same closed loop, with --record, --rerun, --step-timeout
    and the task's randomised resets.

    Example: ichain execute car_game --task figure_eight --store stores/car --record runs/fig8.mcap

    Example: ichain execute water_dispenser --task hot_water --store stores/water --seed 3 --record runs/hot.mcap
    """
    check_controller(controller_kind, "--controller")
    spec = load_pipeline(pipeline)
    target = rerun_target(rerun, record, json_out)
    made = load_plan(plan_file) if plan_file is not None else None
    if made is not None:
        if track is not None or task is not None:
            raise UsageError("give --plan or --track/--task, not both", where="--plan")
        if made.pipeline != spec.name:
            raise UsageError(f"plan is for pipeline '{made.pipeline}', not '{spec.name}'", where=str(plan_file))
    if isinstance(made, GraphCollapsedPlan):
        st = open_store(store, spec.name)
        job = graph_job(spec, made, plan_file, st, seed, steps)
    elif isinstance(made, SequencePlan) or (made is None and task in spec.tasks and spec.tasks[task].goal):
        if track is not None:
            raise UsageError("give --track or --task, not both", where="--track/--task")
        st = open_store(store, spec.name)
        if isinstance(made, SequencePlan):
            if made.store_fingerprint != st.manifest.checksum:
                raise PlanError("the store changed since the plan was made", file=str(plan_file),
                                hint="make the plan again with ichain plan")
            task = made.task
        job = goal_job(spec, task, st, seed, steps)  # type: ignore[arg-type]
    else:
        st, levels = open_chain(spec, store)
        if isinstance(made, CollapsedPlan):
            job = collapsed_job(spec, made, plan_file, st, levels, seed, steps)  # type: ignore[arg-type]
        else:
            if made is not None:
                check_plan_models(made, levels, str(plan_file))
                waypoints = check_waypoints(np.array(made.waypoints), spec, levels[-1].obj, str(plan_file),
                                            lambda row: f"waypoints[{row}]")
                track_name = Path(made.track or plan_file).name  # type: ignore[arg-type]
            else:
                track_path = resolve_track(spec, track, task, plan_option=True)
                waypoints, track_name = load_track(track_path, spec, levels[-1].obj), track_path.name
            controller = build_track_controller(spec, st.manifest, st.model, waypoints, controller_kind,
                                                support=st.support, cache=TensorCache(st.root / "cache" / "tables"))
            limit = steps or DEFAULT_MAX_STEPS

            def say(result: RunResult) -> None:
                m = result.metrics
                out_console.print(f"{track_name}: {m['steps']} steps, mean error {m['mean_error_px']:.3f} px "
                                  f"(max {m['max_error_px']:.2f}), coverage {100 * m['coverage']:.1f} %, "
                                  f"{controller_kind} controller {m['compute_ms_per_step']:.2f} ms/step "
                                  f"(p99 {m['compute_ms_p99']:.2f})"
                                  + ("" if m["success"] or result.failure else f" — not finished within {limit} steps"))

            job = track_job(levels, waypoints, controller, name=f"execute {track_name} seed {seed}",
                            description=f"execute {track_name} with {store}", max_steps=limit,
                            head={"track": track_name, "controller": controller_kind}, say=say)
    execute_job(spec, st, job, simulator_for(spec, sim), seed=seed, record=record, target=target, json_out=json_out,
                step_timeout=step_timeout)


def goal_job(spec: Pipeline, task: str, st: Store, seed: int, steps: int | None) -> Job:
    """A goal task sequenced with the store's models, on the status estimated from what is observed."""
    name = f"execute {task} seed {seed}"

    def say(result: RunResult) -> None:
        m = result.metrics
        for row in m["goals"]:
            value = ", ".join(f"{v} = {x:.3g}" for v, x in row["value"].items())
            out_console.print(f"  {'ok ' if row['holds'] else 'NOT'} {row['goal']:<32} ({value}"
                              + (f"; {100 * row['distance']:.1f} cm away" if "distance" in row else "") + ")",
                              markup=False)
        out_console.print(f"{task}: {'succeeded' if m['success'] else 'failed'} in {m['steps']} steps, "
                          f"controller {m['compute_ms_per_step']:.1f} ms/step", markup=False)

    spec_task = spec.tasks[task]
    return Job(name, f"execute {task} with {st.root}", GoalPolicy(spec, spec_task, st.manifest, st.model, st.support),
               spec_task.step_limit(steps), {obj: list(o.variables) for obj, o in spec.objects.items()},
               f"start: {name}, goal: " + "; ".join(spec_task.goal or []), task=spec_task,
               status=InteractionFilter(spec, st.manifest, st.model, st.support), head={"task": task}, say=say)


def collapsed_job(spec: Pipeline, made: CollapsedPlan, plan_file: Path, st: Store, levels: list[Level], seed: int,
                  steps: int | None) -> Job:
    """A collapsed plan's policy (Algorithm 2), from the task's start."""
    policy = collapsed_policy(spec, made, plan_file, st, levels)
    task = spec.tasks[made.task]
    name = f"execute collapsed {plan_file.name} seed {seed}"

    def say(result: RunResult) -> None:
        m = result.metrics
        where = ", ".join(f"{o}.{v} {x:.1f}" for o, vals in m["final"].items() for v, x in vals.items())
        out_console.print(f"{made.task}: {'reached the goal region' if m['success'] else 'did not reach the goal region'}"
                          f" in {m['steps']} steps (ends at {where}), policy {m['compute_ms_per_step']:.2f} ms/step")

    return Job(name, f"execute collapsed plan {plan_file.name} (task {made.task})", policy, task.step_limit(steps),
               {lv.obj: lv.variables for lv in levels},
               f"start: {name}, task {made.task}, solved {', '.join(g.object for g in made.solved)}", task=task,
               path_object=levels[-1].obj,
               head={"task": made.task, "plan": str(plan_file), "method": "collapsed",
                     "removed": [r.object for r in made.removed], "region": task.region}, say=say)
