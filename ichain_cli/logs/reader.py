"""Reading ichain-log/1 MCAP files into Episodes on the pipeline's control grid (docs/log-format.md)."""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import json
import math
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np
import pandas as pd
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import (
    EndOfFile,
    InvalidMagic,
    McapError,
    RecordLengthLimitExceeded,
)
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from ichain_cli.errors import LogError, did_you_mean, shown
from ichain_cli.logs.decode import Decoders
from ichain_cli.logs.frames import (
    Episode,
    Problem,
    RawLog,
    Recovery,
    Topic,
    control_grid,
    find_gaps,
    first_problem,
    label_columns,
    resample_topic,
)
from ichain_cli.logs.labels import LabelFile, load_labels
from ichain_cli.logs.schemas import (
    COMMAND_SCHEMA,
    COMMAND_TOPIC,
    FORMAT,
    INTERACTION_PREFIX,
    INTERACTION_SCHEMA,
    METADATA_NAME,
    SOURCES,
    STATE_PREFIX,
    state_schema_name,
)
from ichain_cli.logs.sources import episode_from_sources
from ichain_cli.spec import Pipeline, Variable


def read_raw(path: str | Path, *, recover: bool = False, decode: Iterable[str] = ()) -> RawLog:
    """Decode every ichain topic of an MCAP file, and the topics named in `decode` in whatever encoding they
    are, with CRC validation; raise LogError if it cannot be read.

    With `recover`, a damaged file gives what can still be read instead (its `recovery` says how much):
    with a summary, chunk by chunk, skipping damaged ones; without (a recorder that died before writing
    the footer), the records in file order up to the damage."""
    path = Path(path)
    shown = str(path)
    try:
        f = open(path, "rb")
    except OSError as err:
        raise LogError(f"cannot open: {err.strerror}", file=shown) from err
    if f.seek(0, 2) == 0:
        f.close()
        raise LogError("empty file, not an MCAP log", file=shown)
    size = f.seek(0, 2)
    f.seek(0)
    raw = RawLog(path, None, {}, [], decode=frozenset(decode), decoders=Decoders(shown))
    with f:
        try:
            reader = _library(SeekingReader, f, validate_crcs=True, record_size_limit=size)
            header = _library(reader.get_header)
            raw.library, raw.profile = header.library, header.profile
            summary = _library(reader.get_summary)
            for channel in (summary.channels.values() if summary else ()):  # listed even without messages
                schema = summary.schemas.get(channel.schema_id)  # type: ignore[union-attr]
                raw.topics.setdefault(channel.topic, Topic(channel.topic, schema.name if schema else "",
                                                           schema.encoding if schema else "", channel.message_encoding))
            for record in _records(reader.iter_metadata()):
                if record.name == METADATA_NAME:
                    raw.metadata = dict(record.metadata)
            with _cyclic_gc_paused():
                for schema, channel, message in _iter_messages(f, summary, size, shown):
                    _take(raw, schema, channel, message)
        except _Damaged as damaged:
            failure = _translate(damaged.err, shown)
            if not recover or failure.what.startswith("not an MCAP"):
                raise failure from damaged.err
            return _salvage(f, raw, failure.what, size)
    return raw


@contextlib.contextmanager
def _cyclic_gc_paused() -> Iterator[None]:
    """Python's cycle collector off while a log's messages are read: every decoded message is kept, and each
    collection walked all those kept so far — a third of the time reading the ROS 2 sample bags (4.4 s
    against 3.0 s). Decoded messages hold no cycles; refcounting frees the rest as before."""
    if not gc.isenabled():
        yield
        return
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


# What mcap and zstandard raise on a damaged file, from inside their own code: their own errors, and the
# built-ins a bad length or offset sends their parsing into. A damaged length field can ask for any
# amount of memory: records are limited to the file's size, and a chunk that still claims too much to
# decompress is damage like any other. Only calls into those libraries are guarded (`_library`,
# `_records`): the same exceptions from ichain's own code are bugs, and surface as such.
MAX_TIME_NS = 2**63 - 1   # the last nanosecond an int64 holds
READ_ERRORS = (McapError, zstandard.ZstdError, ValueError, RuntimeError, EOFError, struct.error, OSError, MemoryError,
               ArithmeticError, LookupError)


class _Damaged(Exception):
    """A library's error while reading the file: the file's fault."""

    def __init__(self, err: BaseException) -> None:
        super().__init__(str(err))
        self.err = err


