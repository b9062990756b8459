"""Plan files (schemas/plan.schema.json): a goal, the method, per-level step limits and model fingerprints."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ichain_cli.errors import PlanError
from ichain_cli.plan.follow import Level

FORMAT = "ichain-plan/1"


class PlanLevel(BaseModel):
    model_config = ConfigDict(extra="forbid")

    object: str
    edge: str = Field(description="the edge that drives this level (command/<robot> for the robot)")
    step_limits: dict[str, float] = Field(description="what the level can do in one step, per variable (learned)")
    forward_sha256: str
    inverse_sha256: str | None = None


class Plan(BaseModel):
    """A trajectory-following plan (Algorithm 1): what to follow, with which models."""

    model_config = ConfigDict(extra="forbid")

    format: Literal["ichain-plan/1"] = FORMAT
    pipeline: str
    method: Literal["follow"] = "follow"
    task: str | None = None
    track: str | None = Field(default=None, description="the track file the waypoints came from")
    waypoints: list[tuple[float, float]] = Field(description="the commanded path of the chain's last object")
    chain: list[str] = Field(description="objects from the robot to the controlled object")
    levels: list[PlanLevel]
    margin: float = Field(description="fraction of a level's step limit the planner uses")
    store: str


def plan_levels(levels: list[Level]) -> list[PlanLevel]:
    return [PlanLevel(object=lv.obj, edge=lv.edge,
                      step_limits={v: float(x) for v, x in zip(lv.variables, lv.limits)},
                      forward_sha256=lv.forward.sha256,
                      inverse_sha256=lv.inverse.sha256 if lv.inverse is not None else None) for lv in levels]


def check_plan_models(plan: Plan, levels: list[Level], shown: str) -> None:
    """Refuse a plan whose models have changed since it was made."""
    for old, new in zip(plan.levels, plan_levels(levels)):
        if (old.forward_sha256, old.inverse_sha256) != (new.forward_sha256, new.inverse_sha256):
            raise PlanError(f"the models of edge {old.edge} changed since the plan was made", file=shown,
                            hint="make the plan again with ichain plan")


def save_plan(path: str | Path, plan: Plan) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(plan.model_dump(mode="json"), indent=2) + "\n")
    os.replace(tmp, path)


def load_plan(path: str | Path) -> Plan:
    path = Path(path)
    try:
        return Plan.model_validate(json.loads(path.read_text(encoding="utf-8")))
    except OSError as err:
        raise PlanError(f"cannot read plan: {err.strerror}", file=str(path)) from err
    except json.JSONDecodeError as err:
        raise PlanError(f"plan is not JSON ({err})", file=str(path)) from err
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(x) for x in first["loc"]) or None
        raise PlanError(f"not an {FORMAT} plan: {first['msg']}", file=str(path), where=where) from err


def plan_json_schema() -> dict[str, Any]:
    schema = Plan.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$id"] = "ichain.plan"
    return schema
