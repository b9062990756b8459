"""Pipeline specs: pydantic models of a domain's objects, interactions and tasks, and load_pipeline(path)."""

from __future__ import annotations

import re
import typing
from functools import cached_property
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, field_validator

from ichain_cli.errors import SpecError, did_you_mean, first_of
from ichain_cli.resources import builtin_pipelines
from ichain_cli.yamlio import load_yaml

NAME = r"^[a-z][a-z0-9_]*$"
RESERVED_OBJECTS = frozenset({"command", "interaction"})
ESTIMATORS = ("polynomial", "knn", "gradient_boosting", "gaussian_process", "mlp", "decision_tree")
CLASSIFIERS = ("logistic", "knn", "gradient_boosting", "gaussian_process", "decision_tree")
_CONDITION = re.compile(r"^\s*([a-z][a-z0-9_]*)\.([a-z][a-z0-9_]*)\s*(<=|>=|==|!=|<|>)\s*(\S+)\s*$")

Name = Annotated[str, Field(pattern=NAME)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", populate_by_name=True, frozen=True)


class Variable(_Strict):
    """One state or command variable: its type, physical range and unit."""

    type: Literal["float", "int", "bool"] = "float"
    range: tuple[float, float] | None = Field(
        default=None, description="[low, high], required for float and int variables")
    unit: str | None = None
    description: str | None = None


def coerce(value: Any, var: Variable) -> float | int | bool:
    """A value in its variable's Python type (numpy scalars and 0/1 become float, int, bool)."""
    if var.type == "bool":
        return bool(value)
    if var.type == "int":
        return int(round(float(value)))
    return float(value)


class ObjectSpec(_Strict):
    """An object of the interaction graph: a collection of state variables (paper Sect. 4)."""

    description: str | None = None
    frame: str | None = Field(default=None, description="reference frame of its pose variables, if any")
    place: tuple[float, float] | tuple[float, float, float] | None = Field(
        default=None, description="where an object without position variables stands in its frame, for display "
                                  "only (traces draw it there); never used to learn or plan")
    variables: dict[Name, Variable] = Field(min_length=1)


class EstimatorChoice(_Strict):
    """Which estimator learns each model of an edge (docs/store.md); `params` are passed to it."""

    forward: str | list[str] = Field(
        default="polynomial",
        description=f"one estimator ({', '.join(ESTIMATORS)}), or a list of them for cross-validation to choose "
                    "from (params: the keys all share, and under an estimator's name a mapping of its own)")
    inverse: str | list[str] = Field(default="polynomial", description="as forward")
    inverse_method: Literal["learned", "numeric"] = Field(
        default="learned", description="learn the inverse directly (the paper's way) or invert the forward model")
    inverse_noise: Literal["ignore", "expected"] = Field(
        default="ignore",
        description="numeric inverse only: the action whose predicted effect is nearest (ignore), or the one with "
                    "the least expected error under the learned execution noise of the level below (expected)")
    activation: Literal[CLASSIFIERS] = "logistic"  # type: ignore[valid-type]
    deactivation: Literal[CLASSIFIERS] = "logistic"  # type: ignore[valid-type]
    params: dict[str, dict[str, Any]] = Field(
        default_factory=dict, description="hyper-parameters per model: forward, inverse, activation, deactivation")

    @field_validator("forward", "inverse")
    @classmethod
    def _known_estimators(cls, value: str | list[str]) -> str | list[str]:
        names = [value] if isinstance(value, str) else value
        if not names:
            raise ValueError(f"an empty list: name at least one of {', '.join(ESTIMATORS)}")
        for name in names:
            if name not in ESTIMATORS:
                raise ValueError(f"unknown estimator '{name}' ({did_you_mean(name, ESTIMATORS)})")
        return value


class Interaction(_Strict):
    """A directed edge from -> to: the state of `from` acts on `to` (paper Eq. 2 and Sect. 4)."""

    from_: Name = Field(alias="from")
    to: Name
    always_active: bool = Field(default=False, description="a chain edge: always active, needs no labels")
    description: str | None = None
    estimator: EstimatorChoice = Field(default_factory=EstimatorChoice)

    @property
    def name(self) -> str:
        return f"{self.from_}/{self.to}"


class Resample(_Strict):
    """How logs are put on the control grid."""

    tolerance_s: float = Field(
        default=0.01, ge=0, le=3600, allow_inf_nan=False,
        description="a sample stamped up to this late still counts for a grid time (clock jitter)")
    method: Literal["hold", "linear"] = Field(
        default="hold", description="mapped sources: last value at or before each grid time (hold), or float "
                                    "variables interpolated between the samples either side (linear)")
    max_lag_s: float | None = Field(
        default=None, gt=0, allow_inf_nan=False, description="mapped sources: a topic whose value at a grid time is older than this "
                                        "is reported as lagging or stopped, and those rows are not learned from "
                                        "(default: two control periods)")


DERIVATIONS = ("roll", "pitch", "yaw", "difference")
_FIELD_STEP = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\[(\d+|[A-Za-z_][A-Za-z0-9_]*=[^\]]+)\])*$")


