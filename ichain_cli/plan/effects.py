"""What the learned models say a graph's edges do (paper Sect. 4.2.2, Eq. 4): the effects of each edge,
or of several at once, on their support, and the states those effects need of both objects."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ichain_cli.learn.fit import predict
from ichain_cli.plan.goals import Goal, Obs, SequencerSettings, width
from ichain_cli.plan.skills import _scale
from ichain_cli.plan.status import StatusSettings, exact_relations, largest_step
from ichain_cli.spec import Pipeline, Variable
from ichain_cli.store.manifest import Manifest, ModelEntry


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
class EffectModels:
    """A store's models read for the regression: which edge moves which variable and how, what the robot
    can set, what an effect needs. Pure: reads the store once per question and caches the answer."""

    p: Pipeline
    manifest: Manifest
    load: Callable[[ModelEntry], Any]
    support: Callable[[ModelEntry], np.ndarray | None]
    settings: SequencerSettings = field(default_factory=SequencerSettings)
    _effects: dict[tuple[str, str, float], Effect | None] = field(default_factory=dict)
    _movable: dict[str, list[str]] = field(default_factory=dict)
    _relations: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray] | None] = field(default_factory=dict)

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
            eps = 0.5 if discrete else max(2.0 * noise, self.settings.drift * width(var))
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
        floor = max(spread, 1e-3 * width(kind),
                    settings.alike * settings.step_share * largest_step(self.manifest, succ, var))
        if gains.max() <= floor:
            return None
        rows = gains > max(floor, self.settings.effect_share * gains.max())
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

    def seen_at_work(self, eff: Effect) -> dict[str, np.ndarray]:
        """Each object's states in the effect's rows (the successor's, and each parent's): where the
        demonstrations had them while it worked (the food's places while it heated)."""
        succ = self.p.edges[eff.edges[0]].to
        out = {succ: eff.rows[:, :len(self.names(succ))]}
        for parent, start in self.blocks(eff):
            out[parent] = eff.rows[:, start:start + len(self.names(parent))]
        return out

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
        share = self.settings.strong
        strong = eff.gains >= share * eff.gains.max()
        if (strong & (gains >= share * gains.max())).any() and gains.max() > 0.0:
            strong &= gains >= share * gains.max()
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
                tol = max(self.settings.span_share * (hi - lo), self.settings.need_tol * width(var),
                          0.5 if var.type in ("bool", "int") else 0.0)
                X = self._kept(eff, best, c, idle)
                kept = float(self.gain(eff, X[None, :])[0])
                if abs(idle - target) > 1e-9 and kept < self.settings.sensitive * full:
                    if var.type == "bool":
                        goal = Goal(src, (v,), "near", (target,), (0.5,), aim=target)
                    elif target > idle:
                        goal = Goal(src, (v,), ">=", (target - tol,), aim=target)
                    else:
                        goal = Goal(src, (v,), "<=", (target + tol,), aim=target)
                else:
                    # the predecessor's state at t+1 has already made its own step (a tank a sixteenth emptier)
                    margin = max(self.settings.margin * width(var), largest_step(self.manifest, src, v))
                    if v not in boxed or not (hi - lo < self.settings.span_share * eff.spread[c - n]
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
        than `margin` of the variable's range): heating was only ever seen with water in the tank.
        Variables the robot sets to switch the edge on (the cup's pose) are the activation's business."""
        succ = self.p.edges[eff.edges[0]].to
        skip = set(exempt) | set(self.movable(succ))
        out = []
        for k, (v, var) in enumerate(zip(self.names(succ), self.types(succ))):
            if v in skip:
                continue
            lo, hi = float(eff.rows[:, k].min()), float(eff.rows[:, k].max())
            margin = self.settings.margin * width(var)
            now = float(obs[succ][v])
            if now < lo - margin:
                out.append(Goal(succ, (v,), ">=", (lo - margin,)))
            elif now > hi + margin:
                out.append(Goal(succ, (v,), "<=", (hi + margin,)))
        return out

    def let_go(self, eff: Effect, active: dict[str, bool]) -> list[str]:
        """The robot's active edges to the effect's parents that the effect was seen working without: in
        most of its rows the parent is in a state its passive model keeps, with nothing acting on it (an
        oven switched on, its button out). The robot lets go of those while it waits, as the
        demonstrations did; held on, its own shake may work them again (a toggle pressed twice). A button
        that heats only while held down was seen working only pushed in, where it does not stay: kept."""
        out = []
        for e in self.p.interactions:
            if e.from_ != self.p.robot or e.to not in eff.parents or not active.get(e.name, False) \
                    or e.to not in self.manifest.passive:
                continue
            start, n = dict(self.blocks(eff))[e.to], len(self.names(e.to))
            seen = eff.rows[:, start:start + n]
            off = np.abs(self.passive_next(e.to, seen) - seen) / _scale(self.types(e.to))
            if float(np.mean(off.max(axis=1) <= self.settings.kept)) > 0.5:
                out.append(e.name)
        return out


class OnModels:
    """For the planner's parts that work on an EffectModels (`self.models`): its pipeline and settings."""

    models: EffectModels

    @property
    def p(self) -> Pipeline:
        return self.models.p

    @property
    def settings(self) -> SequencerSettings:
        return self.models.settings
