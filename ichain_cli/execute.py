"""The closed loop: controller x simulator x sinks (the recorded run), with the paper's tracking metrics."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import pandas as pd

from ichain_cli.errors import EXIT_FAILED, SimulatorError, TrackError
from ichain_cli.logs.frames import Step
from ichain_cli.logs.writer import write_steps
from ichain_cli.plan.follow import ChainController, build_levels, tracking_error
from ichain_cli.plan.goals import Goal, NoPlanError, task_goals
from ichain_cli.plan.sequence import Sequencer
from ichain_cli.plan.status import InteractionFilter, LabelSource
from ichain_cli.plan.track_control import TrackController
from ichain_cli.sim.protocol import call_simulator, check_info, check_observation
from ichain_cli.spec import DEFAULT_MAX_STEPS, Pipeline
from ichain_cli.store.manifest import Manifest, ModelEntry


def load_track(path: str | Path, p: Pipeline, obj: str) -> np.ndarray:
    """Waypoints (N, 2) from a CSV with header x,y, checked against the object's x and y ranges."""
    path = Path(path)
    try:
        frame = pd.read_csv(path)
    except FileNotFoundError as err:
        raise TrackError("no such track file", file=str(path)) from err
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as err:
        raise TrackError(f"not a CSV track ({err})", file=str(path), hint="a header line x,y then one waypoint per row") \
            from err
    if list(frame.columns[:2]) != ["x", "y"]:
        raise TrackError(f"header is {','.join(map(str, frame.columns))}, expected x,y", file=str(path), where="line 1")
    if len(frame) == 0:
        raise TrackError("track has no waypoints", file=str(path))
    values = frame[["x", "y"]].apply(pd.to_numeric, errors="coerce")
    bad = values.isna().any(axis=1) | ~np.isfinite(values.to_numpy(dtype=float)).all(axis=1)
    if bad.any():
        row = int(np.flatnonzero(bad.to_numpy())[0])
        raise TrackError(f"waypoint is not two numbers: {frame.iloc[row].tolist()}", file=str(path),
                         where=f"line {row + 2}")
    points = values.to_numpy(dtype=float)
    for k, var in enumerate(("x", "y")):
        low, high = p.objects[obj].variables[var].range or (-math.inf, math.inf)
        outside = np.flatnonzero((points[:, k] < low) | (points[:, k] > high))
        if outside.size:
            row = int(outside[0])
            raise TrackError(f"waypoint {var} = {points[row, k]:g} is outside {obj}.{var}'s range [{low:g}, {high:g}]",
                             file=str(path), where=f"line {row + 2}")
    return points


@dataclass
class RunResult:
    """What one execution did: the steps taken, the executed path and the metrics."""

    steps: list[Step]
    executed: np.ndarray
    metrics: dict[str, Any] = field(default_factory=dict)
    failure: str | None = None
    failure_code: int = EXIT_FAILED   # the exit code the failure calls for (that of its IchainError)
    compute_ms: list[float] = field(default_factory=list)   # the controller's time per step
    infos: list[dict[str, Any]] = field(default_factory=list)   # the simulator's info per step, unread


class StepObserver(Protocol):
    """Sees each control step as it happens (the Rerun trace): the step, and the next state planned per level
    (None after the last step)."""

    def on_step(self, k: int, step: Step, planned: dict[str, np.ndarray] | None) -> None: ...


