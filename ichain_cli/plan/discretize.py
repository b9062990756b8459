"""Chain levels as tabular MDPs from learned models (paper Sect. 3.2.1): grids, level tensors, the removal test."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.special import erf

from ichain_cli.spec import Pipeline

Predict = Callable[[np.ndarray], np.ndarray]   # (n, inputs) -> (n, outputs), a learned forward model's means
CHUNK = 1 << 22   # transition rows are built this many numbers at a time at most (32 MB a temporary)


@dataclass(frozen=True)
class Grid:
    """An object's state space cut into cells: per variable, bin edges over its range; cells in C order."""

    variables: tuple[str, ...]
    edges: tuple[np.ndarray, ...]

    @classmethod
    def from_spec(cls, p: Pipeline, obj: str, bins: dict[str, int]) -> Grid:
        """Equal-width bins over each variable's range (the spec requires one; booleans: 2 cells,
        integers: one per value if fewer than asked)."""
        names, edges = [], []
        for name, var in p.objects[obj].variables.items():
            if var.type == "bool":
                e = np.array([-0.5, 0.5, 1.5])
            elif var.type == "int" and var.range[1] - var.range[0] + 1 <= bins.get(name, 10):  # type: ignore[index]
                e = np.arange(var.range[0] - 0.5, var.range[1] + 1.0)  # type: ignore[index]
            else:
                e = np.linspace(*var.range, bins.get(name, 10) + 1)  # type: ignore[misc]
            names.append(name)
            edges.append(e)
        return cls(tuple(names), tuple(edges))

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(e) - 1 for e in self.edges)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def centres(self) -> np.ndarray:
        """(size, variables): each cell's centre, in C order."""
        mids = [(e[:-1] + e[1:]) / 2 for e in self.edges]
        return np.stack([m.ravel() for m in np.meshgrid(*mids, indexing="ij")], axis=1)

    def cell(self, state: np.ndarray) -> int:
        """The cell a state falls in (clipped to the grid)."""
        idx = [int(np.clip(np.searchsorted(e, x, side="right") - 1, 0, len(e) - 2)) for e, x in zip(self.edges, state)]
        return int(np.ravel_multi_index(idx, self.shape))


def _mass(edges: np.ndarray, mean: np.ndarray, sd: float) -> np.ndarray:
    """(n, cells): the probability of each cell under N(mean, sd^2), the outer cells taking the tails."""
    inner = edges[1:-1]
    if sd <= 0:
        cdf = (mean[:, None] >= inner[None, :]).astype(float)
    else:
        z = (inner[None, :] - mean[:, None]) / (sd * math.sqrt(2))
        cdf = 0.5 * (1 - erf(z))  # P(X >= edge)
    upper = np.hstack([np.ones((len(mean), 1)), cdf])   # P(X >= lower edge of each cell)
    lower = np.hstack([cdf, np.zeros((len(mean), 1))])  # P(X >= upper edge)
    return np.clip(upper - lower, 0.0, 1.0)


def level_tensor(forward: Predict, predecessor: Grid, successor: Grid, noise_sd: np.ndarray) -> np.ndarray:
    """T[p, j, k]: from the successor's cell j, with the predecessor's NEXT state in cell p, the
    probability that the successor lands in cell k — the learned forward model's mean at the cells'
    centres (inputs s_j(t) then s_i(t+1), as the store orders them) with its Gaussian noise per
    variable (the residual covariance's diagonal), integrated over each cell."""
    return transition_tensor(forward, predecessor.centres(), successor, noise_sd)


def integral(edges: np.ndarray) -> bool:
    """Whether bin edges cut a variable into one cell per integer (an int's or a bool's grid)."""
    return bool(np.allclose(edges, np.round(edges - 0.5) + 0.5) and np.allclose(np.diff(edges), 1.0))


def cell_samples(grid: Grid, within: int = 1, seed: int = 0) -> np.ndarray:
    """(cells, within, variables): states spread over each cell, for tensors that average over a cell
    rather than read its centre — a cell wider than one step's move (a tank warming 1/80 a step in
    cells of 1/20) would otherwise never be left. A Latin hypercube per cell (each continuous variable
    stratified into `within` equal slices, seeded), over the continuous variables split into two or more
    cells; the others at the cell's centre (an integer's or a boolean's cell is one value; a variable
    left in one cell has nothing to tell apart). `within` = 1: the centres."""
    centres = grid.centres()
    if within <= 1:
        return centres[:, None, :]
    rng = np.random.default_rng(seed)
    out = np.repeat(centres[:, None, :], within, axis=1)
    index = np.stack(np.unravel_index(np.arange(grid.size), grid.shape), axis=1) if grid.size else np.zeros((0, 0))
    for v, edges in enumerate(grid.edges):
        width = np.diff(edges)
        if len(width) < 2 or integral(edges):
            continue
        frac = (rng.permuted(np.tile(np.arange(within), (grid.size, 1)), axis=1) + 0.5) / within
        low = edges[:-1][index[:, v]]
        out[:, :, v] = low[:, None] + frac * width[index[:, v]][:, None]
    return out


