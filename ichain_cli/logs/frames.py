"""The data of logs: the control steps a log is written from (Step), what a read log becomes — raw
topics, problems, gaps, Episodes — and the control grid it is resampled onto (docs/log-format.md).
Below the writer, both readers (ichain-log/1's `reader`, the `sources:` mapping's `sources`) and the
simulators that produce Steps."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ichain_cli.errors import LogError, did_you_mean, first_of
from ichain_cli.logs.decode import Decoders
from ichain_cli.logs.labels import LabelFile, sidecar_path
from ichain_cli.logs.schemas import COMMAND_TOPIC, INTERACTION_PREFIX, STATE_PREFIX
from ichain_cli.spec import Pipeline, Variable

Command = dict[str, Any]   # a robot command: {variable: value}


@dataclass(frozen=True)
class Step:
    """One control step of a run or a demonstration: the state at `time_s`, its labels (None: none
    known), and the command issued then."""

    time_s: float
    obs: dict[str, dict[str, Any]]
    interactions: dict[str, bool] | None
    command: Command | None


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a log. `fatal` problems stop reading; the others only fail validation."""

    what: str
    where: str | None = None
    hint: str | None = None
    fatal: bool = True

    def error(self, path: str) -> LogError:
        return LogError(self.what, file=path, where=self.where, hint=self.hint)


@dataclass
class Topic:
    """Messages of one topic, decoded: log times (ns, in file order) and JSON objects."""

    name: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    times_ns: list[int] = field(default_factory=list)
    messages: list[Any] = field(default_factory=list)

    @property
    def count(self) -> int:
        return len(self.times_ns)


@dataclass(frozen=True)
class Recovery:
    """What `--recover` salvaged from a damaged log: messages kept, lost (None when the file no longer
    says how many it held), and what was wrong."""

    damage: str
    kept: int
    lost: int | None

    def text(self) -> str:
        lost = f"{self.lost} lost" if self.lost is not None else "how many were lost is unknown (no summary)"
        return f"recovered {self.kept} messages, {lost} ({self.damage})"


@dataclass
class RawLog:
    """Everything ichain reads from one MCAP file, before any pipeline is applied."""

    path: Path
    metadata: dict[str, str] | None
    topics: dict[str, Topic]
    problems: list[Problem]
    library: str = ""
    profile: str = ""
    recovery: Recovery | None = None
    decode: frozenset[str] = frozenset()   # foreign topics decoded too (a pipeline's `sources:`)
    decoders: Decoders | None = field(default=None, repr=False)

    @property
    def state_topics(self) -> dict[str, Topic]:
        """State topics by object name."""
        return {t[len(STATE_PREFIX):]: topic for t, topic in self.topics.items() if t.startswith(STATE_PREFIX)}

    @property
    def label_topics(self) -> dict[str, Topic]:
        """Label topics by edge name `<from>/<to>`."""
        return {t[len(INTERACTION_PREFIX):]: topic for t, topic in self.topics.items()
                if t.startswith(INTERACTION_PREFIX)}

    @property
    def command_topic(self) -> Topic | None:
        return self.topics.get(COMMAND_TOPIC)

    def span_ns(self) -> tuple[int, int] | None:
        times = [t for topic in self.topics.values() for t in (topic.times_ns[:1] + topic.times_ns[-1:])]
        return (min(times), max(times)) if times else None


