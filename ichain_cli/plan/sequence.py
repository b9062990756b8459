"""Task sequencing on an interaction graph (paper Sect. 4.2.2): goal regression over learned effects, run with feedback.

A task states only its goal — conditions on object states, and where things must end up. Each
control step, the sequencer regresses from the first unmet goal through the learned models to one
thing the robot can do now:

- a goal on a variable is produced by an incoming edge whose learned forward model moves it that way
  (the "inverse with interaction choice": water rising in the cup means tank->cup dispensing), or
  where no single edge does, by a joint model of several at once (Eq. 4: an oven heats with its door
  shut, running, at a power level);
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
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from ichain_cli.errors import PlanError
from ichain_cli.learn.fit import predict
from ichain_cli.plan.skills import _scale, find_switch, typical_switch
from ichain_cli.plan.status import StatusSettings, exact_relations, largest_step, spacing, within_reach
from ichain_cli.spec import Condition, Pipeline, Task, Variable, parse_condition
from ichain_cli.store.manifest import Manifest, ModelEntry

Obs = dict[str, dict[str, Any]]
MAX_DEPTH = 12
EFFECT_SHARE = 0.3     # an effect row moves the variable at least this share of the best row's change
SENSITIVE = 0.6        # a predecessor variable matters if setting it where the edge idles keeps less of the effect
MARGIN = 0.05         # a state this far (share of the range) outside where an effect was seen is outside it
SWITCH_TOL = 0.005      # the robot within this share of each variable's range of a switching target is there
SWITCH_STEPS = 3        # ... and standing there this many steps without the switch, the target is wrong
STALL_STEPS = 6        # driving a goal this many steps without progress: it is as reached as it gets
ARRIVED = 0.02         # a robot this near (share of each range) its switching state sets its discrete settings
SEEN_WITH = 0.03       # the other object within this share of its ranges of a demonstrated switch is as it was


class NoPlanError(PlanError):
    """Nothing learned can reach the goal (exit 1: the task was understood, it cannot be done with this store)."""

    exit_code = 1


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
    conditions = [goal_from_condition(parse_condition(t), p) for t in task.goal]
    back: dict[str, list[str]] = {}
    for qualified in task.return_to_start:
        obj, var = qualified.split(".", 1)
        back.setdefault(obj, []).append(var)
    returns = [Goal(obj, tuple(vs), "near", tuple(float(start[obj][v]) for v in vs), (task.tolerance,) * len(vs),
                    label=f"{obj} back where it started ({', '.join(vs)})", returns=True) for obj, vs in back.items()]
    return ([g for g in conditions if g.obj != p.robot] + returns + [g for g in conditions if g.obj == p.robot])


def _width(var: Variable) -> float:
    return float(var.range[1] - var.range[0]) if var.range and var.type != "bool" else 1.0


@dataclass
class Effect:
    """What a forward model was seen to do to `var` of its successor in `direction`, on its support: one
    edge's model, or the joint model of several edges active at once (Eq. 4: the parents' states side by
    side, e.g. an oven heating only with its door shut, running, at a power level)."""

    name: str               # the edge, or the joint model's key ("door+button+knob/food")
    edges: tuple[str, ...]  # the edges that must be active together
    parents: tuple[str, ...]
    entry: ModelEntry
    var: str
    direction: float
    rows: np.ndarray        # support rows (s_j(t), s_parent(t+1)...) where the model moves var that way
    gains: np.ndarray       # the change beyond passive, per row (in the direction)
    reference: np.ndarray   # the parents' states where the edges are on but do nothing (median)
    spread: np.ndarray      # the span of each parent variable over the whole support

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
    """The regression of Sect. 4.2.2 over a store's models. `active` is the interaction status the run gives
    it each step (plan.status: estimated from observations, or a simulator's own labels)."""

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
        """Variables of `obj` the robot sets through its edge: what an activation may ask it to set (a cup's
        pose, a button's depression). Not what it only ever moves one way and stays so (a cup's water, which
        only pours out): that is used up, not set. Read off the store once per object."""
        if obj not in self._movable:
            self._movable[obj] = self._find_movable(obj)
        return self._movable[obj]

    def _find_movable(self, obj: str) -> list[str]:
        edge = self.robot_edge(obj)
        if edge is None:
            return []
        entry = self.model(edge, "forward")
        S = self.support(entry)
        if S is None or not len(S):
            return []
        n = len(self.names(obj))
        pred = predict(self.load(entry), entry, S)
        stays = self.passive_next(obj, S[:, :n]) if obj in self.manifest.passive else S[:, :n]
        out = []
        for k, (v, var) in enumerate(zip(self.names(obj), self.types(obj))):
            column = f"{obj}.{v}[t+1]"
            if column not in entry.outputs:
                continue
            o = entry.outputs.index(column)
            noise = float(np.sqrt(entry.noise_covariance[o][o])) if entry.noise_covariance else 0.0
            change = pred[:, o] - S[:, k]
            # a discrete value the model changes by half a unit is set, not drifting: one toggle each way
            # is enough (a dozen presses of an oven's button, ten of them switching it on); a continuous
            # one must be moved both ways more often than a few fitting errors would
            discrete = var.type in ("bool", "int")
            eps = 0.5 if discrete else max(2.0 * noise, 0.01 * _width(var))
            least = 1 if discrete else 3
            up, down = int((change > eps).sum()), int((change < -eps).sum())
            lasting = float(np.mean(np.abs(stays[:, k] - S[:, k]) <= eps)) > 0.5
            if (up >= least and down >= least) or (up + down >= 3 and not lasting):
                out.append(v)
        return out

    def effects(self, obj: str, var: str, direction: float) -> list[Effect]:
        """Every learned way to move `obj.var` in `direction`, best first: the forward model of each incoming
        edge, or where none moves it, each joint model of several incoming edges at once (Eq. 4) — the
        fewest interactions that do it."""
        single = [self.effect(e.name, (e.name,), (e.from_,), self.model(e.name, "forward"), var, direction)
                  for e in self.p.interactions if e.to == obj]
        found = [e for e in single if e is not None]
        if not found:  # several interactions at once only where no single one will do
            for key, entry in self.manifest.joint.items():
                parents, _, succ = key.partition("/")
                if succ == obj:
                    names = tuple(parents.split("+"))
                    found.append(self.effect(key, tuple(f"{o}/{obj}" for o in names), names, entry, var, direction))
        return sorted((e for e in found if e is not None), key=lambda e: -float(e.gains.max()))

    def effect(self, name: str, edges: tuple[str, ...], parents: tuple[str, ...], entry: ModelEntry | None,
               var: str, direction: float) -> Effect | None:
        """Where a forward model moves `var` of its successor in `direction` beyond the passive dynamics, by
        more than twice its noise, on its support; None if nowhere."""
        key = (name, var, direction)
        if key in self._effects:
            return self._effects[key]
        self._effects[key] = None
        succ = self.p.edges[edges[0]].to
        column = f"{succ}.{var}[t+1]"
        S = self.support(entry) if entry else None
        if entry is None or S is None or not len(S) or column not in entry.outputs:
            return None
        n = len(self.names(succ))
        k, out = self.names(succ).index(var), entry.outputs.index(column)
        gains = direction * (predict(self.load(entry), entry, S)[:, out] - self.passive_next(succ, S[:, :n])[:, k])
        noise = float(np.sqrt(entry.noise_covariance[out][out])) if entry.noise_covariance else 0.0
        # and what the status filter would tell apart from the passive dynamics (`alike` of its noise floor,
        # a share of the most anything moves the variable in a step): a passive model fitted where the food
        # rests misjudges it in the hand by as much, and a held dish would seem to be heated by the hand
        settings = StatusSettings()
        kind = self.p.objects[succ].variables[var]
        # a discrete value's "noise" is how often its model missed a toggle out of sample: a predicted change
        # of more than half a unit is a change, whatever that rate
        spread = min(2.0 * noise, 0.5) if kind.type in ("bool", "int") else 2.0 * noise
        floor = max(spread, 1e-3 * _width(kind), settings.alike * settings.step_share * largest_step(self.manifest, succ, var))
        if gains.max() <= floor:
            return None
        rows = gains > max(floor, EFFECT_SHARE * gains.max())
        idle = S[~rows, n:] if (~rows).any() else S[:, n:]
        self._effects[key] = Effect(name, edges, parents, entry, var, direction, S[rows], gains[rows],
                                    np.median(idle, axis=0), np.ptp(S[:, n:], axis=0))
        return self._effects[key]

    def gain(self, eff: Effect, X: np.ndarray) -> np.ndarray:
        succ = self.p.edges[eff.edges[0]].to
        n = len(self.names(succ))
        out = eff.entry.outputs.index(f"{succ}.{eff.var}[t+1]")
        k = self.names(succ).index(eff.var)
        return eff.direction * (predict(self.load(eff.entry), eff.entry, X)[:, out]
                                - self.passive_next(succ, X[:, :n])[:, k])

    def blocks(self, eff: Effect) -> list[tuple[str, int]]:
        """Each parent with the column its state starts at in the effect's rows."""
        start = len(self.names(self.p.edges[eff.edges[0]].to))
        out = []
        for parent in eff.parents:
            out.append((parent, start))
            start += len(self.names(parent))
        return out

    def best_row(self, eff: Effect, obs: Obs) -> np.ndarray:
        """The effect row to aim at: the best one; when the robot acts, the strong one seen nearest the
        successor's state now (what the robot does depends on where the successor is: a knob at level 0 is
        turned a detent up by the roll that took it from 0 to 1)."""
        if self.p.robot not in eff.parents:
            return eff.best
        succ = self.p.edges[eff.edges[0]].to
        n = len(self.names(succ))
        # Each row as it would act on the successor as it is now, by the model: a row's own gain may come
        # from the successor's state in it (a cup already tilted further than the hand that is untilting
        # it), which the robot cannot reproduce by taking the row's pose. Of the rows strong both ways, the
        # one seen nearest the successor's state now.
        now = eff.rows.copy()
        now[:, :n] = self.state(obs, succ)
        gains = self.gain(eff, now)
        strong = eff.gains >= 0.5 * eff.gains.max()
        if (strong & (gains >= 0.5 * gains.max())).any() and gains.max() > 0.0:
            strong &= gains >= 0.5 * gains.max()
        d = (((eff.rows[:, :n] - self.state(obs, succ)) / _scale(self.types(succ))) ** 2).sum(axis=1)
        return eff.rows[strong][int(np.argmin(d[strong]))]

    def predecessor_goals(self, eff: Effect, obs: Obs) -> list[tuple[Goal, bool]]:
        """The predecessors' state the effect needs, variable by variable, each as a goal and whether it
        lasts on its own (the passive dynamics keep it: a tank's heat) or must be driven while the effect
        goes on (a button held down). A variable is needed if the best effect row loses most of its change
        with it where the edge idles (the dispensing tank's flow), or if the effect was only ever seen with
        it in a narrow part of its span and it is outside that now (dispensing was only seen from a hot
        tank: the model cannot know that a cold one makes cold water, the data can only say what worked)."""
        succ = self.p.edges[eff.edges[0]].to
        n = len(self.names(succ))
        best = self.best_row(eff, obs)
        full = float(self.gain(eff, best[None, :])[0])
        out = []
        for src, start in self.blocks(eff):
            now = self.state(obs, src)
            # the robot sets its state directly, and what it moves is placed by the activation: for those,
            # only what the model says matters counts
            boxed = set() if src == self.p.robot else set(self.names(src)) - set(self.movable(src))
            for k, (v, var) in enumerate(zip(self.names(src), self.types(src))):
                c = start + k
                # what the robot does is judged against what it does now; another object's state against
                # where the edge idles
                target, idle = best[c], now[k] if src == self.p.robot else eff.reference[c - n]
                lo, hi = float(eff.rows[:, c].min()), float(eff.rows[:, c].max())
                if src != self.p.robot and var.type == "int":
                    # a setting is judged at the far end of those the effect was seen at (the knob's lowest
                    # level), not at the median of rows it did little in (food already hot, at any level)
                    idle = lo if target - lo >= hi - target else hi
                tol = max(0.25 * (hi - lo), 0.02 * _width(var), 0.5 if var.type in ("bool", "int") else 0.0)
                X = self._kept(eff, best, c, idle)
                if abs(idle - target) > 1e-9 and float(self.gain(eff, X[None, :])[0]) < SENSITIVE * full:
                    if var.type == "bool":
                        goal = Goal(src, (v,), "near", (target,), (0.5,), aim=target)
                    elif target > idle:
                        goal = Goal(src, (v,), ">=", (target - tol,), aim=target)
                    else:
                        goal = Goal(src, (v,), "<=", (target + tol,), aim=target)
                else:
                    # the predecessor's state at t+1 has already made its own step (a tank a sixteenth emptier)
                    margin = max(MARGIN * _width(var), largest_step(self.manifest, src, v))
                    if v not in boxed or not (hi - lo < 0.25 * eff.spread[c - n]
                                              and (now[k] < lo - margin or now[k] > hi + margin)):
                        continue
                    goal = Goal(src, (v,), ">=", (lo - margin,)) if now[k] < lo \
                        else Goal(src, (v,), "<=", (hi + margin,))
                out.append((goal, src != self.p.robot and self._lasts(src, best[start:start + len(now)], k, tol)))
        return out

    def _kept(self, eff: Effect, best: np.ndarray, c: int, value: float) -> np.ndarray:
        """The effect row `best` with column c set to `value`, and the successor's own state moved (least
        far) to keep every linear relation the model's data kept exactly: the demonstrations' water always
        added up to one full cup, so a model may read the tank's next level off the cup's water as well as
        off what poured; asked what an emptier cup does, it is answered with the tank holding the rest, as
        in every row it was fitted on, not with water from nowhere."""
        X = best.copy()
        X[c] = value
        if eff.entry.file not in self._relations:
            self._relations[eff.entry.file] = exact_relations(eff.entry, self.support)
        found = self._relations[eff.entry.file]
        if found is None:
            return X
        mean, scale, null = found
        n = len(self.names(self.p.edges[eff.edges[0]].to))
        off = null @ ((X - mean) / scale) - null @ ((best - mean) / scale)
        own = null[:, :n] / scale[:n]
        if np.max(np.abs(off)) > 1e-12 and np.any(own):
            X[:n] -= np.linalg.pinv(own) @ off
        return X

    def _lasts(self, obj: str, s: np.ndarray, k: int, tol: float) -> bool:
        """Whether the passive dynamics keep variable k of `obj` where it is in state `s` (a tank's heat)."""
        if obj not in self.manifest.passive:
            return False
        return abs(float(self.passive_next(obj, s[None, :])[0, k]) - s[k]) <= tol

    def successor_goals(self, eff: Effect, obs: Obs, exempt: tuple[str, ...]) -> list[Goal]:
        """The successor's own state the effect was seen in, where the current one is outside it (by more
        than MARGIN of the variable's range): heating was only ever seen with water in the tank.
        Variables the robot sets to switch the edge on (the cup's pose) are the activation's business."""
        succ = self.p.edges[eff.edges[0]].to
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
        """Whether `goal` holds for the regression: reached, or as reached as it gets. Where an object must
        end is reached only once it is within half the task's tolerance, and holds then until it leaves the
        tolerance: the step that first brings it inside may end anywhere in it, and an observation a few
        millimetres off must not leave the true place outside."""
        if goal.key in self.relaxed:
            return True
        if not goal.returns:
            return goal.holds(obs)
        if not goal.holds(obs):
            self._settled.discard(goal.key)
        elif replace(goal, tol=tuple(t / 2 for t in goal.tol)).holds(obs):
            self._settled.add(goal.key)
        return goal.key in self._settled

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
        if self._hold is not None and self._hold[0] != " <- ".join(leaf.why):
            self._hold = None
        self._track(obs)
        self._watch_switch(leaf, obs)
        self._previous = obs
        return self._arriving(leaf, obs)

    def _arriving(self, leaf: Leaf, obs: Obs) -> Leaf:
        """An activation's robot keeps its discrete settings (the gripper) as they are until its continuous
        state is there: a hand closed on the way to the food passes the door's handle as if gripping it,
        and the status estimate cannot tell it did not. (Letting go is done at once, where it is.)"""
        if leaf.edge is None or not leaf.want or leaf.chain != (self.p.robot,):
            return leaf
        kinds = self.types(self.p.robot)
        smooth = np.array([v.type == "float" for v in kinds])
        now = self.state(obs, self.p.robot)
        if not smooth.any() or smooth.all():
            return leaf
        off = np.abs(now - leaf.target) / _scale(kinds)
        if float(off[smooth].max()) <= ARRIVED:
            return leaf
        return replace(leaf, target=np.where(smooth, leaf.target, now))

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
            best, idle = self._progress.get(key, (-np.inf, 0))  # idle: steps driven since the best value
            if value > best + eps:
                self._progress[key] = (value, 0)
                continue
            self._progress[key] = (best, idle + 1)
            if idle + 1 >= STALL_STEPS:
                self.relaxed.add(key)
                self.events.append(f"{goal.text()}: no progress for {STALL_STEPS} steps, as reached as it gets "
                                   f"({goal.vars[0]} = {obs[goal.obj][goal.vars[0]]:.3g})")
        self.step += 1

    def achieve(self, goal: Goal, obs: Obs, depth: int, why: list[str], force: bool = False) -> Iterator[Leaf]:
        if depth > MAX_DEPTH:
            raise NoPlanError(f"no plan: the regression for {why[0]} goes deeper than {MAX_DEPTH} steps",
                              file=self.p.name, hint=" <- ".join(why))
        if any(goal.key == g.key for g in self._path):
            raise CycleError(goal.key, f"no plan: {goal.text()} is needed to reach itself", file=self.p.name,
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
        if goal.op == "near" and len(goal.vars) == 1 \
                and self.p.objects[goal.obj].variables[goal.vars[0]].type in ("bool", "int"):
            # a discrete value is reached by crossing toward it (the oven switched off by a press)
            value, now = goal.values[0], float(obs[goal.obj][goal.vars[0]])
            goal = Goal(goal.obj, goal.vars, ">=" if value > now else "<=",
                        (value - 0.5 if value > now else value + 0.5,), label=goal.label)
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
                yield self._wait(obs, why + [f"wait: {goal.obj} gets there by itself"])
                return
        var, direction = goal.vars[0], 1.0 if goal.op == ">=" else -1.0
        options = self.effects(goal.obj, var, direction)
        if not options:
            raise NoPlanError(f"no plan: nothing learned can {'raise' if direction > 0 else 'lower'} "
                              f"{goal.obj}.{var}", file=self.p.name, hint=" <- ".join(why[::-1]))
        failures = []
        for eff in options:
            try:
                yield from self.use(eff, goal, obs, depth, why)
                return
            except NoPlanError as err:
                failures.append(err)
        raise failures[0]

    def use(self, eff: Effect, goal: Goal, obs: Obs, depth: int, why: list[str]) -> Iterator[Leaf]:
        """Produce `goal` by the effect: its lasting needs, the successor's, the switches, then drive it."""
        robot = self.p.robot
        why = why + [f"{'raise' if eff.direction > 0 else 'lower'} {goal.obj}.{eff.var} by {eff.name}"]
        needs = self.predecessor_goals(eff, obs)
        working = self._under_way(eff, goal, obs)
        if not working:  # an effect at work goes on where it is: only its drive matters
            for need, lasts in needs:
                if lasts and not self.holds(need, obs):
                    yield from self._need(eff, need, obs, depth, why)
            for need in self.successor_goals(eff, obs, goal.vars):
                if not self.holds(need, obs):
                    yield from self._need(eff, need, obs, depth, why)
        for edge in eff.edges:
            # and its edges are on, whatever the status says: switching one "on" again may switch it off
            # (the oven's button toggles), and the status of an edge that acts only with others is the
            # hardest to read off what is observed
            if not working and not self.active.get(edge, False):
                yield from self.activate(edge, obs, depth + 1, why)
        drive = [need for need, lasts in needs if not lasts and need.obj != robot]
        for need in drive:
            if not self.holds(need, obs):
                yield from self.achieve(need, obs, depth + 1, why)
        self._drives(goal)
        if robot in eff.parents:  # the robot is one of the causes: it does what the demonstration did
            start = dict(self.blocks(eff))[robot]
            yield Leaf((robot,), self.best_row(eff, obs)[start:start + len(self.names(robot))].copy(), why)
            return
        if not drive:  # the edges do it by themselves once on: wait, holding the robot still
            for edge in self._let_go(eff):
                yield from self.deactivate(edge, obs, depth + 1, why + ["let go: it works without"])
            yield self._wait(obs, why + ["wait"])
            return
        yield from self.achieve(drive[0], obs, depth + 1, why, force=True)

    def _let_go(self, eff: Effect) -> list[str]:
        """The robot's active edges to the effect's parents that the effect was seen working without: in
        most of its rows the parent is in a state its passive model keeps, with nothing acting on it (an
        oven switched on, its button out). The robot lets go of those while it waits, as the
        demonstrations did; held on, its own shake may work them again (a toggle pressed twice). A button
        that heats only while held down was seen working only pushed in, where it does not stay: kept."""
        out = []
        for e in self.p.interactions:
            if e.from_ != self.p.robot or e.to not in eff.parents or not self.active.get(e.name, False) \
                    or e.to not in self.manifest.passive:
                continue
            start, n = dict(self.blocks(eff))[e.to], len(self.names(e.to))
            seen = eff.rows[:, start:start + n]
            off = np.abs(self.passive_next(e.to, seen) - seen) / _scale(self.types(e.to))
            if float(np.mean(off.max(axis=1) <= SEEN_WITH)) > 0.5:
                out.append(e.name)
        return out

    def _wait(self, obs: Obs, why: list[str]) -> Leaf:
        """Hold the robot where it was when this wait began: held at wherever it is each step, its own
        noise walks it off what it holds (a button pushed to the edge of its travel, let go and pushed
        again, toggles the oven off)."""
        key = " <- ".join(why)
        if self._hold is None or self._hold[0] != key:
            self._hold = (key, self.state(obs, self.p.robot))
        return Leaf((self.p.robot,), self._hold[1].copy(), why)

    def _need(self, eff: Effect, need: Goal, obs: Obs, depth: int, why: list[str]) -> Iterator[Leaf]:
        """Achieve a state the effect needs. A need read off where the effect was seen (`aim` None: heating
        was only seen with a full tank), not off what the model says matters, is what worked, not what
        must be: where reaching it would need itself (more water for the tank needs hot water from it), it
        is waived for this effect, which is tried as things are."""
        if (eff.name, need.key) in self._waived:
            return
        try:
            yield from self.achieve(need, obs, depth + 1, why)
        except CycleError as err:
            if need.aim is not None or err.goal_key == need.key or self._outlined is not None:
                raise
            self._waived.add((eff.name, need.key))
            self.events.append(f"{need.text()} for {eff.name}: not reachable ({err.what.removeprefix('no plan: ')}); "
                               "trying without it")

    def _under_way(self, eff: Effect, goal: Goal, obs: Obs) -> bool:
        """Whether the effect is producing the goal right now: over the last step the goal variable moved the
        wanted way. Then the two objects' states need not be ones it was seen in: hot water running into a
        cup that still held a little cold water heats it, from a tank less full than any the
        demonstrations began with."""
        if self._previous is None:
            return False
        var = goal.vars[0]
        moved = (float(obs[goal.obj][var]) - float(self._previous[goal.obj][var])) * eff.direction
        return moved > 2e-3 * _width(self.p.objects[goal.obj].variables[var])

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
        entry = self._switching_model(edge, "activation", why)
        classify = self._classifier(entry)
        if src == robot:
            target = self._robot_switch(edge, True, classify, self.support(entry), obs)
            if target is None:
                raise NoPlanError(f"no plan: no state the demonstrations switched {edge} on in is near", file=self.p.name,
                                  hint=" <- ".join(why[::-1]))
            for other in self.p.interactions:
                if other.from_ == robot and other.name != edge and self.active.get(other.name, False):
                    yield from self.deactivate(other.name, obs, depth + 1, why, toward=target)
            yield Leaf((robot,), target, why, edge=edge, want=True)
            return
        for assume in (False, True):  # first by moving one of them as the other is, then as it was seen
            for obj in (src, dst):
                movable = self.movable(obj)
                found = self._switch_by_moving(classify, self.support(entry), src, dst, obj, movable, obs,
                                               assume) if movable else None
                if found is not None:
                    goals = self._switch_goals(classify, src, dst, obj, movable, found, obs)
                    if all(self.holds(g, obs) for g in goals):  # there, and still off: go as far as it was seen
                        goals = self._switch_goals(classify, src, dst, obj, movable, found, obs, least=False)
                    if all(self.holds(g, obs) for g in goals):  # and further: the classifier's border is off
                        goals = self._beyond(obj, movable, found, obs) or goals
                    for target in goals:
                        if not self.holds(target, obs):
                            yield from self.achieve(target, obs, depth + 1, why)
                    return
        raise NoPlanError(f"no plan: nothing learned can switch on {edge}", file=self.p.name, hint=" <- ".join(why[::-1]))

    def deactivate(self, edge: str, obs: Obs, depth: int, why: list[str], toward: np.ndarray | None = None
                   ) -> Iterator[Leaf]:
        """Switch the robot's edge `edge` off (Sect. 4.2.2: before the next one goes on): where the
        demonstrations let go — first bringing what it holds to such a place if it is nowhere near one.
        Going on `toward` the next target afterwards, the way there must not switch it on again."""
        dst = self.p.edges[edge].to
        robot = self.p.robot
        why = why + [f"switch off {edge}"]
        entry = self._switching_model(edge, "deactivation", why)
        support = self.support(entry)
        s_i, s_j = self.state(obs, robot), self.state(obs, dst)
        target = self._robot_switch(edge, False, self._classifier(entry), support, obs, toward=toward)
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

    def _robot_switch(self, edge: str, want: bool, classify: Callable[[np.ndarray], np.ndarray],
                      support: np.ndarray | None, obs: Obs, toward: np.ndarray | None = None) -> np.ndarray | None:
        """Where the robot switches its edge on (or off): the classifier's accept region searched from here
        (find_switch) — unless the robot already stood there and nothing switched (a classifier's border
        drawn from few examples can be off), then the nearest state a demonstration switched it in, one
        not yet tried. Switching off on the way `toward` another target: the nearest state from which the
        straight way there does not pass back into the edge's region (by its activation classifier)."""
        robot, dst = self.p.robot, self.p.edges[edge].to
        s_i, s_j = self.state(obs, robot), self.state(obs, dst)
        scale = _scale(self.types(robot))
        tried = self._tried.get((edge, want), [])

        def untried(x: np.ndarray) -> bool:
            return all(np.max(np.abs(x - t) / scale) > SWITCH_TOL for t in tried)

        movable = self.movable(dst)
        relevant = np.array([v in movable for v in self.names(dst)]) if movable else None
        target = find_switch(classify, s_i, s_j, self.types(robot), True, support=support, successor=self.types(dst),
                             relevant=relevant)
        rows = support[:, :len(s_i)] if support is not None and len(support) else np.zeros((0, len(s_i)))
        # the state found for this very situation first; then the demonstrated relation between the two
        # objects (typical_switch) even where the classifier, fitted on few switches, doubts it; the
        # demonstrations' own states last
        typical = typical_switch(support, s_j, len(s_i), _scale(self.types(dst)), relevant=relevant) \
            if support is not None and len(support) else None
        firsts = [(c, rank) for c, rank in ((target, 0.0), (typical, 0.5)) if c is not None]
        candidates = [c for c, _ in firsts] + list(rows)
        ranks = [rank for _, rank in firsts] + [1.0] * len(rows)
        cost = [float(np.sqrt((((c - s_i) / scale) ** 2).sum())) + rank for c, rank in zip(candidates, ranks)]
        back_in = self._model_classifier(edge, "activation") if toward is not None else None
        if back_in is not None and candidates:
            way = np.linspace(0.0, 1.0, 12)[1:, None, None]
            starts = np.asarray(candidates, dtype=float)[None, :, :]
            paths = (starts + way * (toward - starts)).reshape(-1, len(s_i))   # all the ways, one classifier call
            inside = back_in(np.hstack([paths, np.repeat(s_j[None, :], len(paths), 0)])).reshape(len(way), -1)
            cost = [c + (10.0 if hit else 0.0) for c, hit in zip(cost, inside.any(axis=0))]
        for k in np.argsort(cost, kind="stable"):
            if untried(candidates[k]):
                return np.array(candidates[k], dtype=float)
        return None

    def _model_classifier(self, edge: str, role: str) -> Callable[[np.ndarray], np.ndarray] | None:
        entry = self.model(edge, role)
        return self._classifier(entry) if entry is not None else None

    def _watch_switch(self, leaf: Leaf, obs: Obs) -> None:
        """A switching skill whose robot stands at its target for SWITCH_STEPS without the switch: that
        target does not work; the next is sought elsewhere."""
        if leaf.edge is None:
            self._at_target = 0
            return
        scale = _scale(self.types(self.p.robot))
        if np.max(np.abs(self.state(obs, self.p.robot) - leaf.target) / scale) <= SWITCH_TOL:
            self._at_target += 1
        else:
            self._at_target = 0
        if self._at_target >= SWITCH_STEPS:
            self._tried.setdefault((leaf.edge, bool(leaf.want)), []).append(leaf.target.copy())
            self.events.append(f"switching {leaf.edge} {'on' if leaf.want else 'off'} did not happen at the "
                               "state found; trying another the demonstrations switched it in")
            self._at_target = 0

    def _switching_model(self, edge: str, role: str, why: list[str]) -> ModelEntry:
        entry = self.model(edge, role)
        if entry is None:
            raise NoPlanError(f"no plan: nothing learned says when {edge} switches {'on' if role == 'activation' else 'off'}",
                              file=self.p.name, hint=" <- ".join(why[::-1]))
        return entry

    def _classifier(self, entry: ModelEntry) -> Callable[[np.ndarray], np.ndarray]:
        model = self.load(entry)
        return lambda X: np.asarray(predict(model, entry, X)).reshape(len(X), -1)[:, 0] > 0.5

    def _switch_goals(self, classify: Callable[[np.ndarray], np.ndarray], src: str, dst: str, obj: str,
                      movable: list[str], found: np.ndarray, obs: Obs, least: bool = True) -> list[Goal]:
        """Goals that bring `obj` to the switching state `found`: its continuous variables together (a
        pose), and each discrete one the classifier needs there (moved back to where it is now, the edge
        no longer switches) as a bound to cross (the oven's on/off: pressed until it is on) — a unit past
        the least change the classifier switches at, or with `least` off the state found."""
        names, now = self.names(obj), self.state(obs, obj)
        other = self.state(obs, dst if obj == src else src)

        def switches(x: np.ndarray) -> bool:
            joint = np.concatenate([x, other] if obj == src else [other, x])[None, :]
            return bool(np.asarray(classify(joint))[0])

        # A discrete variable the switch does not need is left alone (the depth of a button that toggles the
        # oven on); a pose is taken whole, since a classifier fitted on few switches may split on one
        # coordinate alone and so accept places no demonstration switched in.
        smooth = [v for v in movable if self.p.objects[obj].variables[v].type == "float"]
        discrete = []
        for v in movable:
            if v in smooth:
                continue
            k = names.index(v)
            x = found.copy()
            x[k] = now[k]
            if not switches(x):
                discrete.append(v)
        goals = []
        if smooth:
            goals.append(Goal(obj, tuple(smooth), "near", tuple(float(found[names.index(v)]) for v in smooth),
                              tuple(0.01 * _width(self.p.objects[obj].variables[v]) for v in smooth)))
        for v in discrete:
            # the least change that switches: a button pressed just past where it acts
            k = names.index(v)
            step = 1.0 if found[k] > now[k] else -1.0
            value = found[k]
            for x in np.arange(now[k] + step, found[k] + step / 2, step) if least else ():
                trial = found.copy()
                trial[k] = x
                if switches(trial):  # and a unit past it: a border drawn from few switches is not exact
                    kind = self.p.objects[obj].variables[v]
                    low, high = (0.0, 1.0) if kind.type == "bool" else kind.range or (-np.inf, np.inf)
                    value = float(np.clip(x + step, low, high))
                    break
            goals.append(Goal(obj, (v,), ">=", (value - 0.5,)) if step > 0 else Goal(obj, (v,), "<=", (value + 0.5,)))
        return goals

    def _beyond(self, obj: str, movable: list[str], found: np.ndarray, obs: Obs) -> list[Goal]:
        """A unit further than now toward `found`, for each discrete variable of `obj` that is not there yet:
        where the robot stands where the classifier says the edge switches, and it does not."""
        now = self.state(obs, obj)
        out = []
        for v in movable:
            k = self.names(obj).index(v)
            if self.p.objects[obj].variables[v].type != "float" and found[k] != now[k]:
                out.append(Goal(obj, (v,), ">=", (now[k] + 0.5,)) if found[k] > now[k]
                           else Goal(obj, (v,), "<=", (now[k] - 0.5,)))
        return out

    def _switch_by_moving(self, classify: Callable[[np.ndarray], np.ndarray], support: np.ndarray | None,
                          src: str, dst: str, obj: str, movable: list[str], obs: Obs, assume: bool
                          ) -> np.ndarray | None:
        """A state of `obj` (changing only its `movable` variables) that the classifier switches the edge in,
        with the other object as it is — or, with `assume` and if the robot can move the other one too,
        as the demonstrations had it when they switched the edge (the food in the oven, for the oven's
        button to act on it): find_switch with the two objects' roles swapped when the one to move is the
        successor. The support counts by `obj`'s part only (a depression the demonstrations switched
        heating on with, whatever the tank held)."""
        other = dst if obj == src else src
        n_src = len(self.names(src))
        fixed = [v not in movable for v in self.names(obj)]
        s_obj, s_now = self.state(obs, obj), self.state(obs, other)
        n_obj = len(s_obj)
        tries = [s_now]
        other_movable = self.movable(other)
        if not assume and support is not None and len(support) and other_movable:
            # what the robot places of the other object counts too: a tree's box reaches past every
            # demonstration, and a door shut on food held short of the cavity heats nothing
            # (within the reach the status filter believes a switch in)
            part = support[:, n_src:] if obj == src else support[:, :n_src]
            idx = [self.names(other).index(v) for v in other_movable]
            seen = spacing(part[:, idx])
            if seen is not None:
                support = support[within_reach(seen, s_now[idx], StatusSettings().unseen_reach)]
                if not len(support):
                    return None
        if assume:
            if support is None or not len(support) or not other_movable:
                return None
            part = support[:, n_src:] if obj == src else support[:, :n_src]
            idx = [self.names(other).index(v) for v in other_movable]
            d = (((part[:, idx] - s_now[idx]) / _scale(self.types(other))[idx]) ** 2).sum(axis=1)
            seen = s_now.copy()
            seen[idx] = part[int(np.argmin(d)), idx]
            tries = [seen]
        for s_other in tries:
            rows = None
            if support is not None:
                mine = support[:, :n_src] if obj == src else support[:, n_src:]
                rows = np.hstack([mine, np.repeat(s_other[None, :], len(support), 0)])
            if obj == src:
                found = find_switch(classify, s_obj, s_other, self.types(src), True, fixed=fixed, support=rows,
                                    successor=self.types(dst))
            else:
                found = find_switch(lambda X: classify(np.hstack([X[:, n_obj:], X[:, :n_obj]])), s_obj, s_other,
                                    self.types(obj), True, fixed=fixed, support=rows, successor=self.types(other))
            if found is not None:
                return found
        return None

    def __post_init__(self) -> None:
        self._goal_by_key: dict[str, Goal] = {}
        self._path: list[Goal] = []
        self._outlined: set[str] | None = None
        self._tried: dict[tuple[str, bool], list[np.ndarray]] = {}
        self._waived: set[tuple[str, str]] = set()   # (effect, need key): a seen-with need it goes without
        self._movable: dict[str, list[str]] = {}
        self._relations: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray] | None] = {}
        self._at_target = 0
        self._settled: set[str] = set()   # goals where an object must end, reached (see holds)
        self._hold: tuple[str, np.ndarray] | None = None   # the wait under way and where it holds the robot
        self._previous: Obs | None = None   # the observation of the step before, in execution
        self.active: dict[str, bool] = {}
