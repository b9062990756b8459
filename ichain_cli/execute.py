"""The closed loop: controller x simulator x sinks (the recorded run), with the paper's tracking metrics."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import pandas as pd

from ichain_cli.errors import EXIT_FAILED, EXIT_INTERRUPTED, SimulatorError, TrackError
from ichain_cli.logs.frames import Step
from ichain_cli.plan.follow import ChainController, build_levels, tracking_error
from ichain_cli.plan.goals import Goal, NoPlanError, task_goals
from ichain_cli.plan.sequence import Sequencer
from ichain_cli.plan.status import InteractionFilter, LabelSource
from ichain_cli.plan.track_control import SPEEDS, TrackController
from ichain_cli.sim.protocol import check_info, check_observation, reset_simulator, step_simulator
from ichain_cli.spec import DEFAULT_MAX_STEPS, Pipeline, Task
from ichain_cli.store.manifest import Manifest, ModelEntry

Obs = dict[str, dict[str, Any]]


def load_track(path: str | Path, p: Pipeline, obj: str) -> np.ndarray:
    """Waypoints (N, 2) from a CSV with header x,y, checked against the object's x and y ranges."""
    path = Path(path)
    try:
        frame = pd.read_csv(path)
    except FileNotFoundError as err:
        raise TrackError("no such track file", file=str(path)) from err
    except OSError as err:   # a directory, a file it may not read
        raise TrackError(f"cannot read track: {err.strerror or err}", file=str(path),
                         hint="a CSV file with a header line x,y") from err
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as err:
        raise TrackError(f"not a CSV track ({err})", file=str(path), hint="a header line x,y then one waypoint per row") \
            from err
    if list(frame.columns[:2]) != ["x", "y"]:
        raise TrackError(f"header is {','.join(map(str, frame.columns))}, expected x,y", file=str(path), where="line 1")
    values = frame[["x", "y"]].apply(pd.to_numeric, errors="coerce")
    bad = values.isna().any(axis=1) | ~np.isfinite(values.to_numpy(dtype=float)).all(axis=1)
    if bad.any():
        row = int(np.flatnonzero(bad.to_numpy())[0])
        raise TrackError(f"waypoint is not two numbers: {frame.iloc[row].tolist()}", file=str(path),
                         where=f"line {row + 2}")
    return check_waypoints(values.to_numpy(dtype=float), p, obj, str(path), lambda row: f"line {row + 2}")


MAX_PATH_LENGTH = 100_000   # x, y units (px in the car game): 60 times the longest bundled track; the speed
                            # profile plans every unit of it up front (18 s and 640 MB resident, measured, at this length)


def check_waypoints(points: np.ndarray, p: Pipeline, obj: str, shown: str, where: Callable[[int], str]) -> np.ndarray:
    """A path of (x, y) waypoints for `obj`: two at least (one is no path: a run of it takes no step), each
    within the object's x and y ranges; `where(row)` names a waypoint in the file."""
    if len(points) < 2:
        raise TrackError(f"a track needs two waypoints at least, this one has {len(points)}", file=shown,
                         hint="a header line x,y then one waypoint per row")
    for k, var in enumerate(("x", "y")):
        low, high = p.objects[obj].variables[var].range or (-math.inf, math.inf)
        outside = np.flatnonzero((points[:, k] < low) | (points[:, k] > high))
        if outside.size:
            row = int(outside[0])
            raise TrackError(f"waypoint {var} = {points[row, k]:g} is outside {obj}.{var}'s range [{low:g}, {high:g}]",
                             file=shown, where=where(row))
    length = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
    if length > MAX_PATH_LENGTH:
        raise TrackError(f"the path is {length:,.0f} long in {obj}'s x, y units (at most {MAX_PATH_LENGTH:,}): its speed "
                         f"profile would be planned over {length:,.0f} points x {SPEEDS + 1} speeds before the first step",
                         file=shown, hint="split it into shorter tracks, run one after another")
    return points


@dataclass
class RunResult:
    """What one execution did: the steps taken and the metrics."""

    steps: list[Step]
    metrics: dict[str, Any] = field(default_factory=dict)
    failure: str | None = None
    failure_code: int = EXIT_FAILED   # the exit code the failure calls for (that of its IchainError)
    compute_ms: list[float] = field(default_factory=list)   # the controller's time per step
    infos: list[dict[str, Any]] = field(default_factory=list)   # the simulator's info per step, unread


