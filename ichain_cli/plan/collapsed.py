"""`--method collapsed`: the chain's collapsed MDP from learned models, solved optimally (paper Sect. 3.2.1, Algorithm 2).

Each level's tensor comes from its learned forward model and noise on a grid (`discretize.level_tensor`),
cached by the model's fingerprint; levels meeting the removal condition are dropped (merged into the
level above, which then takes the removed level's action directly); the top K remaining levels are
solved by factored value iteration (`mdp.solve_chain`), and below them the trajectory follower
(`follow.ChainController`, Algorithm 1) realises the policy's action — Algorithm 2.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ichain_cli.errors import PlanError, SpecError, did_you_mean
from ichain_cli.plan.discretize import Grid, dependence, level_tensor, removable
from ichain_cli.plan.follow import ChainController, Level
from ichain_cli.plan.mdp import ChainMDP, solve_chain
from ichain_cli.spec import Pipeline, Task
from ichain_cli.store.manifest import ModelEntry

CACHE_FORMAT = "ichain-level-tensor/1"   # part of every cache key: bump it when level_tensor changes
DEFAULT_BINS = 10
REMOVAL_TOL = 0.05
TOL = 1e-3              # value-iteration bound: |V - V*| < TOL


def command_grid(p: Pipeline, bins: dict[str, int]) -> Grid:
    """The robot's command as a grid (the actions of level 1): equal-width bins over each command range."""
    names, edges = [], []
    for name, var in p.command.items():
        if var.type == "bool":
            edges.append(np.array([-0.5, 0.5, 1.5]))
        else:
            edges.append(np.linspace(*var.range, bins.get(name, DEFAULT_BINS) + 1))  # type: ignore[misc]
        names.append(name)
    return Grid(tuple(names), tuple(edges))


def parse_bins(p: Pipeline, items: list[str], where: str = "--bins") -> dict[str, int]:
    """`object.variable=N` pairs (comma-separated or repeated; `command.x` for the robot command), checked."""
    out: dict[str, int] = {}
    for item in (part.strip() for text in items for part in text.split(",") if part.strip()):
        name, eq, count = item.partition("=")
        if not eq or not count.strip().isdigit() or int(count) < 1:
            raise SpecError(f"cannot read {item!r}: expected object.variable=N with N >= 1", where=where,
                            hint="e.g. --bins car.x=20,car.y=15")
        if name.strip() not in p.variables:
            raise SpecError(f"unknown variable '{name.strip()}' ({did_you_mean(name.strip(), p.variables)})",
                            where=where)
        out[name.strip()] = int(count)
    return out


MAX_BYTES = 4 << 30   # what a chain's level tensors, or value iteration over its joint states, may hold


def check_chain_size(commands: Grid, grids: list[Grid], objects: list[str], where: str = "--bins") -> None:
    """Refuse, before anything is allocated, grids whose level tensors (predecessor x cells x cells each) or
    joint value arrays (about three of actions x joint states) would pass MAX_BYTES, saying how much."""
    before = [commands.size, *(g.size for g in grids[:-1])]
    tensors = 8 * sum(b * g.size * g.size for b, g in zip(before, grids))
    joint = math.prod(g.size for g in grids)
    values = 3 * 8 * commands.size * joint
    if max(tensors, values) > MAX_BYTES:
        sizes = " x ".join(f"{o} {g.size:,}" for o, g in zip(objects, grids))
        raise PlanError(f"the grids make {joint:,} joint states ({sizes}) x {commands.size:,} commands: the level "
                        f"tensors would hold {tensors / 2**30:,.1f} GiB and value iteration {values / 2**30:,.1f} GiB "
                        f"(at most {MAX_BYTES / 2**30:.0f} GiB)", where=where,
                        hint="coarser --bins, or --collapse-top to solve fewer levels")


def _of(bins: dict[str, int], obj: str) -> dict[str, int]:
    return {k.split(".", 1)[1]: n for k, n in bins.items() if k.split(".", 1)[0] == obj}


