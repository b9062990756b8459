"""Summaries of logs for `ichain logs info`: topics, rates, coverage and labels, with no pipeline needed."""

from __future__ import annotations

from typing import Any

import numpy as np

from ichain_cli.logs.frames import RawLog
from ichain_cli.logs.labels import LabelFile


def label_coverage(times_ns: list[int], messages: list[Any], span: tuple[int, int]) -> float:
    """Fraction of the log's span during which a sample-and-hold label says active."""
    start, end = span
    if end <= start:
        return 0.0
    active_ns = 0
    for i, (t, msg) in enumerate(zip(times_ns, messages)):
        nxt = times_ns[i + 1] if i + 1 < len(times_ns) else end
        if isinstance(msg, dict) and msg.get("active") is True:
            active_ns += max(0, min(nxt, end) - max(t, start))
    return active_ns / (end - start)


def sidecar_coverage(intervals: list[tuple[float, float]], span: tuple[int, int], shift_s: float) -> float:
    """Fraction of the log's span inside a sidecar's [start, end) intervals (seconds, minus `shift_s`:
    the log's start for a sidecar of absolute times). Overlapping intervals count once."""
    length = (span[1] - span[0]) / 1e9
    if length <= 0:
        return 0.0
    active, reached = 0.0, 0.0
    for a, b in sorted((max(a - shift_s, 0.0), min(b - shift_s, length)) for a, b in intervals):
        a = max(a, reached)
        if b > a:
            active, reached = active + b - a, b
    return active / length


def _labels(raw: RawLog, span: tuple[int, int] | None, sidecar: LabelFile | None) -> dict[str, dict[str, Any]]:
    """Each labelled edge: from a label topic, or from the sidecar (which wins for the edges it names)."""
    if not span:
        return {}
    out: dict[str, dict[str, Any]] = {
        edge: {"source": "topic", "messages": t.count,
               "active_fraction": round(label_coverage(t.times_ns, t.messages, span), 4)}
        for edge, t in raw.label_topics.items()}
    if sidecar is not None:
        shift = span[0] / 1e9 if sidecar.time == "absolute" else 0.0
        for edge, intervals in sidecar.edges.items():
            out[edge] = {"source": "sidecar", "intervals": len(intervals),
                         "active_fraction": round(sidecar_coverage(intervals, span, shift), 4)}
    return dict(sorted(out.items()))


def summarize(raw: RawLog, sidecar: LabelFile | None = None) -> dict[str, Any]:
    """What a log holds, as plain data; `sidecar`: its sidecar labels, if it has a file of them."""
    span = raw.span_ns()
    topics = []
    for name, topic in sorted(raw.topics.items()):
        times = np.asarray(topic.times_ns, dtype=np.int64)
        duration = (times[-1] - times[0]) / 1e9 if times.size > 1 else 0.0
        topics.append({
            "topic": name, "schema": topic.schema_name, "encoding": topic.message_encoding,
            "messages": topic.count,
            "rate_hz": round((times.size - 1) / duration, 3) if duration > 0 else None,
        })
    md = raw.metadata or {}
    return {
        "path": str(raw.path),
        "size_bytes": raw.path.stat().st_size,
        "library": raw.library,
        "profile": raw.profile,
        "format": md.get("format"),
        "pipeline": md.get("pipeline"),
        "source": md.get("source"),
        "seed": md.get("seed"),
        "description": md.get("description"),
        "start_ns": span[0] if span else None,
        "duration_s": round((span[1] - span[0]) / 1e9, 6) if span else 0.0,
        "messages": sum(t.count for t in raw.topics.values()),
        "objects": sorted(raw.state_topics),
        "has_command": raw.command_topic is not None,
        "labels": _labels(raw, span, sidecar),
        "other_topics": sorted(n for n in raw.topics if not n.startswith("/ichain/")),
        "topics": topics,
        "decode_problems": len(raw.problems),
    }
