"""Writing ichain-log/1 MCAP files (docs/log-format.md), atomically: a log appears whole or not at all."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from ichain_cli import __version__
from ichain_cli.errors import LogError
from ichain_cli.logs.frames import Step
from ichain_cli.logs.schemas import (
    COMMAND_SCHEMA,
    COMMAND_TOPIC,
    FORMAT,
    INTERACTION_SCHEMA,
    METADATA_NAME,
    SOURCES,
    command_schema,
    interaction_schema,
    interaction_topic,
    schema_bytes,
    state_schema,
    state_schema_name,
    state_topic,
)
from ichain_cli.spec import Pipeline, Variable, coerce

# Recorded logs start at a fixed epoch so that the same seed gives byte-identical files.
EPOCH_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z


class LogWriter:
    """Writes one episode. Channels are registered on first use, so a log holds only what it covers.

    The file is written under a temporary name and renamed on `close()`; closing after an error
    still keeps what was written (a partial run is flushed, never lost).
    """

    def __init__(self, path: str | Path, pipeline: Pipeline, *, source: str, seed: int | None = None,
                 description: str | None = None, labels: str | None = None) -> None:
        if source not in SOURCES:
            raise LogError(f"source must be one of {', '.join(SOURCES)}, not {source!r}", file=str(path))
        self.path = Path(path)
        self.pipeline = pipeline
        self._tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self._tmp, "wb")
        self._mcap = Writer(self._file, compression=CompressionType.ZSTD)
        self._mcap.start(profile="", library=f"ichain {__version__}")
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self._last_ns: dict[str, int] = {}
        metadata = {"format": FORMAT, "pipeline": pipeline.name, "source": source}
        if seed is not None:
            metadata["seed"] = str(seed)
        if description:
            metadata["description"] = description
        if labels:
            metadata["labels"] = labels
        self._mcap.add_metadata(METADATA_NAME, metadata)
        self.closed = False

    def _channel(self, topic: str, schema_name: str, schema: dict[str, Any]) -> int:
        if topic not in self._channels:
            schema_id = self._mcap.register_schema(schema_name, "jsonschema", schema_bytes(schema))
            self._channels[topic] = self._mcap.register_channel(topic, "json", schema_id)
        return self._channels[topic]

    def _add(self, channel: int, topic: str, time_ns: int, message: dict[str, Any]) -> None:
        if time_ns <= self._last_ns.get(topic, -1):
            raise LogError(f"log_time {time_ns} does not increase on {topic}", file=str(self.path))
        self._last_ns[topic] = time_ns
        seq = self._sequence.get(channel, 0)
        self._sequence[channel] = seq + 1
        data = json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
        self._mcap.add_message(channel, log_time=time_ns, publish_time=time_ns, data=data, sequence=seq)

    def _values(self, variables: dict[str, Variable], values: dict[str, Any], what: str) -> dict[str, Any]:
        missing = [v for v in variables if v not in values]
        if missing:
            raise LogError(f"{what} lacks variable(s) {missing}", file=str(self.path))
        out = {}
        for name, var in variables.items():
            value = coerce(values[name], var)
            if isinstance(value, float) and not math.isfinite(value):
                raise LogError(f"{what}.{name} is {value}, not finite", file=str(self.path))
            out[name] = value
        return out

    def write_state(self, obj: str, values: dict[str, Any], time_ns: int) -> None:
        spec = self.pipeline.objects[obj]
        topic = state_topic(obj)
        channel = self._channel(topic, state_schema_name(obj), state_schema(self.pipeline, obj))
        self._add(channel, topic, time_ns, self._values(spec.variables, values, obj))

    def write_command(self, values: dict[str, Any], time_ns: int) -> None:
        channel = self._channel(COMMAND_TOPIC, COMMAND_SCHEMA, command_schema(self.pipeline))
        self._add(channel, COMMAND_TOPIC, time_ns, self._values(self.pipeline.command, values, "command"))

    def write_label(self, edge: str, active: bool, time_ns: int) -> None:
        topic = interaction_topic(edge)
        channel = self._channel(topic, INTERACTION_SCHEMA, interaction_schema())
        self._add(channel, topic, time_ns, {"active": bool(active)})

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self._mcap.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.replace(self._tmp, self.path)

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_steps(path: str | Path, pipeline: Pipeline, steps: Iterable[Step], *, source: str,
                objects: Iterable[str] | None = None, log_command: bool = True, seed: int | None = None,
                description: str | None = None, start_ns: int = EPOCH_NS, labels: str | None = None) -> int:
    """Write a stepped episode (a demonstration or a run) as ichain-log/1; returns the number of steps.

    Each step's states are stamped at its time; its command (issued then, driving it to the next
    step) too. Labels are written for every labelled edge whose two objects the log covers: at the
    first step, then whenever they change (sample-and-hold). `labels` says where they came from, in
    the log's metadata ("estimated": a run's own estimate, where the simulator reports none).
    """
    covered = list(objects) if objects is not None else list(pipeline.objects)
    edges = [e for e in pipeline.labelled_edges if all(o in covered for o in e.split("/"))]
    shown: dict[str, bool] = {}
    n = 0
    with LogWriter(path, pipeline, source=source, seed=seed, description=description, labels=labels) as log:
        for step in steps:
            t = start_ns + round(step.time_s * 1e9)
            for obj in covered:
                log.write_state(obj, step.obs[obj], t)
            if log_command and step.command is not None:
                log.write_command(step.command, t)
            for edge in edges if step.interactions is not None else ():
                active = bool(step.interactions.get(edge, False))
                if shown.get(edge) != active:
                    log.write_label(edge, active, t)
                    shown[edge] = active
            n += 1
    return n