def check_field_path(path: str) -> str | None:
    """The problem with a field path such as `pose.position.x`, `position[3]` or `position[name=wrist]`."""
    if not path:
        return "empty field path"
    for part in path.split("."):
        if not _FIELD_STEP.match(part):
            return (f"cannot parse field path {path!r} at {part!r}: expected names separated by '.', each "
                    "optionally followed by [index] or [key=value]")
    return None


class Source(_Strict):
    """Where one variable's value comes from in a foreign log: a topic, a field of its messages, and how
    to turn that field into the variable (scale and offset, a derivation, a threshold)."""

    topic: str = Field(min_length=1, description="MCAP topic, e.g. /cup/pose")
    field: str = Field(description="path in the message: pose.position.x, data[0], position[name=wrist_joint]")
    scale: float = Field(default=1.0, allow_inf_nan=False, description="value * scale + offset, before any threshold")
    offset: float = Field(default=0.0, allow_inf_nan=False)
    derive: Literal[DERIVATIONS] | None = Field(  # type: ignore[valid-type]
        default=None, description="roll, pitch or yaw (radians) of a quaternion field {x, y, z, w}; difference: "
                                  "value(t) - value(t-1) on the control grid (0 in the first row)")
    threshold: float | None = Field(default=None, allow_inf_nan=False,
                                    description="bool variables: true where value > threshold")
    stamp: str = Field(default="log", description="time of each message: log (MCAP log_time), header (the "
                                                  "message's header.stamp or timestamp), or a field path to a time")


DEFAULT_MAX_STEPS = 1000   # control steps a run gets where neither --steps nor its task says


class Task(_Strict):
    """A task: a car track to follow, or a goal predicate on object states (paper Sect. 4.2.2)."""

    description: str | None = None
    track: str | None = Field(default=None, description="CSV of waypoints (header x,y), relative to the spec file")
    initial: dict[Name, dict[Name, float | bool]] | None = Field(
        default=None, description="reset state, as reset(options={'state': ...})")
    randomise: dict[Name, dict[Name, tuple[float, float]]] | None = Field(
        default=None, description="reset variables drawn per seed, uniformly in [low, high], over `initial`")
    goal: list[str] = Field(default_factory=list, description="conditions such as 'cup.temp >= 0.9'")
    return_to_start: list[str] = Field(
        default_factory=list, description="variables (object.variable) that must end where they started")
    tolerance: float = Field(default=0.03, gt=0, description="how close return_to_start variables must be")
    max_steps: int | None = Field(default=None, gt=0)
    # rewards of the collapsed MDP (`ichain plan --method collapsed`, paper Sect. 3.2.1)
    region: dict[Name, dict[Name, tuple[float, float]]] | None = Field(
        default=None, description="goal region: per object, per variable [low, high]; the task is done inside it")
    step_cost: float = Field(default=1.0, ge=0, description="collapsed MDP: cost of each step outside the region")
    goal_reward: float = Field(default=0.0, description="collapsed MDP: reward of each step that lands in the region")
    discount: float = Field(default=0.95, ge=0, lt=1, description="collapsed MDP: the discount factor gamma")
    subgraph: list[Name] | None = Field(
        default=None, description="collapsed MDP of a graph: the objects it is solved over (the robot always "
                                  "among them; edges from objects left out count as inactive); default: the "
                                  "goal's objects and every object that drives them")
    bins: dict[str, int] = Field(
        default_factory=dict, description="collapsed MDP grid: cells per variable, 'object.variable' (or "
                                          "'command.variable') -> count; 10 for any variable not named")

    def step_limit(self, steps: int | None = None) -> int:
        """How many control steps a run of the task gets: `steps` (--steps) if given, else the task's own
        `max_steps`, else DEFAULT_MAX_STEPS."""
        return steps or self.max_steps or DEFAULT_MAX_STEPS

    def reset_state(self, seed: int) -> dict[str, dict[str, float | bool]]:
        """The reset state for one seed: `initial`, with the `randomise` variables drawn from the seed."""
        state = {obj: dict(values) for obj, values in (self.initial or {}).items()}
        rng = np.random.default_rng(seed)
        for obj, ranges in sorted((self.randomise or {}).items()):
            for var, (low, high) in sorted(ranges.items()):
                state.setdefault(obj, {})[var] = float(rng.uniform(low, high))
        return state


