"""`--method collapsed` on an interaction graph: the collapsed MDP of Sect. 4.2.1 from a store's learned models.

The state is every object's cell and every edge's activation bit I_ij; the transition is the product of
each edge's true transition (its forward model when active, the successor's passive model when not) and
Q_ij, the classifiers' probabilities of the bits' moves (`learn.fit.predict_proba`: calibrated rates of
the data, not hard labels). As for chains (Sect. 3.2.1) only the robot's own actions are explicit: an
action is the robot's next state, which the robot's own level reaches by trajectory following
(Algorithm 1 on the robot, `follow.ChainController`), however many steps that takes.

The robot's states are not an equal-width grid (a button 2 cm wide would need hundreds of cells of a
hand's workspace) but points: the states its edges in the sub-graph were demonstrated switching and
working in (the classifiers' and forward models' support), and where it went otherwise, clustered
(k-means); a robot state's cell is its nearest point. The other objects get grids (`discretize.Grid`),
and every table averages over states spread inside a cell (`discretize.cell_samples`), so an object
moving less than a cell per step still leaves it at the right rate.

Tables are cached by their models' fingerprints, the grids, the points and the noise, like the chain's
level tensors: a relearned edge recomputes alone.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ichain_cli.errors import PlanError, SpecError, did_you_mean
from ichain_cli.learn.fit import predict, predict_proba
from ichain_cli.plan.collapsed import TensorCache, noise_sd
from ichain_cli.plan.discretize import (
    Grid,
    cell_average,
    integral,
    switch_table,
    transition_tensor,
)
from ichain_cli.plan.follow import ChainController, build_levels
from ichain_cli.plan.goals import Goal, goal_from_condition, width
from ichain_cli.plan.mdp import GraphEdge, GraphMDP, solve_graph
from ichain_cli.plan.status import InteractionFilter
from ichain_cli.spec import Interaction, Pipeline, Task, parse_condition
from ichain_cli.store.manifest import Manifest, ModelEntry

CACHE_FORMAT = "ichain-graph-table/2"   # part of every cache key: bump it when a table's making changes
WITHIN = 16             # states per cell the tables average over
POINTS_PER_EDGE = 12    # robot points per robot edge of the sub-graph ...
POINTS_ELSEWHERE = 8    # ... and from everywhere else the robot went
TOL = 1e-3              # value-iteration bound: |V - V*| < TOL
MAX_BYTES = 4 << 30     # what value iteration may hold: about three (actions x joint states) arrays of float64

Obs = dict[str, dict[str, Any]]
Load = Callable[[ModelEntry], Any]
Support = Callable[[ModelEntry], np.ndarray | None]


@dataclass(frozen=True)
class PointSet:
    """The robot's states as points; a state's cell is its nearest point, distances in shares of each
    variable's range."""

    variables: tuple[str, ...]
    points: np.ndarray
    scale: np.ndarray

    @property
    def size(self) -> int:
        return len(self.points)

    @property
    def shape(self) -> tuple[int, ...]:
        return (self.size,)

    def centres(self) -> np.ndarray:
        return self.points

    def cell(self, state: np.ndarray) -> int:
        return int(np.argmin((((self.points - np.asarray(state, dtype=float)) / self.scale) ** 2).sum(axis=1)))


# --- the sub-graph ---------------------------------------------------------------------------------

def goal_objects(p: Pipeline, task: Task) -> list[str]:
    """The objects a task's goal names (its conditions and region)."""
    named = [parse_condition(text).object for text in task.goal] + list(task.region or {})
    return list(dict.fromkeys(named))