def take_step(env: gym.Env, p: Pipeline, k: int, obs: dict[str, dict[str, Any]], info: dict[str, Any],
              labels: dict[str, bool], command: dict[str, Any], planned: dict[str, np.ndarray] | None,
              steps: list[Step], infos: list[dict[str, Any]], observer: StepObserver | None,
              timeout: float | None = None) -> tuple[dict[str, dict[str, Any]], dict[str, Any], bool]:
    """Control step k: record the state it starts from with the interaction status the run estimates
    (`labels`) and its command, show it to the observer, step the simulator (within `timeout` seconds) and
    check what it answers. Returns the next observation, info and whether the episode ended; a
    SimulatorError if the simulator raised, hung or answered badly. `info` is kept as it came (`infos`),
    for a recording to take ground-truth labels from; nothing here reads them."""
    steps.append(Step(float(info["time"]), obs, dict(labels), command))
    infos.append(info)
    if observer is not None:
        observer.on_step(k, steps[-1], planned)
    obs, _, terminated, truncated, info = call_simulator(env.step, f"step {k + 1}", command, timeout=timeout)
    check_observation(p, obs, f"step {k + 1}")
    check_info(p, info, f"step {k + 1}", labels=False)
    return obs, info, bool(terminated or truncated)


def last_step(k: int, obs: dict[str, dict[str, Any]], info: dict[str, Any], labels: dict[str, bool],
              steps: list[Step], infos: list[dict[str, Any]], observer: StepObserver | None) -> None:
    """The state a run ends in, recorded with no command."""
    steps.append(Step(float(info["time"]), obs, dict(labels), None))
    infos.append(info)
    if observer is not None:
        observer.on_step(k, steps[-1], None)


def follow_track(env: gym.Env, p: Pipeline, controller: TrackController, *, seed: int = 0,
                 max_steps: int = DEFAULT_MAX_STEPS,
                 observer: StepObserver | None = None, step_timeout: float | None = None,
                 status: LabelSource | None = None) -> RunResult:
    """Drive the top object of the controller's chain along its track (`plan.track_control`). A simulator
    that fails midway (raises, hangs past `step_timeout`, answers badly) ends the run there: the steps so
    far are kept, with the failure. The steps' labels come from `status` (the chain's edges, always
    active, without one)."""
    top = controller.levels[-1]
    tracker = controller.tracker
    obs, info = call_simulator(env.reset, "reset", seed=seed)
    check_observation(p, obs, "reset")
    check_info(p, info, "reset", labels=False)
    steps: list[Step] = []
    infos: list[dict[str, Any]] = []
    chain = {e.name: True for e in p.interactions if e.always_active}
    begin = time.perf_counter()
    labels = status.reset(obs, info) if status is not None else chain
    estimating = time.perf_counter() - begin   # the status is part of the next step's compute

    def where(o: dict[str, dict[str, Any]]) -> np.ndarray:
        return np.array([float(o[top.obj]["x"]), float(o[top.obj]["y"])])

    executed = [where(obs)]
    compute: list[float] = []
    done = False
    failure: str | None = None
    failure_code = EXIT_FAILED
    for k in range(max_steps):
        start = time.perf_counter() - estimating
        command, planned = controller.command(obs)
        if command is None:
            done = True
            break
        compute.append(time.perf_counter() - start)
        try:
            obs, info, ended = take_step(env, p, k, obs, info, labels, command, planned, steps, infos, observer,
                                         step_timeout)
        except SimulatorError as err:
            failure, failure_code, done = err.message(), err.exit_code, False
            steps.pop()  # its command never took effect: the run ends in the state it was issued from
            infos.pop()
            break
        begin = time.perf_counter()
        labels = status.update(obs, info) if status is not None else chain
        estimating = time.perf_counter() - begin
        executed.append(where(obs))
        if ended:
            break
    if not done and failure is None:
        tracker.target(executed[-1])   # the progress the last step made
        done = tracker.progress >= tracker.length - 0.5
    last_step(len(steps), obs, info, labels, steps, infos, observer)
    path = np.array(executed)
    mean, worst = tracking_error(path, tracker.dense)
    ms = 1000 * np.array(compute) if compute else np.zeros(1)
    metrics = {"steps": len(steps) - 1, "success": bool(done), "mean_error_px": mean, "max_error_px": worst,
               "coverage": tracker.progress / tracker.length if tracker.length else 1.0,
               "compute_ms_per_step": float(ms.mean()), "compute_ms_p50": float(np.percentile(ms, 50)),
               "compute_ms_p99": float(np.percentile(ms, 99)), "path_length": tracker.length}
    return RunResult(steps, path, metrics, failure, failure_code, list(ms[:len(compute)]), infos)


