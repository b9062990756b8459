"""Which interactions are active, estimated step by step from observations and the learned models (paper Sect. 4, 4.2.1).

A robot has no labels at run time: whether it holds the cup or the button is pressed must come from
what it sees and what it learned. Each edge's bit I_ij is tracked as a probability, the way the
collapsed MDP of Sect. 4.2.1 moves it: from the state at t, an inactive edge switches on with its
activation classifier's probability Q_ij, an active one off with its deactivation classifier's
(`learn.fit.predict_proba`, as rates of the data, not class-balanced votes). The step that follows is
evidence: the successor's observed state at t+1 is more or less likely under the edge's forward model
than under the successor's passive dynamics, each with its learned noise (the cup followed the hand,
or stayed where it was; the tank warmed, or did not). Where the two predict alike (a cup held by a
hand standing still) the classifiers decide alone.

The estimate is the status that drove the step just observed — what a simulator's
`info["interactions"]` would report. Planning and execution never read those: only `ichain record`
(to write a demonstration's labels) and the judging of a run do.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np

from ichain_cli.learn.fit import predict, predict_proba
from ichain_cli.plan.goals import width
from ichain_cli.spec import Pipeline, Variable
from ichain_cli.store.manifest import Manifest, ModelEntry

Obs = dict[str, dict[str, Any]]
class LabelSource(Protocol):
    """Where a run's interaction status comes from, step by step: `reset` at the start, `update` after each step."""

    def reset(self, obs: Obs, info: Any) -> dict[str, bool]: ...

    def update(self, obs: Obs, info: Any) -> dict[str, bool]: ...


@dataclass(frozen=True)
class StatusSettings:
    """What the filter cannot read off the models, with the reason for each value."""

    # One step's evidence moves the log-odds of a bit at most this far (nats). The models are fitted on a
    # few demonstrations and are wrong somewhere; a single surprising step (a noise spike, a model
    # guessing outside its data) must not outweigh everything else, while two or three agreeing steps do.
    evidence_cap: float = 6.0
    # A classifier's switching probability is taken as at most this: fitted on a dozen switches, it is
    # wrong near its border — where a planner's switching target lies — far more often than its
    # cross-validated accuracy over all states says, and one step's clear evidence must outweigh it.
    switch_max: float = 0.9
    # No probability is held closer to 0 or 1 than this, so a bit believed for a long time can still
    # be overturned by a few steps of evidence.
    floor: float = 1e-4
    # The smallest observation noise assumed for an integer variable (in its units): integers are read
    # exactly, and half a unit is the resolution at which an integer model's prediction means anything.
    int_resolution: float = 0.5
    # ... and for a float one, this share of the most it moves in a step anywhere in the data (its
    # learned step limits): a model fitted to exact data has no residual noise, and its small errors
    # away from the data must not count as evidence.
    step_share: float = 0.1
    # Log-odds against an edge per step at which its forward model's inputs lie farther from every
    # transition it was seen active in than `unseen_reach` times the spacing of those transitions among
    # themselves (their 95th-percentile nearest-neighbour distance): a classifier's border drawn from a
    # dozen switches lets a cup "pour" before it is over the tank; what the edge was never seen doing
    # there it is taken not to be doing, until an effect shows otherwise.
    unseen: float = 2.0
    unseen_reach: float = 2.0
    # The collapsed MDP believes a switch, or an edge at work, only within this many spacings of a state the
    # demonstrations had (`seen_switching`, `seen_working`): unlike the filter, which weighs evidence step
    # by step, an optimal policy goes wherever a model errs in its favour — a logistic border drawn from nine
    # knob grips says the wrist at level 4's roll grips a knob at level 0 — so it is held to the spacing of
    # the demonstrations themselves.
    plan_reach: float = 1.0
    # ... in distances whose unit for each variable is its spread over those states, but never less than
    # this share of its range: switches all demonstrated within 3 mm of one pose spread 3 mm, and a pose
    # 3 mm off (a cluster's centre) would be a spread away.
    plan_resolution: float = 0.01
    # The box around the states the demonstrations switched an edge in (`seen_region`), each continuous
    # input's span widened by this share of it on either side (a dozen switches show part of where an
    # edge switches: half their spread again is what they let one say about the rest): the planner places
    # an object inside it before it switches an edge by moving the other, and the filter believes an edge
    # between two objects switched only inside it (`_switch_region`).
    region_slack: float = 0.5
    # Predictions of the edge and of the passive dynamics closer than this (in noise units, over the outputs)
    # say nothing about which drove the step. A model fitted on a few demonstrations extrapolates along
    # relations its data always kept (every demonstration's cup started full, so the tank's water was
    # one minus the cup's): off them, the two predictions part by a model error that is the same every
    # step, and counted step after step as if it were fresh noise it would outweigh any classifier.
    alike: float = 2.0
    # Beyond that band, a model's inputs can leave a relation every one of its training rows kept exactly
    # (a direction of no variance: the demonstrations' water, tank and cup together, always one full
    # cup). How the model carries on off it is a guess between equally good fits, so there a predicted
    # effect that does not show is no evidence against the edge, while an effect that shows still counts.
    # A relation is kept "exactly" where its singular value is below `exact` of the largest (of the rows
    # scaled by their spread), and left where an input is farther from it than `exact_offset` spreads:
    # both are numerical tolerances, not fitted to anything — noisy data keeps no relation this exactly.
    exact: float = 1e-6
    exact_offset: float = 1e-3