class Condition(typing.NamedTuple):
    """A parsed goal condition `object.variable OP value`."""

    object: str
    variable: str
    op: str
    value: float | bool


class Pipeline(_Strict):
    """A domain: objects, robot, interaction edges, control rate, sample logs, estimators and tasks."""

    name: Name
    description: str | None = None
    rate_hz: float = Field(ge=1e-3, le=1e4, allow_inf_nan=False,
                           description="control rate: one transition per 1/rate_hz seconds (1e-3 to 1e4 Hz)")
    robot: Name = Field(description="the object the robot is; its state is level 1 of every chain")
    objects: dict[Name, ObjectSpec] = Field(min_length=1)
    command: dict[Name, Variable] = Field(min_length=1, description="the robot's motor command (level-1 action)")
    interactions: list[Interaction] = Field(default_factory=list)
    simulator: str | None = Field(default=None, description="default simulator: registered id or module:Class")
    sample_logs: list[str] = Field(default_factory=list, description="default logs: files or folders, relative to the spec file")
    label_topics: bool = Field(
        default=True, description="read the logs' interaction label topics (/ichain/interaction/<from>/<to>); false: "
                                  "labels come from sidecar files alone, and label topics are passed over — a spec "
                                  "whose edges were discovered (ichain discover --labels), which the logs' own labels "
                                  "do not name")
    resample: Resample = Field(default_factory=Resample)
    sources: dict[Name, dict[Name, Source]] | None = Field(
        default=None, description="logs in any encoding: per object (and `command`), per variable, the topic and "
                                  "field it is read from; without it logs are ichain-log/1")
    tasks: dict[Name, Task] = Field(default_factory=dict)

    _source: Path | None = PrivateAttr(default=None)
    _domains: dict[str, bool] = PrivateAttr(default_factory=dict)   # names_this_domain's answers, by name

    @property
    def source(self) -> Path | None:
        """The YAML file this spec was loaded from, if any."""
        return self._source

    @property
    def period_ns(self) -> int:
        return round(1e9 / self.rate_hz)

    @property
    def edges(self) -> dict[str, Interaction]:
        return {e.name: e for e in self.interactions}

    @property
    def labelled_edges(self) -> list[str]:
        """Edges that need labels: every edge not marked always-active."""
        return [e.name for e in self.interactions if not e.always_active]

    def columns(self, obj: str) -> list[str]:
        """Frame columns `<object>.<variable>` of one object, in spec order."""
        return [f"{obj}.{v}" for v in self.objects[obj].variables]

    @cached_property
    def variables(self) -> dict[str, Variable]:
        """Every variable by its frame column: `<object>.<variable>` and `command.<variable>`."""
        out = {f"{o}.{v}": var for o, spec in self.objects.items() for v, var in spec.variables.items()}
        out.update({f"command.{v}": var for v, var in self.command.items()})
        return out

    @property
    def source_topics(self) -> set[str]:
        """Topics the `sources:` mapping reads."""
        return {s.topic for variables in (self.sources or {}).values() for s in variables.values()}

    def same_domain(self, other: Pipeline) -> bool:
        """Whether two specs describe the same objects, command and edges (a mapping of a domain's logs
        under another name, say): a simulator of one serves the other."""
        def shape(p: Pipeline) -> Any:
            return (p.robot, {o: spec.variables for o, spec in p.objects.items()}, p.command,
                    sorted((e.name, e.always_active) for e in p.interactions))
        return shape(self) == shape(other)

    def conditions(self, task: str) -> list[Condition]:
        return [parse_condition(c) for c in self.tasks[task].goal]

    def names_this_domain(self, name: object) -> bool:
        """Whether `name` — the pipeline a log's metadata or a simulator names — is this spec, or a spec of the
        same domain under another name (`same_domain`): logs recorded for car_game are read, and its
        simulator runs, with a renamed copy of car_game.yaml."""
        if name == self.name:
            return True
        if not isinstance(name, str):
            return False
        if name not in self._domains:     # asked once per log read: the named spec is loaded once
            try:
                self._domains[name] = load_pipeline(name).same_domain(self)
            except SpecError:  # names a pipeline there is no spec of
                self._domains[name] = False
        return self._domains[name]

    def resolve(self, relative: str) -> Path:
        """A path from the spec (sample logs, tracks) made absolute against the spec's folder; one that is not
        there but is among ichain's own pipelines' files (`tracks/circle.csv`, `../sample_logs/car_game`)
        is that one — a copy of a built-in spec elsewhere still finds its tracks and sample logs."""
        base = self._source.parent if self._source else Path.cwd()
        here = (base / relative).resolve()
        if not here.exists() and not Path(relative).is_absolute():
            shipped = (next(iter(builtin_pipelines().values())).parent / relative).resolve()
            if shipped.exists():
                return shipped
        return here