def _library(fn: Any, *args: Any, **kwargs: Any) -> Any:
    """Call into mcap, its errors as _Damaged."""
    try:
        return fn(*args, **kwargs)
    except READ_ERRORS as err:
        raise _Damaged(err) from err


def _records(items: Iterable[Any]) -> Iterator[Any]:
    """A library's records one by one, its errors while producing them as _Damaged."""
    it = _library(iter, items)
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except READ_ERRORS as err:
            raise _Damaged(err) from err
        yield item


COMPRESSIONS = ("", "zstd", "lz4")   # what mcap decompresses; it reads any other chunk's bytes as if uncompressed


def _iter_messages(f: IO[bytes], summary: Any, size: int, file: str) -> Iterator[tuple[Any, Any, Any]]:
    """(schema, channel, message) for every message, in file order — mcap's own iteration, with two checks
    it leaves out: a chunk compressed in a way mcap cannot undo (it would report a CRC failure, or parse
    garbage), and a Channel record reusing another channel's id (mcap keeps one of them and files the
    other's messages under it, merging two topics without a word). Chunk by chunk from the summary's
    index where there is one, else record by record from the start."""
    schemas: dict[int, Any] = dict(summary.schemas) if summary else {}
    channels: dict[int, Any] = dict(summary.channels) if summary else {}
    if summary is not None and summary.chunk_indexes:
        for index in sorted(summary.chunk_indexes, key=lambda i: i.chunk_start_offset):
            _check_compression(index.compression, index.chunk_start_offset, file)
            f.seek(index.chunk_start_offset + 9)          # past the record's opcode and length
            chunk = _library(Chunk.read, ReadDataStream(f))
            yield from _chunk_messages(chunk, schemas, channels, file, index.chunk_start_offset)
        return
    f.seek(0)
    stream = _library(StreamReader, f, emit_chunks=True, validate_crcs=True, record_size_limit=size)
    for record in _records(stream.records):
        if isinstance(record, Chunk):
            _check_compression(record.compression, f.tell(), file)
            yield from _chunk_messages(record, schemas, channels, file, f.tell())
        else:
            yield from _placed(record, schemas, channels, file, f.tell())


def _chunk_messages(chunk: Any, schemas: dict[int, Any], channels: dict[int, Any], file: str,
                    offset: int) -> Iterator[tuple[Any, Any, Any]]:
    for record in _library(breakup_chunk, chunk, validate_crc=True):
        channel = channels.get(record.channel_id) if type(record) is Message else None
        if channel is not None:           # the common case inline: a generator per message cost 2 us of 15
            yield schemas.get(channel.schema_id), channel, record
        else:
            yield from _placed(record, schemas, channels, file, offset)


def _placed(record: Any, schemas: dict[int, Any], channels: dict[int, Any], file: str,
            offset: int) -> Iterator[tuple[Any, Any, Any]]:
    """A message with its channel and schema; a Schema or Channel record kept, if it agrees with any before."""
    if isinstance(record, Message):
        channel = channels.get(record.channel_id)
        if channel is None:
            raise _Damaged(LookupError(f"a message on channel id {record.channel_id}, which no Channel record "
                                       f"defines (near byte {offset})"))
        yield schemas.get(channel.schema_id), channel, record
    elif isinstance(record, (Channel, Schema)):
        known = (channels if isinstance(record, Channel) else schemas).setdefault(record.id, record)
        if known != record:
            kind, name = ("channel", "topic") if isinstance(record, Channel) else ("schema", "name")
            raise LogError(f"two {kind}s with id {record.id}: {shown(getattr(known, name))} and "
                           f"{shown(getattr(record, name))} (near byte {offset})", file=file,
                           hint=f"the writer reused a {kind} id; MCAP requires records sharing an id to be identical")


def _check_compression(compression: str, offset: int, file: str) -> None:
    if compression not in COMPRESSIONS:
        raise LogError(f"a chunk (near byte {offset}) is compressed with {shown(compression)}, which ichain "
                       "cannot decompress", file=file, hint="write the log with zstd, lz4 or no chunk compression")


