"""Any MCAP (ROS 2 CDR, JSON, protobuf) onto the control grid through a pipeline's `sources:` field mapping."""

from __future__ import annotations

import functools
import math
import operator
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from ichain_cli.errors import LogError, did_you_mean
from ichain_cli.logs.frames import (
    Episode,
    RawLog,
    Topic,
    control_grid,
    find_gaps,
    first_problem,
    hold_index,
    label_columns,
)
from ichain_cli.logs.labels import LabelFile
from ichain_cli.logs.schemas import COMMAND_TOPIC, STATE_PREFIX
from ichain_cli.spec import Pipeline, Source, Variable

COMMAND = "command"
_SELECTOR = re.compile(r"\[([^\]]*)\]")


# -- field paths ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Step:
    """One `.`-separated part of a field path: a field name, then indices or [key=value] selectors."""

    name: str
    selectors: tuple[int | tuple[str, str], ...] = ()


class MissingField(Exception):
    """A field path that does not resolve in a message: what is wrong, and the names found there."""

    def __init__(self, what: str, available: list[str], name: str = "") -> None:
        super().__init__(what)
        self.what = what
        self.available = available
        self.name = name   # the name that was not found, for "did you mean"


def parse_field(path: str) -> tuple[Step, ...]:
    """`pose.position.x`, `position[3]`, `position[name=wrist_joint]` -> steps (syntax checked by the spec)."""
    steps = []
    for part in path.split("."):
        name, _, rest = part.partition("[")
        selectors: list[int | tuple[str, str]] = []
        for sel in _SELECTOR.findall("[" + rest if rest else ""):
            key, eq, value = sel.partition("=")
            selectors.append((key, value) if eq else int(sel))
        steps.append(Step(name, tuple(selectors)))
    return tuple(steps)


def field_names(obj: Any) -> list[str]:
    """The field names of a decoded message: JSON object keys, ROS 2 slots, protobuf fields."""
    if isinstance(obj, dict):
        return [str(k) for k in obj]
    return list(_type_fields(type(obj)))


@functools.cache
def _type_fields(kind: type) -> tuple[str, ...]:
    descriptor = getattr(kind, "DESCRIPTOR", None)
    if descriptor is not None and hasattr(descriptor, "fields_by_name"):
        return tuple(descriptor.fields_by_name)
    return tuple(getattr(kind, "__slots__", ()) or ())


def _child(obj: Any, name: str) -> Any:
    if isinstance(obj, dict):
        if name in obj:
            return obj[name]
    elif name in _type_fields(type(obj)):
        return getattr(obj, name)
    raise MissingField(f"no field '{name}'", field_names(obj), name)


def get_field(message: Any, steps: tuple[Step, ...]) -> Any:
    """The value a field path names in a decoded message; raise MissingField where it does not resolve.

    `[key=value]` picks the element of a list of records whose `key` is `value`, or, for a list beside
    a list of names (ROS's JointState: `name`, `position`), the element at the index of `value` there."""
    value = message
    for step in steps:
        parent = value
        value = _child(parent, step.name)
        for sel in step.selectors:
            if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__len__"):
                raise MissingField(f"'{step.name}' is not a list", field_names(value))
            length = len(value)
            if isinstance(sel, int):
                if not 0 <= sel < length:
                    raise MissingField(f"'{step.name}[{sel}]' is out of range ({length} elements)", [])
                value = value[sel]
                continue
            key, want = sel
            records = [v for v in value if field_names(v)]
            if records:
                found = [v for v in records if key in field_names(v) and str(_child(v, key)) == want]
                have = [str(_child(v, key)) for v in records if key in field_names(v)]
            else:
                listed = _child(parent, key)
                if isinstance(listed, (str, bytes, dict)) or not hasattr(listed, "__iter__"):
                    raise MissingField(f"'{key}' is not a list of names beside '{step.name}'", field_names(parent))
                names = [str(n) for n in listed]
                have = names
                found = [value[names.index(want)]] if want in names and names.index(want) < length else []
            if not found:
                raise MissingField(f"no element of '{step.name}' with {key}={want} "
                                   f"({did_you_mean(want, have)})", [])
            value = found[0]
    return value


# -- values --------------------------------------------------------------------------------