def parse_condition(text: str) -> Condition:
    m = _CONDITION.match(text)
    if not m:
        raise ValueError(f"cannot parse condition {text!r}: expected 'object.variable OP value' "
                         "with OP one of < <= == != >= >")
    raw = m.group(4)
    value: float | bool
    if raw in ("true", "false"):
        value = raw == "true"
    else:
        try:
            value = float(raw)
        except ValueError:
            raise ValueError(f"condition {text!r}: {raw!r} is not a number, true or false") from None
    return Condition(m.group(1), m.group(2), m.group(3), value)


def _check_references(p: Pipeline) -> list[tuple[str, str]]:
    """Cross-field checks pydantic cannot express, as (key path, problem) pairs."""
    problems: list[tuple[str, str]] = []
    objects = list(p.objects)

    def known(path: str, obj: str) -> bool:
        if obj not in p.objects:
            problems.append((path, f"unknown object '{obj}' ({did_you_mean(obj, objects)})"))
            return False
        return True

    def known_variable(path: str, qualified: str) -> None:
        obj, _, var = qualified.partition(".")
        if known(path, obj) and var not in p.objects[obj].variables:
            problems.append((path, f"object '{obj}' has no variable '{var}' "
                                   f"({did_you_mean(var, p.objects[obj].variables)})"))

    for name in objects:
        if name in RESERVED_OBJECTS:
            problems.append((f"objects.{name}", f"'{name}' is reserved for frame columns; rename the object"))
        for vname, var in p.objects[name].variables.items():
            problems += _check_variable(f"objects.{name}.variables.{vname}", var)
    for vname, var in p.command.items():
        problems += _check_variable(f"command.{vname}", var)
    known("robot", p.robot)

    seen: set[str] = set()
    for i, edge in enumerate(p.interactions):
        known(f"interactions[{i}].from", edge.from_)
        known(f"interactions[{i}].to", edge.to)
        if edge.to == p.robot:
            problems.append((f"interactions[{i}].to", f"the robot '{p.robot}' cannot be acted on by another object"))
        if edge.from_ == edge.to:
            problems.append((f"interactions[{i}]", f"edge from '{edge.from_}' to itself"))
        if edge.name in seen:
            problems.append((f"interactions[{i}]", f"duplicate edge {edge.name}"))
        seen.add(edge.name)
    cycle = _always_active_cycle(p)
    if cycle:
        problems.append(("interactions", "always-active edges form a cycle " + " -> ".join(cycle)
                         + ", which the timing convention cannot order; mark one edge not always_active"))

    problems += _check_sources(p)
    for tname, task in p.tasks.items():
        where = f"tasks.{tname}"
        if task.track is None and not task.goal and task.region is None:
            problems.append((where, "a task needs a track, a goal or a region"))
        for obj, bounds in (task.region or {}).items():
            for var, (low, high) in bounds.items():
                known_variable(f"{where}.region.{obj}.{var}", f"{obj}.{var}")
                if not low < high:
                    problems.append((f"{where}.region.{obj}.{var}", f"low {low:g} must be below high {high:g}"))
        for k, obj in enumerate(task.subgraph or []):
            known(f"{where}.subgraph[{k}]", obj)
        for qualified, count in task.bins.items():
            if qualified.partition(".")[0] == "command":
                if qualified.partition(".")[2] not in p.command:
                    problems.append((f"{where}.bins.{qualified}", f"the command has no variable "
                                     f"'{qualified.partition('.')[2]}' ({did_you_mean(qualified.partition('.')[2], p.command)})"))
            else:
                known_variable(f"{where}.bins.{qualified}", qualified)
            if count < 1:
                problems.append((f"{where}.bins.{qualified}", f"needs at least 1 cell, got {count}"))
        for j, text in enumerate(task.goal):
            try:
                cond = parse_condition(text)
            except ValueError as err:
                problems.append((f"{where}.goal[{j}]", str(err)))
                continue
            known_variable(f"{where}.goal[{j}]", f"{cond.object}.{cond.variable}")
        for j, qualified in enumerate(task.return_to_start):
            known_variable(f"{where}.return_to_start[{j}]", qualified)
        for obj, values in (task.initial or {}).items():
            if known(f"{where}.initial.{obj}", obj):
                for var in values:
                    known_variable(f"{where}.initial.{obj}.{var}", f"{obj}.{var}")
        for obj, ranges in (task.randomise or {}).items():
            if known(f"{where}.randomise.{obj}", obj):
                for var, (low, high) in ranges.items():
                    known_variable(f"{where}.randomise.{obj}.{var}", f"{obj}.{var}")
                    if low > high:
                        problems.append((f"{where}.randomise.{obj}.{var}", f"low {low:g} is above high {high:g}"))
        if task.track is not None and not p.resolve(task.track).is_file():
            problems.append((f"{where}.track", f"no such file {task.track} (relative to the spec's folder)"))
    return problems