MAX_BINS = math.isqrt(MAX_BYTES // 8)   # one variable in more cells makes its level's tensor alone pass MAX_BYTES


def check_bin_counts(bins: dict[str, int], where: str = "--bins") -> None:
    """Refuse, before its bin edges are made (10^8 of them took 763 MiB), a count that no grid can hold: an
    object's level tensor is at least cells x cells, so a variable in more than MAX_BINS cells passes
    MAX_BYTES whatever the other variables are."""
    for name, count in bins.items():
        if count > MAX_BINS:
            raise PlanError(f"{name}={count:,}: a level tensor over that many cells would hold at least "
                            f"{8 * count * count / 2**30:,.0f} GiB (at most {MAX_BYTES / 2**30:.0f} GiB: "
                            f"{MAX_BINS:,} cells per variable)", where=where, hint="coarser --bins")


def object_grids(p: Pipeline, objects: list[str], bins: dict[str, int]) -> list[Grid]:
    """One grid per object from `object.variable` bin counts (default 10)."""
    check_bin_counts(bins)
    return [Grid.from_spec(p, obj, _of(bins, obj)) for obj in objects]


def grids_for(p: Pipeline, chain: list[str], bins: dict[str, int]) -> tuple[Grid, list[Grid]]:
    """(the command grid, one grid per chain object) from `object.variable` bin counts (default 10)."""
    check_bin_counts({k: n for k, n in bins.items() if k.startswith("command.")})   # objects': in object_grids
    return command_grid(p, _of(bins, "command")), object_grids(p, chain, bins)


def noise_sd(entry: ModelEntry, n: int) -> np.ndarray:
    """A model's noise per output (the residual covariance's diagonal); zeros without one."""
    cov = entry.noise_covariance
    return np.sqrt(np.clip(np.diag(np.asarray(cov, dtype=float)), 0.0, None)) if cov else np.zeros(n)


# --- level tensors, cached by the model's fingerprint (Sect. 3.2.1's precomputation) ------------------

def tensor_key(model_sha256: str, predecessor: Grid, successor: Grid, noise_sd: np.ndarray) -> str:
    """sha256 of what a level tensor depends on: the model file's fingerprint, both grids and the noise."""
    payload = {"format": CACHE_FORMAT, "model": model_sha256,
               "predecessor": [predecessor.variables, [e.tolist() for e in predecessor.edges]],
               "successor": [successor.variables, [e.tolist() for e in successor.edges]],
               "noise_sd": [float(x) for x in noise_sd]}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


class TensorCache:
    """Level tensors as plain .npy files named by their key (never pickle); written atomically."""

    def __init__(self, root: Path | None) -> None:
        self.root = root

    def get(self, key: str, shape: tuple[int, ...]) -> np.ndarray | None:
        if self.root is None or not (path := self.root / f"{key}.npy").is_file():
            return None
        try:
            T = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError):
            return None                                   # damaged: recompute and overwrite
        return T if T.shape == shape and T.dtype == np.float64 else None

    def put(self, key: str, T: np.ndarray) -> None:
        if self.root is None:
            return
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = self.root / f".{key}.{os.getpid()}.tmp"
        with open(tmp, "wb") as f:
            np.save(f, np.ascontiguousarray(T, dtype=np.float64), allow_pickle=False)
        os.replace(tmp, self.root / f"{key}.npy")


@dataclass
class LevelTable:
    """One chain level on its grids: T[p, j, k] with p the predecessor's next cell (or the command cell)."""

    obj: str
    grid: Grid
    action_grid: Grid          # the predecessor's grid (the command's for the robot)
    T: np.ndarray
    key: str
    cached: bool
    dependence: float


Forward = Callable[[Level], Callable[[np.ndarray], np.ndarray]]   # a level -> its forward model's predict