def subgraph(p: Pipeline, task_name: str, names: list[str] | None = None) -> tuple[list[str], list[Interaction]]:
    """(objects, edges) of the sub-graph a task is collapsed over: `names` (or the task's `subgraph:`), else
    the goal's objects and every object that drives them, down to the robot. Objects in order of their
    distance from the robot along the edges (the robot first: object 0 of the GraphMDP); edges between them in
    the spec's order. Edges from objects left out are taken as inactive: those objects are not moved."""
    task = p.tasks[task_name]
    chosen = names if names is not None else task.subgraph
    if chosen is None:
        chosen, todo = [], goal_objects(p, task)
        while todo:
            obj = todo.pop()
            if obj not in chosen:
                chosen.append(obj)
                todo.extend(e.from_ for e in p.interactions if e.to == obj)
    for obj in chosen:
        if obj not in p.objects:
            raise SpecError(f"unknown object '{obj}' in the sub-graph ({did_you_mean(obj, p.objects)})",
                            where=f"tasks.{task_name}.subgraph" if names is None else "--objects")
    members = set(chosen) | {p.robot}
    distance, frontier = {p.robot: 0}, [p.robot]
    while frontier:
        nxt = []
        for obj in frontier:
            for e in p.interactions:
                if e.from_ == obj and e.to in members and e.to not in distance:
                    distance[e.to] = distance[obj] + 1
                    nxt.append(e.to)
        frontier = nxt
    unreached = sorted(members - set(distance))
    if unreached:
        raise PlanError(f"no edges lead from the robot '{p.robot}' to {unreached} inside the sub-graph "
                        f"{sorted(members)}", where=f"tasks.{task_name}", hint="add the objects that drive them")
    order = sorted(members, key=lambda o: (distance[o], list(p.objects).index(o)))
    edges = [e for e in p.interactions if e.from_ in members and e.to in members and e.to != p.robot]
    return order, edges


# --- the robot's points ------------------------------------------------------------------------------

def _columns(entry: ModelEntry, prefix: str, variables: list[str], when: str) -> list[int] | None:
    names = [f"{prefix}.{v}[{when}]" for v in variables]
    return [entry.inputs.index(n) for n in names] if all(n in entry.inputs for n in names) else None


def robot_points(p: Pipeline, manifest: Manifest, support: Support, edges: list[Interaction],
                 per_edge: int = POINTS_PER_EDGE, elsewhere: int = POINTS_ELSEWHERE) -> PointSet:
    """The robot's states the sub-graph is planned over: for each robot edge, `per_edge` k-means centres of
    where it was seen switching on and off (its classifiers' support) and working (its forward model's);
    and `elsewhere` centres of every state the robot's own model was fitted on. Booleans rounded."""
    from sklearn.cluster import KMeans

    robot = p.robot
    variables = list(p.objects[robot].variables)
    scale = np.array([width(v) for v in p.objects[robot].variables.values()])
    groups: list[tuple[np.ndarray, int]] = []
    for e in edges:
        if e.from_ != robot or e.name not in manifest.edges:
            continue
        rows = []
        for role, when in (("activation", "t"), ("deactivation", "t"), ("forward", "t+1")):
            entry = manifest.edges[e.name].models.get(role)
            data = support(entry) if entry is not None else None
            cols = _columns(entry, robot, variables, when) if entry is not None else None
            if data is not None and cols is not None and len(data):
                rows.append(np.asarray(data, dtype=float)[:, cols])
        if rows:
            groups.append((np.vstack(rows), per_edge))
    own = next((x.models.get("forward") for name, x in manifest.edges.items()
                if name.startswith("command/")), None)
    data = support(own) if own is not None else None
    cols = _columns(own, robot, variables, "t") if own is not None else None
    if data is not None and cols is not None and len(data):
        groups.append((np.asarray(data, dtype=float)[:, cols], elsewhere))
    if not groups:
        raise PlanError(f"the store keeps no states of the robot '{robot}' to plan over (no model support)",
                        hint="learn the store again with ichain learn --refit")
    points = []
    for rows, k in groups:
        unique = np.unique(rows / scale, axis=0)
        k = min(k, len(unique))
        fit = KMeans(n_clusters=k, n_init=4, random_state=0).fit(unique)
        points.append(fit.cluster_centers_ * scale)
    pts = np.vstack(points)
    for i, var in enumerate(p.objects[robot].variables.values()):
        if var.type in ("bool", "int"):
            pts[:, i] = np.round(pts[:, i])
        if var.range:
            pts[:, i] = np.clip(pts[:, i], *var.range)
    return PointSet(tuple(variables), np.unique(pts, axis=0), scale)


