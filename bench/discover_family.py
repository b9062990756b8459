"""Random interaction graphs with known answers, for `ichain discover` (issue #21): `draw(seed)` -> a Graph.

Each graph: a robot `hand` (2 variables, babbling under its command) and 2-5 objects of 1-2 variables, in
[-1, 1]. Half the graphs are **chains** (each object driven by the one before, always active: the car
game's shape); half are **graphs** (each object driven by one or two earlier objects, edges that switch,
a single-parent edge always active with probability 0.3: the dispenser's shape). Couplings, drawn per edge:

- `reads`: j's state is a function of i's, j(t+1) = g(i(t+1)) (a joystick reads where the hand holds it);
- `velocity`: j(t+1) = j(t) + c g(i(t+1)) (a car driven by the stick);
- `carry` (switching, `near` only): while i is within reach, j's first variable is where i's is (a
  grasped cup).

g is linear (a random matrix) or not (saturating tanh, or a dead zone around 0; `reads` never linear:
a chain of copies is every object's function of every other, which no observation orients). A switching edge is active
where i's first variable is beyond a threshold (a button pressed in: `press`, only into targets with
another parent: into a target nothing else drives it is a chain link with a dead zone, which no data tell
apart) or where i is within 0.3 of j (`near`, on the first variable). Passive dynamics: a slow decay toward 0 or none; Gaussian noise on every
variable (0.005-0.03). Demonstrations: scripted babbling of the hand (a random walk with pauses), 60 steps each.

The simulators know the edges; nothing in ichain_cli does: bench_discover.py hands `discover` the
episodes and the pipeline without interactions and scores the answer.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ichain_cli.logs.frames import Episode
from ichain_cli.spec import Pipeline, pipeline_from_dict

STEPS = 60
PERIOD_NS = 1_000_000_000


@dataclass
class Edge:
    source: str
    target: str
    always_active: bool
    coupling: str               # reads | velocity | carry
    gate: str | None            # press | near | None (always active)
    threshold: float
    matrix: np.ndarray          # (d_j, d_i) of g
    shape: str                  # linear | tanh | deadzone
    gain: float


@dataclass
class Graph:
    seed: int
    kind: str                   # chain | graph
    dims: dict[str, int]
    edges: list[Edge]
    decay: dict[str, float]
    noise: dict[str, float]
    episodes: list[Episode] = field(default_factory=list)

    @property
    def truth(self) -> dict[tuple[str, str], bool]:
        return {(e.source, e.target): e.always_active for e in self.edges}

    def pipeline(self) -> Pipeline:
        objects = {o: {"variables": {f"v{k}": {"type": "float", "range": [-1.5, 1.5]} for k in range(d)}}
                   for o, d in self.dims.items()}
        return pipeline_from_dict({
            "name": f"family_{self.seed}", "rate_hz": 1, "robot": "hand", "objects": objects,
            "command": {f"v{k}": {"type": "float", "range": [-1.5, 1.5]} for k in range(self.dims["hand"])}})


def _g(e: Edge, x: np.ndarray) -> np.ndarray:
    if e.shape == "tanh":
        x = np.tanh(2.0 * x)
    elif e.shape == "deadzone":
        x = np.sign(x) * np.maximum(np.abs(x) - 0.15, 0.0)
    return e.matrix @ x


def draw(seed: int) -> Graph:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 7))
    names = ["hand"] + [f"o{k}" for k in range(1, n)]
    dims = {"hand": 2, **{o: int(rng.integers(1, 3)) for o in names[1:]}}
    kind = "chain" if seed % 2 == 0 else "graph"
    edges: list[Edge] = []
    for k, j in enumerate(names[1:], start=1):
        if kind == "chain":
            sources, always = [names[k - 1]], True
        else:
            sources = [names[int(rng.integers(0, k))]]
            if k >= 2 and rng.uniform() < 0.4:
                sources.append(str(rng.choice([o for o in names[:k] if o not in sources])))
            always = len(sources) == 1 and rng.uniform() < 0.3
        for i in sources:
            coupling = str(rng.choice(["reads", "velocity"] if always else ["velocity", "carry", "reads"]))
            # a switch its source's own state alone opens (a button pressed in), into a target nothing else
            # drives, is a chain link with a dead zone: no data tell the two apart, so such gates open only
            # edges into targets with other parents
            gate = (None if always else "near" if coupling == "carry" or len(sources) == 1
                    else str(rng.choice(["press", "near"])))
            # a linear `reads` is a copy: down a chain of copies every object is every other's function, and
            # no data orient it; a stick reads through a dead zone or a saturation
            shapes = ["tanh", "deadzone"] if coupling == "reads" else ["linear", "tanh", "deadzone"]
            matrix = rng.uniform(0.5, 1.0, (dims[j], dims[i])) * rng.choice([-1, 1], (dims[j], dims[i]))
            matrix /= max(1.0, np.abs(matrix).sum(axis=1).max())
            edges.append(Edge(i, j, always, coupling, gate, float(rng.uniform(0.0, 0.4)), matrix,
                              str(rng.choice(shapes)), float(rng.uniform(0.1, 0.25))))
    graph = Graph(seed, kind, dims, edges, {o: float(rng.choice([0.0, 0.05])) for o in names},
                  {o: float(rng.uniform(0.005, 0.03)) for o in names})
    graph.episodes = [_episode(graph, rng, e) for e in range(int(rng.integers(10, 31)))]
    return graph


def _active(e: Edge, nxt: dict[str, np.ndarray], now: dict[str, np.ndarray]) -> bool:
    if e.gate is None:
        return True
    if e.gate == "press":
        return bool(nxt[e.source][0] > e.threshold)
    return bool(abs(nxt[e.source][0] - now[e.target][0]) < 0.3)


def _episode(g: Graph, rng: np.random.Generator, index: int) -> Episode:
    state = {o: rng.uniform(-0.8, 0.8, d) for o, d in g.dims.items()}
    rows: list[dict[str, float]] = []
    command = np.zeros(g.dims["hand"])
    for t in range(STEPS + 1):
        row = {f"{o}.v{k}": float(v[k]) for o, v in state.items() for k in range(len(v))}
        if t % 5 == 0:       # a new babbling target, or a pause there
            command = state["hand"] if rng.uniform() < 0.2 else np.clip(state["hand"] + rng.normal(0, 0.5, 2), -1, 1)
        row.update({f"command.v{k}": float(command[k]) for k in range(len(command))})
        rows.append(row)
        nxt = {"hand": np.clip(state["hand"] + 0.4 * (command - state["hand"]) + rng.normal(0, g.noise["hand"], 2),
                               -1.2, 1.2)}
        for o in [o for o in g.dims if o != "hand"]:     # in order: every parent of o comes before it
            value = state[o] * (1.0 - g.decay[o])
            for e in (e for e in g.edges if e.target == o):
                if not _active(e, nxt, state):
                    continue
                i_next = nxt[e.source]
                if e.coupling == "reads":
                    value = _g(e, i_next)
                elif e.coupling == "velocity":
                    value = value + e.gain * _g(e, i_next)
                else:                                    # carry: held, j's first variable is where i's is
                    value = value.copy()
                    value[0] = i_next[0]
            nxt[o] = np.clip(value + rng.normal(0, g.noise[o], len(value)), -1.2, 1.2)
        state = nxt
    frame = pd.DataFrame(rows, index=pd.Index(np.arange(STEPS + 1, dtype=np.int64) * PERIOD_NS, name="time_ns"))
    return Episode(None, f"family_{g.seed}", "bench", {}, frame, tuple(g.dims), (), True, PERIOD_NS)
