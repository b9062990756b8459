"""Sidecar label files: hand labels as time intervals in `<log stem>.labels.yaml`, next to the log."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from ichain_cli.errors import LogError
from ichain_cli.yamlio import load_yaml

LABELS_FORMAT = "ichain-labels/1"
SUFFIX = ".labels.yaml"


class LabelFile(BaseModel):
    """Interaction labels of one log as intervals: per edge `[start, end)` during which it is active.

    With `time: relative` (the default) times are seconds from the log's start, the earliest log_time of
    any message in it; with `time: absolute`, seconds since the Unix epoch (the clock of MCAP log_time).
    An edge's label is true at grid time t when start <= t < end for one of its intervals, the same as a
    label topic saying true at `start` and false at `end` (docs/log-format.md); an edge named here replaces
    that edge's label topic."""

    model_config = ConfigDict(extra="forbid")

    format: Literal["ichain-labels/1"] = LABELS_FORMAT
    time: Literal["relative", "absolute"] = "relative"
    edges: dict[str, list[tuple[float, float]]] = Field(default_factory=dict)

    @field_validator("edges")
    @classmethod
    def _intervals(cls, edges: dict[str, list[tuple[float, float]]]) -> dict[str, list[tuple[float, float]]]:
        for edge, intervals in edges.items():
            if edge.count("/") != 1 or not all(edge.split("/")):
                raise ValueError(f"edge {edge!r} is not '<from>/<to>'")
            for start, end in intervals:
                if not start < end:
                    raise ValueError(f"{edge}: interval [{start:g}, {end:g}] does not end after it starts")
        return {edge: merge_intervals(intervals) for edge, intervals in edges.items()}

    def events_ns(self, edge: str, log_start_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """The edge's intervals as sample-and-hold label events: (times in ns, active) in time order."""
        base = log_start_ns if self.time == "relative" else 0
        times, active = [], []
        for start, end in self.edges.get(edge, []):
            times += [base + seconds_to_ns(start), base + seconds_to_ns(end)]
            active += [True, False]
        return np.asarray(times, dtype=np.int64), np.asarray(active, dtype=bool)


def seconds_to_ns(seconds: float) -> int:
    """Seconds as integer ns, the whole seconds apart so that epoch times keep their fraction exactly."""
    whole = math.floor(seconds)
    return whole * 1_000_000_000 + round((seconds - whole) * 1e9)


def merge_intervals(intervals: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Sorted, with overlapping or touching intervals joined."""
    out: list[list[float]] = []
    for start, end in sorted((float(a), float(b)) for a, b in intervals):
        if out and start <= out[-1][1]:
            out[-1][1] = max(out[-1][1], end)
        else:
            out.append([start, end])
    return [(a, b) for a, b in out]


def sidecar_path(log: str | Path) -> Path:
    """Where a log's sidecar labels live: `run.mcap` -> `run.labels.yaml`."""
    log = Path(log)
    return log.with_name(log.stem + SUFFIX)


def load_labels(log: str | Path) -> LabelFile | None:
    """The sidecar labels of a log, or None when it has none; a malformed one is a LogError naming it."""
    path = sidecar_path(log)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except OSError as err:
        raise LogError(f"cannot read: {err.strerror}", file=str(path)) from err
    try:
        data = load_yaml(text)
    except yaml.YAMLError as err:
        mark, problem = getattr(err, "problem_mark", None), getattr(err, "problem", None)
        raise LogError("YAML syntax error" + (f": {problem}" if problem else ""), file=str(path),
                       where=f"line {mark.line + 1}" if mark else None) from err
    try:
        return LabelFile.model_validate(data if data is not None else {})
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(part) for part in first["loc"]) or None
        raise LogError(first["msg"], file=str(path), where=where,
                       hint=f"a labels file holds format: {LABELS_FORMAT}, time: relative|absolute, and edges: "
                            "{<from>/<to>: [[start, end], ...]}") from err


def save_labels(log: str | Path, labels: LabelFile) -> Path:
    """Write a log's sidecar atomically; returns its path."""
    path = sidecar_path(log)
    data: dict[str, Any] = {"format": LABELS_FORMAT, "time": labels.time,
                            "edges": {edge: [[round(a, 6), round(b, 6)] for a, b in intervals]
                                      for edge, intervals in sorted(labels.edges.items())}}
    text = ("# interaction labels of " + Path(log).name + ": per edge, [start, end) in seconds"
            + (" from the log's start\n" if labels.time == "relative" else " since the Unix epoch\n")
            + yaml.safe_dump(data, sort_keys=False, default_flow_style=None))
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise LogError(f"cannot write: {err.strerror}", file=str(path)) from err
    return path


def with_interval(labels: LabelFile | None, edge: str, start: float, end: float) -> LabelFile:
    """The labels with one more active interval on `edge` (merged with any it overlaps)."""
    base = labels or LabelFile()
    edges = dict(base.edges)
    edges[edge] = [*edges.get(edge, []), (start, end)]
    return LabelFile(format=LABELS_FORMAT, time=base.time, edges=edges)


def labels_json_schema() -> dict[str, Any]:
    """The JSON Schema of sidecar label files, as exported to schemas/labels.schema.json."""
    schema = LabelFile.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$id"] = "ichain.labels"
    return schema
