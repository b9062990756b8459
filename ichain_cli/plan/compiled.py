"""Learned forward models compiled into lookup tables, so a control step is a few small array operations.

A forward model (s_j(t), a) -> s_j(t+1) (paper Sect. 3.1) is evaluated once, at plan time, on a grid of
its inputs; the table holds the change s_j(t+1) - s_j(t), which varies slowly with the level's own
state (a car moves by what its joystick says wherever it is), and is read by multilinear
interpolation. Inputs the model barely depends on get a single node. A model whose action has too many
variables for a fine grid is not tabulated: it is called directly (`DirectModel`), slower but exact.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ichain_cli.learn.fit import predict
from ichain_cli.plan.collapsed import TensorCache
from ichain_cli.store.manifest import ModelEntry

CACHE_FORMAT = "ichain-track-table/1"   # part of every cache key: bump it when the tabulation changes
BUDGET = 1 << 18      # table nodes per model: 262,144 predictions at plan time
MAX_ACTION_NODES = 201
MIN_ACTION_NODES = 17
OWN_NODES = 5
PROBES = 256


class Slice(Protocol):
    """A level's forward model with its own state s_j(t) fixed: actions (N, n_a) -> next states (N, n_out)."""

    def __call__(self, actions: np.ndarray) -> np.ndarray: ...


class Compiled(Protocol):
    """A compiled forward model: `at(own)` fixes the level's own state for one control step; `__call__` takes
    own states and actions row by row (a rollout, where own states differ per row). `action_low` and
    `action_high` bound the actions it was tabulated over: where its training data lay."""

    n_own: int
    action_low: np.ndarray
    action_high: np.ndarray

    def at(self, own: np.ndarray) -> Slice: ...

    def __call__(self, own: np.ndarray, actions: np.ndarray) -> np.ndarray: ...


