"""The search for switching states (paper Sect. 4.2.2, the activation and deactivation skills): where the
robot, or an object it moves, makes an edge's classifier switch, as the demonstrations had it."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ichain_cli.learn.fit import predict
from ichain_cli.plan.effects import EffectModels, OnModels
from ichain_cli.plan.goals import Goal, NoPlanError, Obs, width
from ichain_cli.plan.skills import _scale, find_switch, typical_switch
from ichain_cli.plan.status import StatusSettings, seen_region
from ichain_cli.store.manifest import ModelEntry


@dataclass
class SwitchSearch(OnModels):
    """Switching states found from the learned classifiers and their support."""

    models: EffectModels

    def robot_switch(self, edge: str, want: bool, classify: Callable[[np.ndarray], np.ndarray],
                     support: np.ndarray | None, obs: Obs, tried: list[np.ndarray],
                     toward: np.ndarray | None = None) -> np.ndarray | None:
        """Where the robot switches its edge on (or off): the classifier's accept region searched from here
        (find_switch) — unless the robot already stood there and nothing switched (a classifier's border
        drawn from few examples can be off), then the nearest state a demonstration switched it in, one
        not yet tried. Switching off on the way `toward` another target: the nearest state from which the
        straight way there does not pass back into the edge's region (by its activation classifier)."""
        robot, dst = self.p.robot, self.p.edges[edge].to
        s_i, s_j = self.models.state(obs, robot), self.models.state(obs, dst)
        scale = _scale(self.models.types(robot))

        def untried(x: np.ndarray) -> bool:
            return all(np.max(np.abs(x - t) / scale) > self.settings.switch_tol for t in tried)

        movable = self.models.movable(dst)
        relevant = np.array([v in movable for v in self.models.names(dst)]) if movable else None
        target = find_switch(classify, s_i, s_j, self.models.types(robot), True, support=support,
                             successor=self.models.types(dst), relevant=relevant)
        rows = support[:, :len(s_i)] if support is not None and len(support) else np.zeros((0, len(s_i)))
        # the state found for this very situation first; then the demonstrated relation between the two
        # objects (typical_switch) even where the classifier, fitted on few switches, doubts it; the
        # demonstrations' own states last
        typical = typical_switch(support, s_j, len(s_i), _scale(self.models.types(dst)), relevant=relevant) \
            if support is not None and len(support) else None
        firsts = [(c, rank) for c, rank in ((target, 0.0), (typical, 0.5)) if c is not None]
        candidates = [c for c, _ in firsts] + list(rows)
        ranks = [rank for _, rank in firsts] + [1.0] * len(rows)
        cost = [float(np.sqrt((((c - s_i) / scale) ** 2).sum())) + rank for c, rank in zip(candidates, ranks)]
        back_in = self.model_classifier(edge, "activation") if toward is not None else None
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

    def model_classifier(self, edge: str, role: str) -> Callable[[np.ndarray], np.ndarray] | None:
        entry = self.models.model(edge, role)
        return self.classifier(entry) if entry is not None else None

    def switching_model(self, edge: str, role: str, why: list[str]) -> ModelEntry:
        entry = self.models.model(edge, role)
        if entry is None:
            raise NoPlanError(f"no plan: nothing learned says when {edge} switches "
                              f"{'on' if role == 'activation' else 'off'}", file=self.p.name,
                              hint=" <- ".join(why[::-1]))
        return entry

    def classifier(self, entry: ModelEntry) -> Callable[[np.ndarray], np.ndarray]:
        model = self.models.load(entry)
        return lambda X: np.asarray(predict(model, entry, X)).reshape(len(X), -1)[:, 0] > 0.5

    def switch_goals(self, classify: Callable[[np.ndarray], np.ndarray], src: str, dst: str, obj: str,
                     movable: list[str], found: np.ndarray, obs: Obs, least: bool = True) -> list[Goal]:
        """Goals that bring `obj` to the switching state `found`: its continuous variables together (a
        pose), and each discrete one the classifier needs there (moved back to where it is now, the edge
        no longer switches) as a bound to cross (the oven's on/off: pressed until it is on) — a unit past
        the least change the classifier switches at, or with `least` off the state found."""
        names, now = self.models.names(obj), self.models.state(obs, obj)
        other = self.models.state(obs, dst if obj == src else src)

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
                              tuple(self.settings.place_tol * width(self.p.objects[obj].variables[v]) for v in smooth)))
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

    def beyond(self, obj: str, movable: list[str], found: np.ndarray, obs: Obs) -> list[Goal]:
        """A unit further than now toward `found`, for each discrete variable of `obj` that is not there yet:
        where the robot stands where the classifier says the edge switches, and it does not."""
        now = self.models.state(obs, obj)
        out = []
        for v in movable:
            k = self.models.names(obj).index(v)
            if self.p.objects[obj].variables[v].type != "float" and found[k] != now[k]:
                out.append(Goal(obj, (v,), ">=", (now[k] + 0.5,)) if found[k] > now[k]
                           else Goal(obj, (v,), "<=", (now[k] - 0.5,)))
        return out

    def switch_by_moving(self, classify: Callable[[np.ndarray], np.ndarray], support: np.ndarray | None,
                         src: str, dst: str, obj: str, movable: list[str], obs: Obs, assume: bool,
                         seen: dict[str, np.ndarray] | None = None) -> np.ndarray | None:
        """A state of `obj` (changing only its `movable` variables) that the classifier switches the edge in,
        with the other object as it is — or, with `assume` and if the robot can move the other one too,
        as the demonstrations had it when they switched the edge (the food in the oven, for the oven's
        button to act on it): find_switch with the two objects' roles swapped when the one to move is the
        successor. The support counts by `obj`'s part (a depression the demonstrations switched heating on
        with, whatever the tank held), and by what the robot places of the other one (the food's place):
        inside the span of the states the demonstrations switched the edge in, or (`seen`, per object)
        those the effect the switch is for was seen at work in."""
        other = dst if obj == src else src
        n_src = len(self.models.names(src))
        fixed = [v not in movable for v in self.models.names(obj)]
        s_obj, s_now = self.models.state(obs, obj), self.models.state(obs, other)
        n_obj = len(s_obj)
        tries = [s_now]
        other_movable = self.models.movable(other)
        if not assume and support is not None and len(support) and other_movable:
            # what the robot places of the other object counts too: it must be inside the region the
            # demonstrations switched the edge with it in, as the status filter believes it (seen_region):
            # a tree's box reaches past every demonstration, and a door shut on food held short of the
            # cavity heats nothing
            part = support[:, n_src:] if obj == src else support[:, :n_src]
            if seen is not None and other in seen:
                part = np.vstack([part, seen[other]])
            idx = [self.models.names(other).index(v) for v in other_movable]
            discrete = np.array([self.p.objects[other].variables[v].type != "float" for v in other_movable])
            lo, hi = seen_region(part[:, idx], discrete, StatusSettings().region_slack)
            if np.any(s_now[idx] < lo) or np.any(s_now[idx] > hi):
                return None
        if assume:
            if support is None or not len(support) or not other_movable:
                return None
            part = support[:, n_src:] if obj == src else support[:, :n_src]
            idx = [self.models.names(other).index(v) for v in other_movable]
            d = (((part[:, idx] - s_now[idx]) / _scale(self.models.types(other))[idx]) ** 2).sum(axis=1)
            seen = s_now.copy()
            seen[idx] = part[int(np.argmin(d)), idx]
            tries = [seen]
        for s_other in tries:
            rows = None
            if support is not None:
                mine = support[:, :n_src] if obj == src else support[:, n_src:]
                rows = np.hstack([mine, np.repeat(s_other[None, :], len(support), 0)])
            if obj == src:
                found = find_switch(classify, s_obj, s_other, self.models.types(src), True, fixed=fixed,
                                    support=rows, successor=self.models.types(dst))
            else:
                found = find_switch(lambda X: classify(np.hstack([X[:, n_obj:], X[:, :n_obj]])), s_obj, s_other,
                                    self.models.types(obj), True, fixed=fixed, support=rows,
                                    successor=self.models.types(other))
            if found is not None:
                return found
        return None