def level_tables(levels: list[Level], commands: Grid, grids: list[Grid], forward: Forward,
                 cache: TensorCache) -> list[LevelTable]:
    """Every level's tensor from its learned forward model and its noise (the residual covariance's
    diagonal), from the cache when the model, the grids and the noise are unchanged — so a changed
    level (a new model for one edge) recomputes alone."""
    tables = []
    for k, (level, grid) in enumerate(zip(levels, grids)):
        before = commands if k == 0 else grids[k - 1]
        sd = noise_sd(level.forward, len(grid.variables))
        key = tensor_key(level.forward.sha256, before, grid, sd)
        T = cache.get(key, (before.size, grid.size, grid.size))
        cached = T is not None
        if T is None:
            T = level_tensor(forward(level), before, grid, sd)
            cache.put(key, T)
        tables.append(LevelTable(level.obj, grid, before, T, key, cached, dependence(T)))
    return tables


# --- rewards from the task ---------------------------------------------------------------------------

def region_cells(task: Task, name: str, table: LevelTable) -> np.ndarray:
    """Which of the level's cells lie wholly inside the task's goal region (boolean, C order)."""
    bounds = (task.region or {}).get(table.obj, {})
    inside = np.ones(table.grid.shape, dtype=bool)
    for v, (var, edges) in enumerate(zip(table.grid.variables, table.grid.edges)):
        if var in bounds:
            low, high = bounds[var]
            ok = (edges[:-1] >= low - 1e-9) & (edges[1:] <= high + 1e-9)
            shape = [1] * len(table.grid.shape)
            shape[v] = len(ok)
            inside = inside & ok.reshape(shape)
    if not inside.any():
        raise PlanError(f"no cell of {table.obj}'s grid lies wholly inside task {name}'s goal region",
                        where=f"tasks.{name}.region", hint=f"use more --bins for {table.obj}, or a larger region")
    return inside.ravel()


def task_rewards(task: Task, name: str, tables: list[LevelTable]) -> list[np.ndarray]:
    """Per level R[p, j, k]: on the region's level, `goal_reward` for landing in a goal cell, else
    -`step_cost`; 0 on the other levels (the joint reward is their sum, Eq. 3)."""
    out = []
    for t in tables:
        R = np.zeros(t.T.shape)
        if t.obj in (task.region or {}):
            inside = region_cells(task, name, t)
            R[:] = np.where(inside, task.goal_reward, -task.step_cost)[None, None, :]
        out.append(R)
    return out


# --- removal and partial collapse -----------------------------------------------------------------

@dataclass
class Collapsed:
    """What `solve` made: the solved levels, the policy over their cells, and how it was made."""

    solved: list[LevelTable]            # the top K kept levels, bottom first: the policy's axes
    action_grid: Grid                   # what the policy's integers index: commands, or the state below
    action_object: str                  # "command" or the chain object whose state is the action
    removed: list[tuple[str, float]]    # (object, dependence) of the dropped levels
    dependences: dict[str, float]
    policy: np.ndarray
    values: np.ndarray
    sweeps: int
    residual: float
    seconds: float
    cache_hits: int
    cache_misses: int
    history: list[tuple[int, float, float]] = field(default_factory=list)   # (sweep, residual, seconds)


