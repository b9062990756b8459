"""Activation skills on an interaction graph (paper Sect. 4.2.2): the states where a learned classifier switches an edge."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ichain_cli.plan.status import StatusSettings, seen_region
from ichain_cli.spec import Variable

Classify = Callable[[np.ndarray], np.ndarray]  # (n, |s_i| + |s_j|) -> (n,) bool: the edge switches (on, or off) at t+1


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
                successor: list[Variable] | None = None, support_radius: float = 0.01,
                candidates: int = 4096, rounds: int = 4, seed: int = 0, relevant: np.ndarray | None = None
                ) -> np.ndarray | None:
    """The predecessor state nearest to `s_i` at which the edge's classifier answers `want` with the
    successor at `s_j` — True for both an activation and a deactivation classifier, which say True
    where the edge switches on, resp. off (paper Sect. 4.1): the target of an activation (or
    deactivation) skill, reached then by the chain controller (Sect. 4.2.2). None if no such state
    exists within the variables' ranges.

    The classifier's accept region is searched from the current state outward: random states over
    the ranges and around `s_i`, then `rounds` of sampling around the nearest accepted one with a
    shrinking radius. Distances are in units of each variable's range. `fixed` variables keep their
    current value (what the robot cannot set directly).

    A classifier fitted on demonstrations is only known near them: far from the data its accept
    region is extrapolation (a logistic boundary can accept states no demonstration came near).
    With `support` (the training inputs (s_i, s_j) where the edge did switch, and the `successor`'s
    variables), a state counts only within `support_radius` of one of them, jointly with s_j, and the
    support's own predecessor states seed the search. First, though, the typical demonstrated
    switching state for this successor state (`typical_switch`) is tried: the nearest state of a
    region lies on its edge, and precise skills (a 2 cm button) miss from there.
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

    if support is not None and successor is not None and len(support):
        typical = typical_switch(support, s_j, len(variables), _scale(successor), relevant=relevant)
        if typical is not None:
            typical = _typed(np.clip(np.where(keep, s_i, typical), low, high)[None, :], variables)
            joint = np.hstack([typical, s_j[None, :]])
            if bool(np.asarray(classify(joint), dtype=bool)[0]) == want:
                return typical[0]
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


def typical_switch(support: np.ndarray, s_j: np.ndarray, n_i: int, successor_scale: np.ndarray, k: int | None = None,
                   relevant: np.ndarray | None = None) -> np.ndarray | None:
    """The predecessor state at which the demonstrations switched the edge, for a successor at `s_j`:
    a local linear fit, over the `k` support rows whose successor state is nearest `s_j`, of the
    predecessor's state on the successor's. A button: where the hand pressed it. A cup: where the hand
    took it — at a cup position between demonstrated ones too, as the fit carries the relation between
    the two objects' frames. None when `s_j` is far (more than 0.2 of the ranges) from every one and
    outside the box around them (`seen_region`): food heated where the cavity was never demonstrated
    is taken out by the relation all the grasps around it kept.
    `relevant` (a mask over the successor's variables) restricts the fit to those: a hot dish is
    taken where a cold one was, by where it stands. Without `k`, the neighbourhood is the one that
    predicts the demonstrations' own switching states best, left out one at a time (`neighbourhood`):
    a relation that is one affine map everywhere (a cup taken where it stands, in another frame) is fitted
    on all of them, a curved one locally."""
    S = np.asarray(support, dtype=float)
    if not len(S):
        return None
    succ = _relation_inputs(S, s_j, n_i, successor_scale, relevant)
    dist = np.sqrt((succ ** 2).sum(axis=1))
    if dist.min() > 0.2:
        lo, hi = seen_region(succ, np.zeros(succ.shape[1], dtype=bool), StatusSettings.region_slack)
        if np.any(lo > 0.0) or np.any(hi < 0.0):   # succ is relative to s_j: s_j itself is at 0
            return None
    if k is None:
        k = neighbourhood(S, n_i, successor_scale, relevant)
    hood = np.argsort(dist)[: min(k, len(S))]
    return _local_fit(succ[hood], S[hood, :n_i])


