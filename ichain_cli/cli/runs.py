"""What `ichain plan`, `execute` and `demo` share: the chain and track a run uses, its Rerun trace, and one
run of a policy in the closed loop — traced, recorded and reported the same way for every method."""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import typer

from ichain_cli.cli.common import emit_json, err_console, serve_until_interrupted, writable_output
from ichain_cli.errors import EXIT_FAILED, UsageError, did_you_mean
from ichain_cli.execute import Policy, RunResult, TrackPolicy, reset, run
from ichain_cli.logs.frames import Step
from ichain_cli.plan.follow import Level, build_levels, chain_to, chain_top
from ichain_cli.plan.status import LabelSource
from ichain_cli.plan.track_control import CONTROLLERS, DEFAULT_CONTROLLER, TrackController
from ichain_cli.record import record_run
from ichain_cli.spec import Pipeline, Task
from ichain_cli.store.store import Store, open_store
from ichain_cli.trace.target import RerunTarget, check_display, check_listening, parse_target

if TYPE_CHECKING:
    from ichain_cli.trace.sink import ExecutionTrace


TrackOption = typer.Option(None, "--track", help="CSV of waypoints (header x,y) for the chain's last object.")
TaskOption = typer.Option(None, "--task", help="A task of the pipeline: one that names a track, or a goal task.")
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


def resolve_track(spec: Pipeline, track: str | None, task: str | None, *, plan_option: bool = False) -> Path:
    """The track file of --track, or of a --task that names one (`plan_option`: the command also takes --plan)."""
    if (track is None) == (task is None):
        choices = "--track CSV, --task NAME or --plan FILE" if plan_option else "--track CSV or --task NAME"
        raise UsageError(f"give exactly one of {choices}", where="--track/--task")
    if task is None:
        return Path(track)  # type: ignore[arg-type]
    if task not in spec.tasks:
        raise UsageError(f"pipeline {spec.name} has no task '{task}' ({did_you_mean(task, spec.tasks)})", where="--task")
    if spec.tasks[task].track is None:
        raise UsageError(f"task '{task}' is a goal task, not a track; trajectory following needs a track",
                         where="--task", hint=f"plan it with --method collapsed (ichain plan {spec.name} --task {task} "
                                              "--method collapsed ...), or give a track task")
    return spec.resolve(spec.tasks[task].track)  # type: ignore[arg-type]


def open_chain(spec: Pipeline, store: Path) -> tuple[Store, list[Level]]:
    st = open_store(store, spec.name)
    return st, build_levels(spec, st.manifest, chain_to(spec, chain_top(spec)))


def rerun_target(text: str | None, record: Path | None, json_out: bool) -> RerunTarget:
    """Where the run's trace goes, and `--record`'s file, both checked writable before any work."""
    if record is not None:
        writable_output(record, "--record")
    if text is not None:
        target = parse_target(text)
        if target.kind == "spawn":
            check_display("--rerun spawn")  # before any work: rerun itself would retry for ~20 s
        elif target.kind == "connect":
            check_listening(target.arg)  # type: ignore[arg-type]
        elif target.kind == "save":
            writable_output(Path(target.arg), "--rerun")  # type: ignore[arg-type]
        return target
    if record is None or json_out:
        return RerunTarget("none")
    return RerunTarget("save", str(writable_output(record.with_suffix(".rrd"), "--record")))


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


@dataclass
class Job:
    """One run as the CLI makes it: the method's policy, where the simulator resets to (`task`: its start),
    the status it runs on (None: a chain's edges, always on), and how it is traced, recorded and reported."""

    name: str                          # "execute circle.csv seed 0": the trace's
    description: str                   # the recorded log's
    policy: Policy
    max_steps: int
    variables: dict[str, list[str]]    # the planned state's order per object, for the trace
    start: str                         # the trace's first event
    task: Task | None = None
    status: LabelSource | None = None
    waypoints: np.ndarray | None = None
    path_object: str | None = None
    head: dict[str, Any] = field(default_factory=dict)              # the JSON report's first fields
    say: Callable[[RunResult], None] = lambda result: None          # the text report


def track_job(levels: list[Level], waypoints: np.ndarray, controller: TrackController, *, name: str, description: str,
              max_steps: int, head: dict[str, Any] | None = None,
              say: Callable[[RunResult], None] | None = None) -> Job:
    """A run that follows `waypoints` with the top of the chain `levels`, the path drawn in its trace."""
    return Job(name, description, TrackPolicy(controller), max_steps, {lv.obj: lv.variables for lv in levels},
               f"start: {name}, {len(waypoints)} waypoints, chain {' -> '.join(lv.obj for lv in levels)}",
               waypoints=waypoints, path_object=levels[-1].obj, head=head or {}, say=say or (lambda result: None))


