"""A Rerun recording sent to its target, and the live trace of an execution."""

from __future__ import annotations

import os
import sys
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ichain_cli import __version__
from ichain_cli.logs.frames import Step
from ichain_cli.spec import Pipeline
from ichain_cli.trace.layout import (
    EVENTS,
    PATH_COLOUR,
    PLAN_PATH,
    SIM_TIME,
    STEP,
    command_path,
    interaction_path,
    log_styling,
    plan_next_path,
    spatial_objects,
    state_path,
    world_path,
)
from ichain_cli.trace.target import RerunTarget, check_display, check_listening

APPLICATION = "ichain"
FLUSH_TIMEOUT_S = 10.0


class Recording:
    """One Rerun recording on an explicit stream (never the global one), sent to its target.

    A saved recording is written to a temporary file beside the target and renamed on close, so a
    reader never sees half a file; close is also what flushes a run cut short by an error.
    """

    def __init__(self, target: RerunTarget, *, name: str, properties: dict[str, Any],
                 default_blueprint: rrb.Blueprint | None, serve_url: str | None = None) -> None:
        self.target = target
        self.url: str | None = None
        self._partial: Path | None = None
        self.rec = rr.RecordingStream(APPLICATION, recording_id=uuid.uuid4().hex)
        # our own timelines only: rerun's automatic wall-clock `log_time` would make runs differ by when they ran
        self.rec.set_log_time_enabled(False)
        if target.kind == "save":
            final = Path(target.arg)  # type: ignore[arg-type]
            final.parent.mkdir(parents=True, exist_ok=True)
            self._partial = final.with_name(f".{final.name}.{os.getpid()}.partial")
            self.rec.save(self._partial, default_blueprint=default_blueprint)
        elif target.kind == "spawn":
            check_display("--spawn")
            self.rec.spawn(default_blueprint=default_blueprint)
        elif target.kind == "serve":
            if serve_url:  # a second recording joins the server the first one started
                self.rec.connect_grpc(serve_url, default_blueprint=default_blueprint)
                self.url = serve_url
            else:
                self.url = self.rec.serve_grpc(default_blueprint=default_blueprint)
        elif target.kind == "connect":
            check_listening(target.arg)  # type: ignore[arg-type]
            self.rec.connect_grpc(target.arg, default_blueprint=default_blueprint)
        self.rec.send_recording_name(name)
        self.rec.send_property(APPLICATION, rr.AnyValues(version=__version__,
                                                         **{k: str(v) for k, v in properties.items()}))

    def event(self, text: str, level: str = rr.TextLogLevel.INFO) -> None:
        self.rec.log(EVENTS, rr.TextLog(text, level=level))

    def close(self) -> None:
        try:
            self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except RuntimeError as err:  # a viewer that went away mid-run: the run itself is still reported
            print(f"warning: {self.target}: could not deliver the whole trace ({str(err).splitlines()[0]})",
                  file=sys.stderr)
        if self.target.kind != "serve":
            self.rec.disconnect()
        if self._partial is not None:
            os.replace(self._partial, Path(self.target.arg))  # type: ignore[arg-type]
            self._partial = None

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def set_step(rec: rr.RecordingStream, k: int, t_s: float) -> None:
    rec.set_time(STEP, sequence=k)
    rec.set_time(SIM_TIME, duration=t_s)


def log_path(rec: rr.RecordingStream, waypoints: np.ndarray) -> None:
    """The commanded path, static: it holds for the whole run."""
    rec.log(PLAN_PATH, rr.LineStrips2D([np.asarray(waypoints, dtype=float)], colors=[PATH_COLOUR]), static=True)


class ExecutionTrace:
    """Streams an execution step by step: where each object is, its state series, the command, each
    interaction's switch and what the planner asked each level for (the layout in `layout`)."""

    def __init__(self, recording: Recording, p: Pipeline, variables: dict[str, list[str]]) -> None:
        self.recording = recording
        self.variables = variables  # per controlled object, the order of its planned state
        self.rec = recording.rec
        self.p = p
        self.spatial = {s.obj: s for s in spatial_objects(p) if s.place is None}  # fixed ones are static
        self._t0: float | None = None
        self._active: dict[str, bool] = {}
        self.switching = set(p.labelled_edges)  # always-active edges never switch: no events for them
        log_styling(self.rec, p, planned=variables)

    def on_step(self, k: int, step: Step, planned: dict[str, np.ndarray] | None) -> None:
        """Log control step k: its observation and labels, and (except after the last) its command and plan."""
        if self._t0 is None:
            self._t0 = step.time_s
        rec = self.rec
        set_step(rec, k, step.time_s - self._t0)
        for obj, values in step.obs.items():
            for var, value in values.items():
                rec.log(state_path(obj, var), rr.Scalars(float(value)))
            if obj in self.spatial:
                s = self.spatial[obj]
                rec.log(world_path(obj), _points(s.axes, [[float(values[a]) for a in s.axes]]))
        if step.command is not None:
            for var, value in step.command.items():
                rec.log(command_path(var), rr.Scalars(float(value)))
        for edge, active in step.interactions.items():
            rec.log(interaction_path(edge), rr.Scalars(float(active)))
            if edge in self.switching and self._active.get(edge, False) != active and (k > 0 or active):
                self.recording.event(f"{edge} {'activated' if active else 'deactivated'}"
                                     + (" (active at start)" if k == 0 else ""))
            self._active[edge] = active
        for obj, nxt in (planned or {}).items():
            names = self.variables[obj]
            if obj in self.spatial and all(a in names for a in self.spatial[obj].axes):
                s = self.spatial[obj]
                rec.log(plan_next_path(obj), _points(s.axes, [[float(nxt[names.index(a)]) for a in s.axes]]))
            else:
                rec.log(plan_next_path(obj), rr.Scalars(np.asarray(nxt, dtype=float)))


    def start(self, text: str) -> None:
        set_step(self.rec, 0, 0.0)
        self.recording.event(text)

    def on_event(self, text: str) -> None:
        """A planner's event at the current step (what a task's sequencer works on, and why)."""
        self.recording.event(text)

    def finish(self, metrics: dict[str, Any]) -> None:
        """The run's outcome as the last event, at the last step logged."""
        done = metrics.get("success", False)
        text = (f"{'finished' if done else 'not finished'} after {metrics.get('steps')} steps"
                + (f": mean error {metrics['mean_error_px']:.3f} px (max {metrics['max_error_px']:.2f}), "
                   f"coverage {100 * metrics['coverage']:.1f} %" if "mean_error_px" in metrics else ""))
        self.recording.event(text, rr.TextLogLevel.INFO if done else rr.TextLogLevel.WARN)


def _points(axes: tuple[str, ...], positions: Any) -> rr.Points2D | rr.Points3D:
    return rr.Points3D(positions) if len(axes) == 3 else rr.Points2D(positions)