@dataclass
class _Edge:
    name: str
    succ: str
    activation: ModelEntry | None
    deactivation: ModelEntry | None
    forward: ModelEntry | None
    passive: ModelEntry | None
    outputs: list[str]            # `obj.var[t+1]` both predictions give
    sd: np.ndarray                # their noise per output
    constant: list[tuple[int, np.ndarray]] | None = None   # forward inputs constant per episode: values seen
    seen: tuple[np.ndarray, np.ndarray, float] | None = None   # forward support (scaled), its scale, spacing
    switched: tuple[np.ndarray, np.ndarray, float] | None = None   # likewise, the states it switched on from
    region: tuple[np.ndarray, np.ndarray] | None = None   # ... the box around them (`seen_region`)
    relations: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None   # exact relations of the forward support
    moves: frozenset[str] = frozenset()   # the outputs its forward model was seen to move


class InteractionFilter:
    """The interaction status of every edge, step by step, from observations only (never the simulator's
    `info["interactions"]`). `reset(obs)` starts a run; `update(obs)` takes the next observation and
    returns the status that drove the step into it. Chain edges (`always_active`) are always on; an edge
    with nothing learned about its switching keeps the status it started with."""

    def __init__(self, p: Pipeline, manifest: Manifest, load: Callable[[ModelEntry], Any],
                 support: Callable[[ModelEntry], np.ndarray | None] | None = None,
                 settings: StatusSettings | None = None) -> None:
        self.p = p
        self.load = load
        self.settings = settings or StatusSettings()
        self.edges: list[_Edge] = []
        for e in p.interactions:
            if e.always_active:
                continue
            models = manifest.edges[e.name].models if e.name in manifest.edges else {}
            forward, passive = models.get("forward"), manifest.passive.get(e.to)
            # evidence from what the edge was seen to move: on an output constant in its data (a heated tank's
            # water) its model knows only that constant, not how the output carries on
            moved = forward.step_limits or {} if forward else {}
            outputs = [o for o in forward.outputs if (passive is None or o in passive.outputs)
                       and moved.get(o.rsplit("[", 1)[0], 0.0) > 0.0] if forward else []
            edge = _Edge(e.name, e.to, models.get("activation"), models.get("deactivation"), forward, passive,
                         outputs, self._noise(manifest, e.to, outputs, forward, passive),
                         self._constant(forward, support), _spacing(forward, support),
                         _spacing(models.get("activation"), support),
                         self._switch_region(models.get("activation"), support, e.from_ != p.robot),
                         exact_relations(forward, support, self.settings.exact), frozenset(outputs))
            self.edges.append(self._separated(edge, support))
        self.belief: dict[str, float] = {}
        self._previous: Obs | None = None

    def seen_switching(self, edge: str, X: np.ndarray) -> np.ndarray:
        """Per row of an edge's activation-classifier inputs: whether the predecessor's state lies within
        `plan_reach` spacings of one the demonstrations switched the edge on from (its discrete variables in
        their span), with the successor's discrete variables as that switch had them — where the collapsed
        MDP lets the classifier switch the edge on. A border drawn from a dozen switches says "grip" 10 cm
        from the knob, or with the wrist at level 4's roll on a knob at 0, and the policy would go there. The
        successor's continuous state (a tank's temperature) is what the edge changes, left to the classifier."""
        e = next((x for x in self.edges if x.name == edge), None)
        if e is None or e.activation is None or e.switched is None:
            return np.ones(len(X), dtype=bool)
        discrete = self._discrete(e.activation)
        mine = np.array([n.startswith(edge.split("/")[0] + ".") for n in e.activation.inputs])
        return _near_columns(e.switched[0], X, mine, mine & discrete, self.settings.plan_reach,
                             exact=~mine & discrete, floor=self._resolution(e.activation))

    def seen_working(self, edge: str, X: np.ndarray) -> np.ndarray:
        """Per row of an edge's forward-model inputs: whether the predecessor's next state (its `[t+1]` inputs)
        lies within `plan_reach` spacings of one the edge was seen working with, its discrete variables in
        their span — a knob's model fitted on a closed hand turning it says nothing of an open hand at another
        roll, and the collapsed MDP moves the successor passively there. The successor's own state is not
        held to its span: the dynamics go on from states never seen (a tank seen heated to 0.5 heats on)."""
        e = next((x for x in self.edges if x.name == edge), None)
        if e is None or e.forward is None or e.seen is None:
            return np.ones(len(X), dtype=bool)
        mine = np.array([n.startswith(edge.split("/")[0] + ".") and n.endswith("[t+1]") for n in e.forward.inputs])
        return _near_columns(e.seen[0], X, mine, mine & self._discrete(e.forward), self.settings.plan_reach,
                             floor=self._resolution(e.forward))

    def _variables(self, entry: ModelEntry) -> list[Variable]:
        """The spec's variable behind each of a model's inputs (`obj.var[t]`)."""
        return [self.p.objects[n.split(".", 1)[0]].variables[n.split(".", 1)[1].rsplit("[", 1)[0]] for n in entry.inputs]

    def _resolution(self, entry: ModelEntry) -> np.ndarray:
        """`plan_resolution` of each input's range (of 1 for a boolean or an unbounded one)."""
        return self.settings.plan_resolution * np.array([width(v) for v in self._variables(entry)])

    def _discrete(self, entry: ModelEntry) -> np.ndarray:
        """Which of a model's inputs are integers or booleans."""
        return np.array([v.type in ("int", "bool") for v in self._variables(entry)])

    def _switch_region(self, entry: ModelEntry | None, support: Callable[[ModelEntry], np.ndarray | None] | None,
                       placed: bool = False) -> tuple[np.ndarray, np.ndarray] | None:
        """The box a classifier is believed in: the span of each discrete input over the states it was seen
        switching in (a knob at 0 was never seen to set food heating, however near the food's place is to
        where it did — a tree fitted to switches that all came with the knob already turned splits on the
        food alone, and a distance over every input lets one unit of knob pass); for an edge between two
        objects (`placed`: not the robot's), every input's, continuous ones widened by `region_slack`."""
        rows = support(entry) if entry is not None and support is not None else None
        if rows is None or not len(rows):
            return None
        discrete = self._discrete(entry)
        # An object the robot placed switches its edge where the demonstrations placed it, the box the
        # planner places it in (SwitchSearch.switch_by_moving): the distance test alone, over every input,
        # lets a cup let go 3 cm off every place under the spout "fill" once the tank heats toward the hot
        # full tank one demonstration dispensed from, and the water runs past it. The robot's own edges
        # keep the discrete inputs only: a box around a dozen poses is narrower than where the robot
        # switches them (a cup taken a little outside every demonstrated grasp is still taken), and the
        # distance test (`unseen_reach`) already keeps a switch near the poses demonstrated.
        if placed:
            return seen_region(rows, discrete, self.settings.region_slack)
        return (np.where(discrete, rows.min(axis=0), -np.inf).astype(float),
                np.where(discrete, rows.max(axis=0), np.inf).astype(float))

    @staticmethod
    def _constant(forward: ModelEntry | None, support: Callable[[ModelEntry], np.ndarray | None] | None
                  ) -> list[tuple[int, np.ndarray]] | None:
        names = forward.metrics.get("episode_constant_inputs") if forward is not None else None
        seen = support(forward) if names and support is not None else None
        if seen is None or not len(seen):
            return None
        return [(forward.inputs.index(n), np.unique(seen[:, forward.inputs.index(n)])) for n in names]

    def _separated(self, e: _Edge, support: Callable[[ModelEntry], np.ndarray | None] | None) -> _Edge:
        """The edge with only the outputs its forward model tells apart from the passive dynamics somewhere
        on its own data (by `alike` noise units): a cup's pose under the spout jitters with the camera
        whether or not water runs, and a model fitted to that jitter predicts it no better than the cup
        standing still — evidence from it would be noise."""
        S = support(e.forward) if e.forward is not None and support is not None and e.outputs else None
        if S is None or not len(S):
            return e
        active = predict(self.load(e.forward), e.forward, S)
        active = np.column_stack([active[:, e.forward.outputs.index(o)] for o in e.outputs])
        still = self._still(e, S)
        if still is None:
            return e
        keep = np.max(np.abs(active - still) / e.sd, axis=0) >= self.settings.alike
        return replace(e, outputs=[o for o, k in zip(e.outputs, keep) if k], sd=e.sd[keep])

    def _still(self, e: _Edge, S: np.ndarray) -> np.ndarray | None:
        """What the passive dynamics (or, without a model of them, standing still) make of each output from
        rows of the forward model's inputs; None where those rows lack what that needs."""
        names = e.forward.inputs
        if e.passive is not None:
            if any(n not in names for n in e.passive.inputs):
                return None
            still = predict(self.load(e.passive), e.passive, S[:, [names.index(n) for n in e.passive.inputs]])
            return np.column_stack([still[:, e.passive.outputs.index(o)] for o in e.outputs])
        now = [o.replace("[t+1]", "[t]") for o in e.outputs]
        return S[:, [names.index(n) for n in now]] if all(n in names for n in now) else None

    def _noise(self, manifest: Manifest, succ: str, outputs: list[str], *entries: ModelEntry | None) -> np.ndarray:
        """Per output, the larger of the two models' learned noise, at least the variable's resolution."""
        sd = np.zeros(len(outputs))
        for entry in entries:
            if entry is None or not entry.noise_covariance:
                continue
            var = np.diag(np.asarray(entry.noise_covariance, dtype=float))
            for k, name in enumerate(outputs):
                if name in entry.outputs:
                    sd[k] = max(sd[k], float(np.sqrt(max(var[entry.outputs.index(name)], 0.0))))
        for k, name in enumerate(outputs):
            var = self.p.objects[succ].variables[name.rsplit("[", 1)[0].split(".", 1)[1]]
            step = largest_step(manifest, succ, name.rsplit("[", 1)[0].split(".", 1)[1])
            floor = self.settings.int_resolution if var.type in ("int", "bool") else \
                max(self.settings.step_share * step, 1e-9)
            sd[k] = max(sd[k], floor)
        return sd

    @property
    def status(self) -> dict[str, bool]:
        out = {e.name: True for e in self.p.interactions if e.always_active}
        out.update({name: b > 0.5 for name, b in self.belief.items()})
        return out

    def reset(self, obs: Obs, info: Any = None) -> dict[str, bool]:
        """Start a run at `obs`: each edge on with its activation classifier's probability there. (`info`,
        the simulator's, is not read: the signature is LabelSource's.)"""
        self.belief = {e.name: self._clip(self._switch(e.activation, obs, e.switched, e.region))
                       if e.activation else 0.0
                       for e in self.edges}
        self._previous = obs
        return self.status

    def update(self, obs: Obs, info: Any = None) -> dict[str, bool]:
        """The status that drove the step from the previous observation to `obs` (`info` is not read)."""
        if self._previous is None:
            return self.reset(obs)
        before = self._previous
        cap = self.settings.evidence_cap
        on_now = [e for e in self.edges if self.belief[e.name] > 0.5]
        for e in self.edges:
            b = self.belief[e.name]
            # what another edge believed on moves says nothing of this one: food carried into the cavity
            # moves as the knob's model, fitted on steps the hand was putting it there, has it move
            taken = frozenset().union(*(o.moves for o in on_now if o is not e and o.succ == e.succ))
            # the activation classifier is believed where the demonstrations switched the edge on, not
            # where it extrapolates (a cup let go 4 cm from any place it was seen under the spout)
            on = self._switch(e.activation, before, e.switched, e.region)
            off = self._switch(e.deactivation, before) if e.deactivation else 0.0
            prior = self._clip(b * (1.0 - off) + (1.0 - b) * on)
            shown = self._evidence(e, before, obs, taken)
            logit = float(np.log(prior / (1.0 - prior))) + float(np.clip(shown, -cap, cap))
            self.belief[e.name] = self._clip(1.0 / (1.0 + np.exp(-logit)))
        self._previous = obs
        return self.status

    def _clip(self, b: float) -> float:
        return float(np.clip(b, self.settings.floor, 1.0 - self.settings.floor))

    def _switch(self, entry: ModelEntry | None, obs: Obs, seen: tuple[np.ndarray, np.ndarray, float] | None = None,
                region: tuple[np.ndarray, np.ndarray] | None = None) -> float:
        """The classifier's switching probability at `obs` (at most switch_max); 0 without one, or away from
        every state the demonstrations switched in (`seen`, where given), or outside the box around them
        (`region`)."""
        if entry is None:
            return 0.0
        x = _row(entry.inputs, obs, obs)
        if not _near(seen, x[0], self.settings):
            return 0.0
        if region is not None and (np.any(x[0] < region[0]) or np.any(x[0] > region[1])):
            return 0.0
        return min(float(predict_proba(self.load(entry), entry, x)[0]), self.settings.switch_max)

    def _as_seen(self, e: _Edge, X: np.ndarray) -> np.ndarray:
        """The forward model's inputs, those that were constant through every demonstration (a heated
        tank that was always full) set to the nearest value it was fitted with: it learned nothing of
        them but that value, and a polynomial evaluated elsewhere in them is a guess."""
        if e.constant is None:
            return X
        X = X.copy()
        for c, seen in e.constant:
            X[:, c] = _snap(X[:, c], seen)
        return X

    def _evidence(self, e: _Edge, before: Obs, after: Obs, taken: frozenset[str] = frozenset()) -> float:
        """log p(after | edge drove the step) - log p(after | it did not), from the successor's outputs but
        those in `taken`."""
        if taken & set(e.outputs):
            keep = [o not in taken for o in e.outputs]
            e = replace(e, outputs=[o for o, k in zip(e.outputs, keep) if k], sd=e.sd[np.array(keep, dtype=bool)])
        if e.forward is None or not e.outputs:
            return 0.0
        observed = _row(e.outputs, after, after)[0]
        raw = _row(e.forward.inputs, before, after)
        x = self._as_seen(e, raw)[0]
        active = predict(self.load(e.forward), e.forward, x[None, :])[0]
        active = np.array([active[e.forward.outputs.index(o)] for o in e.outputs], dtype=float)
        still_rows = self._still(e, raw)
        if still_rows is None:   # a forward model without its successor's own state among its inputs
            return 0.0
        still = still_rows[0]
        # an edge shows itself by what it moves: where its model has the output stay (food resting in the
        # cavity, whatever the knob), a passive model that has it drift there is wrong, not evidence
        now = _row([o.replace("[t+1]", "[t]") for o in e.outputs], before, before)[0]
        moving = np.abs(active - now) / e.sd >= self.settings.alike
        apart = float(np.sqrt(np.sum(((active - still)[moving] / e.sd[moving]) ** 2)))
        # and without the edge the successor follows its passive dynamics, or stays where it is where the
        # passive model, fitted on it at rest elsewhere, is wrong (a dish in the cavity it has drift away)
        unmoved = min(float(np.sum(((observed - still)[moving] / e.sd[moving]) ** 2)),
                      float(np.sum(((observed - now)[moving] / e.sd[moving]) ** 2)))
        shown = 0.0 if apart < self.settings.alike else \
            float(0.5 * (unmoved - np.sum(((observed - active)[moving] / e.sd[moving]) ** 2)))
        if e.relations is not None:
            mean, scale, null = e.relations
            if float(np.max(np.abs(null @ ((x - mean) / scale)))) > self.settings.exact_offset:
                shown = max(shown, 0.0)
        return shown - (0.0 if _near(e.seen, x, self.settings) else self.settings.unseen)


