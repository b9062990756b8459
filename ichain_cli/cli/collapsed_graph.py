"""`ichain plan --method collapsed` on an interaction graph, and the policy such a plan holds for `ichain execute --plan` (paper Sect. 4.2.1)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ichain_cli.cli.collapsed import load_policy, save_policy, sweep_progress
from ichain_cli.cli.common import emit_json, out_console
from ichain_cli.cli.runs import Job
from ichain_cli.errors import PlanError, UsageError, did_you_mean
from ichain_cli.execute import RunResult
from ichain_cli.plan.collapsed import TensorCache, object_grids, parse_bins
from ichain_cli.plan.collapsed_graph import (
    TOL,
    WITHIN,
    PointSet,
    build_graph,
    check_size,
    graph_policy,
    robot_points,
    solve,
    subgraph,
    task_conditions,
)
from ichain_cli.plan.discretize import Grid
from ichain_cli.plan.goals import width
from ichain_cli.plan.planfile import GraphCollapsedPlan, PlanGrid, PlanPoints, save_plan
from ichain_cli.plan.status import InteractionFilter
from ichain_cli.spec import Pipeline
from ichain_cli.store.manifest import Manifest
from ichain_cli.store.store import Store


def is_graph(spec: Pipeline) -> bool:
    """Whether the pipeline has switching edges (a graph, Sect. 4) rather than only a chain's."""
    return any(not e.always_active for e in spec.interactions)


def _task(spec: Pipeline, task: str | None) -> str:
    usable = [n for n, t in spec.tasks.items() if t.goal or t.region]
    if task is None:
        raise UsageError("--method collapsed needs --task NAME (a task with a goal)", where="--task",
                         hint="available: " + (", ".join(usable) or "none"))
    if task not in spec.tasks:
        raise UsageError(f"pipeline {spec.name} has no task '{task}' ({did_you_mean(task, spec.tasks)})", where="--task")
    if task not in usable:
        raise UsageError(f"task '{task}' has no goal, which --method collapsed rewards", where="--task",
                         hint="available: " + (", ".join(usable) or "none"))
    return task


def plan_collapsed_graph(spec: Pipeline, task: str | None, st: Store, store: Path, *, bins: list[str],
                         objects: list[str], collapse_top: int | None, cache: Path | None, out: Path,
                         json_out: bool) -> None:
    """The sub-graph's collapsed MDP from the store's models (cached), its size checked before anything is
    built, solved by factored value iteration; the plan and its policy written."""
    name = _task(spec, task)
    if collapse_top is not None:
        raise UsageError("--collapse-top solves the top levels of a chain, with the trajectory follower below; "
                         "a graph's objects are not levels one above the other", where="--collapse-top",
                         hint="collapse a smaller sub-graph with --objects (e.g. --objects hand,power_button,tank)")
    names = [o.strip() for text in objects for o in text.split(",") if o.strip()] or None
    objs, edges = subgraph(spec, name, names)
    counts = dict(spec.tasks[name].bins)
    counts.update(parse_bins(spec, bins))
    cells = [robot_points(spec, st.manifest, st.support, edges), *object_grids(spec, objs[1:], counts)]
    joint, actions = check_size(cells, objs, len(edges), where="--bins" if names is None else "--objects")
    sizes = " x ".join(f"{o} {c.size}" for o, c in zip(objs, cells))
    if not json_out:
        out_console.print(f"collapsing {', '.join(objs)} with edges {', '.join(e.name for e in edges)}: "
                          f"{sizes} x 2^{len(edges)} bits = {joint:,} joint states x {actions} actions", markup=False)
    cache_dir = cache if cache is not None else store / "cache" / "graph"
    built = build_graph(spec, name, objs, edges, st.manifest, st.model, st.support, cells, TensorCache(cache_dir))
    gamma = spec.tasks[name].discount
    with sweep_progress(json_out) as progress:
        solved = solve(built, gamma, progress=progress)
    points: PointSet = cells[0]  # type: ignore[assignment]
    plan = GraphCollapsedPlan(
        pipeline=spec.name, task=name, store=str(store), objects=objs, edges=built.edges,
        robot=PlanPoints(object=spec.robot, variables=list(points.variables), points=points.points.tolist()),
        grids=[PlanGrid(object=o, variables=list(g.variables), edges=[e.tolist() for e in g.edges])  # type: ignore[union-attr]
               for o, g in zip(objs[1:], cells[1:])],
        models=built.models, within=WITHIN, gamma=gamma, tol=TOL, sweeps=solved.sweeps, residual=solved.residual,
        policy=save_policy(out, solved.policy))
    save_plan(out, plan)
    if json_out:
        emit_json({"plan": str(out), "policy_file": str(out.parent / plan.policy.file),
                   **plan.model_dump(mode="json", exclude={"robot", "grids"}), "robot_points": points.size,
                   "joint_states": joint, "actions": actions, "seconds": solved.seconds,
                   "cache": {"dir": str(cache_dir), "hits": built.hits, "misses": built.misses}})
        return
    out_console.print(f"solved in {solved.sweeps} sweeps, {solved.seconds:.2f} s, last residual {solved.residual:.2g}; "
                      f"the robot's actions: {points.size} states its edges were demonstrated in, reached by "
                      "trajectory following", markup=False)
    out_console.print(f"  tables: {built.hits} from the cache, {built.misses} computed ({cache_dir})", markup=False)
    out_console.print(f"wrote {out} and its policy {out.parent / plan.policy.file}", markup=False)