def _check_sources(p: Pipeline) -> list[tuple[str, str]]:
    problems: list[tuple[str, str]] = []
    for owner, mapped in (p.sources or {}).items():
        if owner == "command":
            variables = p.command
        elif owner in p.objects:
            variables = p.objects[owner].variables
        else:
            problems.append((f"sources.{owner}", f"unknown object '{owner}' "
                             f"({did_you_mean(owner, [*p.objects, 'command'])})"))
            continue
        for vname, source in mapped.items():
            where = f"sources.{owner}.{vname}"
            if vname not in variables:
                problems.append((where, f"'{owner}' has no variable '{vname}' ({did_you_mean(vname, variables)})"))
                continue
            var = variables[vname]
            if (bad := check_field_path(source.field)):
                problems.append((f"{where}.field", bad))
            if source.stamp not in ("log", "header") and (bad := check_field_path(source.stamp)):
                problems.append((f"{where}.stamp", bad + "; or log, or header"))
            if source.threshold is not None and var.type != "bool":
                problems.append((f"{where}.threshold", f"only bool variables take a threshold; {owner}.{vname} "
                                                       f"is {var.type}"))
            if source.derive in ("roll", "pitch", "yaw", "difference") and var.type == "bool":
                problems.append((f"{where}.derive", f"{source.derive} gives a number, but {owner}.{vname} is bool"))
        missing = [v for v in variables if v not in mapped]
        if missing:
            problems.append((f"sources.{owner}", f"variable(s) {', '.join(missing)} of '{owner}' have no source; "
                                                 "map every variable of a mapped object"))
    return problems


def _check_variable(path: str, var: Variable) -> list[tuple[str, str]]:
    if var.type == "bool":
        return [(f"{path}.range", "a bool variable has no range")] if var.range is not None else []
    if var.range is None:
        return [(f"{path}.range", f"a {var.type} variable needs a range [low, high]")]
    low, high = var.range
    if not low < high:
        return [(f"{path}.range", f"low {low} must be below high {high}")]
    return []