# --- goals as per-cell costs -------------------------------------------------------------------------

def task_conditions(p: Pipeline, task: Task) -> list[Goal]:
    """The task's goal conditions and region bounds, as Goals."""
    goals = [goal_from_condition(parse_condition(text), p) for text in task.goal]
    for obj, bounds in (task.region or {}).items():
        for var, (low, high) in bounds.items():
            goals += [Goal(obj, (var,), ">=", (low,)), Goal(obj, (var,), "<=", (high,))]
    return goals


def goal_cells(goals: list[Goal], obj: str, cells: Grid | PointSet) -> np.ndarray | None:
    """Which of an object's cells lie wholly inside its goals (None: no goal names it)."""
    mine = [g for g in goals if g.obj == obj]
    if not mine:
        return None
    if isinstance(cells, PointSet):
        return np.array([all(g.holds({obj: dict(zip(cells.variables, pt))}) for g in mine) for pt in cells.points])
    inside = np.ones(cells.shape, dtype=bool)
    for g in mine:
        v = cells.variables.index(g.vars[0])
        edges = cells.edges[v]
        if integral(edges):   # a cell per value: the value is what holds or not
            centres = (edges[:-1] + edges[1:]) / 2
            ok = np.array([g.holds({obj: {g.vars[0]: x}}) for x in centres])
        elif g.op == ">=":
            ok = edges[:-1] >= g.values[0] - 1e-9
        elif g.op == "<=":
            ok = edges[1:] <= g.values[0] + 1e-9
        else:
            ok = (edges[:-1] >= g.values[0] - g.tol[0] - 1e-9) & (edges[1:] <= g.values[0] + g.tol[0] + 1e-9)
        shape = [1] * len(cells.shape)
        shape[v] = len(ok)
        inside = inside & ok.reshape(shape)
    return inside.ravel()


# --- building the GraphMDP ---------------------------------------------------------------------------

@dataclass
class GraphBuild:
    """A task's collapsed graph MDP and how it was made."""

    objects: list[str]
    edges: list[str]
    cells: list[Grid | PointSet]    # the robot's points, then one grid per object
    mdp: GraphMDP
    models: dict[str, str]          # "edge role" / "passive obj" -> sha256 of the models the tables came from
    hits: int = 0
    misses: int = 0


def joint_size(cells: list[Grid | PointSet], n_edges: int) -> int:
    return math.prod(c.size for c in cells) * 2 ** n_edges


def check_size(cells: list[Grid | PointSet], objects: list[str], n_edges: int, where: str) -> tuple[int, int]:
    """(joint states, actions); refuses, with the count and what it would take, a problem beyond MAX_BYTES."""
    joint, actions = joint_size(cells, n_edges), cells[0].size
    need = 3 * 8 * joint * actions
    if need > MAX_BYTES:
        sizes = " x ".join(f"{o} {c.size}" for o, c in zip(objects, cells))
        raise PlanError(f"the collapsed MDP has {joint:,} joint states ({sizes} x 2^{n_edges} activation bits) and "
                        f"{actions} actions: value iteration would hold about {need / 2**30:,.1f} GiB "
                        f"(at most {MAX_BYTES / 2**30:.0f} GiB)", where=where,
                        hint="coarser --bins, fewer --objects (a sub-graph), or --method sequence")
    return joint, actions


def _key(entry: ModelEntry, what: str, sources: np.ndarray, grid: Grid, noise: np.ndarray, within: int) -> str:
    payload = {"format": CACHE_FORMAT, "model": entry.sha256, "what": what, "within": within,
               "sources": hashlib.sha256(np.ascontiguousarray(sources, dtype=np.float64).tobytes()).hexdigest(),
               "shape": list(sources.shape), "grid": [grid.variables, [e.tolist() for e in grid.edges]],
               "noise": [float(x) for x in noise]}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