class RunObserver(Protocol):
    """Sees each control step as it happens (the Rerun trace): the step, and the next state planned per level
    (None after the last step); and the method's events (what a task's sequencer works on, and why)."""

    def on_step(self, k: int, step: Step, planned: dict[str, np.ndarray] | None) -> None: ...

    def on_event(self, text: str) -> None: ...


Action = tuple[dict[str, Any], dict[str, np.ndarray] | None]   # a command, and the next state planned per level


class Policy(Protocol):
    """A control method inside the closed loop (`run`): the trajectory follower, the graph planner, the
    collapsed MDP's policy. `observe` sees each state the run reaches, the reset's first; `act` gives this
    step's command and plan, or None once the method is done, and raises NoPlanError when nothing learned
    goes on; `events` grows with what it reports; `outcome` is its own share of the metrics at the end."""

    events: list[str]

    def observe(self, obs: Obs) -> None: ...

    def act(self, obs: Obs, labels: dict[str, bool]) -> Action | None: ...

    def outcome(self, obs: Obs, done: bool) -> dict[str, Any]: ...


class ChainLabels:
    """The status of a chain's run: its always-active edges on, at every step (nothing is estimated)."""

    def __init__(self, p: Pipeline) -> None:
        self.labels = {e.name: True for e in p.interactions if e.always_active}

    def reset(self, obs: Obs, info: Any) -> dict[str, bool]:
        return dict(self.labels)

    def update(self, obs: Obs, info: Any) -> dict[str, bool]:
        return dict(self.labels)


def reset(env: gym.Env, p: Pipeline, seed: int, task: Task | None = None) -> tuple[Obs, dict[str, Any]]:
    """Reset the simulator for `seed` — to the task's start (its `initial` state with the `randomise` draws)
    if it sets one — and check what it answers."""
    state = task.reset_state(seed) if task is not None else None
    obs, info = reset_simulator(env, seed=seed, options={"state": state} if state else None)
    check_observation(p, obs, "reset")
    check_info(p, info, "reset", labels=False)
    return obs, info


def run(env: gym.Env, p: Pipeline, policy: Policy, obs: Obs, info: dict[str, Any], *, status: LabelSource | None = None,
        max_steps: int = DEFAULT_MAX_STEPS, observer: RunObserver | None = None, step_timeout: float | None = None
        ) -> RunResult:
    """The closed loop, from a reset state: each step the interaction status (`status`: estimated from what
    is observed, plan.status; a chain's edges always on without one), the policy's command, the step
    recorded and shown to the observer, the simulator stepped (within `step_timeout` seconds) and its
    answer checked. Stops when the policy is done, after `max_steps`, or where nothing learned goes on or
    the simulator fails or the run is interrupted (KeyboardInterrupt: Ctrl-C): the steps so far are kept,
    with the failure. The simulator's info is kept as it
    came (`infos`), for a recording to take ground-truth labels from (record.record_run); nothing here
    reads them."""
    status = status if status is not None else ChainLabels(p)
    steps: list[Step] = []
    infos: list[dict[str, Any]] = []
    compute: list[float] = []
    begin = time.perf_counter()
    labels = status.reset(obs, info)
    estimating = time.perf_counter() - begin   # the status is part of the next step's compute
    policy.observe(obs)
    reported = 0
    done = False
    failure: str | None = None
    failure_code = EXIT_FAILED

    def report() -> None:
        nonlocal reported
        if observer is not None:
            for text in policy.events[reported:]:
                observer.on_event(text)
        reported = len(policy.events)

    for k in range(max_steps):
        pending = False   # a command sent whose answer has not come back
        try:
            start = time.perf_counter() - estimating
            try:
                action = policy.act(obs, labels)
            except NoPlanError as err:  # stop here, keeping the run so far (recorded and traced like any other)
                failure, failure_code = err.message(), err.exit_code
                break
            finally:
                report()
            if action is None:
                done = True
                break
            command, planned = action
            compute.append(time.perf_counter() - start)
            steps.append(Step(float(info["time"]), obs, dict(labels), command))
            infos.append(info)
            pending = True
            if observer is not None:
                observer.on_step(k, steps[-1], planned)
            try:
                after, _, terminated, truncated, answer = step_simulator(env, f"step {k + 1}", command,
                                                                         timeout=step_timeout)
                check_observation(p, after, f"step {k + 1}")
                check_info(p, answer, f"step {k + 1}", labels=False)
            except SimulatorError as err:
                failure, failure_code = err.message(), err.exit_code
                steps.pop()  # its command never took effect: the run ends in the state it was issued from
                infos.pop()
                break
            obs, info = after, answer
            pending = False
            begin = time.perf_counter()
            labels = status.update(obs, info)
            estimating = time.perf_counter() - begin
            policy.observe(obs)
            if terminated or truncated:
                break
        except KeyboardInterrupt:   # Ctrl-C, or SIGTERM where the caller turns it into one: keep the run so far
            kept = len(steps) - pending
            del steps[kept:], infos[kept:], compute[kept:]
            failure, failure_code = f"interrupted at step {k + 1}: the {kept} steps before it are kept", EXIT_INTERRUPTED
            break
    if failure is not None and observer is not None:
        observer.on_event(failure)
    steps.append(Step(float(info["time"]), obs, dict(labels), None))   # the state it ends in, with no command
    infos.append(info)
    if observer is not None:
        observer.on_step(len(steps) - 1, steps[-1], None)
    ms = 1000 * np.array(compute) if compute else np.zeros(1)
    metrics = {"steps": len(steps) - 1, **policy.outcome(obs, done),
               "compute_ms_per_step": float(ms.mean()), "compute_ms_p50": float(np.percentile(ms, 50)),
               "compute_ms_p99": float(np.percentile(ms, 99))}
    if failure is not None:
        metrics["success"] = False
    return RunResult(steps, metrics, failure, failure_code, list(ms[:len(compute)]), infos)


