"""The entity layout other tools rely on (docs/cli.md, issue #5): paths, static styling, the default blueprint."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import rerun as rr
import rerun.blueprint as rrb

from ichain_cli.spec import Pipeline

STEP = "step"          # sequence: the control step
SIM_TIME = "sim_time"  # duration, seconds from the start of the run or log
EVENTS = "/events"
PLAN_PATH = "/plan/path"
COMMAND = "command"

# One colour per object, in pipeline order; enough for the domains we ship and then some.
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
           (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
PLAN_COLOUR = (255, 200, 0)
PATH_COLOUR = (160, 160, 160)


def world_path(obj: str) -> str:
    return f"/world/{obj}"


def state_path(obj: str, var: str) -> str:
    return f"/state/{obj}/{var}"


def command_path(var: str) -> str:
    return f"/command/{var}"


def interaction_path(edge: str) -> str:
    return f"/interaction/{edge}"


def plan_next_path(obj: str) -> str:
    return f"/plan/next/{obj}"


@dataclass(frozen=True)
class Spatial:
    """Where an object is in space: its position variables, and the frame they are measured in."""

    obj: str
    frame: str
    axes: tuple[str, ...]               # ("x", "y") or ("x", "y", "z")
    bounds: tuple[tuple[float, float] | None, ...]
    place: tuple[float, ...] | None = None  # a fixed object: where the spec says it stands


def spatial_objects(p: Pipeline) -> list[Spatial]:
    """Objects with x and y (and maybe z) state variables, and fixed objects the spec places; an object
    without a frame is its own."""
    out = []
    for name, obj in p.objects.items():
        if {"x", "y"} <= set(obj.variables):
            axes = ("x", "y", "z") if "z" in obj.variables else ("x", "y")
            out.append(Spatial(name, obj.frame or name, axes, tuple(obj.variables[a].range for a in axes)))
        elif obj.place is not None:
            axes = ("x", "y", "z")[: len(obj.place)]
            out.append(Spatial(name, obj.frame or name, axes, (None,) * len(axes), tuple(obj.place)))
    return out


def frames(p: Pipeline) -> dict[str, list[Spatial]]:
    """Spatial objects grouped by frame: the paper keeps robot and camera frames apart, and so do the views."""
    grouped: dict[str, list[Spatial]] = {}
    for s in spatial_objects(p):
        grouped.setdefault(s.frame, []).append(s)
    return grouped


def colour(p: Pipeline, obj: str) -> tuple[int, int, int]:
    return PALETTE[list(p.objects).index(obj) % len(PALETTE)] if obj in p.objects else PALETTE[-1]


def log_styling(rec: rr.RecordingStream, p: Pipeline, objects: Iterable[str] | None = None,
                planned: Iterable[str] = ()) -> None:
    """Static styling, logged once: series names and colours, point colours and sizes, for `objects`
    (default all) and the objects whose next state the planner chooses."""
    shown = set(p.objects if objects is None else objects)
    planned = set(planned)
    for s in spatial_objects(p):
        points = rr.Points3D if len(s.axes) == 3 else rr.Points2D
        if s.place is not None:
            radius = max(_radius(t) for t in spatial_objects(p) if t.frame == s.frame)
            rec.log(world_path(s.obj), points([s.place], colors=[colour(p, s.obj)], radii=[2 * radius],
                                              labels=[s.obj]), static=True)
        elif s.obj in shown:
            rec.log(world_path(s.obj), points.from_fields(colors=[colour(p, s.obj)], radii=[_radius(s)]), static=True)
        if s.obj in planned:
            rec.log(plan_next_path(s.obj), points.from_fields(colors=[PLAN_COLOUR], radii=[_radius(s) * 0.6]),
                    static=True)
    for name in planned - {s.obj for s in spatial_objects(p)}:
        rec.log(plan_next_path(name), rr.SeriesLines(names=list(p.objects[name].variables)), static=True)
    for name, obj in p.objects.items():
        if name not in shown:
            continue
        for var in obj.variables:
            rec.log(state_path(name, var), rr.SeriesLines(names=var, colors=[colour(p, name)]), static=True)
    for var in p.command:
        rec.log(command_path(var), rr.SeriesLines(names=var), static=True)
    for k, edge in enumerate(p.interactions):
        rec.log(interaction_path(edge.name), rr.SeriesLines(names=edge.name, colors=[PALETTE[k % len(PALETTE)]]),
                static=True)


def _radius(s: Spatial) -> float:
    """A point size readable at the frame's scale: 1/150 of its widest range."""
    spans = [b[1] - b[0] for b in s.bounds if b is not None]
    return max(spans) / 150 if spans else 0.005


def _trail() -> list[rrb.VisibleTimeRange]:
    """Show everything up to the time cursor, so a moving point draws its trail."""
    return [rrb.VisibleTimeRange(t, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative())
            for t in (STEP, SIM_TIME)]


def spatial_views(p: Pipeline, path_object: str | None = None) -> list[rrb.View]:
    """One spatial view per frame, holding its objects, their planned next positions and the path."""
    views: list[rrb.View] = []
    for frame, objs in frames(p).items():
        contents = [world_path(s.obj) for s in objs] + [plan_next_path(s.obj) for s in objs]
        if path_object in {s.obj for s in objs}:
            contents.append(PLAN_PATH)
        name = f"{frame} frame: " + ", ".join(s.obj for s in objs)
        if all(len(s.axes) == 2 for s in objs):
            bounds = [b for s in objs for b in s.bounds]
            x = [b for b in bounds[0::2] if b]
            y = [b for b in bounds[1::2] if b]
            visual = (rrb.VisualBounds2D(x_range=(min(b[0] for b in x), max(b[1] for b in x)),
                                         y_range=(min(b[0] for b in y), max(b[1] for b in y))) if x and y else None)
            views.append(rrb.Spatial2DView(origin="/", contents=contents, name=name, visual_bounds=visual,
                                           time_ranges=_trail()))
        else:
            views.append(rrb.Spatial3DView(origin="/", contents=contents, name=name, time_ranges=_trail()))
    return views


def blueprint(p: Pipeline, path_object: str | None = None) -> rrb.Blueprint:
    """Spatial views per frame and the event log on the left; a time-series view per object, the command
    and the interactions on the right."""
    series: list[rrb.View] = [rrb.TimeSeriesView(origin=f"/state/{o}", name=o) for o in p.objects]
    series.append(rrb.TimeSeriesView(origin=f"/{COMMAND}", name="robot command"))
    if p.interactions:
        series.append(rrb.TimeSeriesView(origin="/interaction", name="interactions (1 = active)"))
    left = [*spatial_views(p, path_object), rrb.TextLogView(origin=EVENTS, name="events")]
    return rrb.Blueprint(rrb.Horizontal(rrb.Vertical(*left), rrb.Vertical(*series), column_shares=[3, 2]),
                         collapse_panels=False)