class _Tables:
    """Transition and switching tables from stored models, through the cache."""

    def __init__(self, p: Pipeline, load: Load, cache: TensorCache, within: int) -> None:
        self.p, self.load, self.cache, self.within = p, load, cache, within
        self.hits = self.misses = 0

    def _through(self, key: str, shape: tuple[int, ...], make: Callable[[], np.ndarray]) -> np.ndarray:
        T = self.cache.get(key, shape)
        if T is not None:
            self.hits += 1
            return T
        self.misses += 1
        T = make()
        self.cache.put(key, T)
        return T

    def _model(self, entry: ModelEntry, layout: list[str], proba: bool) -> Callable[[np.ndarray], np.ndarray]:
        missing = [n for n in entry.inputs if n not in layout]
        if missing:
            raise PlanError(f"the {entry.role} model {entry.file} reads {missing}, outside the objects it connects",
                            hint="collapse a sub-graph that holds them (--objects)")
        cols = [layout.index(n) for n in entry.inputs]
        model = self.load(entry)
        if proba:
            return lambda X: predict_proba(model, entry, X[:, cols])
        return lambda X: predict(model, entry, X[:, cols])

    def transition(self, entry: ModelEntry, src: str | None, sources: np.ndarray, dst: str, grid: Grid,
                   gate: Callable[[np.ndarray], np.ndarray] | None = None, passive: np.ndarray | None = None
                   ) -> np.ndarray:
        """T[p, j, k] of `dst` driven by `src`'s next state at `sources[p]` (passive: src None, one row); where
        `gate` (over the model's inputs) says the edge was never seen working, `passive[j]` instead."""
        names = [f"{dst}.{v}[t]" for v in grid.variables]
        if src is not None:
            names += [f"{src}.{v}[t+1]" for v in self.p.objects[src].variables]
        sd = noise_sd(entry, len(grid.variables))
        gated = "gated by support " + (entry.support.sha256 if entry.support else "none") if gate else "ungated"
        key = _key(entry, f"transition, {gated}", sources, grid, sd, self.within)
        forward = self._model(entry, names, proba=False)

        def make() -> np.ndarray:
            T = transition_tensor(forward, sources, grid, sd, self.within)
            if gate is None or passive is None:
                return T
            cols = [names.index(n) for n in entry.inputs]
            w = cell_average(lambda X: gate(X[:, cols]), sources, grid, self.within, source_first=False)[..., None]
            return w * T + (1.0 - w) * passive[None]
        return self._through(key, (len(sources), grid.size, grid.size), make)

    def switch(self, entry: ModelEntry | None, src: str, sources: np.ndarray, dst: str, grid: Grid,
               believed: InteractionFilter | None = None) -> np.ndarray:
        """P[p, j] that the classifier says switch, with `src` at `sources[p]` and `dst` in cell j (0 without one);
        0 too where the filter (`believed`, for an activation) believes no switch from `sources[p]`
        (`InteractionFilter.seen_switching`)."""
        if entry is None:
            return np.zeros((len(sources), grid.size))
        names = [f"{src}.{v}[t]" for v in self.p.objects[src].variables] + [f"{dst}.{v}[t]" for v in grid.variables]
        gated = "gated by support " + (entry.support.sha256 if entry.support else "none") if believed else "ungated"
        key = _key(entry, f"switch, {gated}", sources, grid, np.zeros(0), self.within)
        proba = self._model(entry, names, proba=True)

        def make() -> np.ndarray:
            P = switch_table(proba, sources, grid, self.within)
            if believed is None:
                return P
            cols = [names.index(n) for n in entry.inputs]
            gate = cell_average(lambda X: believed.seen_switching(f"{src}/{dst}", X[:, cols]), sources, grid)
            return P * gate   # at the cells' centres: the successor's discrete values count, its continuous ones not
        return self._through(key, (len(sources), grid.size), make)