def largest_step(manifest: Manifest, obj: str, var: str) -> float:
    """The most any learned model of `obj`'s next state (an edge's, several edges' at once, the passive
    dynamics) moves `obj.var` in one step: its step limits."""
    models = [*(edge.models.get("forward") for edge in manifest.edges.values() if edge.to == obj),
              *(entry for key, entry in manifest.joint.items() if key.rpartition("/")[2] == obj),
              manifest.passive.get(obj)]
    return max((m.step_limits.get(f"{obj}.{var}", 0.0) for m in models if m is not None and m.step_limits),
               default=0.0)


def _near_columns(rows: np.ndarray, X: np.ndarray, cols: np.ndarray, box: np.ndarray, reach: float,
                  exact: np.ndarray | None = None, floor: np.ndarray | None = None) -> np.ndarray:
    """Per row of X: whether its `cols` lie within `reach` spacings of those of a support row (the spacing over
    distinct rows: repeated states would make it 0), the nearest such row having its `exact` columns (the
    demonstrations' own answer to which discrete state goes with a predecessor's state: a wrist at level
    2's roll grips a knob at level 2, not at 0), and its `box` columns within the span of the rows' (a value
    the support never had — an open hand where every switch came from a closed one — is unseen, however
    near the rest). Each column's unit is its spread over the rows, at least its `floor`."""
    X = np.asarray(X, dtype=float)
    exact = np.zeros(len(cols), dtype=bool) if exact is None else exact
    ok = ((X[:, box] >= rows[:, box].min(axis=0)) & (X[:, box] <= rows[:, box].max(axis=0))).all(axis=1)
    ref = np.unique(rows[:, cols], axis=0)
    if not cols.any() or len(ref) < 2:
        return ok & _matches(rows[:, exact], X[:, exact])
    spread = ref.std(axis=0)
    if floor is not None:
        spread = np.where(spread > 1e-9, np.maximum(spread, floor[cols]), spread)
    scale = np.where(spread > 1e-9, spread, np.inf)
    d = np.linalg.norm((ref[:, None, :] - ref[None, :, :]) / scale, axis=2)
    np.fill_diagonal(d, np.inf)
    limit = reach * float(np.quantile(d.min(axis=1), 0.95))
    for start in range(0, len(X), 4096):   # (chunk x support x inputs) at a time
        chunk = X[start:start + 4096]
        d = np.linalg.norm((chunk[:, None, cols] - rows[None, :, cols]) / scale, axis=2)
        nearest = d <= d.min(axis=1, keepdims=True) + 1e-9
        same = (np.abs(chunk[:, None, exact] - rows[None, :, exact]) < 1e-6).all(axis=2)
        ok[start:start + 4096] &= (d.min(axis=1) <= limit) & (nearest & same).any(axis=1)
    return ok


