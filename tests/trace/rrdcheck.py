"""Reading .rrd files back with rerun's own reader, for the trace tests."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import rerun as rr
from rerun.chunk import RrdReader


def strict_rerun() -> Iterator[None]:
    """rerun's strict mode for a test: bad data raises instead of warning."""
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(False)


def read_series(path: Path, component: str, recording: int = 0) -> dict[str, list[tuple[int, Any]]]:
    """Entity -> [(step or sample, value)] of one component, from an .rrd read back with rerun's reader."""
    reader = RrdReader(str(path))
    out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    for chunk in reader.stream(store=reader.recordings()[recording]):
        batch = chunk.to_record_batch()
        if component not in batch.schema.names or chunk.is_static:
            continue
        index = next(n for n in ("step", "sample", "sweep") if n in batch.schema.names)
        for k, v in zip(batch.column(index).to_pylist(), batch.column(component).to_pylist()):
            out[chunk.entity_path].append((k, v[0] if isinstance(v, list) and len(v) == 1 else v))
    return {e: sorted(rows, key=lambda r: r[0]) for e, rows in out.items()}
