"""`ichain plan --method collapsed`, and the policy such a plan holds for `ichain execute --plan` (paper Sect. 3.2.1, Algorithm 2)."""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import stat
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from ichain_cli.cli.common import emit_json, err_console, out_console
from ichain_cli.errors import PlanError, UsageError, did_you_mean
from ichain_cli.learn.fit import predict
from ichain_cli.plan.collapsed import (
    TOL,
    Collapsed,
    CollapsedPolicy,
    TensorCache,
    check_chain_size,
    grids_for,
    level_tables,
    parse_bins,
    solve,
)
from ichain_cli.plan.discretize import Grid
from ichain_cli.plan.follow import ChainController, Level, check_plan_models, plan_levels
from ichain_cli.plan.planfile import CollapsedPlan, PlanGrid, PolicyFile, RemovedLevel, save_plan
from ichain_cli.spec import Pipeline
from ichain_cli.store.store import Store


def goal_task(spec: Pipeline, task: str | None) -> str:
    if task is None:
        raise UsageError("--method collapsed needs --task NAME (a task with a goal region)", where="--task")
    if task not in spec.tasks:
        raise UsageError(f"pipeline {spec.name} has no task '{task}' ({did_you_mean(task, spec.tasks)})", where="--task")
    if spec.tasks[task].region is None:
        with_region = [n for n, t in spec.tasks.items() if t.region is not None]
        raise UsageError(f"task '{task}' has no goal region, which --method collapsed rewards",
                         where="--task", hint="available: " + (", ".join(with_region) or "none") +
                         "; add region: {object: {variable: [low, high]}} to a task")
    return task


def _grid(obj: str, g: Grid) -> PlanGrid:
    return PlanGrid(object=obj, variables=list(g.variables), edges=[e.tolist() for e in g.edges])