def _take(raw: RawLog, schema: Any, channel: Any, message: Any) -> None:
    """One message into its topic, decoded if it is ichain's or asked for (one that does not decode is a problem)."""
    topic = raw.topics.get(channel.topic)
    if topic is None:
        topic = raw.topics[channel.topic] = Topic(channel.topic, schema.name if schema else "",
                                                  schema.encoding if schema else "", channel.message_encoding)
    if message.log_time > MAX_TIME_NS:   # MCAP allows 2^64 - 1; nanoseconds as int64 end in the year 2262
        raw.problems.append(Problem(f"log_time {message.log_time} ns is past 2^63 - 1 (the year 2262)",
                                    where=channel.topic, hint="log times are nanoseconds since the Unix epoch"))
        return
    if channel.topic.startswith("/ichain/"):
        try:
            decoded = json.loads(message.data)
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            raw.problems.append(Problem(f"message is not JSON ({err})",
                                        where=f"{channel.topic} at {message.log_time} ns"))
            return
    elif channel.topic in raw.decode and raw.decoders is not None:
        decoder = raw.decoders.for_channel(schema, channel)
        try:
            decoded = decoder(message.data)
        except Exception as err:  # each decoding library raises its own types on a malformed message
            raw.problems.append(Problem(f"message does not decode as {channel.message_encoding} "
                                        f"({type(err).__name__}: {err})",
                                        where=f"{channel.topic} at {message.log_time} ns"))
            return
    else:
        decoded = None
    topic.times_ns.append(message.log_time)
    topic.messages.append(decoded)


def _salvage(f: IO[bytes], failed: RawLog, damage: str, size: int) -> RawLog:
    raw = RawLog(failed.path, None, {}, [], decode=failed.decode, decoders=failed.decoders)
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    summary = None
    try:
        f.seek(0)
        seeking = _library(SeekingReader, f, validate_crcs=True, record_size_limit=size)
        summary = _library(seeking.get_summary)
        header = _library(seeking.get_header)
        raw.library, raw.profile = header.library, header.profile
        for record in _records(seeking.iter_metadata()):
            if record.name == METADATA_NAME:
                raw.metadata = dict(record.metadata)
    except _Damaged:
        summary = None
    kept = 0
    if summary is not None and summary.chunk_indexes:
        schemas, channels = dict(summary.schemas), dict(summary.channels)
        for index in summary.chunk_indexes:  # chunk by chunk: a damaged one costs only its own messages
            end = index.chunk_start_offset + index.chunk_length
            if not 0 <= index.chunk_start_offset < size:  # a damaged summary points anywhere
                continue
            f.seek(index.chunk_start_offset)
            batch = []
            try:
                stream = _library(StreamReader, f, skip_magic=True, emit_chunks=False, validate_crcs=True,
                                  record_size_limit=size)
                for record in _records(stream.records):
                    if f.tell() > end:
                        break
                    if isinstance(record, Message):
                        batch.append(record)
            except _Damaged:
                continue
            for message in batch:
                channel = channels.get(message.channel_id)
                if channel is not None:
                    _take(raw, schemas.get(channel.schema_id), channel, message)
                    kept += 1
        total = summary.statistics.message_count if summary.statistics else None
        raw.recovery = Recovery(damage, kept, None if total is None else max(total - kept, 0))
        return raw
    f.seek(0)
    try:  # no summary: the records in file order, up to the damage
        stream = _library(StreamReader, f, emit_chunks=False, validate_crcs=True, record_size_limit=size)
        for record in _records(stream.records):
            if isinstance(record, Header):
                raw.library, raw.profile = record.library, record.profile
            elif isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Metadata) and record.name == METADATA_NAME:
                raw.metadata = dict(record.metadata)
            elif isinstance(record, Message) and record.channel_id in channels:
                channel = channels[record.channel_id]
                _take(raw, schemas.get(channel.schema_id), channel, record)
                kept += 1
    except _Damaged:
        pass
    raw.recovery = Recovery(damage, kept, None)
    return raw


def _translate(err: BaseException, shown: str) -> LogError:
    """A library's error on a damaged file as the one line that says what is wrong with it."""
    if isinstance(err, InvalidMagic):
        return LogError("not an MCAP file (bad magic bytes)", file=shown, hint="ichain reads MCAP logs (.mcap)")
    if isinstance(err, EndOfFile):
        return LogError("file ends early: empty or truncated", file=shown)
    if isinstance(err, RecordLengthLimitExceeded):
        return LogError("truncated or unfinished MCAP file (no valid footer)", file=shown,
                        hint="was the recorder stopped before it finished the file?")
    if isinstance(err, (CRCValidationError, zstandard.ZstdError, MemoryError, OverflowError)):
        return LogError(f"damaged chunk: {err}", file=shown, hint="part of the file is corrupt")
    return LogError(f"cannot read MCAP: {type(err).__name__}: {err}", file=shown)


# -- checking against a pipeline -----------------------------------------------------------