def transition_tensor(forward: Predict, sources: np.ndarray, successor: Grid, noise_sd: np.ndarray,
                      within: int = 1) -> np.ndarray:
    """T[p, j, k]: the successor's move from its cell j to cell k with its driver at `sources[p]` (a
    predecessor's next state, one row per cell or point; zero columns for passive dynamics) — the forward
    model's mean at (s_j(t), source) with Gaussian noise per variable, averaged over `within` states of
    cell j (`cell_samples`) and integrated over cell k. Built one source row at a time, so memory is
    that of T plus a chunk of rows of at most CHUNK (cells x within x cells) numbers."""
    sources = np.asarray(sources, dtype=float).reshape(len(sources), -1)
    samples = cell_samples(successor, within).reshape(-1, len(successor.edges))
    J, K = successor.size, successor.size
    M = len(samples) // max(J, 1)
    T = np.empty((len(sources), J, K))
    chunk = max(1, CHUNK // max(J * M * K, 1))
    for start in range(0, len(sources), chunk):
        src = sources[start:start + chunk]
        n = len(src) * J * M
        X = np.hstack([np.tile(samples, (len(src), 1)), np.repeat(src, J * M, axis=0)])
        mean = np.asarray(forward(X), dtype=float).reshape(n, -1)
        mass = np.ones((n, 1))
        for v, edges in enumerate(successor.edges):  # independent per variable: an outer product of masses
            mass = (mass[:, :, None] * _mass(edges, mean[:, v], float(noise_sd[v]))[:, None, :]).reshape(n, -1)
        rows = mass.reshape(len(src), J, M, K).mean(axis=2)
        T[start:start + chunk] = rows / rows.sum(axis=2, keepdims=True)
    return T


def cell_average(f: Predict, sources: np.ndarray, successor: Grid, within: int = 1, source_first: bool = True
                 ) -> np.ndarray:
    """A[p, j]: the mean of a per-row function (a classifier's probability, a share believed) over `within`
    states of the successor's cell j (`cell_samples`), with the predecessor at `sources[p]`; its inputs are
    (source, successor state) when `source_first` (a classifier's order), else (successor state, source)
    (a forward model's)."""
    sources = np.asarray(sources, dtype=float).reshape(len(sources), -1)
    samples = cell_samples(successor, within)
    J, M = samples.shape[:2]
    flat = np.tile(samples.reshape(J * M, -1), (len(sources), 1))
    src = np.repeat(sources, J * M, axis=0)
    X = np.hstack([src, flat] if source_first else [flat, src])
    return np.asarray(f(X), dtype=float).reshape(len(sources), J, M).mean(axis=2)


def switch_table(proba: Predict, sources: np.ndarray, successor: Grid, within: int = 1) -> np.ndarray:
    """P[p, j]: a classifier's probability (inputs s_i(t), s_j(t)) with the predecessor at `sources[p]`
    and the successor in cell j, averaged over `within` states of the cell (`cell_samples`)."""
    return np.clip(cell_average(proba, sources, successor, within), 0.0, 1.0)


def removable(T: np.ndarray, R: np.ndarray | None = None, tol: float = 0.05) -> bool:
    """The paper's removal condition (Sect. 3.2.1): a level whose transition (and reward) do not depend
    on its own state s_i — only on the predecessor's — can be dropped, the predecessor's next state
    mapping straight to the level's. A learned model is never exactly independent, so: the mean,
    over (p, j), of the total variation between row T[p, j] and the mean row T[p, :] is at most
    `tol` (the car game's learned joystick level: 0.003; its car level: 0.99)."""
    if dependence(T) > tol:
        return False
    return R is None or bool(np.abs(R - R.mean(axis=1, keepdims=True)).mean() <= tol)


def dependence(T: np.ndarray) -> float:
    """Mean total variation of T[p, j, :] from its mean over j: 0 when the level ignores its own state."""
    return float(0.5 * np.abs(T - T.mean(axis=1, keepdims=True)).sum(axis=2).mean())