def quaternion_angle(q: Any, which: str) -> float:
    """Roll, pitch or yaw (radians, ZYX convention as ROS's tf2) of a quaternion {x, y, z, w} or [x, y, z, w]."""
    if isinstance(q, (list, tuple)) and len(q) == 4:
        x, y, z, w = (_number(v) for v in q)
    else:
        try:
            x, y, z, w = (_number(_child(q, k)) for k in "xyzw")
        except MissingField as err:
            raise MissingField(f"not a quaternion: {err.what}", err.available) from None
    return _angle(x, y, z, w, which)


def _angle(x: float, y: float, z: float, w: float, which: str) -> float:
    if which == "roll":
        return math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    if which == "pitch":
        return math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _number(value: Any) -> float:
    """A field's value as a finite float; MissingField (with what it is) for anything else — a string, a
    record, NaN or inf, an integer too large for a float."""
    if isinstance(value, (int, float, np.integer, np.floating, bool, np.bool_)):
        try:
            number = float(value)
        except OverflowError:
            raise MissingField("is an integer too large for a float", []) from None
        if not math.isfinite(number):
            raise MissingField(f"is {number}, not a finite number", [])
        return number
    raise MissingField(f"is {type(value).__name__}, not a number", field_names(value))


_STAMP_PATHS = (parse_field("header.stamp"), parse_field("timestamp"), parse_field("stamp"))
_INT64 = 2**63 - 1


def _whole(value: Any, name: str) -> int:
    """An integer part of a time ({sec, nanosec}): an int, or a float with no fraction."""
    if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)):
        return int(value)
    if isinstance(value, (float, np.floating)) and math.isfinite(value) and float(value).is_integer():
        return int(value)
    raise MissingField(f"'{name}' is {value!r:.40}, not a whole number", [])


def time_ns(value: Any) -> int:
    """A time field as ns: ROS {sec, nanosec}, protobuf {seconds, nanos}, Foxglove JSON {sec, nsec}, or
    seconds. MissingField for anything that is not a time an MCAP log could hold (int64 ns)."""
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        seconds = _number(value)
        if abs(seconds) * 1e9 > _INT64:
            raise MissingField(f"is {seconds:g} s, beyond any time an MCAP log holds", [])
        return round(seconds * 1e9)
    names = field_names(value)
    sec = next((n for n in ("sec", "seconds", "secs") if n in names), None)
    nsec = next((n for n in ("nanosec", "nanos", "nsec", "nsecs") if n in names), None)
    if sec is None:
        raise MissingField("is not a time (expected sec and nanosec, or seconds)", names)
    ns = _whole(_child(value, sec), sec) * 1_000_000_000 + (_whole(_child(value, nsec), nsec) if nsec else 0)
    if abs(ns) > _INT64:
        raise MissingField(f"is {ns // 1_000_000_000} s, beyond any time an MCAP log holds", [])
    return ns


def message_time_ns(message: Any, stamp: str) -> int:
    """The time of a message by a source's `stamp`: its header (header.stamp, timestamp or stamp) or a path."""
    if stamp != "header":
        return time_ns(get_field(message, parse_field(stamp)))
    for path in _STAMP_PATHS:
        try:
            found = get_field(message, path)
        except MissingField:
            continue
        return time_ns(found)           # a stamp that is there but is not a time is an error, not a miss
    raise MissingField("has no header.stamp, timestamp or stamp", field_names(message))


# -- the mapping ---------------------------------------------------------------------------

def sources_of(p: Pipeline, owner: str) -> dict[str, Source]:
    """An object's (or the command's) sources: as mapped, else the ichain-log/1 topic of that object."""
    if p.sources and owner in p.sources:
        return p.sources[owner]
    variables = p.command if owner == COMMAND else p.objects[owner].variables
    topic = COMMAND_TOPIC if owner == COMMAND else STATE_PREFIX + owner
    return {v: Source(topic=topic, field=v) for v in variables}


@dataclass(frozen=True)
class TopicReport:
    """How one source topic lines up with the control grid: its rate, and where its values were stale."""

    topic: str
    stamp: str
    messages: int
    rate_hz: float | None
    latency_s: float | None          # median of log_time - stamp, for header stamps
    stale_rows: int                  # grid rows whose value is older than max_lag_s (a lagging or silent topic)
    ends_early_s: float              # how long before the log's last mapped message this topic stopped
    variables: tuple[str, ...]


@dataclass(frozen=True)
class _Series:
    times_ns: np.ndarray
    values: np.ndarray