class TrackPolicy:
    """Trajectory following (`plan.track_control`): the top object of the controller's chain along its track."""

    def __init__(self, controller: TrackController) -> None:
        self.controller = controller
        self.events: list[str] = []
        self.executed: list[np.ndarray] = []

    def observe(self, obs: Obs) -> None:
        top = self.controller.top
        self.executed.append(np.array([float(obs[top]["x"]), float(obs[top]["y"])]))

    def act(self, obs: Obs, labels: dict[str, bool]) -> Action | None:
        command, planned = self.controller.command(obs)
        return None if command is None else (command, planned)

    def outcome(self, obs: Obs, done: bool) -> dict[str, Any]:
        tracker = self.controller.tracker
        if not done:
            tracker.target(self.executed[-1])   # the progress the last step made
            done = tracker.progress >= tracker.length - 0.5
        mean, worst = tracking_error(np.array(self.executed), tracker.dense)
        return {"success": bool(done), "mean_error_px": mean, "max_error_px": worst,
                "coverage": tracker.progress / tracker.length if tracker.length else 1.0, "path_length": tracker.length}


def follow_track(env: gym.Env, p: Pipeline, controller: TrackController, *, seed: int = 0,
                 max_steps: int = DEFAULT_MAX_STEPS, observer: RunObserver | None = None,
                 step_timeout: float | None = None, status: LabelSource | None = None) -> RunResult:
    """Drive the top object of the controller's chain along its track from the simulator's reset for `seed`."""
    obs, info = reset(env, p, seed)
    return run(env, p, TrackPolicy(controller), obs, info, status=status, max_steps=max_steps, observer=observer,
               step_timeout=step_timeout)