def check_graph_models(plan: GraphCollapsedPlan, manifest: Manifest, shown: str) -> None:
    """Refuse a plan whose models have changed (or gone) since it was made."""
    for key, sha in plan.models.items():
        first, second = key.split(" ", 1)
        if first == "passive":
            entry = manifest.passive.get(second)
        else:
            got = manifest.edges.get(first)
            entry = got.models.get(second) if got else None
        if entry is None or entry.sha256 != sha:
            raise PlanError(f"the {key} model changed since the plan was made", file=shown,
                            hint="make the plan again with ichain plan --method collapsed")


def graph_job(spec: Pipeline, made: GraphCollapsedPlan, plan_file: Path, st: Store, seed: int,
              steps: int | None) -> Job:
    """A collapsed graph plan's policy, from the task's start, on the status estimated from what is observed."""
    shown = str(plan_file)
    if made.task not in spec.tasks:
        raise PlanError(f"the plan's task '{made.task}' is no longer in pipeline {spec.name}", file=shown)
    check_graph_models(made, st.manifest, shown)
    points = PointSet(tuple(made.robot.variables), np.array(made.robot.points, dtype=float),
                      np.array([width(v) for v in spec.objects[spec.robot].variables.values()]))
    grids = [Grid(tuple(g.variables), tuple(np.array(e) for e in g.edges)) for g in made.grids]
    want = [points.size, *(g.size for g in grids), *(2 for _ in made.edges)]
    if made.policy.shape != want:
        raise PlanError(f"the plan's policy has shape {made.policy.shape}, its grids make {want}", file=shown)
    policy = graph_policy(spec, made.task, st.manifest, st.model, made.objects, made.edges, [points, *grids],
                          load_policy(made.policy, plan_file, points.size))
    task = spec.tasks[made.task]
    name = f"execute collapsed {plan_file.name} seed {seed}"

    def say(result: RunResult) -> None:
        m = result.metrics
        for g in task_conditions(spec, task):
            out_console.print(f"  {'ok ' if g.holds(result.steps[-1].obs) else 'NOT'} {g.text()}", markup=False)
        out_console.print(f"{made.task}: {'succeeded' if m['success'] else 'failed'} in {m['steps']} steps, "
                          f"policy {m['compute_ms_per_step']:.2f} ms/step", markup=False)

    return Job(name, f"execute collapsed plan {plan_file.name} (task {made.task})", policy, task.step_limit(steps),
               {obj: list(o.variables) for obj, o in spec.objects.items()},
               f"start: {name}, task {made.task}, sub-graph {', '.join(made.objects)}", task=task,
               status=InteractionFilter(spec, st.manifest, st.model, st.support),
               head={"task": made.task, "plan": shown, "method": "collapsed", "objects": made.objects}, say=say)