@contextlib.contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """While the closed loop runs, SIGTERM acts as Ctrl-C: the run stops, and what it did is recorded."""
    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


class StepProgress:
    """A run's progress on stderr as it goes (a RunObserver beside the trace): steps of the most, ms per step,
    and how it goes — the path object's distance to the nearest waypoint on a track, the method's latest
    event (what the sequencer works on) on a goal task. A live line in a terminal; elsewhere a line every
    PIPED_EVERY_S seconds."""

    PIPED_EVERY_S = 10.0

    def __init__(self, job: Job, quiet: bool, trace: ExecutionTrace | None = None) -> None:
        self.job, self.quiet, self.trace = job, quiet, trace
        self.start = self.last_line = time.perf_counter()
        self.steps, self.now = 0, ""
        self.status = err_console.status("", spinner="dots") if err_console.is_terminal and not quiet else None
        if self.status is not None:
            self.status.start()

    def on_step(self, k: int, step: Step, planned: dict[str, np.ndarray] | None) -> None:
        if self.trace is not None:
            self.trace.on_step(k, step, planned)
        if self.quiet or step.command is None:
            return
        self.steps = k + 1
        state = step.obs.get(self.job.path_object or "", {})
        if self.job.waypoints is not None and "x" in state and "y" in state:   # a track is in x, y (docs/cli.md)
            at = np.array([float(state["x"]), float(state["y"])])
            self.now = f"{float(np.min(np.linalg.norm(self.job.waypoints - at, axis=1))):.2f} from the nearest waypoint"
        self._show()

    def on_event(self, text: str) -> None:
        if self.trace is not None:
            self.trace.on_event(text)
        self.now = text
        self._show()

    def _show(self) -> None:
        if self.quiet:
            return
        seconds = time.perf_counter() - self.start
        line = (f"{self.job.name}: step {self.steps} of at most {self.job.max_steps}, "
                f"{1000 * seconds / max(self.steps, 1):.0f} ms/step" + (f"; {self.now}" if self.now else ""))
        if self.status is not None:
            self.status.update(line[:200])
        elif time.perf_counter() - self.last_line >= self.PIPED_EVERY_S:
            self.last_line = time.perf_counter()
            err_console.print(line[:200], markup=False)

    def close(self) -> None:
        if self.status is not None:
            self.status.stop()


def run_job(spec: Pipeline, st: Store, job: Job, env: gym.Env, *, seed: int, record: Path | None, target: RerunTarget,
            step_timeout: float | None = None, quiet: bool = False) -> tuple[RunResult, ExecutionTrace | None]:
    """Reset, run the job's policy in the closed loop (execute.run) traced to `target`, record it; its
    progress on stderr unless `quiet` (`StepProgress`)."""
    with traced(target, spec, st, job.variables, seed=seed, name=job.name, start=job.start, waypoints=job.waypoints,
                path_object=job.path_object) as trace, sigterm_interrupts():
        obs, info = reset(env, spec, seed, job.task)
        shown = StepProgress(job, quiet, trace)
        try:
            result = run(env, spec, job.policy, obs, info, status=job.status, max_steps=job.max_steps,
                         observer=shown, step_timeout=step_timeout)
        finally:
            shown.close()
        if trace is not None:
            trace.finish(result.metrics)
    if record is not None:
        record_run(record, spec, result.steps, result.infos, seed, job.description)
    return result, trace


def execute_job(spec: Pipeline, st: Store, job: Job, env: gym.Env, *, seed: int, record: Path | None,
                target: RerunTarget, json_out: bool, step_timeout: float | None = None) -> None:
    """`ichain execute`: run the job, report it (JSON or text), keep a served trace up; exit 1 (or the
    failure's code) unless it succeeded."""
    result, trace = run_job(spec, st, job, env, seed=seed, record=record, target=target, step_timeout=step_timeout,
                            quiet=json_out)
    m = result.metrics
    if json_out:
        emit_json({"pipeline": spec.name, **job.head, "store": str(st.root), "seed": seed,
                   "record": str(record) if record else None, "failure": result.failure,
                   "rerun": str(target.arg) if target.kind == "save" else str(target), **m})
    else:
        job.say(result)
        if record is not None:
            err_console.print(f"recorded the run in {record}")
    if result.failure is not None:
        err_console.print(f"error: {result.failure}", markup=False)
    if trace is not None and trace.recording.target.kind == "serve":
        serve_until_interrupted(trace.recording.url, "the trace")
    if not m["success"]:
        raise typer.Exit(result.failure_code if result.failure else EXIT_FAILED)
