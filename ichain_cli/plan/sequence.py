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
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ichain_cli.plan.effects import Effect, EffectModels
from ichain_cli.plan.goals import CycleError, Goal, Leaf, NoPlanError, Obs, SequencerSettings
from ichain_cli.plan.monitor import Monitor
from ichain_cli.plan.skills import _scale
from ichain_cli.plan.switching import SwitchSearch
from ichain_cli.spec import Pipeline
from ichain_cli.store.manifest import Manifest, ModelEntry


@dataclass
class Sequencer:
    """The regression of Sect. 4.2.2 over a store's models. `active` is the interaction status the run gives
    it each step (plan.status: estimated from observations, or a simulator's own labels). Its jobs live
    beside it: reading effects off the models (EffectModels), the search for switching states
    (SwitchSearch), watching the run (Monitor)."""

    p: Pipeline
    manifest: Manifest
    load: Callable[[ModelEntry], Any]
    support: Callable[[ModelEntry], np.ndarray | None]
    goals: list[Goal]
    settings: SequencerSettings = field(default_factory=SequencerSettings)

    def __post_init__(self) -> None:
        self.models = EffectModels(self.p, self.manifest, self.load, self.support, self.settings)
        self.switches = SwitchSearch(self.models)
        self.monitor = Monitor(self.models)
        self.active: dict[str, bool] = {}
        self._current = 0
        self._path: list[Goal] = []
        self._outlined: set[str] | None = None
        self._waived: set[tuple[str, str]] = set()   # (effect, need key): a seen-with need it goes without

    @property
    def events(self) -> list[str]:
        return self.monitor.events

    @property
    def relaxed(self) -> set[str]:
        return self.monitor.relaxed

    def decide(self, obs: Obs, active: dict[str, bool]) -> Leaf | None:
        """What the robot does this step toward the task; None when every goal holds."""
        self.active = active
        self.monitor.begin_step()
        if all(self.monitor.holds(g, obs) for g in self.goals):
            return None
        # Stay with the goal being worked on until it holds: a goal broken on the way (the cup's water,
        # poured into the tank to be heated) is taken up again after it.
        if self.monitor.holds(self.goals[self._current], obs):
            self._current = next(k for k, g in enumerate(self.goals) if not self.monitor.holds(g, obs))
        goal = self.goals[self._current]
        steps = self.achieve(goal, obs, 0, [f"goal {goal.text()}"])
        try:
            leaf = next(steps)
        finally:
            steps.close()  # the rest of the regression is for later steps
        return self.monitor.end_step(leaf, obs)

    def outline(self, obs: Obs, active: dict[str, bool]) -> list[Leaf]:
        """The whole regression from this state, for every unmet goal in order, each need expanded once:
        what is switched on and driven, and for what — the interaction sequence as far as it can be seen
        from here (needs that only arise on the way, like letting go of the cup to press a button, or that
        the way meets by itself, like the cup emptied by pouring, show or vanish when execution gets there).
        Raises NoPlanError when some goal cannot be reached with what was learned."""
        self.active = dict(active)
        self.monitor.begin_step()
        out: list[Leaf] = []
        self._outlined = set()
        try:
            for goal in self.goals:
                if not self.monitor.holds(goal, obs):
                    out.extend(self.achieve(goal, obs, 0, [f"goal {goal.text()}"]))
        finally:
            self._outlined = None
        return out

    def achieve(self, goal: Goal, obs: Obs, depth: int, why: list[str], force: bool = False) -> Iterator[Leaf]:
        if depth > self.settings.max_depth:
            raise NoPlanError(f"no plan: the regression for {why[0]} goes deeper than {self.settings.max_depth} "
                              "steps", file=self.p.name, hint=" <- ".join(why))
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
            target = self.models.state(obs, robot)
            names = self.models.names(robot)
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
            edge = self.models.robot_edge(goal.obj)
            if edge is None:
                raise NoPlanError(f"no plan: nothing learned can move {goal.obj} to {goal.text()}", file=self.p.name,
                                  hint=" <- ".join(why))
            if not self.active.get(edge, False):
                yield from self.activate(edge, obs, depth + 1, why + [f"move {goal.obj} with {edge}"])
            target = self.models.state(obs, goal.obj)
            names = self.models.names(goal.obj)
            for v, x in zip(goal.vars, goal.values):
                target[names.index(v)] = x
            yield Leaf((robot, goal.obj), target, why + [f"move {goal.obj} with {edge}"])
            return
        if goal.obj in self.manifest.passive and not force and self._comes_by_itself(goal, obs):
            if self._outlined is not None or self.monitor.expects(goal):
                yield self.monitor.wait(obs, why + [f"wait: {goal.obj} gets there by itself"])
                return
            held = self._holding(goal.obj)
            if held is not None:  # it would, let go of: the robot's hold may keep it where it is
                yield from self.deactivate(held, obs, depth + 1, why + [f"let go: {goal.obj} gets there by itself"])
                return
        var, direction = goal.vars[0], 1.0 if goal.op == ">=" else -1.0
        options = self.models.effects(goal.obj, var, direction)
        if not options:
            raise NoPlanError(f"no plan: nothing learned can {'raise' if direction > 0 else 'lower'} "
                              f"{goal.obj}.{var}", file=self.p.name, hint=" <- ".join(why[::-1]))
        failures = []
        for eff in options:
            try:
                yield from self.use(eff, goal, obs, depth, why, force)
                return
            except NoPlanError as err:
                failures.append(err)
        raise failures[0]

    def use(self, eff: Effect, goal: Goal, obs: Obs, depth: int, why: list[str], force: bool = False) -> Iterator[Leaf]:
        """Produce `goal` by the effect: its lasting needs, the successor's, the switches, then drive it."""
        robot = self.p.robot
        why = why + [f"{'raise' if eff.direction > 0 else 'lower'} {goal.obj}.{eff.var} by {eff.name}"]
        needs = self.models.predecessor_goals(eff, obs)
        # an effect at work goes on where it is: only its drive matters. At work is moving the goal the
        # wanted way, or holding a drive that holds (a tank dispensing at its rate is not moving its
        # flow, and emptying below every tank the demonstrations dispensed from is what it is for)
        working = self.monitor.under_way(goal, eff.direction, obs) or (force and self.monitor.holds(goal, obs))
        if not working:
            for need, lasts in needs:
                if lasts and not self.monitor.holds(need, obs) and not self._after_letting_go(need, obs):
                    yield from self._need(eff, need, obs, depth, why)
            for need in self.models.successor_goals(eff, obs, goal.vars):
                if not self.monitor.holds(need, obs):
                    yield from self._need(eff, need, obs, depth, why)
        for edge in eff.edges:
            # and its edges are on, whatever the status says: switching one "on" again may switch it off
            # (the oven's button toggles), and the status of an edge that acts only with others is the
            # hardest to read off what is observed
            if not working and not self.active.get(edge, False):
                yield from self.activate(edge, obs, depth + 1, why, seen=self.models.seen_at_work(eff))
        drive = [need for need, lasts in needs if not lasts and need.obj != robot]
        for need in drive:
            if not self.monitor.holds(need, obs):
                yield from self.achieve(need, obs, depth + 1, why)
        self.monitor.drives(goal)
        if robot in eff.parents:  # the robot is one of the causes: it does what the demonstration did
            start = dict(self.models.blocks(eff))[robot]
            row = self.models.best_row(eff, obs)
            yield Leaf((robot,), row[start:start + len(self.models.names(robot))].copy(), why)
            return
        if not drive:  # the edges do it by themselves once on: wait, holding the robot still
            for edge in self.models.let_go(eff, self.active):
                yield from self.deactivate(edge, obs, depth + 1, why + ["let go: it works without"])
            yield self.monitor.wait(obs, why + ["wait"])
            return
        yield from self.achieve(drive[0], obs, depth + 1, why, force=True)

    def _after_letting_go(self, need: Goal, obs: Obs) -> bool:
        """Whether a need comes by itself once the robot lets go of its object, which it is holding: the
        object's passive model meets the need at the next step (a button pressed in springs back out), and
        the robot's edge to it is on, or over the last step the object moved against the need (the status
        may not have seen the press yet). Such a need waits until the switches are made: pressing the button
        to start the oven pushes it in past where the heating was seen, and waiting there, held, for it to
        come back stops the press short of starting the oven."""
        if need.obj not in self.manifest.passive or not self._comes_by_itself(need, obs):
            return False
        held = any(e.from_ == self.p.robot and e.to == need.obj and self.active.get(e.name, False)
                   for e in self.p.interactions)
        return held or self.monitor.under_way(need, 1.0 if need.op == "<=" else -1.0, obs)

    def _holding(self, obj: str) -> str | None:
        """The robot's edge to `obj`: the one on if the status says so, else any (the status may have missed it)."""
        edges = [e.name for e in self.p.interactions if e.from_ == self.p.robot and e.to == obj
                 and self.models.model(e.name, "deactivation") is not None]
        return next((e for e in edges if self.active.get(e, False)), edges[0] if edges else None)

    def _comes_by_itself(self, goal: Goal, obs: Obs) -> bool:
        """Whether the passive model of `goal`'s object meets it at the next step."""
        after = self.models.passive_next(goal.obj, self.models.state(obs, goal.obj)[None, :])[0]
        return Goal(goal.obj, goal.vars, goal.op, goal.values, goal.tol).holds(
            {goal.obj: dict(zip(self.models.names(goal.obj), after))})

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
            self.events.append(f"{need.text()} for {eff.name}: not reachable "
                               f"({err.what.removeprefix('no plan: ')}); trying without it")

    def activate(self, edge: str, obs: Obs, depth: int, why: list[str],
                 seen: dict[str, np.ndarray] | None = None) -> Iterator[Leaf]:
        """Switch `edge` on: by an activation skill if the robot is its predecessor (after switching its
        other interaction off), else by moving whichever of its two objects the robot can move into the
        classifier's accept region."""
        src, dst = self.p.edges[edge].from_, self.p.edges[edge].to
        robot = self.p.robot
        why = why + [f"switch on {edge}"]
        entry = self.switches.switching_model(edge, "activation", why)
        classify = self.switches.classifier(entry)
        if src == robot:
            target = self.switches.robot_switch(edge, True, classify, self.support(entry), obs,
                                                self.monitor.tried.get((edge, True), []))
            if target is None:
                raise NoPlanError(f"no plan: no state the demonstrations switched {edge} on in is near",
                                  file=self.p.name, hint=" <- ".join(why[::-1]))
            for other in self.p.interactions:
                if other.from_ == robot and other.name != edge and self.active.get(other.name, False):
                    yield from self.deactivate(other.name, obs, depth + 1, why, toward=target)
            yield Leaf((robot,), target, why, edge=edge, want=True)
            return
        for assume in (False, True):  # first by moving one of them as the other is, then as it was seen
            for obj in (src, dst):
                movable = self.models.movable(obj)
                found = self.switches.switch_by_moving(classify, self.support(entry), src, dst, obj, movable,
                                                       obs, assume, seen) if movable else None
                if found is not None:
                    goals = self.switches.switch_goals(classify, src, dst, obj, movable, found, obs)
                    if all(self.monitor.holds(g, obs) for g in goals):  # there, and still off: go as far as it was seen
                        goals = self.switches.switch_goals(classify, src, dst, obj, movable, found, obs, least=False)
                    if all(self.monitor.holds(g, obs) for g in goals):  # and further: the classifier's border is off
                        goals = self.switches.beyond(obj, movable, found, obs) or goals
                    for target in goals:
                        if not self.monitor.holds(target, obs):
                            yield from self.achieve(target, obs, depth + 1, why)
                    return
        raise NoPlanError(f"no plan: nothing learned can switch on {edge}", file=self.p.name,
                          hint=" <- ".join(why[::-1]))

    def deactivate(self, edge: str, obs: Obs, depth: int, why: list[str], toward: np.ndarray | None = None
                   ) -> Iterator[Leaf]:
        """Switch the robot's edge `edge` off (Sect. 4.2.2: before the next one goes on): where the
        demonstrations let go — first bringing what it holds to such a place if it is nowhere near one.
        Going on `toward` the next target afterwards, the way there must not switch it on again."""
        dst = self.p.edges[edge].to
        robot = self.p.robot
        why = why + [f"switch off {edge}"]
        entry = self.switches.switching_model(edge, "deactivation", why)
        support = self.support(entry)
        s_i, s_j = self.models.state(obs, robot), self.models.state(obs, dst)
        target = self.switches.robot_switch(edge, False, self.switches.classifier(entry), support, obs,
                                            self.monitor.tried.get((edge, False), []), toward=toward)
        if target is not None:
            yield Leaf((robot,), target, why, edge=edge, want=False)
            return
        if support is None or not len(support):
            raise NoPlanError(f"no plan: nothing learned says where {edge} switches off", file=self.p.name)
        n = len(s_i)
        movable = self.models.movable(dst)
        if movable:
            idx = [self.models.names(dst).index(v) for v in movable]
            scale = _scale(self.models.types(dst))[idx]
            d = np.sqrt((((support[:, n:][:, idx] - s_j[idx]) / scale) ** 2).sum(axis=1))
            k = int(np.argmin(d))
            if d[k] > self.settings.margin:  # bring it where it was let go, then let go
                place = Goal(dst, tuple(movable), "near", tuple(float(x) for x in support[k, n:][idx]),
                             tuple(self.settings.place_tol * float(s) for s in scale))
                yield from self.achieve(place, obs, depth + 1, why + ["put it where it was let go"])
        # where the robot itself was when the demonstrations let go, nearest first
        d = np.sqrt((((support[:, :n] - s_i) / _scale(self.models.types(robot))) ** 2).sum(axis=1))
        yield Leaf((robot,), support[int(np.argmin(d)), :n].copy(), why, edge=edge, want=False)