@dataclass(frozen=True)
class Gap:
    """A topic silent for more than two control periods (or a source's `max_lag_s`), from `start_ns` to
    `end_ns`; rows within it hold stale values of `objects` (object names, or `command`)."""

    topic: str
    start_ns: int
    end_ns: int
    objects: tuple[str, ...] = ()

    @property
    def seconds(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    def covers(self, times_ns: np.ndarray, tolerance_ns: int = 0) -> np.ndarray:
        """Which grid times held a stale value through this gap: after its start, and before the sample
        that ends it by more than the resampling tolerance (which counts that sample)."""
        return (times_ns > self.start_ns) & (times_ns + tolerance_ns < self.end_ns)


@dataclass(frozen=True)
class Episode:
    """One demonstration on the control grid.

    `frame` is indexed by grid time `time_ns` (log time, nanoseconds) and has columns
    `<object>.<variable>` for every covered object, `command.<variable>` when the robot command was
    logged, and a boolean column `<from>/<to>` per labelled edge (sample-and-hold; inactive before
    its first label). Row t and row t+1 are one transition; by the paper's timing convention the
    label in row t+1 says whether the edge drove it, and the command in row t drove it.
    """

    path: Path | None
    pipeline: str
    source: str
    metadata: dict[str, str]
    frame: pd.DataFrame
    objects: tuple[str, ...]
    edges: tuple[str, ...]
    has_command: bool
    period_ns: int
    gaps: tuple[Gap, ...] = ()
    recovery: Recovery | None = None   # what `recover` salvaged, when the file was damaged

    @property
    def times_s(self) -> np.ndarray:
        """Grid times in seconds from the episode's first row."""
        t = self.frame.index.to_numpy(dtype=np.int64)
        return (t - t[0]) / 1e9 if len(t) else np.zeros(0)

    @property
    def n_transitions(self) -> int:
        return max(len(self.frame) - 1, 0)

    def state(self, obj: str) -> pd.DataFrame:
        """The columns of one object, named by variable."""
        cols = [c for c in self.frame.columns if c.startswith(obj + ".")]
        return self.frame[cols].rename(columns=lambda c: c.split(".", 1)[1])


# -- reading the file ----------------------------------------------------------------------


def first_problem(fatal: list[Problem], shown: str) -> LogError:
    """The first fatal problem as the error, saying how many more there are."""
    first = fatal[0]
    if len(fatal) == 1:
        return first.error(shown)
    err = first_of(LogError, [(f.where, f.what) for f in fatal], file=shown, hint=first.hint,
                   more_hint="; ichain logs validate lists them")
    err.problems = [{"where": f.where, "what": f.what, "hint": f.hint} for f in fatal]
    return err


MAX_GRID = 10_000_000   # control steps one log may hold: 28 hours at 100 Hz


def control_grid(p: Pipeline, origin: int, start: int, end: int, shown: str) -> np.ndarray:
    """Grid times origin + k / rate_hz (rounded to the ns so long logs do not drift) from the first at which
    every sampled topic has a value (`start`) to the last at which every state topic still has (`end`)."""
    tol = round(p.resample.tolerance_s * 1e9)
    step = 1e9 / p.rate_hz
    first_k = max(0, math.ceil((start - tol - origin) / step))
    last_k = math.floor((end + tol - origin) / step)
    if last_k - first_k + 1 > MAX_GRID:   # checked before allocating: rows x every variable follow from it
        raise LogError(f"{(end - start) / 1e9:,.1f} s at {p.rate_hz:g} Hz is {last_k - first_k + 1:,} control steps, "
                       f"more than {MAX_GRID:,}", file=shown,
                       hint="check the pipeline's rate_hz, or split the log")
    grid = origin + np.round(np.arange(first_k, max(last_k, first_k - 1) + 1) * step).astype(np.int64)
    if grid.size == 0:
        raise LogError("log is shorter than one control period on its common span", file=shown,
                       hint=f"topics overlap from {start} to {end} ns")
    return grid


def hold_index(times_ns: np.ndarray, grid: np.ndarray, tol: int) -> np.ndarray:
    """Per grid time, the index of the last sample at or before it (up to `tol` late still counts); -1 if none."""
    return np.searchsorted(times_ns, grid + tol, side="right") - 1


def label_columns(raw: RawLog, p: Pipeline, objects: tuple[str, ...], grid: np.ndarray,
                  sidecar: LabelFile | None, columns: dict[str, np.ndarray]) -> tuple[str, ...]:
    """Add a sample-and-hold bool column per labelled edge the log covers, from its label topic or the
    sidecar (which wins for the edges it names); returns the edges."""
    tol = round(p.resample.tolerance_s * 1e9)
    topics = raw.label_topics if p.label_topics else {}
    named = set(sidecar.edges) if sidecar else set()
    where = str(sidecar_path(raw.path))
    for edge in sorted(named):
        if edge not in p.edges:
            raise LogError(f"label for unknown edge '{edge}' ({did_you_mean(edge, p.labelled_edges)})",
                           file=where, where=f"edges.{edge}")
        if p.edges[edge].always_active:
            raise LogError(f"label on always-active edge '{edge}'", file=where, where=f"edges.{edge}",
                           hint="always-active (chain) edges take no labels")
    span = raw.span_ns()
    edges = tuple(e for e in p.labelled_edges
                  if e in topics or e in named or all(o in objects for o in e.split("/")))
    for edge in edges:
        if sidecar is not None and edge in named:
            times, active = sidecar.events_ns(edge, span[0] if span else 0)
        elif edge in topics and topics[edge].count:
            times = np.asarray(topics[edge].times_ns, dtype=np.int64)
            active = np.array([bool(m["active"]) for m in topics[edge].messages])
        else:
            times, active = np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool)
        if not times.size:
            columns[edge] = np.zeros(grid.size, dtype=bool)
            continue
        idx = hold_index(times, grid, tol)
        columns[edge] = np.where(idx >= 0, active[np.maximum(idx, 0)], False)
    return edges


def resample_topic(topic: Topic, variables: dict[str, Variable], prefix: str, grid: np.ndarray,
              tol: int) -> dict[str, np.ndarray]:
    """Last value at or before each grid time (a sample up to `tol` late still counts)."""
    idx = hold_index(np.asarray(topic.times_ns, dtype=np.int64), grid, tol)
    out = {}
    for name, var in variables.items():
        dtype = {"float": np.float64, "int": np.int64, "bool": bool}[var.type]
        values = np.array([m[name] for m in topic.messages], dtype=dtype)
        out[f"{prefix}.{name}"] = values[idx]
    return out


def find_gaps(series: list[tuple[str, np.ndarray, tuple[str, ...]]], limit: int, first: int,
              last: int) -> Iterator[Gap]:
    """Silences longer than `limit` ns within each (topic, times, objects fed), and at either end of the span."""
    for name, times, objects in series:
        times = np.concatenate(([min(first, times[0])], times, [max(last, times[-1])]))
        for i in np.flatnonzero(np.diff(times) > limit):
            yield Gap(name, int(times[i]), int(times[i + 1]), objects)