def solve(p: Pipeline, task_name: str, tables: list[LevelTable], *, collapse_top: int | None = None,
          gamma: float | None = None, tol: float = TOL, remove: bool = True,
          progress: Callable[[int, float, float], None] | None = None) -> Collapsed:
    """Drop the levels meeting the removal condition (interior levels only: the robot acts, the top
    carries the goal), collapse the top `collapse_top` remaining levels (all by default) into one MDP
    and solve it by factored value iteration.

    A removed level i is merged into level i+1: T'_{i+1}[p, j, k] = sum_m Tbar_i[p, m] T_{i+1}[m, j, k],
    Tbar_i its (state-independent) mean row — the predecessor's next state acts on level i+1 directly
    (Sect. 3.2.1). When the solved block does not reach the robot, its action is the state of the
    original level just below it, which the trajectory follower realises (Algorithm 2); a removed level
    just below the block is that level (the car's action is then a joystick reading)."""
    task = p.tasks[task_name]
    regions = set(task.region or {})
    removed = [k for k in range(1, len(tables) - 1)
               if remove and tables[k].obj not in regions and removable(tables[k].T, tol=REMOVAL_TOL)]
    kept = [k for k in range(len(tables)) if k not in removed]
    K = len(kept) if collapse_top is None else collapse_top
    if not 1 <= K <= len(kept):
        raise PlanError(f"--collapse-top {K}: the chain has {len(kept)} levels after removal "
                        f"({', '.join(tables[k].obj for k in kept)})", where="--collapse-top",
                        hint=f"give 1 to {len(kept)}")
    block = kept[-K:]
    missing = regions - {tables[k].obj for k in block}
    if missing:
        raise PlanError(f"task {task_name}'s goal region is on {sorted(missing)}, outside the solved top {K} "
                        f"level(s) {[tables[k].obj for k in block]}", where="--collapse-top",
                        hint="collapse more levels")
    T_levels = []
    for idx, k in enumerate(block):
        T = tables[k].T
        if idx > 0:  # the removed levels between this one and the block level below, topmost first
            for r in range(k - 1, block[idx - 1], -1):
                T = np.einsum("pm,mjk->pjk", tables[r].T.mean(axis=1), T, optimize=True)
        T_levels.append(T)
    solved = [tables[k] for k in block]
    R = task_rewards(task, task_name, solved)
    chain = ChainMDP(T=T_levels, R=R)
    history: list[tuple[int, float, float]] = []
    start = time.perf_counter()

    def report(k: int, bound: float) -> None:
        history.append((k, bound, time.perf_counter() - start))
        if progress is not None:
            progress(k, bound, history[-1][2])

    V, policy = solve_chain(chain, gamma=task.discount if gamma is None else gamma, tol=tol, progress=report)
    action_object = "command" if block[0] == 0 else tables[block[0] - 1].obj
    return Collapsed(solved, tables[block[0]].action_grid, action_object,
                     [(tables[k].obj, tables[k].dependence) for k in removed],
                     {t.obj: t.dependence for t in tables}, policy.astype(np.int32), V,
                     history[-1][0] if history else 0, history[-1][1] if history else 0.0,
                     time.perf_counter() - start,
                     sum(t.cached for t in tables), sum(not t.cached for t in tables), history)


# --- execution: the policy each step, realised down the chain ---------------------------------------

def in_region(task: Task, obs: dict[str, dict[str, Any]]) -> bool:
    return all(lo <= float(obs[obj][v]) <= hi for obj, bounds in (task.region or {}).items()
               for v, (lo, hi) in bounds.items())


@dataclass
class CollapsedPolicy:
    """A solved collapsed MDP in the closed loop (execute.run), Algorithm 2: each step the solved levels'
    cells from the observation and the policy's action there — when the action is a state of a level below,
    the chain controller's command toward it (`move_one_step_toward`), else the robot command itself.
    Done in the task's goal region."""

    p: Pipeline
    task: Task
    policy: np.ndarray
    grids: list[Grid]
    solved: list[str]
    action_grid: Grid
    action_object: str
    controller: ChainController | None
    events: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._centres = self.action_grid.centres()

    def observe(self, obs: dict[str, dict[str, Any]]) -> None:
        pass

    def act(self, obs: dict[str, dict[str, Any]], labels: dict[str, bool]
            ) -> tuple[dict[str, Any], dict[str, np.ndarray] | None] | None:
        if in_region(self.task, obs):
            return None
        cells = tuple(g.cell(np.array([float(obs[obj][v]) for v in g.variables]))
                      for obj, g in zip(self.solved, self.grids))
        target = self._centres[int(self.policy[cells])]
        if self.action_object == "command":
            return {v: (bool(target[i] > 0.5) if self.p.command[v].type == "bool" else float(target[i]))
                    for i, v in enumerate(self.action_grid.variables)}, None
        return self.controller.command(obs, target)  # type: ignore[union-attr]

    def outcome(self, obs: dict[str, dict[str, Any]], done: bool) -> dict[str, Any]:
        return {"success": in_region(self.task, obs), "final": {obj: dict(obs[obj]) for obj in self.solved}}
