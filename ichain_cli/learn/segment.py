"""Segmentation: per-edge training sets from unordered, partial, labelled episodes (paper Sect. 3.1, 4.1)."""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ichain_cli.logs.frames import Episode
from ichain_cli.spec import Pipeline, Variable

COMMAND = "command"


@dataclass
class TrainingSet:
    """Samples of one model: X (n, inputs) -> Y (n, outputs), with column names and output types."""

    inputs: list[str]
    outputs: list[str]
    output_types: list[Variable]
    X: list[np.ndarray] = field(default_factory=list)
    Y: list[np.ndarray] = field(default_factory=list)

    def add(self, X: np.ndarray, Y: np.ndarray) -> None:
        if len(X):
            self.X.append(np.asarray(X, dtype=np.float64))
            self.Y.append(np.asarray(Y, dtype=np.float64))

    @property
    def x(self) -> np.ndarray:
        return np.concatenate(self.X) if self.X else np.zeros((0, len(self.inputs)))

    @property
    def y(self) -> np.ndarray:
        return np.concatenate(self.Y) if self.Y else np.zeros((0, len(self.outputs)))

    @property
    def n(self) -> int:
        return sum(len(x) for x in self.X)

    def varying(self) -> np.ndarray:
        """Per input column, whether it varies within some episode. One that is constant through every
        episode (what a cup held in one demonstration contains, another demonstration's tank level) can
        only tell the episodes apart: a model that uses it learns which demonstration a sample came from,
        not how the objects act, and is wrong on a value between those it saw."""
        out = np.zeros(len(self.inputs), dtype=bool)
        for chunk in self.X:
            out |= np.ptp(chunk, axis=0) > 1e-9
        return out

    def digest(self) -> str:
        """sha256 of the columns and the samples: equal exactly when the training data is."""
        h = hashlib.sha256("|".join(self.inputs + ["->"] + self.outputs).encode())
        h.update(np.ascontiguousarray(self.x).tobytes())
        h.update(np.ascontiguousarray(self.y).tobytes())
        return h.hexdigest()


@dataclass
class EdgeData:
    """Everything learned about one edge i -> j (or the robot's own command -> robot level)."""

    name: str
    source: str
    target: str
    forward: TrainingSet
    inverse: TrainingSet
    activation: TrainingSet | None = None
    deactivation: TrainingSet | None = None

    def digest(self) -> str:
        h = hashlib.sha256()
        for ts in (self.forward, self.inverse, self.activation, self.deactivation):
            h.update((ts.digest() if ts is not None else "-").encode())
        return h.hexdigest()


@dataclass
class Segments:
    """All training sets of a pipeline: per edge, passive dynamics per object, joint multi-parent models."""

    edges: dict[str, EdgeData]
    passive: dict[str, TrainingSet]
    joint: dict[str, TrainingSet]
    episodes: int = 0
    skipped: dict[str, int] = field(default_factory=dict)  # object -> transitions whose cause is unknown


def _vars(p: Pipeline, obj: str) -> dict[str, Variable]:
    return p.command if obj == COMMAND else p.objects[obj].variables


def _cols(p: Pipeline, obj: str, when: str) -> list[str]:
    return [f"{obj}.{v}[{when}]" for v in _vars(p, obj)]


def robot_edge(p: Pipeline) -> str:
    """Name of level 1 of every chain: the robot command driving the robot."""
    return f"{COMMAND}/{p.robot}"


def empty_segments(p: Pipeline) -> Segments:
    edges: dict[str, EdgeData] = {}
    pairs = [(COMMAND, p.robot)] + [(e.from_, e.to) for e in p.interactions]
    for i, j in pairs:
        name = f"{i}/{j}"
        labelled = i != COMMAND and not p.edges[name].always_active
        out_j = list(_vars(p, j).values())
        edges[name] = EdgeData(
            name, i, j,
            forward=TrainingSet(_cols(p, j, "t") + _cols(p, i, "t+1" if i != COMMAND else "t"),
                                _cols(p, j, "t+1"), out_j),
            inverse=TrainingSet(_cols(p, j, "t") + _cols(p, j, "t+1"),
                                _cols(p, i, "t+1" if i != COMMAND else "t"), list(_vars(p, i).values())),
            activation=TrainingSet(_cols(p, i, "t") + _cols(p, j, "t"), [f"{name}[t+1]"],
                                   [Variable(type="bool")]) if labelled else None,
            deactivation=TrainingSet(_cols(p, i, "t") + _cols(p, j, "t"), [f"{name} off[t+1]"],
                                     [Variable(type="bool")]) if labelled else None,
        )
    passive = {o: TrainingSet(_cols(p, o, "t"), _cols(p, o, "t+1"), list(_vars(p, o).values()))
               for o in p.objects if o != p.robot}
    return Segments(edges, passive, {})


def _stale_rows(ep: Episode, tolerance_s: float) -> dict[str, np.ndarray]:
    """Per object (and `command`), rows whose values were held through a gap of a topic feeding it (a row
    whose sample ends the gap within the resampling tolerance is fresh)."""
    times = ep.frame.index.to_numpy(dtype=np.int64)
    tol = round(tolerance_s * 1e9)
    stale: dict[str, np.ndarray] = {}
    for gap in ep.gaps:
        mask = gap.covers(times, tol)
        for obj in gap.objects:
            stale[obj] = stale.get(obj, np.zeros(len(times), dtype=bool)) | mask
    return stale