def record_run(path: str | Path, p: Pipeline, result: RunResult, seed: int, description: str) -> None:
    """The run as ichain-log/1, so it can be learned from: with the simulator's ground-truth labels where it
    reports them at every step, else with the labels the run estimated (and the log's metadata says so)."""
    truth = len(result.infos) == len(result.steps) and all("interactions" in i for i in result.infos)
    steps = [replace(s, interactions=dict(i["interactions"])) for s, i in zip(result.steps, result.infos)] \
        if truth else result.steps
    write_steps(path, p, steps, source="sim", seed=seed, description=description,
                labels=None if truth else "estimated")


class TaskObserver(StepObserver, Protocol):
    """A step observer that also hears the sequencer's phases (what it works on, and why)."""

    def on_event(self, text: str) -> None: ...


def run_task(env: gym.Env, p: Pipeline, sequencer: Sequencer, controller: Callable[[tuple[str, ...]], ChainController],
             status: LabelSource, obs: dict[str, dict[str, Any]], info: dict[str, Any], *,
             max_steps: int = DEFAULT_MAX_STEPS, observer: TaskObserver | None = None,
             step_timeout: float | None = None
             ) -> RunResult:
    """Run a goal task from a reset state: each step the interaction status is estimated from what is
    observed (`status`, plan.status), and the sequencer regresses from the goals to one thing the robot does
    now (paper Sect. 4.2.2), which the chain controller of that leaf turns into the command. Stops when
    every goal holds, after `max_steps`, or where nothing learned goes on or the simulator fails (the steps
    so far kept, with the failure)."""
    steps: list[Step] = []
    infos: list[dict[str, Any]] = []
    begin = time.perf_counter()
    labels = status.reset(obs, info)
    estimating = time.perf_counter() - begin   # the status is part of the next step's compute
    compute: list[float] = []
    phases: list[dict[str, Any]] = []
    phase: str | None = None
    seen_events = 0
    done = False
    failure: str | None = None
    failure_code = EXIT_FAILED
    for k in range(max_steps):
        start = time.perf_counter() - estimating
        try:
            leaf = sequencer.decide(obs, labels)
        except NoPlanError as err:  # stop here, keeping the run so far (recorded and traced like any other)
            failure, failure_code = err.message(), err.exit_code
            if observer is not None:
                observer.on_event(failure)
            break
        for text in sequencer.events[seen_events:]:
            if observer is not None:
                observer.on_event(text)
        seen_events = len(sequencer.events)
        if leaf is None:
            done = True
            break
        now = " <- ".join(leaf.why[::-1])
        if now != phase:
            phases.append({"step": k, "do": leaf.why[-1], "for": leaf.why[0].removeprefix("goal "), "why": leaf.why[::-1]})
            if observer is not None:
                observer.on_event(now)
        phase = now
        command, planned = controller(leaf.chain).command(obs, leaf.target)
        if len(leaf.chain) > 1:  # moving an object through the robot: keep its grip (a discrete state) as it is
            for var in p.command:
                if p.command[var].type == "bool" and var in obs[p.robot]:
                    command[var] = bool(obs[p.robot][var])
        compute.append(time.perf_counter() - start)
        try:
            obs, info, ended = take_step(env, p, k, obs, info, labels, command, planned, steps, infos, observer,
                                         step_timeout)
        except SimulatorError as err:
            failure, failure_code = err.message(), err.exit_code
            if observer is not None:
                observer.on_event(failure)
            steps.pop()  # its command never took effect: the run ends in the state it was issued from
            infos.pop()
            break
        begin = time.perf_counter()
        labels = status.update(obs, info)
        estimating = time.perf_counter() - begin
        if ended:
            break
    last_step(len(steps), obs, info, labels, steps, infos, observer)
    ms = 1000 * np.array(compute) if compute else np.zeros(1)
    metrics = {"steps": len(steps) - 1, "finished": done, **task_outcome(sequencer.goals, obs),
               "compute_ms_per_step": float(ms.mean()), "compute_ms_p50": float(np.percentile(ms, 50)),
               "compute_ms_p99": float(np.percentile(ms, 99)), "relaxed": sorted(sequencer.relaxed), "phases": phases}
    if failure is not None:
        metrics["success"] = False
    return RunResult(steps, np.zeros((0, 2)), metrics, failure, failure_code, list(ms[:len(compute)]), infos)


