"""`ichain plan`: a plan file for a track (trajectory following), a goal task (its interaction sequence) or a
task's goal region (the collapsed MDP's policy)."""

from __future__ import annotations

from pathlib import Path

import typer

from ichain_cli.cli.collapsed import plan_collapsed
from ichain_cli.cli.collapsed_graph import is_graph, plan_collapsed_graph
from ichain_cli.cli.common import JsonOption, emit_json, handles_errors, out_console, stage, writable_output
from ichain_cli.cli.runs import StoreOption, TaskOption, TrackOption, open_chain, resolve_track
from ichain_cli.cli.sim import simulator_for
from ichain_cli.errors import UsageError, did_you_mean
from ichain_cli.execute import load_track, outline_goal_task
from ichain_cli.plan.follow import plan_levels
from ichain_cli.plan.planfile import Plan, PlanStep, SequencePlan, save_plan
from ichain_cli.plan.track_control import MARGIN
from ichain_cli.spec import Pipeline, load_pipeline
from ichain_cli.store.store import Store, open_store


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
    cache: Path = typer.Option(None, "--cache", help="collapsed: table cache (default: STORE/cache/levels, "
                                                     "STORE/cache/graph for graphs)."),
    objects: list[str] = typer.Option([], "--objects", help="collapsed, graphs: the sub-graph to solve over, e.g. "
                                      "hand,power_button,tank (default: the task's subgraph, else the goal's objects "
                                      "and all that drive them)."),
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

    On a graph (switching edges) `--method collapsed` solves the collapsed MDP of Sect. 4.2.1 over a
    sub-graph (`--objects`, or the task's `subgraph:`): every object's cell and every edge's activation
    bit, transitions from the forward and passive models, the bits' moves from the classifiers'
    probabilities; the robot's actions are the states its edges were demonstrated in. The joint state
    count is printed before solving, and a problem too large for memory is refused.

    Example: ichain plan water_dispenser --task heat_tank --store stores/water --method collapsed --out plans/heat.json

    Example: ichain plan water_dispenser --task hot_water --store stores/water --out plans/hot_water.json
    """
    spec = load_pipeline(pipeline)
    writable_output(out, "--out")
    if method is None:
        method = "sequence" if task in spec.tasks and spec.tasks[task].goal and track is None else "follow"
    if method == "sequence":
        plan_sequence(spec, task, open_store(store, spec.name), seed, out, json_out)
        return
    if method == "collapsed":
        if track is not None:
            raise UsageError("--method collapsed plans for a --task with a goal region, not a --track", where="--track")
        if is_graph(spec):
            plan_collapsed_graph(spec, task, open_store(store, spec.name), store, bins=bins, objects=objects,
                                 collapse_top=collapse_top, cache=cache, out=out, json_out=json_out)
            return
        st, levels = open_chain(spec, store)
        plan_collapsed(spec, task, st, levels, store, bins=bins, collapse_top=collapse_top, cache=cache, out=out,
                       json_out=json_out, margin=MARGIN)
        return
    if method != "follow":
        raise UsageError(f"unknown method '{method}' (available: follow, collapsed, sequence)", where="--method")
    track_path = resolve_track(spec, track, task)
    with stage(f"loading the chain's models from {store}", json_out):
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



def plan_sequence(spec: Pipeline, task: str | None, st: Store, seed: int, out: Path, json_out: bool) -> None:
    """`ichain plan --task` for a goal task: its interaction sequence, regressed from the start state."""
    if task is None or task not in spec.tasks or not spec.tasks[task].goal:
        goal_tasks = [n for n, t in spec.tasks.items() if t.goal]
        raise UsageError(f"--method sequence needs a goal task ({did_you_mean(task or '', goal_tasks)})",
                         where="--task")
    env = simulator_for(spec)
    with stage(f"regressing {task}'s goals through the learned effects", json_out):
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
