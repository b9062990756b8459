"""Regenerate schemas/ from the code: python -m ichain_cli.export_schemas [DEST] (a test fails when they drift).

Above every module whose data it describes (logs, store, plan files, specs), so that none of them
imports another's schema."""

from __future__ import annotations

import sys
from pathlib import Path

from ichain_cli.logs.labels import labels_json_schema
from ichain_cli.logs.schemas import INTERACTION_SCHEMA, interaction_schema, message_schemas, schema_bytes
from ichain_cli.plan.planfile import plan_json_schema
from ichain_cli.resources import builtin_pipelines, data_dir
from ichain_cli.spec import Pipeline, load_pipeline, pipeline_json_schema
from ichain_cli.store.manifest import store_json_schema


def schema_files(pipelines: list[Pipeline]) -> dict[str, bytes]:
    """The contents of schemas/, by path relative to it."""
    files = {"pipeline.schema.json": schema_bytes(pipeline_json_schema()),
             "labels.schema.json": schema_bytes(labels_json_schema()),
             "store.schema.json": schema_bytes(store_json_schema()),
             "plan.schema.json": schema_bytes(plan_json_schema()),
             f"messages/{INTERACTION_SCHEMA}.json": schema_bytes(interaction_schema())}
    for p in pipelines:
        for name, schema in message_schemas(p).items():
            if name != INTERACTION_SCHEMA:
                files[f"messages/{p.name}/{name}.json"] = schema_bytes(schema)
    return files


def export_schemas(dest: Path) -> list[Path]:
    """Write schemas/ for the built-in pipelines; returns the files written."""
    written = []
    for rel, data in schema_files([load_pipeline(p) for p in builtin_pipelines().values()]).items():
        path = dest / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
        written.append(path)
    return written


if __name__ == "__main__":
    for path in export_schemas(Path(sys.argv[1]) if len(sys.argv) > 1 else data_dir("schemas")):
        print(path)