def _matches(rows: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Per row of X: whether it equals one of `rows` (no columns: always)."""
    if not rows.shape[1]:
        return np.ones(len(X), dtype=bool)
    return (np.abs(X[:, None, :] - rows[None, :, :]) < 1e-6).all(axis=2).any(axis=1)


def _within(seen: tuple[np.ndarray, np.ndarray, float] | None, X: np.ndarray, reach: float) -> np.ndarray:
    """Per row of X: within `reach` spacings of a row of `seen` (`_spacing`); all True without rows."""
    X = np.asarray(X, dtype=float)
    ok = np.ones(len(X), dtype=bool)
    if seen is None:
        return ok
    rows, scale, gap = seen
    for start in range(0, len(X), 4096):   # (chunk x support x inputs) at a time
        d = np.linalg.norm((X[start:start + 4096, None, :] - rows[None, :, :]) / scale, axis=2).min(axis=1)
        ok[start:start + 4096] = d <= reach * gap
    return ok


def _near(seen: tuple[np.ndarray, np.ndarray, float] | None, x: np.ndarray, settings: StatusSettings) -> bool:
    """Whether `x` lies within `unseen_reach` spacings of a row of `seen` (`_spacing`); True without rows."""
    return bool(_within(seen, np.asarray(x, dtype=float)[None, :], settings.unseen_reach)[0])


def seen_region(rows: np.ndarray, discrete: np.ndarray, slack: float) -> tuple[np.ndarray, np.ndarray]:
    """The box (low, high per column) around `rows`: a discrete column's span exactly, a continuous one's
    widened by `slack` of its span on either side, one that never varied unbounded (it says nothing)."""
    lo, hi = rows.min(axis=0).astype(float), rows.max(axis=0).astype(float)
    width = hi - lo
    lo = np.where(discrete, lo, np.where(width > 1e-12, lo - slack * width, -np.inf))
    hi = np.where(discrete, hi, np.where(width > 1e-12, hi + slack * width, np.inf))
    return lo, hi


def _spacing(entry: ModelEntry | None, support: Callable[[ModelEntry], np.ndarray | None] | None
             ) -> tuple[np.ndarray, np.ndarray, float] | None:
    """A model's support (a forward model's training inputs; a classifier's states that switched), their
    spread, and how far apart they lie (the 95th percentile of each one's distance to its nearest other)."""
    rows = support(entry) if entry is not None and support is not None else None
    if rows is None or len(rows) < 3:
        return None
    spread = rows.std(axis=0)
    scale = np.where(spread > 1e-9, spread, np.inf)   # what never varied there says nothing of distance
    d = np.linalg.norm((rows[:, None, :] - rows[None, :, :]) / scale, axis=2)
    np.fill_diagonal(d, np.inf)
    return rows, scale, float(np.quantile(d.min(axis=1), 0.95))


def exact_relations(forward: ModelEntry | None, support: Callable[[ModelEntry], np.ndarray | None] | None,
                    exact: float = StatusSettings.exact) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The linear relations the forward model's training inputs all keep exactly: (their mean, spread, and
    the directions of no variance, in spreads, one per row); None where there are none. Inputs that never
    varied are left out (given 0 weight): the episode-constant ones are snapped to what was seen anyway."""
    rows = support(forward) if forward is not None and support is not None else None
    if rows is None or len(rows) < 2:
        return None
    mean, spread = rows.mean(axis=0), rows.std(axis=0)
    varied = spread > 1e-9
    Z = (rows[:, varied] - mean[varied]) / spread[varied]
    _, sigma, vt = np.linalg.svd(Z, full_matrices=True)
    sigma = np.concatenate([sigma, np.zeros(len(vt) - len(sigma))])   # fewer rows than inputs: the rest is null
    null_dirs = vt[sigma < exact * sigma.max()]
    if not len(null_dirs):
        return None
    null = np.zeros((len(null_dirs), len(mean)))
    null[:, varied] = null_dirs
    return mean, np.where(varied, spread, 1.0), null


def _snap(values: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Each value replaced by the nearest of `seen` (a column of training inputs)."""
    return seen[np.argmin(np.abs(seen[:, None] - values[None, :]), axis=0)]


def _row(names: list[str], before: Obs, after: Obs) -> np.ndarray:
    """One model row of `obj.var[t]` values (from `before`) and `obj.var[t+1]` values (from `after`)."""
    out = []
    for name in names:
        base, when = name.rsplit("[", 1)
        obj, var = base.split(".", 1)
        out.append(float((after if when == "t+1]" else before)[obj][var]))
    return np.array([out])