def content_digest(ep: Episode) -> str:
    """sha256 of an episode's grid frame (values and grid times): what it holds, not where it came from."""
    return hashlib.sha256(pd.util.hash_pandas_object(ep.frame, index=True).to_numpy().tobytes()).hexdigest()


def segment(p: Pipeline, episodes: Iterable[Episode]) -> Segments:
    """Split episodes into the training sets of every model, by the timing convention of docs/log-format.md.

    For each object j and transition t -> t+1 the active incoming edges are read from the labels at
    t+1 (always-active edges are active). None active: a passive sample of j. One edge i -> j: an
    active sample of that edge, (s_j(t), s_i(t+1)) -> s_j(t+1), and its inverse. Several: a joint
    sample whose action is the Cartesian product of the parents' states (Eq. 4). A transition is
    used only when every object involved is covered, not across a gap, and not when an always-active
    parent is missing from the log (its effect would be unaccounted for); a labelled edge with no
    labels in the log is inactive, as docs/log-format.md says of the time before a first label. Activation samples are (s_i(t), s_j(t)) of steps inactive at t, labelled by the
    status at t+1; deactivation samples likewise for active steps.

    The order of the episodes does not matter (the demonstrations are unordered, Sect. 5.2): they are
    taken in the order of their contents' digest, so shuffled files give the same training sets, rows
    in the same order, the same data hashes and the same models.
    """
    episodes = sorted(episodes, key=content_digest)
    seg = empty_segments(p)
    incoming: dict[str, list[str]] = {}
    for e in p.interactions:
        incoming.setdefault(e.to, []).append(e.name)
    for ep in episodes:
        seg.episodes += 1
        n = ep.n_transitions
        if n <= 0:
            continue
        frame = ep.frame
        stale = _stale_rows(ep, p.resample.tolerance_s)
        covered = set(ep.objects) | ({COMMAND} if ep.has_command else set())

        def block(obj: str, rows: slice) -> np.ndarray:
            return frame[[f"{obj}.{v}" for v in _vars(p, obj)]].to_numpy(dtype=np.float64)[rows]

        def fresh(objs: Iterable[str]) -> np.ndarray:
            ok = np.ones(n, dtype=bool)
            for o in objs:
                if o in stale:
                    ok &= ~stale[o][:-1] & ~stale[o][1:]
            return ok

        now, nxt = slice(0, n), slice(1, n + 1)
        # Level 1: the command at t drives the robot from t to t+1.
        if p.robot in covered and COMMAND in covered:
            ok = fresh([p.robot, COMMAND])
            edge = seg.edges[robot_edge(p)]
            s_t, s_n, cmd = block(p.robot, now)[ok], block(p.robot, nxt)[ok], block(COMMAND, now)[ok]
            edge.forward.add(np.hstack([s_t, cmd]), s_n)
            edge.inverse.add(np.hstack([s_t, s_n]), cmd)

        for j in p.objects:
            if j == p.robot or j not in covered:
                continue
            names = incoming.get(j, [])
            status = np.ones((len(names), n), dtype=bool)
            known = np.ones(n, dtype=bool)
            for k, name in enumerate(names):
                e = p.edges[name]
                if e.always_active:
                    known &= e.from_ in covered
                elif name in frame:
                    status[k] = frame[name].to_numpy(dtype=bool)[1:]
                else:
                    # No label topic and the parent not covered: inactive, as before a first label (docs/log-format.md).
                    status[k] = False
            usable = known & fresh([j] + [p.edges[nm].from_ for nm in names if p.edges[nm].from_ in covered])
            seg.skipped[j] = seg.skipped.get(j, 0) + int((~known).sum())
            s_t, s_n = block(j, now), block(j, nxt)
            n_active = status.sum(axis=0)
            passive = usable & (n_active == 0)
            seg.passive[j].add(s_t[passive], s_n[passive])
            for k, name in enumerate(names):
                only = usable & status[k] & (n_active == 1)
                if not only.any():
                    continue
                a_n = block(p.edges[name].from_, nxt)
                seg.edges[name].forward.add(np.hstack([s_t[only], a_n[only]]), s_n[only])
                seg.edges[name].inverse.add(np.hstack([s_t[only], s_n[only]]), a_n[only])
            multi = usable & (n_active > 1)
            for combo in {tuple(np.flatnonzero(status[:, t])) for t in np.flatnonzero(multi)}:
                rows = multi & np.all(status[list(combo)], axis=0) & (n_active == len(combo))
                parents = [p.edges[names[k]].from_ for k in combo]
                key = "+".join(parents) + "/" + j
                if key not in seg.joint:
                    seg.joint[key] = TrainingSet(
                        _cols(p, j, "t") + [c for i in parents for c in _cols(p, i, "t+1")],
                        _cols(p, j, "t+1"), list(_vars(p, j).values()))
                seg.joint[key].add(np.hstack([s_t[rows]] + [block(i, nxt)[rows] for i in parents]), s_n[rows])

        for name in p.labelled_edges:
            e = p.edges[name]
            if name not in frame or e.from_ not in covered or e.to not in covered:
                continue
            label = frame[name].to_numpy(dtype=bool)
            ok = fresh([e.from_, e.to])
            pair = np.hstack([block(e.from_, now), block(e.to, now)])
            was, becomes = label[:-1], label[1:]
            off, on = ok & ~was, ok & was
            seg.edges[name].activation.add(pair[off], becomes[off, None])      # type: ignore[union-attr]
            seg.edges[name].deactivation.add(pair[on], ~becomes[on, None])     # type: ignore[union-attr]
    return seg