class GoalPolicy:
    """A goal task on an interaction graph: each step the sequencer regresses from the goals to one thing the
    robot does now (paper Sect. 4.2.2), which the chain controller of that leaf turns into the command. The
    goals are stated on the first observation (where things must end is where they start)."""

    def __init__(self, p: Pipeline, task: Task, manifest: Manifest, load: Callable[[ModelEntry], Any],
                 support: Callable[[ModelEntry], np.ndarray | None]) -> None:
        self.p, self.task, self.manifest, self.load, self.support = p, task, manifest, load, support
        for entry in manifest.entries():   # loaded before the clock starts: loading is not a control step's work
            load(entry)
        self.sequencer: Sequencer | None = None
        self.events: list[str] = []
        self.phases: list[dict[str, Any]] = []
        self._controllers: dict[tuple[str, ...], ChainController] = {}
        self._phase: str | None = None
        self._step = 0
        self._seen = 0

    def observe(self, obs: Obs) -> None:
        if self.sequencer is None:
            self.sequencer = Sequencer(self.p, self.manifest, self.load, self.support, task_goals(self.p, self.task, obs))

    def controller(self, chain: tuple[str, ...]) -> ChainController:
        if chain not in self._controllers:
            self._controllers[chain] = ChainController(self.p, build_levels(self.p, self.manifest, list(chain)), self.load)
        return self._controllers[chain]

    def act(self, obs: Obs, labels: dict[str, bool]) -> Action | None:
        assert self.sequencer is not None, "observe the reset first"
        k, self._step = self._step, self._step + 1
        try:
            leaf = self.sequencer.decide(obs, labels)
        finally:
            self.events.extend(self.sequencer.events[self._seen:])
            self._seen = len(self.sequencer.events)
        if leaf is None:
            return None
        now = " <- ".join(leaf.why[::-1])
        if now != self._phase:
            self.phases.append({"step": k, "do": leaf.why[-1], "for": leaf.why[0].removeprefix("goal "),
                                "why": leaf.why[::-1]})
            self.events.append(now)
        self._phase = now
        command, planned = self.controller(leaf.chain).command(obs, leaf.target)
        if len(leaf.chain) > 1:  # moving an object through the robot: keep its grip (a discrete state) as it is
            for var in self.p.command:
                if self.p.command[var].type == "bool" and var in obs[self.p.robot]:
                    command[var] = bool(obs[self.p.robot][var])
        return command, planned

    def outcome(self, obs: Obs, done: bool) -> dict[str, Any]:
        assert self.sequencer is not None, "observe the reset first"
        return {"finished": done, **task_outcome(self.sequencer.goals, obs), "relaxed": sorted(self.sequencer.relaxed),
                "phases": self.phases}


def task_outcome(goals: list[Goal], end: Obs) -> dict[str, Any]:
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
    obs, info = reset(env, p, seed, p.tasks[task])
    goals = task_goals(p, p.tasks[task], obs)
    leaves = Sequencer(p, manifest, load, support, goals).outline(
        obs, InteractionFilter(p, manifest, load, support).reset(obs, info))
    return goals, _unrepeated([{"do": leaf.why[-1], "for": leaf.why[0].removeprefix("goal "), "why": leaf.why[::-1]}
                               for leaf in leaves], p)


def _unrepeated(steps: list[dict[str, Any]], p: Pipeline) -> list[dict[str, Any]]:
    """The outline without a "switch on E" while E is still on from an earlier one (no other edge from E's
    source switched on since: the hand has not let the cup go), which each goal's own regression repeats."""
    held: dict[str, str] = {}      # source object -> the edge it last switched on
    kept = []
    for step in steps:
        verb, _, edge = step["do"].rpartition(" ")
        if edge in p.edges and verb in ("switch on", "switch off"):
            source = p.edges[edge].from_
            if verb == "switch off":
                held.pop(source, None)
            elif held.get(source) == edge:
                continue
            else:
                held[source] = edge
        kept.append(step)
    return kept


def run_goal_task(env: gym.Env, p: Pipeline, task: str, manifest: Manifest, load: Callable[[ModelEntry], Any],
                  support: Callable[[ModelEntry], np.ndarray | None], *, seed: int = 0, max_steps: int | None = None,
                  observer: RunObserver | None = None, step_timeout: float | None = None) -> RunResult:
    """Reset to the task's start for `seed`, sequence the task with the store's models (Sect. 4.2.2) and run
    it on the interaction status estimated from what is observed (plan.status.InteractionFilter): the
    simulator's own labels are never read."""
    spec = p.tasks[task]
    policy = GoalPolicy(p, spec, manifest, load, support)
    obs, info = reset(env, p, seed, spec)
    return run(env, p, policy, obs, info, status=InteractionFilter(p, manifest, load, support),
               max_steps=spec.step_limit(max_steps), observer=observer, step_timeout=step_timeout)