def _extract(topic: Topic, owner: str, var: str, source: Source, shown: str) -> _Series:
    steps = parse_field(source.field)
    angle = source.derive if source.derive in ("roll", "pitch", "yaw") else None

    def checked(log_ns: int, message: Any) -> tuple[int, float]:
        """One message, every step checked: its time and value, or the LogError that says what is wrong."""
        what = f"field '{source.field}'"
        try:
            raw = get_field(message, steps)
            value = quaternion_angle(raw, angle) if angle else _number(raw)
            what = f"stamp '{source.stamp}'"
            t = log_ns if source.stamp == "log" else message_time_ns(message, source.stamp)
        except MissingField as err:
            kind = f" of {topic.schema_name}" if topic.schema_name else ""
            names = f" ({did_you_mean(err.name, err.available)})" if err.available else ""
            raise LogError(f"{what}{kind}: {err.what}{names}", file=shown, where=f"{topic.name} at {log_ns} ns",
                           hint=f"sources.{owner}.{var} in the pipeline") from None
        return t, value

    # the messages of a topic share one schema: the first, read with every check, tells which getters
    # serve the rest (C-speed attribute lookups); a message they do not serve is read with every check
    first = topic.messages[0] if topic.messages else None
    fast = _plain_getter(steps, first) if first is not None else None
    to_value: Callable[[Any], float] = _number
    if angle:
        to_value = functools.partial(quaternion_angle, which=angle)
        q = fast(first) if fast is not None else None
        if q is not None and not isinstance(q, (dict, list, tuple)) and set("xyzw") <= set(field_names(q)):
            parts = operator.attrgetter("x", "y", "z", "w")      # a quaternion record: its parts by attribute
            to_value = lambda q, which=angle: _angle(*map(_number, parts(q)), which)  # noqa: E731
    stamp = _stamp_getter(source.stamp, first) if first is not None and source.stamp != "log" else None
    served = fast is not None and (source.stamp == "log" or stamp is not None)
    times, values = [], []
    for log_ns, message in zip(topic.times_ns, topic.messages):
        try:
            if not served:
                raise LookupError               # no getters for this topic: every message checked
            value = to_value(fast(message))     # type: ignore[misc]
            t = log_ns if stamp is None else stamp(message)
        except (LookupError, AttributeError, TypeError, MissingField):
            t, value = checked(log_ns, message)
        mapped = value * source.scale + source.offset
        if not math.isfinite(mapped):
            raise LogError(f"field '{source.field}': {value:g} * scale {source.scale:g} + offset {source.offset:g} "
                           "is not a finite number", file=shown, where=f"{topic.name} at {log_ns} ns",
                           hint=f"sources.{owner}.{var} in the pipeline")
        times.append(t)
        values.append(mapped)
    t = np.asarray(times, dtype=np.int64)
    v = np.asarray(values, dtype=np.float64)
    if source.stamp != "log":  # header stamps need not arrive in order
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
    return _Series(t, v)


def _plain_getter(steps: tuple[Step, ...], sample: Any) -> Callable[[Any], Any] | None:
    """For a path that resolves in `sample`: a getter of it on messages like it, without `get_field`'s checks
    (a message it does not serve raises LookupError, AttributeError or TypeError): operator.attrgetter for
    plain names; else a walk by attribute or key, [index], and [key=value] at the index `value` had beside
    it in `sample` (checked to be `value` in each message). None for selectors over lists of records."""
    try:
        get_field(sample, steps)
    except MissingField:
        return None
    if not any(step.selectors for step in steps) and not isinstance(sample, dict):
        return operator.attrgetter(".".join(step.name for step in steps))
    plan: list[tuple[str, bool, list[tuple[Any, ...]]]] = []     # (name, by key, selectors)
    value = sample
    for step in steps:
        parent, by_key = value, isinstance(value, dict)
        value = _child(parent, step.name)
        selectors: list[tuple[Any, ...]] = []
        for sel in step.selectors:
            if isinstance(sel, int):
                selectors.append(("index", sel))
                value = value[sel]
                continue
            key, want = sel
            if any(field_names(v) for v in value):
                return None
            names = [str(n) for n in _child(parent, key)]
            selectors.append(("beside", key, want, names.index(want)))
            value = value[names.index(want)]
        plan.append((step.name, by_key, selectors))

    def walk(message: Any) -> Any:
        value = message
        for name, by_key, selectors in plan:
            parent = value
            value = value[name] if by_key else getattr(value, name)
            for sel in selectors:
                if sel[0] == "beside":
                    _, key, want, at = sel
                    if str((parent[key] if by_key else getattr(parent, key))[at]) != want:
                        raise LookupError(want)     # the names moved: read this message with every check
                    sel = ("index", at)
                value = value[sel[1]]
        return value
    return walk