def check_log(raw: RawLog, p: Pipeline) -> list[Problem]:
    """Every problem of a log against ichain-log/1 and pipeline `p`: metadata, schemas, messages, times."""
    problems = list(raw.problems)
    md = raw.metadata
    if md is None:
        problems.append(Problem(f"no '{METADATA_NAME}' metadata record",
                                hint=f"write metadata {METADATA_NAME} with format={FORMAT}, pipeline, source"))
    else:
        if md.get("format") != FORMAT:
            problems.append(Problem(f"metadata format is {md.get('format')!r}, expected {FORMAT!r}",
                                    where=METADATA_NAME))
        if not p.names_this_domain(md.get("pipeline")):
            problems.append(Problem(f"log is for pipeline {md.get('pipeline')!r}, not {p.name!r}",
                                    where=METADATA_NAME, hint="pass the pipeline the log was recorded for"))
        if md.get("source") not in SOURCES:
            problems.append(Problem(f"metadata source is {md.get('source')!r}, expected one of "
                                    f"{', '.join(SOURCES)}", where=METADATA_NAME))

    ichain_topics = {n: t for n, t in raw.topics.items() if n.startswith("/ichain/")}
    if not raw.state_topics:
        problems.append(Problem("no state topics (/ichain/state/<object>)", hint="is this an ichain-log/1 file?"))
    for name, topic in ichain_topics.items():
        if name.startswith(STATE_PREFIX):
            obj = name[len(STATE_PREFIX):]
            if obj not in p.objects:
                problems.append(Problem(f"unknown object '{obj}' ({did_you_mean(obj, p.objects)})", where=name))
                continue
            problems += _check_topic(topic, state_schema_name(obj), p.objects[obj].variables)
        elif name == COMMAND_TOPIC:
            problems += _check_topic(topic, COMMAND_SCHEMA, p.command)
        elif name.startswith(INTERACTION_PREFIX):
            edge = name[len(INTERACTION_PREFIX):]
            if not p.label_topics:
                continue        # the spec's labels are its sidecars' alone (a discovered graph's)
            if edge not in p.edges:
                problems.append(Problem(f"label for unknown edge '{edge}' ({did_you_mean(edge, p.edges)})",
                                        where=name))
                continue
            if p.edges[edge].always_active:
                problems.append(Problem(f"label on always-active edge '{edge}'", where=name,
                                        hint="always-active (chain) edges take no labels"))
                continue
            problems += _check_topic(topic, INTERACTION_SCHEMA, {"active": Variable(type="bool")})
        else:
            problems.append(Problem("unknown ichain topic", where=name,
                                    hint="ichain topics are /ichain/state/<object>, /ichain/command, "
                                         "/ichain/interaction/<from>/<to>"))
    return problems


def _check_topic(topic: Topic, schema_name: str, variables: dict[str, Variable]) -> list[Problem]:
    problems: list[Problem] = []
    if topic.schema_name != schema_name:
        problems.append(Problem(f"schema is {topic.schema_name!r}, expected {schema_name!r}", where=topic.name))
    if topic.schema_encoding != "jsonschema" or topic.message_encoding != "json":
        problems.append(Problem(f"encoding is {topic.message_encoding!r} with {topic.schema_encoding!r} schema, "
                                "expected json with jsonschema", where=topic.name))
        return problems
    times = np.asarray(topic.times_ns, dtype=np.int64)
    bad = np.flatnonzero(np.diff(times) <= 0)
    if bad.size:
        problems.append(Problem(f"log_time does not increase ({bad.size} time(s)), first at {times[bad[0] + 1]} ns",
                                where=topic.name, hint="log_time must increase within a topic"))
    for t, msg in zip(topic.times_ns, topic.messages):
        where = f"{topic.name} at {t} ns"
        if not isinstance(msg, dict):
            problems.append(Problem("message is not a JSON object", where=where))
            continue
        missing = [v for v in variables if v not in msg]
        if missing:
            problems.append(Problem(f"missing field(s) {missing}", where=where))
        for key in msg:
            if key not in variables:
                problems.append(Problem(f"unknown field {shown(key)} ({did_you_mean(key, variables)})", where=where))
        for name, var in variables.items():
            if name in msg:
                problem = _check_value(msg[name], var, name)
                if problem:
                    problems.append(Problem(problem[0], where=where, fatal=problem[1]))
    return problems


