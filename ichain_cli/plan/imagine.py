"""The interaction graph run on its learned models alone: what the robot expects a command to do (for planning)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from ichain_cli.learn.fit import predict
from ichain_cli.learn.segment import robot_edge
from ichain_cli.spec import Pipeline
from ichain_cli.store.manifest import Manifest, ModelEntry

Obs = dict[str, dict[str, Any]]


class LearnedGraph:
    """One control step of the graph from the store's models, following the timing convention of
    DESIGN.md §3 (paper Sect. 3, end): each labelled edge's status for t -> t+1 comes from its activation
    (or deactivation) classifier on the two objects at t; the robot moves by its learned level-1 model;
    every other object by the forward model of its one active incoming edge (the joint model of Eq. 4
    when several are active, if one was learned), by its passive dynamics when none is, with the
    predecessors' states at t+1 — objects are updated in order of their distance from the robot."""

    def __init__(self, p: Pipeline, manifest: Manifest, load: Callable[[ModelEntry], Any]) -> None:
        self.p, self.manifest, self.load = p, manifest, load
        order, frontier = [p.robot], [p.robot]
        while frontier:
            frontier = [e.to for e in p.interactions if e.from_ in frontier and e.to not in order]
            order.extend(dict.fromkeys(frontier))
        self.order = order + [o for o in p.objects if o not in order]

    def _state(self, obs: Obs, obj: str) -> np.ndarray:
        return np.array([float(obs[obj][v]) for v in self.p.objects[obj].variables])

    def _typed(self, obj: str, x: np.ndarray) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for v, value in zip(self.p.objects[obj].variables, x):
            kind = self.p.objects[obj].variables[v].type
            out[v] = bool(value > 0.5) if kind == "bool" else int(round(float(value))) if kind == "int" else float(value)
        return out

    def _run(self, entry: ModelEntry | None, X: np.ndarray) -> np.ndarray | None:
        return None if entry is None else np.asarray(predict(self.load(entry), entry, X[None, :]))[0]

    def step(self, obs: Obs, active: dict[str, bool], command: dict[str, Any]) -> tuple[Obs, dict[str, bool]]:
        """(the next state, the edges' status that drove the step) the models predict for `command`."""
        status = {}
        for e in self.p.interactions:
            if e.always_active:
                status[e.name] = True
                continue
            entry = self.manifest.edges.get(e.name)
            role = "deactivation" if active.get(e.name, False) else "activation"
            model = entry.models.get(role) if entry else None
            X = np.concatenate([self._state(obs, e.from_), self._state(obs, e.to)])
            switch = self._run(model, X)
            flips = bool(switch is not None and float(np.ravel(switch)[0]) > 0.5)
            status[e.name] = active.get(e.name, False) != flips
        nxt: Obs = {}
        robot = self.p.robot
        level = self.manifest.edges.get(robot_edge(self.p))
        cmd = np.array([float(command[v]) for v in self.p.command])
        moved = self._run(level.models.get("forward") if level else None,
                          np.concatenate([self._state(obs, robot), cmd]))
        nxt[robot] = self._typed(robot, moved) if moved is not None else dict(obs[robot])
        for obj in self.order[1:]:
            parents = sorted(e.from_ for e in self.p.interactions if e.to == obj and status[e.name])
            now = self._state(obs, obj)
            after = {o: self._state(nxt, o) if o in nxt else self._state(obs, o) for o in parents}
            y = None
            if len(parents) == 1:
                entry = self.manifest.edges.get(f"{parents[0]}/{obj}")
                y = self._run(entry.models.get("forward") if entry else None,
                              np.concatenate([now, after[parents[0]]]))
            elif parents:
                y = self._run(self.manifest.joint.get(f"{'+'.join(parents)}/{obj}"),
                              np.concatenate([now] + [after[o] for o in parents]))
            if y is None:
                y = self._run(self.manifest.passive.get(obj), now)
            nxt[obj] = self._typed(obj, y) if y is not None else dict(obs[obj])
        return nxt, status


class ImaginedEnv(gym.Env):
    """A LearnedGraph behind the simulator protocol (DESIGN.md §5), so the same closed loop that runs the
    simulator can run the robot's expectations: planning is execution against the learned models."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, graph: LearnedGraph, start: Obs, active: dict[str, bool], rate_hz: float) -> None:
        self.graph, self.start, self.start_active, self.period = graph, start, dict(active), 1.0 / rate_hz
        self.pipeline = graph.p.name
        self._obs, self._active, self._time = start, dict(active), 0.0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[Obs, dict[str, Any]]:
        super().reset(seed=seed)
        self._obs, self._active, self._time = self.start, dict(self.start_active), 0.0
        return self._obs, {"interactions": dict(self._active), "time": self._time}

    def step(self, action: dict[str, Any]) -> tuple[Obs, float, bool, bool, dict[str, Any]]:
        self._obs, self._active = self.graph.step(self._obs, self._active, action)
        self._time += self.period
        return self._obs, 0.0, False, False, {"interactions": dict(self._active), "time": self._time}
