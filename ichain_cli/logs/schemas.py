"""JSON Schemas shipped in schemas/: ichain-log/1 messages (from pipeline specs), specs, store manifests, plans."""

from __future__ import annotations

import hashlib
import json
from typing import Any

from ichain_cli.spec import Pipeline, Variable

FORMAT = "ichain-log/1"
METADATA_NAME = "ichain.episode"
STATE_PREFIX = "/ichain/state/"
COMMAND_TOPIC = "/ichain/command"
INTERACTION_PREFIX = "/ichain/interaction/"
COMMAND_SCHEMA = "ichain.command"
INTERACTION_SCHEMA = "ichain.interaction"
SOURCES = ("robot", "human", "sim")
DRAFT = "https://json-schema.org/draft/2020-12/schema"


def state_topic(obj: str) -> str:
    return f"{STATE_PREFIX}{obj}"


def state_schema_name(obj: str) -> str:
    return f"ichain.state.{obj}"


def interaction_topic(edge: str) -> str:
    return f"{INTERACTION_PREFIX}{edge}"


def _property(var: Variable) -> dict[str, Any]:
    prop: dict[str, Any] = {"type": {"float": "number", "int": "integer", "bool": "boolean"}[var.type]}
    if var.range is not None:
        prop["minimum"], prop["maximum"] = var.range
    if var.unit:
        prop["unit"] = var.unit
    if var.description:
        prop["description"] = var.description
    return prop


def _object_schema(name: str, title: str, variables: dict[str, Variable]) -> dict[str, Any]:
    return {
        "$schema": DRAFT,
        "$id": name,
        "title": title,
        "type": "object",
        "properties": {v: _property(var) for v, var in variables.items()},
        "required": list(variables),
        "additionalProperties": False,
    }


def state_schema(p: Pipeline, obj: str) -> dict[str, Any]:
    """Schema of `/ichain/state/<obj>` messages: one key per state variable."""
    return _object_schema(state_schema_name(obj), f"{p.name}: state of {obj}", p.objects[obj].variables)


def command_schema(p: Pipeline) -> dict[str, Any]:
    """Schema of `/ichain/command` messages: the robot command issued at the message's time."""
    return _object_schema(COMMAND_SCHEMA, f"{p.name}: robot command", p.command)


def interaction_schema() -> dict[str, Any]:
    """Schema of `/ichain/interaction/<from>/<to>` label messages (sample-and-hold)."""
    return {
        "$schema": DRAFT,
        "$id": INTERACTION_SCHEMA,
        "title": "interaction label: is the edge active from this time on",
        "type": "object",
        "properties": {"active": {"type": "boolean"}},
        "required": ["active"],
        "additionalProperties": False,
    }


def schema_bytes(schema: dict[str, Any]) -> bytes:
    """The exact bytes written to schemas/ and into MCAP schema records."""
    return (json.dumps(schema, indent=2) + "\n").encode()


def schema_fingerprint(schema: dict[str, Any]) -> str:
    """sha256 of a schema's canonical JSON: changes exactly when the variables, types or ranges change."""
    canonical = json.dumps(schema, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(canonical).hexdigest()


def message_schemas(p: Pipeline) -> dict[str, dict[str, Any]]:
    """Every message schema of a pipeline by schema name."""
    out = {state_schema_name(o): state_schema(p, o) for o in p.objects}
    out[COMMAND_SCHEMA] = command_schema(p)
    out[INTERACTION_SCHEMA] = interaction_schema()
    return out