def _check_value(value: Any, var: Variable, name: str) -> tuple[str, bool] | None:
    """(problem, fatal) for a field value, or None when it is fine."""
    if var.type == "bool":
        return None if isinstance(value, bool) else (f"{name} = {shown(value)} is not a boolean", True)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"{name} = {shown(value)} is not a number", True
    if isinstance(value, int) and abs(value) > 2**53:   # JSON integers have no bound; a float holds 2^53 exactly
        return f"{name} = {shown(value)} is too large a number", True
    if not math.isfinite(value):
        return f"{name} = {value} is not finite", True
    if var.type == "int" and value != int(value):
        return f"{name} = {shown(value)} is not an integer", True
    if var.range is not None and not var.range[0] <= value <= var.range[1]:
        return f"{name} = {shown(value)} is outside its range [{var.range[0]:g}, {var.range[1]:g}]", False
    return None


# -- resampling ----------------------------------------------------------------------------

def episode_from_raw(raw: RawLog, p: Pipeline, sidecar: LabelFile | None = None) -> Episode:
    """Resample a checked ichain-log/1 log onto the control grid, with labels from its topics or `sidecar`;
    raise LogError on the first fatal problem."""
    shown = str(raw.path)
    fatal = [q for q in check_log(raw, p) if q.fatal]
    if fatal:
        raise first_problem(fatal, shown)
    states = {o: t for o, t in raw.state_topics.items() if t.count}
    if not states:
        raise LogError("no state messages", file=shown)
    command = raw.command_topic if raw.command_topic and raw.command_topic.count else None
    tol = round(p.resample.tolerance_s * 1e9)
    sampled = list(states.values()) + ([command] if command else [])
    origin = min(t.times_ns[0] for t in sampled)
    grid = control_grid(p, origin, max(t.times_ns[0] for t in sampled),
                        min(t.times_ns[-1] for t in states.values()), shown)

    columns: dict[str, np.ndarray] = {}
    objects = tuple(o for o in p.objects if o in states)
    for obj in objects:
        columns.update(resample_topic(states[obj], p.objects[obj].variables, obj, grid, tol))
    if command:
        columns.update(resample_topic(command, p.command, "command", grid, tol))
    edges = label_columns(raw, p, objects, grid, sidecar, columns)
    frame = pd.DataFrame(columns, index=pd.Index(grid, name="time_ns"))
    silences = [(t.name, np.asarray(t.times_ns, dtype=np.int64),
                 (t.name[len(STATE_PREFIX):],) if t.name.startswith(STATE_PREFIX) else ("command",)) for t in sampled]
    gaps = tuple(find_gaps(silences, 2 * p.period_ns, origin, max(t.times_ns[-1] for t in states.values())))
    md = raw.metadata or {}
    return Episode(raw.path, p.name, md.get("source", ""), md, frame, objects, edges, command is not None,
                   p.period_ns, gaps)


# -- convenience ---------------------------------------------------------------------------

def reads_natively(raw: RawLog, p: Pipeline) -> bool:
    """Whether a log is read as ichain-log/1: always for a pipeline without `sources:`, and for one with
    them when the log says it is ichain-log/1 (a run recorded by `ichain execute --record`, say)."""
    return p.sources is None or (raw.metadata or {}).get("format") == FORMAT


def episode_from_log(raw: RawLog, p: Pipeline, sidecar: LabelFile | None = None) -> Episode:
    """A read log as an Episode: as ichain-log/1 if it is one, else through the pipeline's `sources:`."""
    if reads_natively(raw, p):
        return episode_from_raw(raw, p, sidecar)
    return episode_from_sources(raw, p, sidecar)


def read_episode(path: str | Path, p: Pipeline, *, recover: bool = False) -> Episode:
    """Read one log as an Episode of pipeline `p`: ichain-log/1, or any MCAP through the pipeline's `sources:`;
    labels from its label topics or its sidecar labels file."""
    raw = read_raw(path, recover=recover, decode=p.source_topics)
    episode = episode_from_log(raw, p, load_labels(path))
    return dataclasses.replace(episode, recovery=raw.recovery) if raw.recovery else episode


def expand_log_paths(args: Iterable[str | Path]) -> list[Path]:
    """Files as given; folders become their *.mcap files, sorted. Missing paths are a LogError."""
    out: list[Path] = []
    for arg in args:
        path = Path(arg)
        if path.is_dir():
            found = sorted(path.glob("*.mcap"))
            if not found:
                raise LogError("folder holds no .mcap logs", file=str(path))
            out += found
        elif path.is_file():
            out.append(path)
        else:
            raise LogError("no such file or folder", file=str(path))
    return out


def iter_episodes(paths: Iterable[str | Path], p: Pipeline) -> Iterator[Episode]:
    for path in expand_log_paths(paths):
        yield read_episode(path, p)
