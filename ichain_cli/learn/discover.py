"""The interaction graph discovered from unlabelled demonstrations: which object drives which, chain link or switch.

The paper supplies the graph a priori and names that as its main limitation (Sect. 7: "it would still be
preferable for the robot to autonomously discover the interaction graph structure", pointing to structure
discovery in Bayesian networks). The method, measured on `bench/bench_discover.py`'s random graphs:

1. **The model form of an edge** (Sect. 3.1, Eq. 1): j's change s_j(t+1) - s_j(t) from s_j(t) and the
   parents' s_i(t+1). Each object j other than the robot (driven by its command) is the target of a
   regression with a flexible learner (a ridge line and extremely randomised trees on its residuals, many
   outputs at once, targets scaled by their spread); its error is held out by whole demonstrations, so a
   coupling must hold in logs the learner did not see (a person's habit on one track is not a law); the
   folds are dealt over the demonstrations sorted by what moved in them, so that two showings of one
   skill (the only two presses of a button) fall in different folds.
2. **A candidate** i -> j: adding s_i(t+1) to j's passive regressors lowers the held-out error of some
   variable of j by at least `min_gain` of that variable's variance (its *score*).
3. **Explained by the others** (a conditional-dependence test), per variable of j: backward elimination
   over j's candidates drops, while some removal costs under `min_beyond` of the variance (under
   `min_gain` for the last one left), one the others explain — hand -> car goes when the joystick explains
   the car as well without it. Of several such, first one farther from the robot than j (j's own effects
   mirror it), farthest first; then the one whose removal costs least (plain backward elimination: of a
   hand and the joystick it moves, the one that explains the car worse). Depths are first guessed from how well the robot's own
   state explains each object, then taken from the graph found, until they settle. Per variable, because
   a parent may drive some of j's variables and only stand in for another's effect on the rest (the hand
   carries the food, and where it reaches says the door is open, but the door stops the heat). Between two
   objects that drive each other each one's next state mirrors the other's change (the tank's loss is the
   cup's gain): a parent that only the partner explained away is restored (`_unmirror`).
4. **Outward from the robot**: an edge i -> j is kept only where the robot reaches i through kept edges
   without passing through j; one that points back inward is dropped and j re-examined without i
   (co-variation alone cannot give a direction: in the car game's human driving the joystick follows the
   car as much as it drives it, through the person; in the water dispenser the cup pours into the tank
   and the tank fills the cup, each reached from the hand on its own).
5. **Chain link or switch**: on the larger half of i's moves (beyond `moved` of its range, in the
   variables of i whose moves go with j's changes), whether j changed in a way only i explains
   (`_classify`); an edge is always active where j has no other parent, responds on at least `always` of
   them and is silent in no demonstration where i moved; else it switches.
   Where it switches, labels come from the perturbed passive dynamics `learn.suggest` weighs.

Pure: episodes in, a `Discovery` out; `cli/discover.py` reads logs and writes the spec and sidecars.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from sklearn.ensemble import ExtraTreesRegressor
from sklearn.linear_model import Ridge
from sklearn.model_selection import KFold

from ichain_cli.logs.frames import Episode
from ichain_cli.spec import Interaction, Pipeline


CHAIN_LINK_ESTIMATOR = {"forward": ["polynomial", "mlp"], "inverse_method": "numeric", "inverse_noise": "expected"}


@dataclass(frozen=True)
class Settings:
    """Knobs of `discover`; the defaults are the documented method."""

    min_gain: float = 0.05      # a candidate explains this share of some variable's variance, held out
    min_beyond: float = 0.075   # ... and a parent this share beyond the target's other parents
    always: float = 0.5         # share of the parent's moving steps at which the target responds: a chain link
    silent: float = 0.1         # ... and in no demonstration responds to fewer than this share of them
    moved: float = 0.01         # a variable changed when it moved by this share of its range
    responds: float = 0.1       # ... and the target responded where it changed by this share of its
                                #     spread beyond what its other parents explain
    min_rows: int = 20          # transitions needed to test a pair
    min_moves: int = 10         # moves of a parent in a demonstration that speak for it
    trees: int = 30
    min_leaf: int = 2
    folds: int = 8              # folds, of whole demonstrations
    seed: int = 0


@dataclass
class Evidence:
    """What the data say about one ordered pair, kept or not."""

    source: str
    target: str
    score: float                    # marginal: held-out share of some variable of the target's variance explained
    variables: list[str]            # the target's variables it explains (by at least min_gain, marginally)
    steps: int                      # transitions with both objects logged
    kept: bool = False
    conditional: float | None = None    # share it explains beyond the target's other parents (kept edges)
    support: int = 0                # steps at which the target responds to it
    active_share: float | None = None   # of the steps the source moved, the share with a response
    always_active: bool | None = None
    reason: str = ""

    @property
    def name(self) -> str:
        return f"{self.source}/{self.target}"

    def as_json(self) -> dict[str, object]:
        return {"from": self.source, "to": self.target, "always_active": self.always_active,
                "score": round(self.score, 4), "conditional": None if self.conditional is None
                else round(self.conditional, 4), "variables": self.variables, "steps": self.steps,
                "support": self.support, "active_share": None if self.active_share is None
                else round(self.active_share, 4), "reason": self.reason}


@dataclass
class Discovery:
    pipeline: str
    robot: str
    edges: list[Evidence] = field(default_factory=list)
    rejected: list[Evidence] = field(default_factory=list)

    def interactions(self) -> list[Interaction]:
        """The discovered edges as a spec's `interactions:`. A chain link is learned from every step its objects
        are logged, and what drives it is only known to bend (the discovery's learner is non-linear): its
        forward model is the one cross-validation prefers of a polynomial and a ReLU network, inverted
        numerically with the least expected error under the level below's execution noise."""
        return [Interaction.model_validate({
            "from": e.source, "to": e.target, "always_active": bool(e.always_active),
            **({"estimator": CHAIN_LINK_ESTIMATOR} if e.always_active else {}),
            "description": f"discovered: explains {', '.join(e.variables)} (held-out share {e.score:.3f}; "
                           f"{'responds at ' + format(e.active_share, '.0%') + ' of its moves' if e.active_share is not None else 'no moves seen'})"})
            for e in self.edges]

    def as_json(self) -> dict[str, object]:
        return {"pipeline": self.pipeline, "edges": [e.as_json() for e in self.edges],
                "rejected": [e.as_json() for e in self.rejected]}


@dataclass
class _Target:
    """One target object's transitions over every episode that logs it, with its possible parents."""

    name: str
    change: np.ndarray                  # (n, d) s_j(t+1) - s_j(t), scaled by its spread
    own: np.ndarray                     # (n, d) s_j(t)
    group: np.ndarray                   # (n,) episode index
    signature: np.ndarray               # (episodes, objects) share of each episode's steps each object moved
    parents: dict[str, np.ndarray]      # object -> (n, d_i) s_i(t+1), NaN where that episode lacks it
    move: dict[str, np.ndarray]         # object -> (n, d_i) how far each variable of s_i moved, as a share of
                                        # its range (NaN: not logged)
    live: np.ndarray                    # (d,) outputs that vary at all


# (target, parents, the objects whose logged rows count) -> (held-out error per variable, predictions)
Fit = Callable[["_Target", frozenset[str], frozenset[str]], tuple[np.ndarray, np.ndarray]]


def every_pair(p: Pipeline) -> Pipeline:
    """`p` with an edge, none always active, for every ordered pair of distinct objects: the spec to read
    logs for `discover` with, which reads whatever edges their label topics or sidecars name (and uses none)."""
    objects = list(p.objects)
    return p.model_copy(update={"interactions": [Interaction.model_validate({"from": a, "to": b})
                                                 for a in objects for b in objects if a != b]})


def discover(p: Pipeline, episodes: Sequence[Episode], settings: Settings = Settings()) -> Discovery:
    """The interaction graph of `p`'s objects from `episodes`' states (their labels and `p.interactions` are
    never read), by the method of the module docstring."""
    result = Discovery(p.name, p.robot)
    signature = _signatures(p, episodes, settings)
    targets = {j: _target(p, j, episodes, signature, settings) for j in p.objects if j != p.robot}
    evidence: dict[tuple[str, str], Evidence] = {}
    cache: dict[tuple[str, frozenset[str], frozenset[str]], tuple[np.ndarray, np.ndarray]] = {}

    def fit(t: _Target, parents: frozenset[str], rows_of: frozenset[str]) -> tuple[np.ndarray, np.ndarray]:
        key = (t.name, parents, rows_of)
        if key not in cache:
            cache[key] = _held_out(t, parents, _rows(t, rows_of), settings)
        return cache[key]

    for j, t in targets.items():
        for i in p.objects:
            if i == j:
                continue
            rows = _rows(t, frozenset({i}))
            ev = Evidence(i, j, 0.0, [], int(rows.sum()))
            evidence[i, j] = ev
            if ev.steps < settings.min_rows:
                ev.reason = f"logged together on {ev.steps} steps (at least {settings.min_rows} to test)"
                continue
            base, _ = fit(t, frozenset(), frozenset({i}))
            with_i, _ = fit(t, frozenset({i}), frozenset({i}))
            gains = np.where(t.live, base - with_i, 0.0)
            ev.score = float(gains.max())
            ev.variables = [v for v, g in zip(p.objects[j].variables, gains) if g >= settings.min_gain]
            if ev.score < settings.min_gain:
                ev.reason = (f"explains at most {ev.score:.3f} of a variance of {j} beyond its own dynamics "
                             f"(at least {settings.min_gain:g})")

    # a first guess at each object's place in the graph: the better the robot's own state explains it, the
    # nearer the robot (noise and bends add up down a chain); then each graph found gives the next guess
    by_robot = sorted((o for o in targets), key=lambda o: -evidence[p.robot, o].score)
    depth = {p.robot: 0, **{o: 1 + k for k, o in enumerate(by_robot)}}
    for _ in range(len(p.objects)):
        excluded: dict[str, set[str]] = {j: set() for j in targets}
        while True:
            for ev in evidence.values():
                if ev.score >= settings.min_gain and ev.steps >= settings.min_rows:
                    ev.reason, ev.conditional = "", None
            explains = {j: _eliminate(targets[j], [i for i in p.objects if i != j and not evidence[i, j].reason
                                                    and i not in excluded[j]], evidence, fit, depth, settings)
                        for j in targets}
            for j, i in ((j, i) for j in targets for i in excluded[j]):
                evidence[i, j].reason = f"points inward: {p.robot} reaches {i} only through {j}, or not at all"
            parents = {j: sorted(e) for j, e in explains.items()}
            inward = [(i, j) for j, ps in parents.items() for i in ps if i not in _reachable(p.robot, parents, j)]
            if not inward:
                break
            # one at a time, the weakest first: of two objects that explain each other (neither reached but
            # through the other) one is the cause
            i, j = min(inward, key=lambda e: (evidence[e].conditional or 0.0, e))
            excluded[j].add(i)
        found = _depths(p.robot, parents, list(p.objects))
        if found == depth:
            break
        depth = found
    _unmirror(p, targets, parents, explains, evidence, excluded, depth, fit, settings)
    _prune(targets, parents, explains, evidence, fit, settings)
    for j, ps in parents.items():
        names = list(p.objects[j].variables)
        for i in ps:
            ev = evidence[i, j]
            ev.kept, ev.reason = True, ""
            ev.variables = [names[v] for v in explains[j][i]]
            _classify(targets[j], i, ps, explains[j][i], ev, fit, settings)
    order = list(p.objects)
    ranked = sorted(evidence.values(), key=lambda e: (order.index(e.source), order.index(e.target)))
    result.edges = [e for e in ranked if e.kept]
    result.rejected = [e for e in ranked if not e.kept]
    return result


# -- data --------------------------------------------------------------------------------------

def _width(p: Pipeline, obj: str, values: np.ndarray) -> np.ndarray:
    """Each variable's range, or its observed span where the spec gives none (1 where it never moves)."""
    out = []
    for k, var in enumerate(p.objects[obj].variables.values()):
        if var.range is not None and var.range[1] > var.range[0]:
            out.append(float(var.range[1] - var.range[0]))
        else:
            span = float(np.ptp(values[:, k])) if len(values) else 0.0
            out.append(span if span > 0 else 1.0)
    return np.array(out)


def _target(p: Pipeline, j: str, episodes: Sequence[Episode], signature: np.ndarray, st: Settings) -> _Target:
    own, change, group = [], [], []
    parents: dict[str, list[np.ndarray]] = {i: [] for i in p.objects if i != j}
    for g, ep in enumerate(episodes):
        if j not in ep.objects or ep.n_transitions < 1:
            continue
        s = ep.frame[p.columns(j)].to_numpy(dtype=np.float64)
        own.append(s[:-1])
        change.append(s[1:] - s[:-1])
        group.append(np.full(len(s) - 1, g))
        for i in parents:
            if i in ep.objects:
                parents[i].append(ep.frame[p.columns(i)].to_numpy(dtype=np.float64))
            else:
                parents[i].append(np.full((len(s), len(p.objects[i].variables)), np.nan))
    d = len(p.objects[j].variables)
    if not own:
        none = {i: np.zeros((0, len(p.objects[i].variables))) for i in parents}
        return _Target(j, np.zeros((0, d)), np.zeros((0, d)), np.zeros(0, dtype=int), signature, none, dict(none),
                       np.zeros(d, dtype=bool))
    dx = np.concatenate(change)
    spread = dx.std(axis=0)
    live = spread > 0
    scaled = dx / np.where(live, spread, 1.0)
    full: dict[str, np.ndarray] = {}
    move: dict[str, np.ndarray] = {}
    for i, blocks in parents.items():
        nxt = np.concatenate([b[1:] for b in blocks])
        prev = np.concatenate([b[:-1] for b in blocks])
        full[i] = nxt
        width = _width(p, i, nxt[~np.isnan(nxt).any(axis=1)])
        move[i] = np.abs(nxt - prev) / width
    return _Target(j, scaled, np.concatenate(own), np.concatenate(group), signature, full, move, live)


def _signatures(p: Pipeline, episodes: Sequence[Episode], st: Settings) -> np.ndarray:
    """(episodes, 2 x objects): which objects moved in each episode (on at least 5 % of its steps), then on
    what share of its steps: demonstrations of one skill sort next to each other."""
    out = np.zeros((len(episodes), 2 * len(p.objects)))
    for g, ep in enumerate(episodes):
        for k, o in enumerate(p.objects):
            if o in ep.objects and ep.n_transitions:
                s = ep.frame[p.columns(o)].to_numpy(dtype=np.float64)
                share = float(((np.abs(np.diff(s, axis=0)) / _width(p, o, s)).max(axis=1) > st.moved).mean())
                out[g, k], out[g, len(p.objects) + k] = float(share >= 0.05), share
    return out


def _rows(t: _Target, objects: frozenset[str]) -> np.ndarray:
    """The transitions at which every one of `objects` is logged with the target."""
    rows = np.ones(len(t.change), dtype=bool)
    for i in objects:
        rows &= ~np.isnan(t.parents[i]).any(axis=1)
    return rows


def _held_out(t: _Target, parents: frozenset[str], rows: np.ndarray, st: Settings) -> tuple[np.ndarray, np.ndarray]:
    """(per output: held-out mean squared error as a share of its variance, the (n_rows, d) held-out
    predictions) of j's change from s_j(t) and the parents' s_i(t+1), folds by episode."""
    X = np.hstack([t.own[rows]] + [t.parents[i][rows] for i in sorted(parents)])
    Y = t.change[rows]
    groups = t.group[rows]
    present = np.unique(groups)
    if len(present) >= 3:
        # whole demonstrations out, dealt round-robin in the order of what moved in them: two showings of
        # one skill (the only two presses of a button) fall in different folds, so each is predicted from
        # a model that saw the other
        order = present[np.lexsort(t.signature[present].T[::-1])]
        fold_of = {int(g): k % min(st.folds, len(present)) for k, g in enumerate(order)}
        fold = np.array([fold_of[int(g)] for g in groups])
        splits = [(np.flatnonzero(fold != f), np.flatnonzero(fold == f)) for f in np.unique(fold)]
    else:
        splits = list(KFold(n_splits=min(st.folds, len(X)), shuffle=True, random_state=st.seed).split(X))
    pred = np.zeros_like(Y)
    for train, test in splits:
        pred[test] = _fit_predict(X[train], Y[train], X[test], st)
    var = np.maximum(Y.var(axis=0), 1e-12)
    return np.mean((Y - pred) ** 2, axis=0) / var, pred


def _fit_predict(X: np.ndarray, Y: np.ndarray, X_new: np.ndarray, st: Settings) -> np.ndarray:
    """A ridge line, then extremely randomised trees on what it leaves: trees alone fit a change that is linear
    in the inputs (a stick that reads where the hand is: its change is the hand's reading less its own last
    one) in steps, the line alone no switch or saturation."""
    scale = X.std(axis=0)
    scale[scale == 0] = 1.0
    centre = X.mean(axis=0)
    line = Ridge(alpha=1.0).fit((X - centre) / scale, Y)
    rest = Y - line.predict((X - centre) / scale).reshape(Y.shape)
    trees = ExtraTreesRegressor(n_estimators=st.trees, min_samples_leaf=st.min_leaf, random_state=st.seed)
    trees.fit(X, rest if rest.shape[1] > 1 else rest[:, 0])
    return (line.predict((X_new - centre) / scale).reshape(len(X_new), -1)
            + trees.predict(X_new).reshape(len(X_new), -1))


def _eliminate(t: _Target, candidates: list[str], evidence: dict[tuple[str, str], Evidence], fit: Fit,
               depth: dict[str, int], st: Settings) -> dict[str, list[int]]:
    """Backward elimination over j's candidate parents, per variable of j (step 3 of the method): {parent:
    the variables it is kept for}. Per variable, because a parent may drive some of j's variables and only
    stand in for others' true causes (the hand carries the food, and where it reaches says the door is open,
    but the door is what stops the heating)."""
    kept: dict[str, list[int]] = {}
    for group in _co_observed(t, candidates, st):
        rows_of = frozenset(group)
        for v in np.flatnonzero(t.live):
            current = set(group)
            while current:
                err, _ = fit(t, frozenset(current), rows_of)
                cost = {i: float(fit(t, frozenset(current - {i}), rows_of)[0][v] - err[v]) for i in current}
                # of those the others explain, one farther from the robot than j goes first (j's own effects
                # mirror it), the farthest first; then the one whose removal costs least (a rule that took
                # the one nearest the robot instead lost a hand's own switches to objects it also moves:
                # dev family recall 0.76, against 0.81) (beyond the others, `min_beyond` of the variance; alone,
                # as much as a candidate needs)
                need = st.min_beyond if len(current) > 1 else st.min_gain
                weakest = min(sorted(current), key=lambda i: (cost[i] >= need, depth[i] <= depth[t.name],
                                                              -depth[i] if depth[i] > depth[t.name] else 0,
                                                              cost[i]))
                if cost[weakest] >= need:
                    for i in current:
                        ev = evidence[i, t.name]
                        ev.conditional = max(ev.conditional or 0.0, cost[i])
                        kept.setdefault(i, []).append(int(v))
                    break
                current.remove(weakest)
        for i in group:
            if i not in kept:
                evidence[i, t.name].reason = (f"explained by {', '.join(sorted(set(group) - {i})) or 'its own dynamics'}"
                                              f" on every variable of {t.name}")
    return kept


def _depths(robot: str, parents: dict[str, list[str]], objects: list[str]) -> dict[str, int]:
    """Each object's number of edges from the robot (those it does not reach: one more than any reached)."""
    depth = {robot: 0}
    frontier = [robot]
    while frontier:
        nxt = []
        for src in frontier:
            for j, ps in parents.items():
                if src in ps and j not in depth:
                    depth[j] = depth[src] + 1
                    nxt.append(j)
        frontier = nxt
    far = max(depth.values()) + 1
    return {o: depth.get(o, far) for o in objects}


def _unmirror(p: Pipeline, targets: dict[str, _Target], parents: dict[str, list[str]],
              explains: dict[str, dict[str, list[int]]], evidence: dict[tuple[str, str], Evidence],
              excluded: dict[str, set[str]], depth: dict[str, int], fit: Fit, st: Settings) -> None:
    """Between two objects that drive each other (a cup pouring into a tank that fills it), each one's state
    at t+1 mirrors the other's change: the tank's loss is the cup's gain. A parent i of j that only j's
    partner k explained away is kept where it explains j without k, unless it drives k from nearer the
    robot (without the cup the hand, which tilts it, would explain the tank's gain too)."""
    for j, t in sorted(targets.items(), key=lambda jt: -depth[jt[0]]):
        for k in [k for k in parents[j] if j in parents.get(k, [])]:
            for i in sorted(p.objects, key=lambda o: -depth[o]):
                ev = evidence.get((i, j))
                if (ev is None or i in (j, k) or i in parents[j] or i in excluded[j]
                        or (i in parents.get(k, []) and depth[i] < depth[k])
                        or ev.score < st.min_gain or ev.steps < st.min_rows
                        or i not in _reachable(p.robot, parents, j)):
                    continue
                others = [o for o in parents[j] if o != k]
                group = next((g for g in _co_observed(t, [i] + others, st) if i in g), [i])
                rows_of = frozenset(group)
                err, _ = fit(t, frozenset(group), rows_of)
                without, _ = fit(t, frozenset(group) - {i}, rows_of)
                cost = np.where(t.live, without - err, 0.0)
                keep = [int(v) for v in np.flatnonzero(cost >= st.min_beyond)]
                if keep:
                    parents[j] = sorted(parents[j] + [i])
                    explains[j][i] = keep
                    ev.conditional = float(cost.max())


def _prune(targets: dict[str, _Target], parents: dict[str, list[str]], explains: dict[str, dict[str, list[int]]],
           evidence: dict[tuple[str, str], Evidence], fit: Fit, st: Settings) -> None:
    """The sparsest graph: an edge i -> j goes where i reaches another parent k of j through kept edges and
    j's other parents explain each of the variables i was kept for as well (within `min_beyond`) — i still
    drives j, through k (hand -> car through the joystick; the dispense button warms the cup through the
    tank that fills it with hot water). The smallest loss first, then again. "As well" is the best held-out
    error of any subset of j's parents, with i against without: a flexible learner given one more input it
    cannot use can do worse, so comparing the two full sets would call i needed for what an extra input
    cost. Elimination judged each variable from its own order of removals, so it may keep a parent for a
    variable that a parent kept for others explains too. A parent that reaches no other parent of j is
    left: nothing else carries its effect."""
    for j, t in targets.items():
        while len(parents[j]) > 1:
            group = next((g for g in _co_observed(t, parents[j], st) if len(g) == len(parents[j])), None)
            if group is None:
                break
            mediated = [i for i in group if (set(parents[j]) - {i}) & _reachable(i, parents, j)]
            if not mediated:
                break
            rows_of = frozenset(group)
            errors = {frozenset(s): fit(t, frozenset(s), rows_of)[0]
                      for k in range(len(group) + 1) for s in itertools.combinations(sorted(group), k)}
            best = np.min(np.stack(list(errors.values())), axis=0)
            loss = {i: float(max(np.min(np.stack([e for s, e in errors.items() if i not in s]), axis=0)[v] - best[v]
                                 for v in explains[j][i])) for i in mediated}
            i = min(sorted(loss), key=lambda o: loss[o])
            if loss[i] >= st.min_beyond:
                break
            parents[j].remove(i)
            freed = explains[j].pop(i)
            # a freed variable goes to the parents of the best subset without i
            for v in freed:
                subset = min((s for s in errors if i not in s), key=lambda s: (errors[s][v], len(s), sorted(s)))
                for k in subset:
                    if v not in explains[j][k]:
                        explains[j][k] = sorted(explains[j][k] + [v])
            evidence[i, j].reason = (f"explained as well by {', '.join(parents[j])}, which {i} drives: "
                                     f"{i} reaches {j} through them")
            evidence[i, j].conditional = loss[i]


def _co_observed(t: _Target, candidates: list[str], st: Settings) -> list[list[str]]:
    """The candidates in groups logged together with the target on enough steps (logs that hold only some
    of the objects: the car game's self-play and human driving never log all three)."""
    groups: list[list[str]] = []
    for i in candidates:
        for g in groups:
            if _rows(t, frozenset(g + [i])).sum() >= st.min_rows:
                g.append(i)
                break
        else:
            groups.append([i])
    return groups


def _reachable(robot: str, parents: dict[str, list[str]], avoiding: str) -> set[str]:
    """The objects the robot reaches through the edges `parents` holds without passing through `avoiding`."""
    reached, frontier = {robot}, [robot]
    while frontier:
        src = frontier.pop()
        for j, ps in parents.items():
            if src in ps and j not in reached and j != avoiding:
                reached.add(j)
                frontier.append(j)
    return reached


def _classify(t: _Target, i: str, parents: list[str], variables: list[int], ev: Evidence, fit: Fit, st: Settings
              ) -> None:
    """Chain link or switch (step 5). A step *responds* to i where j's variables that i explains changed in a
    way the held-out model without i misses by `responds` of their spread and the model with i halves that
    miss. A chain link is j's one parent, j responds on at least `always` of the steps i moved, and no
    demonstration where i moved is silent (j responding to under `silent` of its moves): a switch shows
    whole demonstrations of i moving alone (the hand pressing a button with the cup on the table), and
    a target with several parents is driven by each in turn. Not every move of a chain link's source
    shows: a car driven by the stick does not change its course when the stick moves within its dead
    zone."""
    group = next((g for g in _co_observed(t, parents, st) if i in g), [i])
    rows_of = frozenset(group)
    rows = _rows(t, rows_of)
    _, with_i = fit(t, frozenset(group), rows_of)
    _, without = fit(t, frozenset(group) - {i}, rows_of)
    Y = t.change[rows][:, variables]
    miss_without = ((Y - without[:, variables]) ** 2).max(axis=1)
    miss_with = ((Y - with_i[:, variables]) ** 2).max(axis=1)
    respond = (miss_without >= st.responds ** 2) & (miss_with <= 0.5 * miss_without)
    # i's variables that matter to j: those whose moves go with j's changes that only i explains (the stick
    # reads the hand's left-right axis alone: its moves up and down are no test of the link)
    steps = t.move[i][rows]
    unexplained = np.abs(Y - without[:, variables])
    relevance = np.array([max(_correlation(steps[:, k], unexplained[:, v]) for v in range(Y.shape[1]))
                          for k in range(steps.shape[1])])
    relevant = relevance >= 0.5 * relevance.max() if relevance.size and relevance.max() > 0 else np.ones(steps.shape[1], bool)
    move = steps[:, relevant].max(axis=1) if steps.shape[1] else np.zeros(len(steps))
    moving = move > st.moved
    # the larger half of i's moves: a small move of a chain link's source moves its target within the noise
    moving &= move >= (np.median(move[moving]) if moving.any() else 0.0)
    ev.support = int(respond.sum())
    if not moving.any():
        ev.active_share, ev.always_active = None, False
        return
    ev.active_share = float(respond[moving].mean())
    groups = t.group[rows]
    per_episode = [float(respond[moving & (groups == g)].mean()) for g in np.unique(groups[moving])
                   if (moving & (groups == g)).sum() >= st.min_moves]
    ev.always_active = (len(parents) == 1 and ev.active_share >= st.always
                        and all(share >= st.silent for share in per_episode))


def _correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation of two series, 0 where either is constant."""
    if a.std() == 0 or b.std() == 0:
        return 0.0
    return float(np.corrcoef(a, b)[0, 1])


__all__ = ["Discovery", "Evidence", "Settings", "discover", "every_pair"]