def _stamp_getter(stamp: str, sample: Any) -> Callable[[Any], int] | None:
    """A message's time (`message_time_ns`) for messages like `sample`: the stamp path that serves it, read
    as {sec, nanosec} by attribute where it is that; None where `sample`'s stamp does not resolve."""
    paths = _STAMP_PATHS if stamp == "header" else (parse_field(stamp),)
    for path in paths:
        getter = _plain_getter(path, sample)
        if getter is None:
            continue
        value = getter(sample)
        if isinstance(value, dict) or not {"sec", "nanosec"} <= set(field_names(value)):
            return lambda message, getter=getter: time_ns(getter(message))

        def ros_time(message: Any, getter: Callable[[Any], Any] = getter) -> int:
            value = getter(message)
            sec, nanosec = value.sec, value.nanosec
            if type(sec) is not int or type(nanosec) is not int:
                return time_ns(value)
            ns = sec * 1_000_000_000 + nanosec
            if abs(ns) > _INT64:
                raise MissingField("beyond any time an MCAP log holds", [])
            return ns
        return ros_time
    return None


def _to_grid(series: _Series, var: Variable, source: Source, grid: np.ndarray, tol: int, linear: bool) -> np.ndarray:
    idx = hold_index(series.times_ns, grid, tol)
    if linear and var.type == "float" and source.derive != "difference" and series.times_ns.size > 1:
        values = np.interp(grid, series.times_ns, series.values)
    else:
        values = series.values[np.maximum(idx, 0)]
    if source.derive == "difference":
        values = np.diff(values, prepend=values[:1])
    if var.type == "bool":
        return values > source.threshold if source.threshold is not None else values != 0
    if var.type == "int":
        return np.rint(values).astype(np.int64)
    return values


def iter_coverage(raw: RawLog, p: Pipeline) -> Iterator[tuple[str, str, Source, bool]]:
    """(owner, variable, source, whether its topic has messages in this log) for every mapped variable."""
    for owner in [*p.objects, COMMAND]:
        for var, source in sources_of(p, owner).items():
            topic = raw.topics.get(source.topic)
            yield owner, var, source, bool(topic and topic.count)


def episode_from_sources(raw: RawLog, p: Pipeline, sidecar: LabelFile | None = None) -> Episode:
    """Resample the mapped variables of a log onto the control grid (docs/log-format.md's rules for any topics).

    An object is covered when every topic it is mapped to has messages; one with only some is an error
    naming the missing topic. Each variable's values are read from its field (angles from quaternions,
    scale and offset), put on the grid (hold or linear), then differenced, thresholded or rounded to the
    variable's type. Rows where a topic's value is older than `resample.max_lag_s` are gaps."""
    shown = str(raw.path)
    fatal = [q for q in raw.problems if q.fatal]
    if fatal:
        raise first_problem(fatal, shown)
    coverage: dict[str, list[tuple[str, Source, bool]]] = {}
    for owner, var, source, present in iter_coverage(raw, p):
        coverage.setdefault(owner, []).append((var, source, present))
    covered = [o for o, entries in coverage.items() if all(present for _, _, present in entries)]
    for owner, entries in coverage.items():
        absent = [(v, s) for v, s, present in entries if not present]
        if absent and len(absent) < len(entries):
            var, source = absent[0]
            raise LogError(f"{owner}.{var}: topic {source.topic} has no messages, though other topics of "
                           f"'{owner}' do ({did_you_mean(source.topic, [t for t in raw.topics if raw.topics[t].count])})",
                           file=shown, hint=f"sources.{owner}.{var} in the pipeline")
    objects = tuple(o for o in p.objects if o in covered)
    if not objects:
        mapped = sorted({s.topic for entries in coverage.values() for _, s, _ in entries})
        raise LogError("no object of the pipeline is covered: none of its mapped topics has messages here",
                       file=shown, hint=f"mapped topics: {', '.join(mapped[:8])}; this log has "
                                        f"{', '.join(sorted(raw.topics)[:8]) or 'none'}")
    owners = [*objects, *([COMMAND] if COMMAND in covered else [])]

    series: dict[tuple[str, str], _Series] = {}
    for owner in owners:
        for var, source, _ in coverage[owner]:
            series[owner, var] = _extract(raw.topics[source.topic], owner, var, source, shown)
    # one clock per (topic, stamp): the times every variable read from it shares
    clocks: dict[tuple[str, str], tuple[np.ndarray, list[str]]] = {}
    for (owner, var), s in series.items():
        source = sources_of(p, owner)[var]
        clocks.setdefault((source.topic, source.stamp), (s.times_ns, []))[1].append(f"{owner}.{var}")
    state_clocks = [t for (topic, stamp), (t, names) in clocks.items()
                    if any(not n.startswith(COMMAND + ".") for n in names)]
    starts = [int(t[0]) for t, _ in clocks.values()]
    origin = min(starts)
    grid = control_grid(p, origin, max(starts), min(int(t[-1]) for t in state_clocks), shown)

    tol = round(p.resample.tolerance_s * 1e9)
    linear = p.resample.method == "linear"
    columns: dict[str, np.ndarray] = {}
    for owner in owners:
        variables = p.command if owner == COMMAND else p.objects[owner].variables
        for var, spec in variables.items():
            columns[f"{owner}.{var}"] = _to_grid(series[owner, var], spec, sources_of(p, owner)[var], grid, tol, linear)
    edges = label_columns(raw, p, objects, grid, sidecar, columns)
    frame = pd.DataFrame(columns, index=pd.Index(grid, name="time_ns"))

    limit = round((p.resample.max_lag_s or 2 / p.rate_hz) * 1e9)
    end = max(int(t[-1]) for t in state_clocks)
    gaps = tuple(find_gaps([(topic, t, tuple(sorted({n.split(".")[0] for n in names})))
                            for (topic, _), (t, names) in clocks.items()], limit, origin, end))
    md = raw.metadata or {}
    return Episode(raw.path, p.name, md.get("source", ""), md, frame, objects, edges, COMMAND in covered,
                   p.period_ns, gaps)


