"""Run-time monitoring of the graph planner's steps: progress and stalls of the goals driven, switching
states that do not switch, waits held, places reached."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ichain_cli.plan.effects import EffectModels, OnModels
from ichain_cli.plan.goals import Goal, Leaf, Obs, width
from ichain_cli.plan.skills import _scale


@dataclass
class Monitor(OnModels):
    """What the sequencer learns about its own run as it goes: goals relaxed after a stall, targets tried
    without the switch, the wait under way, and the events to report."""

    models: EffectModels
    relaxed: set[str] = field(default_factory=set)
    events: list[str] = field(default_factory=list)
    driving: set[str] = field(default_factory=set)         # goals this step's leaf drives directly
    tried: dict[tuple[str, bool], list[np.ndarray]] = field(default_factory=dict)   # switching states that failed
    previous: Obs | None = None   # the observation of the step before
    _progress: dict[str, tuple[float, int]] = field(default_factory=dict)
    _goal_by_key: dict[str, Goal] = field(default_factory=dict)
    _at_target: int = 0
    _settled: set[str] = field(default_factory=set)        # goals where an object must end, reached (holds)
    _hold: tuple[str, np.ndarray] | None = None             # the wait under way and where it holds the robot
    unkept: set[str] = field(default_factory=set)           # goals the passive model said come by themselves; did not
    _waits: dict[str, tuple[int, int]] = field(default_factory=dict)   # goal key -> (steps waited, last step)
    _step: int = 0

    def end_step(self, leaf: Leaf, obs: Obs) -> Leaf:
        """Account for this step's leaf (progress, switching, the wait) and return it as the robot runs it."""
        if self._hold is not None and self._hold[0] != " <- ".join(leaf.why):
            self._hold = None
        self.track(obs)
        self.watch_switch(leaf, obs)
        self.previous = obs
        return self.arriving(leaf, obs)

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

    def begin_step(self) -> None:
        """A new regression: nothing driven yet."""
        self.driving = set()
        self._step += 1

    def expects(self, goal: Goal) -> bool:
        """Whether to go on waiting for `goal`, which the passive model predicts is reached by itself at the
        next step: not once that has been predicted for `passive_steps` steps in a row and has not come."""
        if goal.key in self.unkept:
            return False
        waited, last = self._waits.get(goal.key, (0, -1))
        waited = waited + 1 if last == self._step - 1 else 1
        self._waits[goal.key] = (waited, self._step)
        if waited <= self.settings.passive_steps:
            return True
        self.unkept.add(goal.key)
        self.events.append(f"{goal.text()}: predicted to come by itself, still not after {waited - 1} steps; "
                           "driven instead")
        return False

    def track(self, obs: Obs) -> None:
        """Progress of the goals being driven this step; one that stalls counts as reached (as far as it goes)."""
        for key in self.driving:
            goal = self._goal_by_key[key]
            if goal.op == "near" or goal.holds(obs) or key in self.relaxed:
                continue
            value = float(obs[goal.obj][goal.vars[0]]) * (1.0 if goal.op == ">=" else -1.0)
            eps = self.settings.progress * width(self.p.objects[goal.obj].variables[goal.vars[0]])
            best, idle = self._progress.get(key, (-np.inf, 0))  # idle: steps driven since the best value
            if value > best + eps:
                self._progress[key] = (value, 0)
                continue
            self._progress[key] = (best, idle + 1)
            if idle + 1 >= self.settings.stall_steps:
                self.relaxed.add(key)
                self.events.append(f"{goal.text()}: no progress for {self.settings.stall_steps} steps, as reached "
                                   f"as it gets ({goal.vars[0]} = {obs[goal.obj][goal.vars[0]]:.3g})")

    def watch_switch(self, leaf: Leaf, obs: Obs) -> None:
        """A switching skill whose robot stands at its target for `switch_steps` without the switch: that
        target does not work; the next is sought elsewhere."""
        if leaf.edge is None:
            self._at_target = 0
            return
        scale = _scale(self.models.types(self.p.robot))
        if np.max(np.abs(self.models.state(obs, self.p.robot) - leaf.target) / scale) <= self.settings.switch_tol:
            self._at_target += 1
        else:
            self._at_target = 0
        if self._at_target >= self.settings.switch_steps:
            self.tried.setdefault((leaf.edge, bool(leaf.want)), []).append(leaf.target.copy())
            self.events.append(f"switching {leaf.edge} {'on' if leaf.want else 'off'} did not happen at the "
                               "state found; trying another the demonstrations switched it in")
            self._at_target = 0

    def wait(self, obs: Obs, why: list[str]) -> Leaf:
        """Hold the robot where it was when this wait began: held at wherever it is each step, its own
        noise walks it off what it holds (a button pushed to the edge of its travel, let go and pushed
        again, toggles the oven off)."""
        key = " <- ".join(why)
        if self._hold is None or self._hold[0] != key:
            self._hold = (key, self.models.state(obs, self.p.robot))
        return Leaf((self.p.robot,), self._hold[1].copy(), why)

    def arriving(self, leaf: Leaf, obs: Obs) -> Leaf:
        """An activation's robot keeps its discrete settings (the gripper) as they are until its continuous
        state is there: a hand closed on the way to the food passes the door's handle as if gripping it,
        and the status estimate cannot tell it did not. (Letting go is done at once, where it is.)"""
        if leaf.edge is None or not leaf.want or leaf.chain != (self.p.robot,):
            return leaf
        kinds = self.models.types(self.p.robot)
        smooth = np.array([v.type == "float" for v in kinds])
        now = self.models.state(obs, self.p.robot)
        if not smooth.any() or smooth.all():
            return leaf
        off = np.abs(now - leaf.target) / _scale(kinds)
        if float(off[smooth].max()) <= self.settings.arrived:
            return leaf
        return replace(leaf, target=np.where(smooth, leaf.target, now))

    def under_way(self, goal: Goal, direction: float, obs: Obs) -> bool:
        """Whether an effect is producing the goal right now: over the last step the goal variable moved the
        wanted way (`direction`). Then the two objects' states need not be ones it was seen in: hot water running into a
        cup that still held a little cold water heats it, from a tank less full than any the
        demonstrations began with."""
        if self.previous is None:
            return False
        var = goal.vars[0]
        moved = (float(obs[goal.obj][var]) - float(self.previous[goal.obj][var])) * direction
        return moved > self.settings.progress * width(self.p.objects[goal.obj].variables[var])

    def drives(self, goal: Goal) -> None:
        """This step's leaf drives `goal` directly (all it needs holds): its progress is watched."""
        self.driving.add(goal.key)
        self._goal_by_key[goal.key] = goal