def _always_active_cycle(p: Pipeline) -> list[str] | None:
    graph: dict[str, list[str]] = {}
    for e in p.interactions:
        if e.always_active:
            graph.setdefault(e.from_, []).append(e.to)
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in graph.get(node, []):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in list(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def _key_path(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def _known_keys(loc: tuple[int | str, ...]) -> list[str]:
    """Field names valid at `loc`, walking the Pipeline model, for 'did you mean' on unknown keys."""
    model: Any = Pipeline
    for part in loc:
        if isinstance(model, type) and issubclass(model, BaseModel):
            field = next((f for n, f in model.model_fields.items() if (f.alias or n) == part), None)
            if field is None:
                return []
            model = field.annotation
        else:
            args = typing.get_args(model)
            origin = typing.get_origin(model)
            if origin is dict:
                model = args[1]
            elif origin is list:
                model = args[0]
            else:
                model = next((a for a in args if isinstance(a, type) and issubclass(a, BaseModel)), None)
                if model is None:
                    return []
                if isinstance(part, str):
                    field = next((f for n, f in model.model_fields.items() if (f.alias or n) == part), None)
                    model = field.annotation if field else None
        while typing.get_origin(model) is Annotated:
            model = typing.get_args(model)[0]
    if isinstance(model, type) and issubclass(model, BaseModel):
        return [f.alias or n for n, f in model.model_fields.items()]
    return []


def _describe(err: Any) -> tuple[str, str]:
    loc = tuple(err["loc"])
    if err["type"] == "extra_forbidden":
        parent, key = loc[:-1], str(loc[-1])
        return _key_path(parent), f"unknown key '{key}' ({did_you_mean(key, _known_keys(parent))})"
    if err["type"] == "missing":
        return _key_path(loc), "required key is missing"
    if err["type"] == "value_error":    # a field validator's own message, without pydantic's prefix
        return _key_path(loc), str(err["ctx"]["error"])
    return _key_path(loc), err["msg"]


def pipeline_from_dict(data: Any, *, source: Path | None = None) -> Pipeline:
    """Validate a parsed spec; raise SpecError naming the file, the key path and the problem."""
    fname = source.name if source else "<pipeline>"
    if not isinstance(data, dict):
        raise SpecError("a pipeline spec must be a mapping of keys", file=fname)
    try:
        p = Pipeline.model_validate(data)
    except ValidationError as err:
        raise first_of(SpecError, [_describe(e) for e in err.errors()], file=fname) from err
    p._source = source.resolve() if source else None
    problems = _check_references(p)
    if problems:
        raise first_of(SpecError, problems, file=fname)
    return p


def resolve_pipeline_path(arg: str | Path) -> Path:
    """A PIPELINE argument: a YAML path, or the name of a built-in pipeline (`car_game`)."""
    path = Path(arg)
    if path.is_file():
        return path
    builtins = builtin_pipelines()
    name = path.stem if path.suffix in (".yaml", ".yml") else str(arg)
    if name in builtins and (path.parent == Path(".") or path.parent.name == "pipelines"):
        return builtins[name]
    raise SpecError("no such pipeline file or built-in pipeline", file=str(arg),
                    hint=did_you_mean(name, builtins) + "; or give the path of a YAML spec")


def load_pipeline(arg: str | Path) -> Pipeline:
    """Load and validate a pipeline spec from a YAML file or a built-in name."""
    path = resolve_pipeline_path(arg)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise SpecError(f"cannot read: {err.strerror}", file=str(path)) from err
    except UnicodeDecodeError as err:
        line = path.read_bytes()[: err.start].count(b"\n") + 1
        raise SpecError(f"not UTF-8 text (byte {err.object[err.start]:#04x})", file=path.name, where=f"line {line}",
                        hint="pipeline specs are YAML in UTF-8") from err
    try:
        data = load_yaml(text)
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else None
        raise SpecError(f"YAML syntax error: {err.problem or err.context}", file=path.name, where=where) from err
    except yaml.YAMLError as err:
        raise SpecError(f"YAML error: {err}", file=path.name) from err
    return pipeline_from_dict(data, source=path)


def pipeline_json_schema() -> dict[str, Any]:
    """The JSON Schema of pipeline specs, as exported to schemas/pipeline.schema.json."""
    schema = Pipeline.model_json_schema(by_alias=True)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$id"] = "ichain.pipeline"
    return schema