def topic_reports(raw: RawLog, p: Pipeline, episode: Episode) -> list[TopicReport]:
    """Per mapped topic (and stamp) of a read episode: rate, latency behind header stamps, stale grid rows."""
    grid = episode.frame.index.to_numpy(dtype=np.int64)
    reports = []
    last = max((t.times_ns[-1] for t in raw.topics.values() if t.count), default=0)
    by_clock: dict[tuple[str, str], list[str]] = {}
    for owner, var, source, present in iter_coverage(raw, p):
        if present and (owner in episode.objects or (owner == COMMAND and episode.has_command)):
            by_clock.setdefault((source.topic, source.stamp), []).append(f"{owner}.{var}")
    for (name, stamp), variables in sorted(by_clock.items()):
        topic = raw.topics[name]
        log_t = np.asarray(topic.times_ns, dtype=np.int64)
        latency = None
        if stamp != "log":
            stamps = np.array([message_time_ns(m, stamp) for m in topic.messages], dtype=np.int64)
            latency = float(np.median(log_t - stamps)) / 1e9
        duration = (log_t[-1] - log_t[0]) / 1e9 if log_t.size > 1 else 0.0
        stale = np.zeros(grid.size, dtype=bool)
        for gap in episode.gaps:
            if gap.topic == name:
                stale |= gap.covers(grid, round(p.resample.tolerance_s * 1e9))
        reports.append(TopicReport(name, stamp, topic.count, round((log_t.size - 1) / duration, 3) if duration else None,
                                   latency, int(stale.sum()), (last - int(log_t[-1])) / 1e9, tuple(variables)))
    return reports



def variable_coverage(raw: RawLog, p: Pipeline) -> list[dict[str, Any]]:
    """Per mapped variable: its topic and field, and whether this log has it (with the values' range) or why not."""
    rows = []
    for owner, var, source, present in iter_coverage(raw, p):
        row: dict[str, Any] = {"variable": f"{owner}.{var}", "topic": source.topic, "field": source.field}
        if not present:
            row["found"] = False
            row["problem"] = "no messages" if source.topic in raw.topics else "topic not in this log"
        else:
            try:
                values = _extract(raw.topics[source.topic], owner, var, source, str(raw.path)).values
                row.update(found=True, messages=int(values.size), min=float(values.min()), max=float(values.max()))
            except LogError as err:
                row.update(found=False, problem=f"{err.where}: {err.what}" if err.where else err.what)
        rows.append(row)
    return rows
