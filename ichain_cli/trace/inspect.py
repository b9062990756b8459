"""Recordings of what is on disk: a demonstration log in the execution layout, and what an .rrd file holds."""

from __future__ import annotations

import os
import subprocess
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from ichain_cli.errors import LogError, UsageError
from ichain_cli.learn.explain import ModelView
from ichain_cli.logs.frames import Episode
from ichain_cli.spec import Pipeline
from ichain_cli.trace.layout import (EVENTS, SIM_TIME, STEP, command_path, interaction_path, log_styling,
                                     spatial_objects, state_path, world_path)


def log_episode(rec: rr.RecordingStream, p: Pipeline, ep: Episode) -> int:
    """Send a demonstration as whole columns (one call per series, not per row), in the layout of an
    execution trace, so a demonstration and a run can be compared side by side. Returns the rows sent."""
    log_styling(rec, p, ep.objects)
    frame = ep.frame
    n = len(frame)
    steps = np.arange(n, dtype=np.int64)
    times = ep.times_s

    def send(path: str, columns: Any, rows: np.ndarray | None = None) -> None:
        pick = slice(None) if rows is None else rows
        rec.send_columns(path, indexes=[rr.TimeColumn(STEP, sequence=steps[pick]),
                                        rr.TimeColumn(SIM_TIME, duration=times[pick])], columns=columns)

    for obj in ep.objects:
        for var in p.objects[obj].variables:
            values = frame[f"{obj}.{var}"].to_numpy(dtype=float)
            ok = np.isfinite(values)
            send(state_path(obj, var), rr.Scalars.columns(scalars=values[ok]), ok)
    for s in spatial_objects(p):
        if s.obj not in ep.objects or s.place is not None:
            continue
        xyz = frame[[f"{s.obj}.{a}" for a in s.axes]].to_numpy(dtype=float)
        ok = np.isfinite(xyz).all(axis=1)
        points = rr.Points3D if len(s.axes) == 3 else rr.Points2D
        send(world_path(s.obj), points.columns(positions=xyz[ok]), ok)
    if ep.has_command:
        for var in p.command:
            values = frame[f"command.{var}"].to_numpy(dtype=float)
            ok = np.isfinite(values)
            send(command_path(var), rr.Scalars.columns(scalars=values[ok]), ok)
    texts: list[tuple[int, str]] = []
    for edge in p.interactions:
        if edge.name in ep.edges:
            active = frame[edge.name].to_numpy(dtype=bool)
        elif edge.always_active and edge.from_ in ep.objects and edge.to in ep.objects:
            active = np.ones(n, dtype=bool)
        else:
            continue  # the log does not cover this edge
        send(interaction_path(edge.name), rr.Scalars.columns(scalars=active.astype(float)))
        switches = np.flatnonzero(np.diff(active.astype(np.int8)))
        texts += [(int(k) + 1, f"{edge.name} {'activated' if active[k + 1] else 'deactivated'}") for k in switches]
        if n and active[0] and not edge.always_active:
            texts.append((0, f"{edge.name} activated (active at start)"))
    origin = int(frame.index[0]) if n else 0
    for gap in ep.gaps:
        row = int(np.searchsorted(frame.index.to_numpy(), gap.start_ns))
        texts.append((min(row, max(n - 1, 0)), f"gap: {gap.topic} silent for {gap.seconds:.2f} s "
                                               f"from {(gap.start_ns - origin) / 1e9:.2f} s"))
    if texts:
        texts.sort()
        rows = np.array([k for k, _ in texts])
        levels = ["WARN" if t.startswith("gap") else "INFO" for _, t in texts]
        send(EVENTS, rr.TextLog.columns(text=[t for _, t in texts], level=levels), rows)
    return n


def merge_rrds(parts: list[Path], out: Path) -> None:
    """Several recordings into one .rrd (rerun's own `rrd merge`; concatenated files would fail their CRC)."""
    partial = out.with_name(f".{out.name}.{os.getpid()}.partial")
    cmd = [sys.executable, "-m", "rerun", "rrd", "merge", *map(str, parts), "-o", str(partial)]
    done = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "CI": "1"})
    if done.returncode != 0:
        partial.unlink(missing_ok=True)
        last = (done.stderr.strip().splitlines() or ["no message"])[-1]
        raise UsageError(f"could not merge the recordings: {last}", where=str(out))
    os.replace(partial, out)


def describe_rrd(path: str | Path) -> dict[str, Any]:
    """What an .rrd holds: per recording its name, properties, timelines and rows per entity."""
    try:
        reader = RrdReader(str(path))
        entries = reader.recordings()
    except (RuntimeError, OSError, ValueError) as err:
        raise LogError(f"not a readable Rerun recording ({str(err).splitlines()[0]})", file=str(path),
                       hint="ichain inspect reads .rrd files written by rerun 0.41") from err
    recordings = []
    for entry in entries:
        rows: dict[str, int] = defaultdict(int)
        static: set[str] = set()
        timelines: set[str] = set()
        properties: dict[str, Any] = {}
        for chunk in reader.stream(store=entry):
            entity = chunk.entity_path
            if entity.startswith("/__properties"):
                properties.update(_property_values(chunk))
                continue
            if chunk.is_static:
                static.add(entity)
            else:
                rows[entity] += chunk.num_rows
                timelines.update(chunk.timeline_names)
        recordings.append({"application_id": entry.application_id, "recording_id": entry.recording_id,
                           "name": properties.pop("RecordingInfo:name", None),
                           "start_time_ns": properties.pop("RecordingInfo:start_time", None),
                           "properties": properties, "timelines": sorted(timelines),
                           "entities": {e: rows.get(e, 0) for e in sorted(set(rows) | static)}})
    return {"file": str(path), "recordings": recordings, "blueprints": len(reader.blueprints())}