def _locate(axis: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cell index and fraction of x on a uniform axis, clamped to its ends (no extrapolation)."""
    if len(axis) == 1:
        return np.zeros(len(x), dtype=np.intp), np.zeros(len(x))
    step = (axis[-1] - axis[0]) / (len(axis) - 1)
    u = np.clip((x - axis[0]) / step, 0.0, len(axis) - 1 - 1e-9)
    i = u.astype(np.intp)
    return i, u - i


def interpolate(axes: list[np.ndarray], values: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Multilinear interpolation of `values` (shape (*len(axes), n_out)) at the rows of X (N, len(axes))."""
    located = [_locate(ax, X[:, d]) for d, ax in enumerate(axes)]
    live = [d for d, ax in enumerate(axes) if len(ax) > 1]
    base = tuple(located[d][0] for d in range(len(axes)))
    out = np.zeros((len(X), values.shape[-1]))
    for corner in itertools.product((0, 1), repeat=len(live)):
        index = list(base)
        weight = np.ones(len(X))
        for d, c in zip(live, corner):
            i, w = located[d]
            index[d] = i + c
            weight = weight * (w if c else 1.0 - w)
        out += weight[:, None] * values[tuple(index)]
    return out


@dataclass(frozen=True)
class TableSlice:
    """A table with the own state fixed: bilinear (or multilinear) over the action's nodes only."""

    own: np.ndarray
    axes: list[np.ndarray]
    delta: np.ndarray
    low: np.ndarray
    high: np.ndarray

    def __call__(self, actions: np.ndarray) -> np.ndarray:
        return np.clip(self.own + interpolate(self.axes, self.delta, actions), self.low, self.high)


@dataclass(frozen=True)
class Table:
    """s(t+1) - s(t) of a forward model on a uniform grid of its inputs (own state first, then the action)."""

    axes: list[np.ndarray]
    delta: np.ndarray       # (*[len(a) for a in axes], n_out)
    n_own: int
    low: np.ndarray         # the outputs' ranges: predictions stay inside them
    high: np.ndarray

    @property
    def action_low(self) -> np.ndarray:
        return np.array([a[0] for a in self.axes[self.n_own:]])

    @property
    def action_high(self) -> np.ndarray:
        return np.array([a[-1] for a in self.axes[self.n_own:]])

    def at(self, own: np.ndarray) -> TableSlice:
        own = np.asarray(own, dtype=float)
        delta = self.delta
        for d in range(self.n_own):   # interpolate the own-state axes away, one at a time
            i, w = _locate(self.axes[d], own[d:d + 1])
            if len(self.axes[d]) == 1:
                delta = delta[0]
            else:
                delta = (1.0 - w[0]) * delta[i[0]] + w[0] * delta[i[0] + 1]
        return TableSlice(own, self.axes[self.n_own:], delta, self.low, self.high)

    def __call__(self, own: np.ndarray, actions: np.ndarray) -> np.ndarray:
        X = np.hstack([own, actions])
        return np.clip(own + interpolate(self.axes, self.delta, X), self.low, self.high)


@dataclass(frozen=True)
class DirectModel:
    """A forward model called as it is (for actions with too many variables to tabulate finely)."""

    model: Any
    entry: ModelEntry
    n_own: int
    action_low: np.ndarray
    action_high: np.ndarray

    def at(self, own: np.ndarray) -> Slice:
        own = np.asarray(own, dtype=float)
        return lambda actions: self(np.repeat(own[None, :], len(actions), 0), actions)

    def __call__(self, own: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return predict(self.model, self.entry, np.hstack([own, actions]))


def _bounds(support: np.ndarray | None, ranges: list[tuple[float, float]]) -> list[np.ndarray]:
    """Per input, the span to tabulate: where the training data lay (its support), within the variable's range."""
    out = []
    for d, (lo, hi) in enumerate(ranges):
        if support is not None and len(support):
            lo, hi = max(lo, float(support[:, d].min())), min(hi, float(support[:, d].max()))
            if hi <= lo:
                hi = lo
        out.append(np.array([lo, hi]))
    return out


def table_key(entry: ModelEntry, axes: list[np.ndarray]) -> str:
    """sha256 of what a table depends on: the model file's fingerprint and the grid."""
    payload = {"format": CACHE_FORMAT, "model": entry.sha256, "axes": [a.tolist() for a in axes]}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def compile_forward(model: Any, entry: ModelEntry, ranges: list[tuple[float, float]], *,
                    support: np.ndarray | None = None, budget: int = BUDGET, seed: int = 0,
                    cache: TensorCache | None = None) -> Compiled:
    """Tabulate a forward model whose inputs are its outputs' s(t) (in order) then the action, over `ranges`
    (one per input; the support narrows them to where the data lay).

    Own-state inputs on which the change s(t+1) - s(t) does not depend (its spread across them is below a
    fifth of the model's residual noise, probed at random actions) get one node; the others OWN_NODES.
    The action's inputs share what the budget leaves; with fewer than MIN_ACTION_NODES per variable the
    model is not tabulated but called directly. With a `cache`, the table's values are kept there by
    `table_key` (plain .npy), so a second run with the same model skips the grid's predictions.
    """
    n_out = len(entry.outputs)
    n_in = len(entry.inputs)
    n_act = n_in - n_out
    spans = _bounds(support, ranges)
    rng = np.random.default_rng(seed)
    centre = np.array([s.mean() for s in spans])
    noise = np.sqrt(np.clip(np.diag(np.asarray(entry.noise_covariance, dtype=float)), 0.0, None)) \
        if entry.noise_covariance else np.zeros(n_out)

    def change(X: np.ndarray) -> np.ndarray:
        # the model's own answer, not clipped to the outputs' ranges: a clipped node next to a range's edge
        # would bend the interpolation far inside it (the slices clip what they return instead)
        out = []
        for chunk in range(0, len(X), 65536):
            part = X[chunk:chunk + 65536]
            out.append(np.asarray(model.predict(part), dtype=float).reshape(len(part), n_out) - part[:, :n_out])
        return np.vstack(out)

    own_nodes = []
    actions = np.column_stack([rng.uniform(*spans[n_out + k], PROBES) for k in range(n_act)]) if n_act else \
        np.zeros((PROBES, 0))
    at_centre = change(np.hstack([np.repeat(centre[None, :n_out], PROBES, 0), actions]))
    scale = at_centre.max(axis=0) - at_centre.min(axis=0)
    floor = np.maximum(0.2 * noise, 1e-6 * scale + 1e-12)
    for d in range(n_out):
        levels = np.linspace(*spans[d], OWN_NODES)
        X = np.repeat(np.hstack([np.repeat(centre[None, :n_out], PROBES, 0), actions]), OWN_NODES, 0)
        X[:, d] = np.tile(levels, PROBES)
        spread = change(X).reshape(PROBES, OWN_NODES, n_out).std(axis=1).max(axis=0)
        own_nodes.append(OWN_NODES if np.any(spread > floor) and spans[d][1] > spans[d][0] else 1)
    left = budget / float(np.prod(own_nodes))
    per_action = int(min(MAX_ACTION_NODES, np.floor(left ** (1.0 / n_act)))) if n_act else 1
    if n_act and per_action < MIN_ACTION_NODES:
        return DirectModel(model, entry, n_out, np.array([s[0] for s in spans[n_out:]]),
                           np.array([s[1] for s in spans[n_out:]]))
    axes = [np.linspace(*spans[d], n) if n > 1 else np.array([spans[d].mean()]) for d, n in enumerate(own_nodes)]
    axes += [np.linspace(*spans[n_out + k], per_action) for k in range(n_act)]
    shape = (*[len(a) for a in axes], n_out)
    key = table_key(entry, axes)
    delta = cache.get(key, shape) if cache is not None else None
    if delta is None:
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, n_in)
        delta = change(grid).reshape(shape)
        if cache is not None:
            cache.put(key, delta)
    low = np.array([t.range[0] if t.range else -np.inf for t in entry.output_types])
    high = np.array([t.range[1] if t.range else np.inf for t in entry.output_types])
    return Table(axes, delta, n_out, low, high)


__all__ = ["Compiled", "DirectModel", "Slice", "Table", "TableSlice", "compile_forward", "interpolate"]