def build_graph(p: Pipeline, task_name: str, objects: list[str], edges: list[Interaction], manifest: Manifest,
                load: Load, support: Support, cells: list[Grid | PointSet], cache: TensorCache,
                within: int = WITHIN) -> GraphBuild:
    """The GraphMDP of a sub-graph (Sect. 4.2.1) from the store: object 0 the robot on its points, moved to
    the action's point (its next state, reached by trajectory following); each other object's passive
    dynamics from its passive model (none: it keeps its state); each edge's active transition from its
    forward model and its bits' moves from its activation and deactivation classifiers (an always-active
    edge: on, and never off) — an activation only from predecessor states near those the demonstrations
    switched the edge on from (`InteractionFilter.seen_switching`: a classifier's border drawn from a dozen
    switches says "grip" 10 cm from the knob, and the policy would send the hand there), an active
    transition only from predecessor states near those the edge was seen working from (`seen_working`;
    elsewhere the successor moves passively: a knob's model fitted on a closed hand says an open hand
    turns it, and the policy would open the hand to turn it). The successor's own state is left to the
    models: a tank seen switched on and heated below 0.5 switches on and heats above it. The reward, from the task: `goal_reward` for a step that lands every object in
    a cell wholly inside its goals, `-step_cost` for any other (`GraphMDP.landing`: the goal is a
    conjunction — costs per object would make holding a button down to heat the tank cost double)."""
    task = p.tasks[task_name]
    tables = _Tables(p, load, cache, within)
    believed = InteractionFilter(p, manifest, load, support)
    index = {obj: k for k, obj in enumerate(objects)}
    goals = task_conditions(p, task)
    inside = np.ones([c.size for c in cells], dtype=bool)
    for k, (obj, c) in enumerate(zip(objects, cells)):
        mine = goal_cells(goals, obj, c)
        if mine is not None:
            shape = [1] * len(cells)
            shape[k] = c.size
            inside = inside & mine.reshape(shape)
    if not inside.any():
        raise PlanError(f"no cell lies wholly inside task {task_name}'s goal", where=f"tasks.{task_name}.bins",
                        hint="use more --bins for the goal's variables")
    landing = np.where(inside, task.goal_reward, -task.step_cost)
    A = cells[0].size
    T0 = np.zeros((A, A, A))
    T0[np.arange(A), :, np.arange(A)] = 1.0           # T0[a, s, s'] = 1 where s' = a
    T = [T0]
    R = [np.zeros((A, A, A))]
    models: dict[str, str] = {}
    for obj, grid in zip(objects[1:], cells[1:]):
        entry = manifest.passive.get(obj)
        if entry is None:
            T.append(np.eye(grid.size))
        else:
            T.append(tables.transition(entry, None, np.zeros((1, 0)), obj, grid)[0])  # type: ignore[arg-type]
            models[f"passive {obj}"] = entry.sha256
        R.append(np.zeros((grid.size, grid.size)))
    graph_edges = []
    for e in edges:
        got = manifest.edges.get(e.name)
        forward = got.models.get("forward") if got else None
        if forward is None:
            why = "; ".join(f"{r}: {w}" for r, w in got.missing.items()) if got else "not in the store"
            raise PlanError(f"the store has no forward model for edge {e.name} ({why})",
                            hint="learn it from logs that cover both objects, or leave it out (--objects)")
        src, dst = index[e.from_], index[e.to]
        sources, grid = cells[src].centres(), cells[dst]
        active = tables.transition(forward, e.from_, sources, e.to, grid,  # type: ignore[arg-type]
                                   gate=lambda X, name=e.name: believed.seen_working(name, X), passive=T[dst])
        models[f"{e.name} forward"] = forward.sha256
        if e.always_active:
            on, off = np.ones((len(sources), grid.size)), np.zeros((len(sources), grid.size))
        else:
            roles = {r: got.models.get(r) for r in ("activation", "deactivation")}  # type: ignore[union-attr]
            on = tables.switch(roles["activation"], e.from_, sources, e.to, grid, believed)  # type: ignore[arg-type]
            off = tables.switch(roles["deactivation"], e.from_, sources, e.to, grid)  # type: ignore[arg-type]
            models.update({f"{e.name} {r}": x.sha256 for r, x in roles.items() if x is not None})
        graph_edges.append(GraphEdge(src, dst, active, np.zeros(active.shape), on, off))
    mdp = GraphMDP(T=T, R=R, edges=graph_edges, landing=landing)
    return GraphBuild(objects, [e.name for e in edges], cells, mdp, models, tables.hits, tables.misses)