def _property_values(chunk: Any) -> dict[str, Any]:
    """A property chunk's values: the recording's name and start time, and our own `ichain` properties."""
    batch = chunk.to_record_batch()
    out: dict[str, Any] = {}
    for name in batch.schema.names:
        if name.startswith("rerun.controls"):
            continue
        value = batch.column(name).to_pylist()[0]
        while isinstance(value, list) and len(value) == 1:
            value = value[0]
        out[name] = value
    return out


# -- model stores ----------------------------------------------------------------------------

SAMPLE = "sample"  # sequence: training sample index (store recordings)
SWEEP = "sweep"    # sequence: point along one input (store recordings)
ACCEPT, REJECT = (60, 180, 75), (170, 170, 170)
WRONG = (230, 25, 75)


def _part(name: str) -> str:
    """A column name as a readable entity path part: joystick.lr[t+1] -> joystick.lr.next."""
    return rr.escape_entity_path_part(name.replace("[t+1]", ".next").replace("[t]", ".now"))


def _model_path(view: ModelView, *parts: str) -> str:
    return "/model/" + "/".join([view.key, view.role, *map(_part, parts)])


def log_store(rec: rr.RecordingStream, p: Pipeline, views: list[ModelView]) -> int:
    """Per stored model: its predictions against the training data and the residuals (timeline `sample`),
    the model along each input with the others at their median (timeline `sweep`), and for classifiers
    the accept region over the training samples. Returns the rows sent."""
    rows = 0
    for view in views:
        e = view.entry
        rec.log(_model_path(view), rr.TextDocument(
            f"{view.role} {view.key}: {e.estimator} {e.params or ''}, {e.n_samples} training samples; "
            f"inputs {', '.join(e.inputs)} -> outputs {', '.join(e.outputs)}; metrics {e.metrics}"
            + ("" if view.same_data else f"; shown on {view.n_data} samples that differ from the training data"
               if view.n_data else "; its training logs were not found")), static=True)
        if view.fit is not None:
            n = len(view.fit.actual)
            index = [rr.TimeColumn(SAMPLE, sequence=np.arange(n))]
            for k, out in enumerate(view.fit.outputs):
                for what, values in (("data", view.fit.actual[:, k]), ("predicted", view.fit.predicted[:, k])):
                    path = _model_path(view, "fit", out, what)
                    rec.log(path, rr.SeriesLines(names=f"{out} {what}"), static=True)
                    rec.send_columns(path, indexes=index, columns=rr.Scalars.columns(scalars=values))
                path = _model_path(view, "residual", out)
                rec.log(path, rr.SeriesLines(names=f"{out} predicted - data"), static=True)
                rec.send_columns(path, indexes=index, columns=rr.Scalars.columns(scalars=view.fit.residual[:, k]))
                rows += 3 * n
        for sweep in view.sweeps:
            index = [rr.TimeColumn(SWEEP, sequence=np.arange(len(sweep.values)))]
            for k, out in enumerate(view.entry.outputs):
                path = _model_path(view, "along", sweep.input, out)
                rec.log(path, rr.SeriesLines(names=out), static=True)
                rec.send_columns(path, indexes=index, columns=rr.Scalars.columns(scalars=sweep.outputs[:, k]))
                rows += len(sweep.values)
        if view.accept is not None:
            a = view.accept
            rec.log(_model_path(view, "accept", "region"), rr.Points2D(
                a.grid, colors=np.where(a.grid_predicted[:, None], ACCEPT, REJECT).astype(np.uint8),
                radii=_spacing(a.grid) * 0.35), static=True)
            colors = np.where(a.label[:, None], ACCEPT, REJECT)
            colors[a.label != a.predicted] = WRONG
            rec.log(_model_path(view, "accept", "samples"), rr.Points2D(
                a.samples, colors=colors.astype(np.uint8), radii=_spacing(a.grid) * 0.25), static=True)
            rows += len(a.samples) + len(a.grid)
    return rows


def _spacing(grid: np.ndarray) -> float:
    spans = grid.max(axis=0) - grid.min(axis=0)
    return float(max(spans.min(), 1e-9) / 30)


def store_blueprint(p: Pipeline, views: list[ModelView]) -> rrb.Blueprint:
    """A tab per edge (and per passive object): each model's fit, residuals, sweeps and accept region."""
    tabs: dict[str, list[rrb.View]] = {}
    for view in views:
        panel = tabs.setdefault(view.key, [])
        panel.append(rrb.TextDocumentView(origin=_model_path(view), name=f"{view.role}: what it is",
                                          contents=[_model_path(view)]))
        if view.fit is not None:
            panel.append(rrb.TimeSeriesView(origin=_model_path(view, "fit"), name=f"{view.role}: data and prediction"))
            panel.append(rrb.TimeSeriesView(origin=_model_path(view, "residual"), name=f"{view.role}: residuals"))
        for sweep in view.sweeps:
            panel.append(rrb.TimeSeriesView(
                origin=_model_path(view, "along", sweep.input),
                name=f"{view.role} along {sweep.input} ({sweep.values[0]:.3g} .. {sweep.values[-1]:.3g})"))
        if view.accept is not None:
            a = view.accept
            panel.append(rrb.Spatial2DView(origin=_model_path(view, "accept"),
                                           name=f"{view.role}: accept region over {a.axes[0]} x {a.axes[1]}"))
    return rrb.Blueprint(rrb.Tabs(*[rrb.Grid(*vs, name=key) for key, vs in tabs.items()]), collapse_panels=False)
