"""What the graph planner works toward and hands on: goals, the leaves of its regression, its errors, and
the thresholds it still sets (paper Sect. 4.2.2)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from ichain_cli.errors import EXIT_FAILED, PlanError
from ichain_cli.spec import Condition, Pipeline, Task, Variable, parse_condition

Obs = dict[str, dict[str, Any]]


@dataclass(frozen=True)
class SequencerSettings:
    """The thresholds the sequencer still sets, each with its reason. Everything else it reads off the
    store: noise floors and step limits of the learned models, what the status filter tells apart
    (StatusSettings), the spans and spacings of the demonstrations' own states. Shares are of each
    variable's range."""

    # The regression from a goal down to the robot is this deep at most: deeper is a cycle the goal-key
    # check does not see (a need reached through a different bound on the same variable).
    max_depth: int = 12
    # An effect row is one that moves the variable at least this share of the most any row moves it
    # (beyond the noise floor the model and the filter give): weaker rows are where the effect barely acts.
    effect_share: float = 0.3
    # A predecessor variable is needed if setting it where the edge idles keeps less than this share of the
    # effect (a knob at its lowest level heats at half the rate).
    sensitive: float = 0.6
    # A state this far outside the span an effect was seen in is outside it (the state's own step counts too).
    margin: float = 0.05
    # The robot within this share of each range of a switching state stands there ...
    switch_tol: float = 0.005
    # ... and standing there this many steps without the switch, the state is wrong: another is tried.
    switch_steps: int = 3
    # A goal driven this many steps without progress is as reached as it gets (the cup poured out).
    stall_steps: int = 6
    # A goal the passive model predicts is reached by itself at the next step, still not reached after this
    # many steps of waiting, is not (a button held short of where it starts the oven, which its passive
    # model, fitted on presses let go, says starts it): it is driven instead. One step, and two for noise.
    passive_steps: int = 3
    # A goal variable that moved this share of its range over a step is moving (the effect under way).
    progress: float = 2e-3
    # A robot this near its switching state sets its discrete settings there (closes the gripper).
    arrived: float = 0.02
    # An object its passive model moves less than this share of its ranges in a step keeps its state
    # (an oven switched on stays on with nobody at the button).
    kept: float = 0.03
    # An object to be placed (where a switch was seen, where it was let go) is there within this share.
    place_tol: float = 0.01
    # A continuous value a model moves less than this share in a step is drifting, not moved (what the
    # robot can set is what its edge's model moves both ways by more).
    drift: float = 0.01
    # The rows of an effect to aim at are those at least this share as strong as its best.
    strong: float = 0.5
    # A need's bound stops this share of the span the effect was seen over short of the row aimed at (the
    # effect is no one exact value), and an effect seen over less than this share of a variable's whole
    # span was seen only there.
    span_share: float = 0.25
    # ... and at least this share of the variable's range short.
    need_tol: float = 0.02


class NoPlanError(PlanError):
    """Nothing learned can reach the goal (exit 1: the task was understood, it cannot be done with this store)."""

    exit_code = EXIT_FAILED


class CycleError(NoPlanError):
    """The regression needs a goal to reach itself (`goal_key`)."""

    def __init__(self, goal_key: str, what: str, **kwargs: Any) -> None:
        self.goal_key = goal_key
        super().__init__(what, **kwargs)


@dataclass(frozen=True)
class Goal:
    """A condition on one object: `var >= value`, `var <= value`, or each of `vars` within `tol` of `values`."""

    obj: str
    vars: tuple[str, ...]
    op: Literal[">=", "<=", "near"]
    values: tuple[float, ...]
    tol: tuple[float, ...] = ()
    label: str | None = None    # how the task states it; a goal the planner derived has none
    returns: bool = False       # where the object must end: its start
    aim: float | None = None    # for a bound read off an effect: the value the effect was seen with

    def holds(self, obs: Obs) -> bool:
        now = [float(obs[self.obj][v]) for v in self.vars]
        if self.op == ">=":
            return now[0] >= self.values[0]
        if self.op == "<=":
            return now[0] <= self.values[0]
        return all(abs(x - v) <= t for x, v, t in zip(now, self.values, self.tol))

    @property
    def key(self) -> str:
        return f"{self.obj}.{','.join(self.vars)} {self.op} {','.join(f'{x:.6g}' for x in self.values)}"

    def text(self) -> str:
        if self.label:
            return self.label
        if self.op == "near":
            return f"{self.obj} at " + ", ".join(f"{v}={x:.3g}" for v, x in zip(self.vars, self.values))
        return f"{self.obj}.{self.vars[0]} {self.op} {self.values[0]:.3g}"


@dataclass
class Leaf:
    """One thing the robot does now: bring `chain[-1]` to `target` (the robot itself, or an object it
    moves through one active edge), for `why` — the regression from the goal down to here."""

    chain: tuple[str, ...]
    target: np.ndarray
    why: list[str]
    edge: str | None = None       # a switching skill's edge, and whether it switches it on
    want: bool | None = None


def goal_from_condition(c: Condition, p: Pipeline) -> Goal:
    """A spec condition as a Goal; `==` on a boolean or integer is `near` within half a unit."""
    var = p.objects[c.object].variables[c.variable]
    value = float(c.value)
    shown = f"{c.object}.{c.variable} {c.op} " + (str(c.value).lower() if isinstance(c.value, bool) else f"{c.value:g}")
    if c.op in (">=", ">"):
        return Goal(c.object, (c.variable,), ">=", (value + (1e-9 if c.op == ">" else 0.0),), label=shown)
    if c.op in ("<=", "<"):
        return Goal(c.object, (c.variable,), "<=", (value - (1e-9 if c.op == "<" else 0.0),), label=shown)
    if c.op == "!=" and var.type == "bool":
        value = 1.0 - value
    elif c.op == "!=":
        raise PlanError(f"goal {c.object}.{c.variable} != {c.value:g} cannot be planned for", file=p.name,
                        hint="state the goal as a bound (>=, <=) or a value (==)")
    return Goal(c.object, (c.variable,), "near", (value,), (0.5 if var.type in ("bool", "int") else 1e-3 * width(var),),
                label=shown)


def task_goals(p: Pipeline, task: Task, start: Obs) -> list[Goal]:
    """The task's goals in the order they are pursued: conditions on objects (the spec's order), then where
    things must end up (`return_to_start`, at their starting values), then the robot's own state, which it
    sets last and directly."""
    conditions = [goal_from_condition(parse_condition(t), p) for t in task.goal]
    back: dict[str, list[str]] = {}
    for qualified in task.return_to_start:
        obj, var = qualified.split(".", 1)
        back.setdefault(obj, []).append(var)
    returns = [Goal(obj, tuple(vs), "near", tuple(float(start[obj][v]) for v in vs), (task.tolerance,) * len(vs),
                    label=f"{obj} back where it started ({', '.join(vs)})", returns=True) for obj, vs in back.items()]
    return ([g for g in conditions if g.obj != p.robot] + returns + [g for g in conditions if g.obj == p.robot])


def width(var: Variable) -> float:
    """A variable's range (1 for a boolean or an unbounded one): the unit its shares are of."""
    return float(var.range[1] - var.range[0]) if var.range and var.type != "bool" else 1.0