# --- solving -----------------------------------------------------------------------------------------

@dataclass
class GraphSolved:
    policy: np.ndarray          # int32, shaped (robot points, object cells ..., 2 per edge): the action's point
    values: np.ndarray
    sweeps: int
    residual: float
    seconds: float
    history: list[tuple[int, float, float]] = field(default_factory=list)


def solve(build: GraphBuild, gamma: float, tol: float = TOL,
          progress: Callable[[int, float, float], None] | None = None) -> GraphSolved:
    """Factored value iteration over the graph (`mdp.solve_graph`)."""
    history: list[tuple[int, float, float]] = []
    start = time.perf_counter()

    def report(k: int, bound: float) -> None:
        history.append((k, bound, time.perf_counter() - start))
        if progress is not None:
            progress(*history[-1])

    V, policy = solve_graph(build.mdp, gamma=gamma, tol=tol, progress=report)
    return GraphSolved(policy.astype(np.int32), V, history[-1][0] if history else 0,
                       history[-1][1] if history else 0.0, time.perf_counter() - start, history)


# --- execution ---------------------------------------------------------------------------------------

@dataclass
class GraphPolicy:
    """A solved collapsed graph MDP in the closed loop (execute.run): each step the robot's nearest point,
    the objects' cells and the edges' bits as the status filter estimates them (never the simulator's labels),
    the policy's point there, and the robot's command toward it (Algorithm 1 on the robot's own level).
    Done when every goal condition of the task holds."""

    p: Pipeline
    task: Task
    objects: list[str]
    edges: list[str]
    cells: list[Grid | PointSet]
    policy: np.ndarray
    controller: ChainController
    events: list[str] = field(default_factory=list)
    _last: int | None = None

    def observe(self, obs: Obs) -> None:
        pass

    def done(self, obs: Obs) -> bool:
        return all(g.holds(obs) for g in task_conditions(self.p, self.task))

    def act(self, obs: Obs, labels: dict[str, bool]) -> tuple[dict[str, Any], dict[str, np.ndarray]] | None:
        if self.done(obs):
            return None
        index = tuple(c.cell(np.array([float(obs[obj][v]) for v in c.variables]))
                      for obj, c in zip(self.objects, self.cells))
        bits = tuple(int(bool(labels.get(e, False))) for e in self.edges)
        a = int(self.policy[index + bits])
        if a != self._last:
            shown = ", ".join(f"{v}={x:.3g}" for v, x in zip(self.cells[0].variables, self.cells[0].centres()[a]))
            self.events.append(f"policy: {self.p.robot} to point {a} ({shown})")
            self._last = a
        return self.controller.command(obs, self.cells[0].centres()[a])

    def outcome(self, obs: Obs, done: bool) -> dict[str, Any]:
        return {"success": self.done(obs), "final": {obj: dict(obs[obj]) for obj in self.objects[1:]}}


def graph_policy(p: Pipeline, task_name: str, manifest: Manifest, load: Load, objects: list[str], edges: list[str],
                 cells: list[Grid | PointSet], policy: np.ndarray) -> GraphPolicy:
    robot = build_levels(p, manifest, [p.robot])
    return GraphPolicy(p, p.tasks[task_name], objects, edges, cells, policy, ChainController(p, robot, load))