def _relation_inputs(S: np.ndarray, s_j: np.ndarray, n_i: int, successor_scale: np.ndarray,
                     relevant: np.ndarray | None) -> np.ndarray:
    succ = (S[:, n_i:] - np.asarray(s_j, dtype=float)) / successor_scale
    if relevant is not None and np.any(relevant):  # only where the successor is, not what else it holds
        succ = succ[:, np.asarray(relevant, dtype=bool)]
    return succ


def _local_fit(succ: np.ndarray, pred: np.ndarray) -> np.ndarray:
    A = np.hstack([np.ones((len(succ), 1)), succ])
    coef, *_ = np.linalg.lstsq(A, pred, rcond=1e-6)  # minimum norm: flat directions stay flat
    return coef[0]  # the fit at the query itself (offset 0)


NEIGHBOURHOODS = (8, 16, 32)   # the local fits' sizes tried, beside all the rows
_NEIGHBOURHOOD_CACHE: dict[tuple[bytes, ...], int] = {}


def neighbourhood(support: np.ndarray, n_i: int, successor_scale: np.ndarray, relevant: np.ndarray | None) -> int:
    """How many support rows typical_switch fits on: of NEIGHBOURHOODS and all of them, the size whose
    fits predict each row's predecessor state from the others best (in the predecessor's spread). Kept per
    support, as the support of a run does not change."""
    S = np.asarray(support, dtype=float)
    # a column the same in every row (the other object as it is now, repeated) changes no fit: keyed without
    # its value, so a support that only carries the current state along is found again step after step
    varying = np.ptp(S, axis=0) > 0 if len(S) else np.zeros(S.shape[1], dtype=bool)
    key = (S[:, varying].tobytes(), varying.tobytes(), bytes([n_i]), np.asarray(successor_scale, dtype=float).tobytes(),
           b"" if relevant is None else np.asarray(relevant, dtype=bool).tobytes())
    if key in _NEIGHBOURHOOD_CACHE:
        return _NEIGHBOURHOOD_CACHE[key]
    n = len(S)
    sizes = sorted({min(k, n - 1) for k in NEIGHBOURHOODS} | {n - 1})
    spread = S[:, :n_i].std(axis=0) + 1e-9
    best, best_err = NEIGHBOURHOODS[0], np.inf
    if n >= 3:
        for size in sizes:
            err = 0.0
            for r in range(n):
                succ = _relation_inputs(np.delete(S, r, axis=0), S[r, n_i:], n_i, successor_scale, relevant)
                hood = np.argsort(np.sqrt((succ ** 2).sum(axis=1)))[:size]
                err += float((((_local_fit(succ[hood], np.delete(S, r, axis=0)[hood, :n_i]) - S[r, :n_i]) / spread) ** 2
                              ).sum())
            if err < best_err - 1e-12:
                best, best_err = (n if size == n - 1 else size), err
    if len(_NEIGHBOURHOOD_CACHE) > 64:
        _NEIGHBOURHOOD_CACHE.clear()
    _NEIGHBOURHOOD_CACHE[key] = best
    return best


def _near(X: np.ndarray, support: np.ndarray, scale: np.ndarray, radius: float) -> np.ndarray:
    """Rows of X within `radius` (range units) of some support row."""
    S = np.asarray(support, dtype=float) / scale
    out = np.zeros(len(X), dtype=bool)
    for start in range(0, len(X), 256):  # blocks: the full (rows x support x dims) array can be large
        block = X[start:start + 256] / scale
        out[start:start + 256] = (((block[:, None, :] - S[None, :, :]) ** 2).sum(axis=2)).min(axis=1) <= radius ** 2
    return out
