"""Task sequencing on an interaction graph (paper Sect. 4.2.2): goal regression over learned effects, run with feedback.

A task states only its goal — conditions on object states, and where things must end up. Each
control step, the sequencer regresses from the first unmet goal through the learned models to one
thing the robot can do now:

- a goal on a variable is produced by an incoming edge whose learned forward model moves it that way
  (the "inverse with interaction choice": water rising in the cup means tank->cup dispensing);
- using an edge needs (1) the predecessor's lasting state that the effect was seen with (a hot tank),
  (2) the successor's own state it was seen with (an empty cup, water in the tank before heating),
  (3) the edge switched on — an activation skill (Sect. 4.2.2), after the robot's other interaction is
  switched off — and (4) the predecessor driven to the effect's state while it lasts (the dispense
  button held down), each in turn a goal, regressed the same way down to the robot.

Everything comes from the store: effects and the states they need are read off the forward models
on their training inputs (their support), activation targets off the classifiers and theirs. The
robot re-derives its step from the observed state every step, so a slipped cup or a button let go
early is noticed at once and put right. A goal whose driving stops making progress (the cup is
empty, the tank drained) counts as reached as far as it can be.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from ichain_cli.errors import PlanError
from ichain_cli.learn.fit import predict
from ichain_cli.plan.skills import _bounds, _scale, find_switch
from ichain_cli.spec import Condition, Pipeline, Task, Variable
from ichain_cli.store.manifest import Manifest, ModelEntry

Obs = dict[str, dict[str, Any]]
MAX_DEPTH = 12
EFFECT_SHARE = 0.3     # an effect row moves the variable at least this share of the best row's change
SENSITIVE = 0.6        # a predecessor variable matters if setting it where the edge idles keeps less of the effect
MARGIN = 0.05         # a state this far (share of the range) outside where an effect was seen is outside it
STALL_STEPS = 6        # driving a goal this many steps without progress: it is as reached as it gets


class NoPlanError(PlanError):
    """Nothing learned can reach the goal (exit 1: the task was understood, it cannot be done with this store)."""

    exit_code = 1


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
    return Goal(c.object, (c.variable,), "near", (value,), (0.5 if var.type in ("bool", "int") else 1e-3 * _width(var),),
                label=shown)


def task_goals(p: Pipeline, task: Task, start: Obs) -> list[Goal]:
    """The task's goals in the order they are pursued: conditions on objects (the spec's order), then where
    things must end up (`return_to_start`, at their starting values), then the robot's own state, which it
    sets last and directly."""
    conditions = [goal_from_condition(c, p) for c in (parse(t) for t in task.goal)]
    back: dict[str, list[str]] = {}
    for qualified in task.return_to_start:
        obj, var = qualified.split(".", 1)
        back.setdefault(obj, []).append(var)
    returns = [Goal(obj, tuple(vs), "near", tuple(float(start[obj][v]) for v in vs), (task.tolerance,) * len(vs),
                    label=f"{obj} back where it started ({', '.join(vs)})", returns=True) for obj, vs in back.items()]
    return ([g for g in conditions if g.obj != p.robot] + returns + [g for g in conditions if g.obj == p.robot])


def parse(text: str) -> Condition:
    from ichain_cli.spec import parse_condition
    return parse_condition(text)


def _width(var: Variable) -> float:
    return float(var.range[1] - var.range[0]) if var.range and var.type != "bool" else 1.0


@dataclass
class Effect:
    """What edge `edge` was seen to do to `var` of its successor in `direction`, on its forward model's support."""

    edge: str
    var: str
    direction: float
    rows: np.ndarray        # support rows (s_j(t), s_i(t+1)) where the model moves var that way
    gains: np.ndarray       # the change beyond passive, per row (in the direction)
    reference: np.ndarray   # the predecessor's state where the edge is on but does nothing (median)
    spread: np.ndarray      # the span of each predecessor variable over the whole support

    @property
    def best(self) -> np.ndarray:
        return self.rows[int(np.argmax(self.gains))]


@dataclass
class Leaf:
    """One thing the robot does now: bring `chain[-1]` to `target` (the robot itself, or an object it
    moves through one active edge), for `why` — the regression from the goal down to here."""

    chain: tuple[str, ...]
    target: np.ndarray
    why: list[str]
    edge: str | None = None       # a switching skill's edge, and whether it switches it on
    want: bool | None = None