def save_policy(out: Path, policy: np.ndarray) -> PolicyFile:
    side = out.with_name(out.stem + ".policy.npy")
    side.parent.mkdir(parents=True, exist_ok=True)
    tmp = side.with_name(f".{side.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        np.save(f, np.ascontiguousarray(policy, dtype=np.int32), allow_pickle=False)
    os.replace(tmp, side)
    return PolicyFile(file=side.name, sha256=hashlib.sha256(side.read_bytes()).hexdigest(), shape=list(policy.shape))


def load_policy(policy: PolicyFile, plan_file: Path, actions: int) -> np.ndarray:
    """A plan's policy array, checked: its sha256, a plain array of the shape the plan says, every entry an
    action index in 0..actions-1."""
    side = plan_file.parent / policy.file
    shown = str(side)
    try:
        info = side.stat()
        if not stat.S_ISREG(info.st_mode):   # a FIFO or /dev/zero would be read without end
            raise PlanError("the plan's policy is not a regular file", file=shown)
        if info.st_size > 4 * math.prod(policy.shape) + 4096:   # int32 entries and the .npy header
            raise PlanError(f"the policy file is {info.st_size:,} bytes, more than an int32 array of shape "
                            f"{policy.shape} takes", file=shown, hint="make the plan again with ichain plan")
        data = side.read_bytes()
    except OSError as err:
        raise PlanError(f"cannot read the plan's policy: {err.strerror}", file=shown,
                        hint="keep the .policy.npy beside its plan, or make the plan again") from err
    if hashlib.sha256(data).hexdigest() != policy.sha256:
        raise PlanError("the policy file does not match its plan (sha256 mismatch)", file=shown,
                        hint="make the plan again with ichain plan --method collapsed")
    import io
    try:
        array = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as err:
        raise PlanError(f"not a plain numpy array ({err})", file=shown) from err
    if list(array.shape) != policy.shape:
        raise PlanError(f"policy has shape {list(array.shape)}, the plan says {policy.shape}", file=shown)
    if array.dtype.kind not in "iu" or (array.size and (array.min() < 0 or array.max() >= actions)):
        raise PlanError(f"policy entries must be action indices 0..{actions - 1} ({array.dtype} array)", file=shown,
                        hint="make the plan again with ichain plan --method collapsed")
    return array


def plan_collapsed(spec: Pipeline, task: str | None, st: Store, levels: list[Level], store: Path, *,
                   bins: list[str], collapse_top: int | None, cache: Path | None, out: Path, json_out: bool,
                   margin: float) -> None:
    """Build (or reuse) the level tensors, drop removable levels, solve the top K, save plan + policy."""
    name = goal_task(spec, task)
    counts = dict(spec.tasks[name].bins)
    counts.update(parse_bins(spec, bins))
    commands, grids = grids_for(spec, [lv.obj for lv in levels], counts)
    check_chain_size(commands, grids, [lv.obj for lv in levels])
    cache_dir = cache if cache is not None else store / "cache" / "levels"
    tables = level_tables(levels, commands, grids,
                          lambda lv: (lambda X, e=lv.forward: predict(st.model(e), e, X)), TensorCache(cache_dir))
    with sweep_progress(json_out) as progress:
        made = solve(spec, name, tables, collapse_top=collapse_top, progress=progress)
    task_spec = spec.tasks[name]
    follow = [] if made.action_object == "command" else [lv.obj for lv in levels][: [lv.obj for lv in levels]
                                                                                 .index(made.action_object) + 1]
    plan = CollapsedPlan(
        pipeline=spec.name, task=name, chain=[lv.obj for lv in levels], levels=plan_levels(levels), store=str(store),
        removed=[RemovedLevel(object=o, dependence=d) for o, d in made.removed],
        collapse_top=len(made.solved), solved=[_grid(t.obj, t.grid) for t in made.solved],
        action=_grid(made.action_object, made.action_grid), follow=follow, margin=margin,
        gamma=task_spec.discount, tol=TOL, sweeps=made.sweeps, residual=made.residual,
        policy=save_policy(out, made.policy))
    save_plan(out, plan)
    _report(plan, made, out, cache_dir, json_out)


@contextlib.contextmanager
def sweep_progress(quiet: bool) -> Iterator[Callable[[int, float, float], None]]:
    """A callback for value iteration's sweeps: a spinner with the residual in a terminal, the first sweep and
    then a line every two seconds when piped, nothing under --json."""
    live = err_console.is_terminal and not quiet
    shown = [-math.inf]
    with err_console.status("solving the collapsed MDP", spinner="dots") if live else contextlib.nullcontext() as status:
        def progress(k: int, residual: float, seconds: float) -> None:
            if quiet:
                return
            text = f"sweep {k}: residual {residual:.3g}, {seconds:.2f} s"
            if live:
                status.update(text)  # type: ignore[union-attr]
            elif k == 1 or seconds - shown[0] >= 2.0:
                shown[0] = seconds
                err_console.print(text)
        yield progress


def _report(plan: CollapsedPlan, made: Collapsed, out: Path, cache_dir: Path, json_out: bool) -> None:
    joint = int(np.prod(plan.policy.shape))
    if json_out:
        emit_json({"plan": str(out), "policy_file": str(out.parent / plan.policy.file),
                   **plan.model_dump(mode="json", exclude={"solved", "action"}),
                   "joint_states": joint, "actions": made.action_grid.size, "seconds": made.seconds,
                   "dependence": made.dependences, "cache": {"dir": str(cache_dir), "hits": made.cache_hits,
                                                             "misses": made.cache_misses}})
        return
    for obj, dep in made.removed:
        out_console.print(f"removed level {obj}: its transition hardly depends on its own state "
                          f"(dependence {dep:.3f} <= 0.05, Sect. 3.2.1); the level below acts on the next one directly")
    kept = [o for o in plan.chain if o not in {r.object for r in plan.removed}]
    out_console.print(f"solved the top {plan.collapse_top} of {len(kept)} levels ({', '.join(kept)}): "
                      f"{joint:,} joint states x {made.action_grid.size} actions ({plan.action.object}), "
                      f"{made.sweeps} sweeps in {made.seconds:.2f} s, last residual {made.residual:.2g}")
    if plan.follow:
        out_console.print(f"  below it the trajectory follower drives {' -> '.join(plan.follow)} to the policy's "
                          f"{plan.action.object} state (Algorithm 2)")
    floor = made.values.min()
    if np.allclose(made.values[made.values < made.values.max() - 1e-9], floor, atol=10 * plan.tol) and floor < 0:
        err_console.print("warning: the goal region is reached from no cell outside it — probably a cell is wider "
                          "than what its object can move in one step (use more --bins)")
    out_console.print(f"  level tensors: {made.cache_hits} from the cache, {made.cache_misses} computed ({cache_dir})")
    out_console.print(f"wrote {out} and its policy {out.parent / plan.policy.file}")


def collapsed_policy(spec: Pipeline, plan: CollapsedPlan, plan_file: Path, st: Store, levels: list[Level]
                     ) -> CollapsedPolicy:
    """A collapsed plan's policy, checked against the store's models, ready for the closed loop."""
    check_plan_models(plan, levels, str(plan_file))
    if plan.task not in spec.tasks:
        raise PlanError(f"the plan's task '{plan.task}' is no longer in pipeline {spec.name}", file=str(plan_file))
    grids = [Grid(tuple(g.variables), tuple(np.array(e) for e in g.edges)) for g in plan.solved]
    action = Grid(tuple(plan.action.variables), tuple(np.array(e) for e in plan.action.edges))
    controller = ChainController(spec, levels[: len(plan.follow)], st.model, margin=plan.margin) if plan.follow else None
    return CollapsedPolicy(spec, spec.tasks[plan.task], load_policy(plan.policy, plan_file, action.size), grids,
                           [g.object for g in plan.solved], action, plan.action.object, controller)
