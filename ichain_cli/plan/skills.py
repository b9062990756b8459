"""Activation skills and interaction choice on an interaction graph (paper Sect. 4.2.2), from learned models."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ichain_cli.spec import Variable

Classify = Callable[[np.ndarray], np.ndarray]  # (n, |s_i| + |s_j|) -> (n,) bool: the edge active at t+1
Predict = Callable[[np.ndarray], np.ndarray]   # (n, inputs) -> (n, outputs)


def _scale(variables: list[Variable]) -> np.ndarray:
    """Per variable, the width distances are measured in (its range; 1 for booleans and unbounded ones)."""
    return np.array([(v.range[1] - v.range[0]) if v.range and v.type != "bool" else 1.0 for v in variables])


def _bounds(variables: list[Variable]) -> tuple[np.ndarray, np.ndarray]:
    low = np.array([0.0 if v.type == "bool" else (v.range[0] if v.range else -1.0) for v in variables])
    high = np.array([1.0 if v.type == "bool" else (v.range[1] if v.range else 1.0) for v in variables])
    return low, high


def _typed(X: np.ndarray, variables: list[Variable]) -> np.ndarray:
    X = X.copy()
    for k, v in enumerate(variables):
        if v.type == "bool":
            X[:, k] = X[:, k] > 0.5
        elif v.type == "int":
            X[:, k] = np.rint(X[:, k])
    return X


def find_switch(classify: Classify, s_i: np.ndarray, s_j: np.ndarray, variables: list[Variable], want: bool, *,
                fixed: list[bool] | None = None, support: np.ndarray | None = None,
                successor: list[Variable] | None = None, support_radius: float = 0.1,
                candidates: int = 4096, rounds: int = 4, seed: int = 0) -> np.ndarray | None:
    """The predecessor state nearest to `s_i` at which the edge's classifier says the interaction will be
    `want` (on or off) with the successor at `s_j`: the target of an activation (or deactivation)
    skill, reached then by the chain controller (paper Sect. 4.2.2). None if no such state exists
    within the variables' ranges.

    The classifier's accept region is searched from the current state outward: random states over
    the ranges and around `s_i`, then `rounds` of sampling around the nearest accepted one with a
    shrinking radius. Distances are in units of each variable's range. `fixed` variables keep their
    current value (what the robot cannot set directly).

    A classifier fitted on demonstrations is only known near them: far from the data its accept
    region is extrapolation (a logistic boundary can accept states no demonstration came near).
    With `support` (the training inputs (s_i, s_j) where the edge did switch, and the `successor`'s
    variables), a state counts only within `support_radius` of one of them, jointly with s_j, and the
    support's own predecessor states seed the search.
    """
    rng = np.random.default_rng(seed)
    s_i = np.asarray(s_i, dtype=float)
    low, high = _bounds(variables)
    scale = _scale(variables)
    keep = np.array(fixed or [False] * len(variables))

    s_j = np.asarray(s_j, dtype=float)
    joint_scale = np.concatenate([scale, _scale(successor)]) if successor is not None else None

    def accepted(cands: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cands = _typed(np.clip(np.where(keep, s_i, cands), low, high), variables)
        joint = np.hstack([cands, np.repeat(s_j[None, :], len(cands), 0)])
        ok = np.asarray(classify(joint), dtype=bool) == want
        if support is not None and joint_scale is not None and len(support):
            ok &= _near(joint, support, joint_scale, support_radius)
        return cands[ok], np.sqrt((((cands[ok] - s_i) / scale) ** 2).sum(axis=1))

    wide = rng.uniform(low, high, size=(candidates // 2, len(variables)))
    near = s_i + rng.normal(0.0, 1.0, size=(candidates // 2, len(variables))) * scale / 10
    seeds = [s_i[None, :], wide, near]
    if support is not None and len(support):
        seeds.append(np.asarray(support, dtype=float)[:, : len(variables)])
    found, dist = accepted(np.vstack(seeds))
    if not len(found):
        return None
    best, best_d = found[np.argmin(dist)], float(dist.min())
    radius = max(best_d, 1e-3) * scale / 2
    for _ in range(rounds):
        # pull toward s_i: the nearest accepted state lies between s_i and the best found so far
        toward = s_i + rng.uniform(0.0, 1.0, size=(candidates // 8, 1)) * (best - s_i)
        around = best + rng.normal(0.0, 1.0, size=(candidates // 8, len(variables))) * radius
        more, d = accepted(np.vstack([toward, around]))
        if len(more) and d.min() < best_d:
            best, best_d = more[np.argmin(d)], float(d.min())
        radius = radius / 3
    return best


def _near(X: np.ndarray, support: np.ndarray, scale: np.ndarray, radius: float) -> np.ndarray:
    """Rows of X within `radius` (range units) of some support row."""
    S = np.asarray(support, dtype=float) / scale
    out = np.zeros(len(X), dtype=bool)
    for start in range(0, len(X), 256):  # blocks: the full (rows x support x dims) array can be large
        block = X[start:start + 256] / scale
        out[start:start + 256] = (((block[:, None, :] - S[None, :, :]) ** 2).sum(axis=2)).min(axis=1) <= radius ** 2
    return out


@dataclass(frozen=True)
class Effect:
    """What an incoming edge can do to one variable of its successor in one step, from here."""

    edge: str
    change: float             # the largest predicted change in the wanted direction, beyond passive
    predecessor: np.ndarray   # the predecessor's next state that produces it


def best_effect(edge: str, forward: Predict, s_j: np.ndarray, predecessor: list[Variable], output: int,
                direction: float, passive_next: float, *, candidates: int = 1024, seed: int = 0) -> Effect:
    """The most a predecessor state can move output `output` of s_j(t+1) in `direction` (+1 or -1)
    beyond where the successor goes on its own (`passive_next`), by the edge's learned forward model
    T_ij(s_j(t), s_i(t+1)) — the "inverse with interaction choice" of Sect. 4.2.2: an edge whose
    best change is no more than noise cannot produce the wanted change from this state."""
    rng = np.random.default_rng(seed)
    low, high = _bounds(predecessor)
    cands = _typed(rng.uniform(low, high, size=(candidates, len(predecessor))), predecessor)
    pred = np.asarray(forward(np.hstack([np.repeat(np.asarray(s_j, dtype=float)[None, :], len(cands), 0), cands])))
    gain = direction * (pred[:, output] - passive_next)
    k = int(np.argmax(gain))
    return Effect(edge, float(gain[k]), cands[k])


def choose_interaction(effects: list[Effect], noise: dict[str, float]) -> list[Effect]:
    """The edges that can produce the change, best first: those whose change exceeds twice the edge's
    noise (the residual standard deviation of that output in its forward model)."""
    able = [e for e in effects if e.change > 2.0 * noise.get(e.edge, 0.0) and e.change > 0]
    return sorted(able, key=lambda e: -e.change)
