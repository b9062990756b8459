"""Plan files (schemas/plan.schema.json): a goal, the method, per-level step limits and model fingerprints.

Told apart by `method`: `follow` (a track for Algorithm 1), `collapsed` (a policy of a chain's collapsed
MDP, Sect. 3.2.1 and Algorithm 2), `collapsed_graph` (a policy of a graph's, Sect. 4.2.1) — a policy's
array in a sidecar .npy whose sha256 the plan holds — and `sequence` (a goal task's interaction sequence)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from ichain_cli.errors import PlanError

FORMAT = "ichain-plan/1"


class PlanLevel(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    object: str
    edge: str = Field(description="the edge that drives this level (command/<robot> for the robot)")
    step_limits: dict[str, float] = Field(description="what the level can do in one step, per variable (learned)")
    forward_sha256: str
    inverse_sha256: str | None = None


class Plan(BaseModel):
    """A trajectory-following plan (Algorithm 1): what to follow, with which models."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    format: Literal["ichain-plan/1"] = FORMAT
    pipeline: str
    method: Literal["follow"] = "follow"
    task: str | None = None
    track: str | None = Field(default=None, description="the track file the waypoints came from")
    waypoints: list[tuple[float, float]] = Field(min_length=2, description="the commanded path of the chain's last "
                                                                           "object (two waypoints at least)")
    chain: list[str] = Field(description="objects from the robot to the controlled object")
    levels: list[PlanLevel]
    margin: float = Field(gt=0, le=1, description="fraction of a level's step limit the planner uses")
    store: str


class PlanGrid(BaseModel):
    """A grid of `ichain_cli.plan.discretize.Grid`: the bin edges of each variable, cells in C order."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    object: str = Field(description="a chain object, or 'command' for the robot command")
    variables: list[str]
    edges: list[list[float]]


class PolicyFile(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    file: str = Field(description="the policy array (.npy, no pickle), relative to the plan file")
    sha256: str
    shape: list[int] = Field(description="one axis per solved level's cells; values index the action grid")


class RemovedLevel(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    object: str
    dependence: float = Field(description="mean total variation of its transition across its own state")


class CollapsedPlan(BaseModel):
    """A policy of the collapsed MDP (Sect. 3.2.1): the cell of each solved level -> an action, which is
    a robot command, or — with --collapse-top below the chain's length — the state of the level below,
    realised by trajectory following (Algorithm 2)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    format: Literal["ichain-plan/1"] = FORMAT
    pipeline: str
    method: Literal["collapsed"] = "collapsed"
    task: str
    chain: list[str] = Field(description="objects from the robot to the top of the chain")
    levels: list[PlanLevel]
    store: str
    removed: list[RemovedLevel] = Field(description="levels dropped by the removal condition")
    collapse_top: int = Field(description="how many of the remaining levels were solved jointly")
    solved: list[PlanGrid] = Field(description="the solved levels' grids, bottom first: the policy's axes")
    action: PlanGrid = Field(description="what the policy's values index")
    follow: list[str] = Field(description="the chain the trajectory follower drives toward the action "
                                          "(robot .. action object); empty when the action is the command")
    margin: float = Field(gt=0, le=1, description="fraction of a level's step limit the follower heads per step")
    gamma: float
    tol: float
    sweeps: int
    residual: float
    policy: PolicyFile


class PlanPoints(BaseModel):
    """The robot's states of a collapsed graph plan (`plan.collapsed_graph.PointSet`): a state's cell is its
    nearest point, distances in shares of each variable's range."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    object: str
    variables: list[str]
    points: list[list[float]]


class GraphCollapsedPlan(BaseModel):
    """A policy of an interaction graph's collapsed MDP (Sect. 4.2.1): (the robot's point, each object's cell,
    each edge's activation bit) -> the robot point to go to, reached by trajectory following."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    format: Literal["ichain-plan/1"] = FORMAT
    pipeline: str
    method: Literal["collapsed_graph"] = "collapsed_graph"
    task: str
    store: str
    objects: list[str] = Field(description="the sub-graph's objects, the robot first: the policy's first axes")
    edges: list[str] = Field(description="the sub-graph's edges: the policy's last axes, one activation bit each")
    robot: PlanPoints
    grids: list[PlanGrid] = Field(description="one per object after the robot")
    models: dict[str, str] = Field(description="'EDGE ROLE' or 'passive OBJECT' -> sha256 of the models used")
    within: int = Field(description="states per cell the tables averaged over")
    gamma: float
    tol: float
    sweeps: int
    residual: float
    policy: PolicyFile


class PlanStep(BaseModel):
    """One step of a goal task's interaction sequence, with the regression that asks for it."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True, allow_inf_nan=False)

    do: str = Field(description="what the robot does: switch an edge on or off, move an object, drive an effect")
    for_: str = Field(alias="for", description="the task goal it serves")
    why: list[str] = Field(description="the regression from that goal down to this step")


class SequencePlan(BaseModel):
    """A goal task's interaction sequence (Sect. 4.2.2), regressed from its goals through the learned
    effects from the start state; execution re-derives each step from what it observes."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    format: Literal["ichain-plan/1"] = FORMAT
    pipeline: str
    method: Literal["sequence"] = "sequence"
    task: str
    seed: int = Field(description="the reset the start state was observed from")
    store: str
    store_fingerprint: str | None = Field(description="the checksum of the store's manifest")
    goals: list[str]
    steps: list[PlanStep]


AnyPlan = Annotated[Plan | CollapsedPlan | GraphCollapsedPlan | SequencePlan, Field(discriminator="method")]
_ANY = TypeAdapter(AnyPlan)


def save_plan(path: str | Path, plan: Plan | CollapsedPlan | GraphCollapsedPlan | SequencePlan) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(plan.model_dump(mode="json", by_alias=True), indent=2) + "\n")
    os.replace(tmp, path)


def load_plan(path: str | Path) -> Plan | CollapsedPlan | GraphCollapsedPlan | SequencePlan:
    path = Path(path)
    try:
        return _ANY.validate_python(json.loads(path.read_text(encoding="utf-8")))
    except OSError as err:
        raise PlanError(f"cannot read plan: {err.strerror}", file=str(path)) from err
    except UnicodeDecodeError as err:
        raise PlanError(f"plan is not UTF-8 text (byte {err.start})", file=str(path)) from err
    except json.JSONDecodeError as err:
        raise PlanError(f"plan is not JSON ({err})", file=str(path)) from err
    except RecursionError as err:
        raise PlanError("plan is nested too deeply to be a plan", file=str(path)) from err
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(x) for x in first["loc"]) or None
        raise PlanError(f"not an {FORMAT} plan: {first['msg']}", file=str(path), where=where) from err


def plan_json_schema() -> dict[str, Any]:
    schema = _ANY.json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$id"] = "ichain.plan"
    return schema