def task_outcome(goals: list[Goal], end: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """How a goal task ended, judged from its last recorded state: each goal with its final
    value(s) and whether it holds (strictly: a goal given up as reached-as-far-as-it-goes does not count),
    how far each object that must end where it started is from there, and success if every goal holds."""
    rows = []
    for g in goals:
        row: dict[str, Any] = {"goal": g.text(), "holds": g.holds(end),
                               "value": {v: float(end[g.obj][v]) for v in g.vars}}
        if g.returns:
            row["distance"] = float(np.linalg.norm([float(end[g.obj][v]) - x for v, x in zip(g.vars, g.values)]))
        rows.append(row)
    return {"success": all(r["holds"] for r in rows), "goals": rows}


def outline_goal_task(env: gym.Env, p: Pipeline, task: str, manifest: Manifest, load: Callable[[ModelEntry], Any],
                      support: Callable[[ModelEntry], np.ndarray | None], *, seed: int = 0
                      ) -> tuple[list[Goal], list[dict[str, Any]]]:
    """The task's goals and its interaction sequence as regressed from the start state of `seed` (observed
    from a reset; nothing is stepped): one entry per step, each need expanded once. NoPlanError when
    nothing learned reaches a goal."""
    obs, info = call_simulator(env.reset, "reset", seed=seed, options={"state": p.tasks[task].reset_state(seed)})
    check_observation(p, obs, "reset")
    check_info(p, info, "reset", labels=False)
    goals = task_goals(p, p.tasks[task], obs)
    leaves = Sequencer(p, manifest, load, support, goals).outline(
        obs, InteractionFilter(p, manifest, load, support).reset(obs, info))
    return goals, [{"do": leaf.why[-1], "for": leaf.why[0].removeprefix("goal "), "why": leaf.why[::-1]}
                   for leaf in leaves]


def run_goal_task(env: gym.Env, p: Pipeline, task: str, manifest: Manifest, load: Callable[[ModelEntry], Any],
                  support: Callable[[ModelEntry], np.ndarray | None], *, seed: int = 0, max_steps: int | None = None,
                  observer: TaskObserver | None = None, step_timeout: float | None = None) -> RunResult:
    """Reset to the task's start for `seed` (its `initial` state with the `randomise` draws), sequence the
    task with the store's models (Sect. 4.2.2) and run it on the interaction status estimated from what
    is observed (plan.status.InteractionFilter): the simulator's own labels are never read."""
    spec = p.tasks[task]
    for entry in manifest.entries():   # loaded before the clock starts: loading is not a control step's work
        load(entry)
    obs, info = call_simulator(env.reset, "reset", seed=seed, options={"state": spec.reset_state(seed)})
    check_observation(p, obs, "reset")
    check_info(p, info, "reset", labels=False)
    sequencer = Sequencer(p, manifest, load, support, task_goals(p, spec, obs))
    controllers: dict[tuple[str, ...], ChainController] = {}

    def controller(chain: tuple[str, ...]) -> ChainController:
        if chain not in controllers:
            controllers[chain] = ChainController(p, build_levels(p, manifest, list(chain)), load)
        return controllers[chain]

    return run_task(env, p, sequencer, controller, InteractionFilter(p, manifest, load, support), obs, info,
                    max_steps=spec.step_limit(max_steps), observer=observer, step_timeout=step_timeout)