@dataclass
class Sequencer:
    """The regression of Sect. 4.2.2 over a store's models. `active` is the interaction status the robot
    observes (the simulator's `info["interactions"]`)."""

    p: Pipeline
    manifest: Manifest
    load: Callable[[ModelEntry], Any]
    support: Callable[[ModelEntry], np.ndarray | None]
    goals: list[Goal]
    step: int = 0
    relaxed: set[str] = field(default_factory=set)
    events: list[str] = field(default_factory=list)
    _effects: dict[tuple[str, str, float], Effect | None] = field(default_factory=dict)
    _progress: dict[str, tuple[float, int]] = field(default_factory=dict)
    _driving: set[str] = field(default_factory=set)
    _current: int = 0

    # -- what the models say ----------------------------------------------------------------------
    def names(self, obj: str) -> list[str]:
        return list(self.p.objects[obj].variables)

    def types(self, obj: str) -> list[Variable]:
        return list(self.p.objects[obj].variables.values())

    def state(self, obs: Obs, obj: str) -> np.ndarray:
        return np.array([float(obs[obj][v]) for v in self.names(obj)])

    def model(self, edge: str, role: str) -> ModelEntry | None:
        entry = self.manifest.edges.get(edge)
        return entry.models.get(role) if entry else None

    def passive_next(self, obj: str, S: np.ndarray) -> np.ndarray:
        entry = self.manifest.passive.get(obj)
        return predict(self.load(entry), entry, S) if entry else S

    def robot_edge(self, obj: str) -> str | None:
        """The edge by which the robot moves `obj` directly, if it has one with models."""
        name = f"{self.p.robot}/{obj}"
        return name if name in self.p.edges and self.model(name, "forward") and self.model(name, "inverse") else None

    def movable(self, obj: str) -> list[str]:
        """Variables of `obj` the robot moves both ways through its edge (a cup's pose; not its water, which
        only pours out): what an activation may ask the robot to set."""
        edge = self.robot_edge(obj)
        if edge is None:
            return []
        entry = self.model(edge, "forward")
        S = self.support(entry)
        if S is None or not len(S):
            return []
        pred = predict(self.load(entry), entry, S)
        out = []
        for k, (v, var) in enumerate(zip(self.names(obj), self.types(obj))):
            column = f"{obj}.{v}[t+1]"
            if column not in entry.outputs:
                continue
            o = entry.outputs.index(column)
            noise = float(np.sqrt(entry.noise_covariance[o][o])) if entry.noise_covariance else 0.0
            change = pred[:, o] - S[:, k]
            eps = max(2.0 * noise, 0.01 * _width(var))
            if (change > eps).sum() >= 3 and (change < -eps).sum() >= 3:
                out.append(v)
        return out

    def effect(self, edge: str, var: str, direction: float) -> Effect | None:
        """Where the edge's forward model moves `var` of its successor in `direction` beyond the passive
        dynamics, by more than twice its noise, on its support; None if nowhere."""
        key = (edge, var, direction)
        if key in self._effects:
            return self._effects[key]
        self._effects[key] = None
        entry = self.model(edge, "forward")
        succ = self.p.edges[edge].to
        column = f"{succ}.{var}[t+1]"
        S = self.support(entry) if entry else None
        if entry is None or S is None or not len(S) or column not in entry.outputs:
            return None
        n = len(self.names(succ))
        k, out = self.names(succ).index(var), entry.outputs.index(column)
        gains = direction * (predict(self.load(entry), entry, S)[:, out] - self.passive_next(succ, S[:, :n])[:, k])
        noise = float(np.sqrt(entry.noise_covariance[out][out])) if entry.noise_covariance else 0.0
        floor = max(2.0 * noise, 1e-3 * _width(self.p.objects[succ].variables[var]))
        if gains.max() <= floor:
            return None
        rows = gains > max(floor, EFFECT_SHARE * gains.max())
        idle = S[~rows, n:] if (~rows).any() else S[:, n:]
        self._effects[key] = Effect(edge, var, direction, S[rows], gains[rows], np.median(idle, axis=0),
                                    np.ptp(S[:, n:], axis=0))
        return self._effects[key]

    def gain(self, eff: Effect, X: np.ndarray) -> np.ndarray:
        entry = self.model(eff.edge, "forward")
        succ = self.p.edges[eff.edge].to
        n = len(self.names(succ))
        out = entry.outputs.index(f"{succ}.{eff.var}[t+1]")
        k = self.names(succ).index(eff.var)
        return eff.direction * (predict(self.load(entry), entry, X)[:, out] - self.passive_next(succ, X[:, :n])[:, k])

    def predecessor_goals(self, eff: Effect, obs: Obs) -> list[tuple[Goal, bool]]:
        """The predecessor's state the effect needs, variable by variable, each as a goal and whether it
        lasts on its own (the passive dynamics keep it: a tank's heat) or must be driven while the effect
        goes on (a button held down). A variable is needed if the best effect row loses most of its change
        with it where the edge idles (the dispensing tank's flow), or if the effect was only ever seen with
        it in a narrow part of its span and it is outside that now (dispensing was only seen from a hot
        tank: the model cannot know that a cold one makes cold water, the data can only say what worked)."""
        src, succ = self.p.edges[eff.edge].from_, self.p.edges[eff.edge].to
        n = len(self.names(succ))
        best = eff.best
        full = float(self.gain(eff, best[None, :])[0])
        now = self.state(obs, src)
        # the robot sets its state directly, and what it moves is placed by the activation: for those, only
        # what the model says matters counts
        boxed = set() if src == self.p.robot else set(self.names(src)) - set(self.movable(src))
        out = []
        for k, (v, var) in enumerate(zip(self.names(src), self.types(src))):
            target, idle = best[n + k], eff.reference[k]
            lo, hi = float(eff.rows[:, n + k].min()), float(eff.rows[:, n + k].max())
            tol = max(0.25 * (hi - lo), 0.02 * _width(var), 0.5 if var.type in ("bool", "int") else 0.0)
            X = best.copy()
            X[n + k] = idle
            if abs(idle - target) > 1e-9 and float(self.gain(eff, X[None, :])[0]) < SENSITIVE * full:
                if var.type == "bool":
                    goal = Goal(src, (v,), "near", (target,), (0.5,))
                elif target > idle:
                    goal = Goal(src, (v,), ">=", (target - tol,))
                else:
                    goal = Goal(src, (v,), "<=", (target + tol,))
            else:
                # the predecessor's state at t+1 has already made its own step (a tank a sixteenth emptier)
                margin = max(MARGIN * _width(var), self._one_step(src, v))
                if v not in boxed or not (hi - lo < 0.25 * eff.spread[k] and (now[k] < lo - margin or now[k] > hi + margin)):
                    continue
                goal = Goal(src, (v,), ">=", (lo - margin,)) if now[k] < lo else Goal(src, (v,), "<=", (hi + margin,))
            out.append((goal, src != self.p.robot and self._lasts(src, best[n:], k, tol)))
        return out

    def _one_step(self, obj: str, var: str) -> float:
        """The most any edge into `obj` moves `var` in one step (the learned step limits)."""
        steps = [entry.models["forward"].step_limits.get(f"{obj}.{var}", 0.0)
                 for entry in self.manifest.edges.values()
                 if entry.to == obj and "forward" in entry.models and entry.models["forward"].step_limits]
        return max(steps, default=0.0)

    def _lasts(self, obj: str, s: np.ndarray, k: int, tol: float) -> bool:
        """Whether the passive dynamics keep variable k of `obj` where it is in state `s` (a tank's heat)."""
        if obj not in self.manifest.passive:
            return False
        return abs(float(self.passive_next(obj, s[None, :])[0, k]) - s[k]) <= tol

    def successor_goals(self, eff: Effect, obs: Obs, exempt: tuple[str, ...]) -> list[Goal]:
        """The successor's own state the effect was seen in, where the current one is outside it (by more
        than MARGIN of the variable's range): heating was only ever seen with water in the tank.
        Variables the robot sets to switch the edge on (the cup's pose) are the activation's business."""
        succ = self.p.edges[eff.edge].to
        skip = set(exempt) | set(self.movable(succ))
        out = []
        for k, (v, var) in enumerate(zip(self.names(succ), self.types(succ))):
            if v in skip:
                continue
            lo, hi = float(eff.rows[:, k].min()), float(eff.rows[:, k].max())
            margin = MARGIN * _width(var)
            now = float(obs[succ][v])
            if now < lo - margin:
                out.append(Goal(succ, (v,), ">=", (lo - margin,)))
            elif now > hi + margin:
                out.append(Goal(succ, (v,), "<=", (hi + margin,)))
        return out

    # -- the regression -----------------------------------------------------------------------------
    def holds(self, goal: Goal, obs: Obs) -> bool:
        return goal.holds(obs) or goal.key in self.relaxed

    def decide(self, obs: Obs, active: dict[str, bool]) -> Leaf | None:
        """What the robot does this step toward the task; None when every goal holds."""
        self.active = active
        self._driving = set()
        if all(self.holds(g, obs) for g in self.goals):
            return None
        # Stay with the goal being worked on until it holds: a goal broken on the way (the cup's water,
        # poured into the tank to be heated) is taken up again after it.
        if self.holds(self.goals[self._current], obs):
            self._current = next(k for k, g in enumerate(self.goals) if not self.holds(g, obs))
        goal = self.goals[self._current]
        steps = self.achieve(goal, obs, 0, [f"goal {goal.text()}"])
        try:
            leaf = next(steps)
        finally:
            steps.close()  # the rest of the regression is for later steps
        self._track(obs)
        return leaf

    def outline(self, obs: Obs, active: dict[str, bool]) -> list[Leaf]:
        """The whole regression from this state, for every unmet goal in order, each need expanded once:
        what is switched on and driven, and for what — the interaction sequence as far as it can be seen
        from here (needs that only arise on the way, like letting go of the cup to press a button, or that
        the way meets by itself, like the cup emptied by pouring, show or vanish when execution gets there).
        Raises NoPlanError when some goal cannot be reached with what was learned."""
        self.active = dict(active)
        self._driving = set()
        out: list[Leaf] = []
        self._outlined = set()
        try:
            for goal in self.goals:
                if not self.holds(goal, obs):
                    out.extend(self.achieve(goal, obs, 0, [f"goal {goal.text()}"]))
        finally:
            self._outlined = None
        return out

    def _track(self, obs: Obs) -> None:
        """Progress of the goals being driven this step; one that stalls counts as reached (as far as it goes)."""
        for key in self._driving:
            goal = self._goal_by_key[key]
            if goal.op == "near" or goal.holds(obs) or key in self.relaxed:
                continue
            value = float(obs[goal.obj][goal.vars[0]]) * (1.0 if goal.op == ">=" else -1.0)
            eps = 2e-3 * _width(self.p.objects[goal.obj].variables[goal.vars[0]])
            best, since = self._progress.get(key, (-np.inf, self.step))
            if value > best + eps:
                self._progress[key] = (value, self.step)
            elif self.step - since >= STALL_STEPS:
                self.relaxed.add(key)
                self.events.append(f"{goal.text()}: no progress for {STALL_STEPS} steps, as reached as it gets "
                                   f"({goal.vars[0]} = {obs[goal.obj][goal.vars[0]]:.3g})")
        self.step += 1

    def achieve(self, goal: Goal, obs: Obs, depth: int, why: list[str], force: bool = False) -> Iterator[Leaf]:
        if depth > MAX_DEPTH:
            raise NoPlanError(f"no plan: the regression for {why[0]} goes deeper than {MAX_DEPTH} steps",
                              file=self.p.name, hint=" <- ".join(why))
        if any(goal.key == g.key for g in self._path):
            raise NoPlanError(f"no plan: {goal.text()} is needed to reach itself", file=self.p.name,
                              hint=" <- ".join(why[::-1]))
        if self._outlined is not None:  # an outline expands each need once
            if goal.key in self._outlined:
                return
            self._outlined.add(goal.key)
        self._path.append(goal)
        try:
            yield from self._achieve(goal, obs, depth, why, force)
        finally:
            self._path.pop()

    def _achieve(self, goal: Goal, obs: Obs, depth: int, why: list[str], force: bool) -> Iterator[Leaf]:
        robot = self.p.robot
        if goal.obj == robot:
            target = self.state(obs, robot)
            names = self.names(robot)
            for v, x in zip(goal.vars, goal.values):
                target[names.index(v)] = x
            yield Leaf((robot,), target, why)
            return
        if goal.op == "near":
            edge = self.robot_edge(goal.obj)
            if edge is None:
                raise NoPlanError(f"no plan: nothing learned can move {goal.obj} to {goal.text()}", file=self.p.name,
                                  hint=" <- ".join(why))
            if not self.active.get(edge, False):
                yield from self.activate(edge, obs, depth + 1, why + [f"move {goal.obj} with {edge}"])
            target = self.state(obs, goal.obj)
            names = self.names(goal.obj)
            for v, x in zip(goal.vars, goal.values):
                target[names.index(v)] = x
            yield Leaf((robot, goal.obj), target, why + [f"move {goal.obj} with {edge}"])
            return
        if goal.obj in self.manifest.passive and not force:
            after = self.passive_next(goal.obj, self.state(obs, goal.obj)[None, :])[0]
            if Goal(goal.obj, goal.vars, goal.op, goal.values, goal.tol).holds(
                    {goal.obj: dict(zip(self.names(goal.obj), after))}):
                yield Leaf((robot,), self.state(obs, robot), why + [f"wait: {goal.obj} gets there by itself"])
                return
        var, direction = goal.vars[0], 1.0 if goal.op == ">=" else -1.0
        options = [eff for e in self.p.interactions if e.to == goal.obj
                   if (eff := self.effect(e.name, var, direction)) is not None]
        if not options:
            raise NoPlanError(f"no plan: nothing learned can {'raise' if direction > 0 else 'lower'} "
                              f"{goal.obj}.{var}", file=self.p.name, hint=" <- ".join(why[::-1]))
        options.sort(key=lambda e: -float(e.gains.max()))
        failures = []
        for eff in options:
            try:
                yield from self.use(eff, goal, obs, depth, why)
                return
            except NoPlanError as err:
                failures.append(err)
        raise failures[0]

    def use(self, eff: Effect, goal: Goal, obs: Obs, depth: int, why: list[str]) -> Iterator[Leaf]:
        """Produce `goal` with edge `eff.edge`: its lasting needs, the successor's, the switch, then drive it."""
        src = self.p.edges[eff.edge].from_
        why = why + [f"{'raise' if eff.direction > 0 else 'lower'} {goal.obj}.{eff.var} by {eff.edge}"]
        needs = self.predecessor_goals(eff, obs)
        for need, lasts in needs:
            if lasts and not self.holds(need, obs):
                yield from self.achieve(need, obs, depth + 1, why)
        for need in self.successor_goals(eff, obs, goal.vars):
            if not self.holds(need, obs):
                yield from self.achieve(need, obs, depth + 1, why)
        if not self.active.get(eff.edge, False):
            yield from self.activate(eff.edge, obs, depth + 1, why)
        if src == self.p.robot:
            self._drives(goal)
            target = self.state(obs, src)
            n = len(self.names(goal.obj))
            for need, _ in needs:
                k = self.names(src).index(need.vars[0])
                target[k] = eff.best[n + k]
            yield Leaf((src,), target, why)
            return
        drive = [need for need, lasts in needs if not lasts]
        for need in drive:
            if not self.holds(need, obs):
                yield from self.achieve(need, obs, depth + 1, why)
        self._drives(goal)
        if not drive:  # the edge does it by itself once on: wait, holding the robot still
            yield Leaf((self.p.robot,), self.state(obs, self.p.robot), why + ["wait"])
            return
        yield from self.achieve(drive[0], obs, depth + 1, why, force=True)

    def _drives(self, goal: Goal) -> None:
        """This step's leaf drives `goal` directly (all it needs holds): its progress is watched."""
        self._driving.add(goal.key)
        self._goal_by_key[goal.key] = goal

    def activate(self, edge: str, obs: Obs, depth: int, why: list[str]) -> Iterator[Leaf]:
        """Switch `edge` on: by an activation skill if the robot is its predecessor (after switching its
        other interaction off), else by moving whichever of its two objects the robot can move into the
        classifier's accept region."""
        src, dst = self.p.edges[edge].from_, self.p.edges[edge].to
        robot = self.p.robot
        why = why + [f"switch on {edge}"]
        entry = self.model(edge, "activation")
        if entry is None:
            raise NoPlanError(f"no plan: nothing learned says when {edge} switches on", file=self.p.name,
                              hint=" <- ".join(why[::-1]))
        classify = self._classifier(entry)
        if src == robot:
            for other in self.p.interactions:
                if other.from_ == robot and other.name != edge and self.active.get(other.name, False):
                    yield from self.deactivate(other.name, obs, depth + 1, why)
            target = find_switch(classify, self.state(obs, src), self.state(obs, dst), self.types(src), True,
                                 support=self.support(entry), successor=self.types(dst))
            if target is None:
                raise NoPlanError(f"no plan: no state the demonstrations switched {edge} on in is near", file=self.p.name,
                                  hint=" <- ".join(why[::-1]))
            yield Leaf((robot,), target, why, edge=edge, want=True)
            return
        for obj in (src, dst):
            movable = self.movable(obj)
            if not movable:
                continue
            found = self._switch_by_moving(classify, self.support(entry), src, dst, obj, movable, obs)
            if found is not None:
                names = self.names(obj)
                tol = tuple(0.01 * _width(self.p.objects[obj].variables[v]) for v in movable)
                target = Goal(obj, tuple(movable), "near", tuple(float(found[names.index(v)]) for v in movable),
                              tuple(max(t, 0.5) if self.p.objects[obj].variables[v].type == "int" else t
                                    for t, v in zip(tol, movable)))
                yield from self.achieve(target, obs, depth + 1, why)
                return
        raise NoPlanError(f"no plan: nothing learned can switch on {edge}", file=self.p.name, hint=" <- ".join(why[::-1]))

    def deactivate(self, edge: str, obs: Obs, depth: int, why: list[str]) -> Iterator[Leaf]:
        """Switch the robot's edge `edge` off (Sect. 4.2.2: before the next one goes on): where the
        demonstrations let go — first bringing what it holds to such a place if it is nowhere near one."""
        dst = self.p.edges[edge].to
        robot = self.p.robot
        why = why + [f"switch off {edge}"]
        entry = self.model(edge, "deactivation")
        if entry is None:
            raise NoPlanError(f"no plan: nothing learned says when {edge} switches off", file=self.p.name,
                              hint=" <- ".join(why[::-1]))
        support = self.support(entry)
        s_i, s_j = self.state(obs, robot), self.state(obs, dst)
        target = find_switch(self._classifier(entry), s_i, s_j, self.types(robot), True, support=support,
                             successor=self.types(dst))
        if target is not None:
            yield Leaf((robot,), target, why, edge=edge, want=False)
            return
        if support is None or not len(support):
            raise NoPlanError(f"no plan: nothing learned says where {edge} switches off", file=self.p.name)
        n = len(s_i)
        movable = self.movable(dst)
        if movable:
            idx = [self.names(dst).index(v) for v in movable]
            scale = _scale(self.types(dst))[idx]
            d = np.sqrt((((support[:, n:][:, idx] - s_j[idx]) / scale) ** 2).sum(axis=1))
            k = int(np.argmin(d))
            if d[k] > 0.05:  # bring it where it was let go, then let go
                place = Goal(dst, tuple(movable), "near", tuple(float(x) for x in support[k, n:][idx]),
                             tuple(0.01 * float(s) for s in scale))
                yield from self.achieve(place, obs, depth + 1, why + ["put it where it was let go"])
        # where the robot itself was when the demonstrations let go, nearest first
        d = np.sqrt((((support[:, :n] - s_i) / _scale(self.types(robot))) ** 2).sum(axis=1))
        yield Leaf((robot,), support[int(np.argmin(d)), :n].copy(), why, edge=edge, want=False)

    def _classifier(self, entry: ModelEntry) -> Callable[[np.ndarray], np.ndarray]:
        model = self.load(entry)
        return lambda X: np.asarray(predict(model, entry, X)).reshape(len(X), -1)[:, 0] > 0.5

    def _switch_by_moving(self, classify: Callable[[np.ndarray], np.ndarray], support: np.ndarray | None,
                          src: str, dst: str, obj: str, movable: list[str], obs: Obs) -> np.ndarray | None:
        """A state of `obj` (changing only its `movable` variables) that the classifier switches the edge in,
        with the other object as it is: find_switch with the two objects' roles swapped when the one to
        move is the successor. The other object cannot be moved, so the support counts by `obj`'s part
        only (a depression the demonstrations switched heating on with, whatever the tank held)."""
        other = dst if obj == src else src
        n_src = len(self.names(src))
        fixed = [v not in movable for v in self.names(obj)]
        s_obj, s_other = self.state(obs, obj), self.state(obs, other)
        n_obj = len(s_obj)
        if support is not None:
            support = support.copy()
            if obj == src:
                support[:, n_src:] = s_other
            else:
                support = np.hstack([support[:, n_src:], np.repeat(s_other[None, :], len(support), 0)])
        if obj == src:
            return find_switch(classify, s_obj, s_other, self.types(src), True, fixed=fixed, support=support,
                               successor=self.types(dst))

        def classify_swapped(X: np.ndarray) -> np.ndarray:
            return classify(np.hstack([X[:, n_obj:], X[:, :n_obj]]))

        return find_switch(classify_swapped, s_obj, s_other, self.types(obj), True, fixed=fixed, support=support,
                           successor=self.types(other))

    def __post_init__(self) -> None:
        self._goal_by_key: dict[str, Goal] = {}
        self._path: list[Goal] = []
        self._outlined: set[str] | None = None
        self.active: dict[str, bool] = {}


def check_bounds(p: Pipeline, obj: str, target: np.ndarray) -> np.ndarray:
    low, high = _bounds(list(p.objects[obj].variables.values()))
    return np.clip(target, low, high)
