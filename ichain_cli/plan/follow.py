"""Successive trajectory following down an interaction chain: the paper's Algorithm 1 (Sect. 3.2.2)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ichain_cli.errors import PlanError, SpecError, did_you_mean
from ichain_cli.learn.fit import predict
from ichain_cli.learn.segment import robot_edge
from ichain_cli.plan.planfile import CollapsedPlan, Plan, PlanLevel
from ichain_cli.spec import Pipeline
from ichain_cli.store.manifest import Manifest, ModelEntry


@dataclass(frozen=True)
class Level:
    """One object of the chain, with the learned models of the edge that drives it."""

    obj: str
    variables: list[str]
    edge: str
    forward: ModelEntry
    inverse: ModelEntry | None
    limits: np.ndarray      # what the level can do in one step, per variable (learned)
    low: np.ndarray
    high: np.ndarray


def chain_to(p: Pipeline, top: str) -> list[str]:
    """The objects from the robot up to `top` along always-active edges (an interaction chain)."""
    if top not in p.objects:
        raise SpecError(f"unknown object '{top}' ({did_you_mean(top, p.objects)})", file=p.name)
    parents = {e.to: e.from_ for e in p.interactions if e.always_active}
    chain = [top]
    while chain[-1] != p.robot:
        if chain[-1] not in parents:
            raise PlanError(f"no chain of always-active edges from the robot '{p.robot}' to '{top}'", file=p.name,
                            hint="trajectory following needs a chain; graphs need activation skills")
        chain.append(parents[chain[-1]])
    return chain[::-1]


def chain_top(p: Pipeline) -> str:
    """The far end of the chain of always-active edges that starts at the robot."""
    children: dict[str, list[str]] = {}
    for e in p.interactions:
        if e.always_active:
            children.setdefault(e.from_, []).append(e.to)
    node = p.robot
    while len(children.get(node, [])) == 1:
        node = children[node][0]
    if node == p.robot:
        raise PlanError(f"no always-active edge leaves the robot '{p.robot}'", file=p.name,
                        hint="trajectory following needs a chain of always-active edges")
    return node


def build_levels(p: Pipeline, manifest: Manifest, chain: list[str], *, inverses: bool = True) -> list[Level]:
    """Levels robot..top with their stored models; a missing model is a PlanError naming the edge. Without
    `inverses` only forward models are needed (controllers that search through them)."""
    levels = []
    for k, obj in enumerate(chain):
        edge = robot_edge(p) if k == 0 else f"{chain[k - 1]}/{obj}"
        entry = manifest.edges.get(edge)
        forward = entry.models.get("forward") if entry else None
        inverse = entry.models.get("inverse") if entry else None
        if forward is None or (inverses and k > 0 and inverse is None):
            why = "; ".join(f"{r}: {w}" for r, w in entry.missing.items()) if entry else "not in the store"
            raise PlanError(f"the store has no {'forward' if forward is None else 'inverse'} model for edge {edge} "
                            f"({why})", hint="learn it from logs that cover both objects")
        variables = list(p.objects[obj].variables)
        limits = np.array([(forward.step_limits or {}).get(f"{obj}.{v}", np.inf) for v in variables])
        rng = [p.objects[obj].variables[v].range or (0.0, 1.0) for v in variables]
        levels.append(Level(obj, variables, edge, forward, inverse, limits,
                            np.array([r[0] for r in rng]), np.array([r[1] for r in rng])))
    if set(p.command) != set(levels[0].variables):
        raise PlanError(f"the robot command {sorted(p.command)} does not name the robot's state variables "
                        f"{levels[0].variables}", hint="trajectory following sends the robot its next state as target")
    return levels


def state_plan(level: Level, current: np.ndarray, goal: np.ndarray, margin: float = 1.0) -> np.ndarray:
    """The next state on the way from `current` to `goal` that the level can reach in one step: the whole
    move scaled down (direction kept) until no variable moves more than its learned step limit."""
    move = goal - current
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.where(np.abs(move) > 1e-12, margin * level.limits / np.abs(move), np.inf)
    scale = min(1.0, float(np.min(ratios)))
    return np.clip(current + scale * move, level.low, level.high)


class ChainController:
    """Algorithm 1: each step, from the re-read state, plan the top object's next state toward its goal,
    invert it into the predecessor's required next state, and recurse down to the robot, whose
    command is that next state (the robot is position-controlled: "control robot toward s_1")."""

    def __init__(self, p: Pipeline, levels: list[Level], load: Callable[[ModelEntry], Any], margin: float = 0.9) -> None:
        self.p = p
        self.levels = levels
        self.load = load
        self.margin = margin
        for level in levels:  # load (and verify) every model before the first step
            load(level.forward)
            if level.inverse is not None:
                load(level.inverse)

    def action_noise(self, k: int) -> np.ndarray | None:
        """The learned covariance of where level k's action (the state of level k - 1) lands around where
        it is sent, when level k's edge asks for `inverse_noise: expected` on a numeric inverse; else None.

        The robot lands around its command with its learned execution noise; any other level lands
        around its planned state with its forward model's residual noise. None too when the store has
        no such estimate (a store learned before it was recorded: `ichain learn --refit` adds it).
        """
        level = self.levels[k]
        edge = self.p.edges.get(level.edge)
        if edge is None or edge.estimator.inverse_noise != "expected" or level.inverse is None \
                or level.inverse.method != "numeric":
            return None
        below = self.levels[k - 1].forward
        cov = below.execution_noise_covariance if k - 1 == 0 else below.noise_covariance
        return None if cov is None else np.asarray(cov, dtype=float)

    def state(self, obs: dict[str, dict[str, Any]], level: Level) -> np.ndarray:
        return np.array([float(obs[level.obj][v]) for v in level.variables])

    def command(self, obs: dict[str, dict[str, Any]], goal: np.ndarray) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(robot command, the next state planned for each level) for one control step toward `goal`."""
        planned: dict[str, np.ndarray] = {}
        for k in range(len(self.levels) - 1, 0, -1):
            level = self.levels[k]
            current = self.state(obs, level)
            nxt = state_plan(level, current, goal, self.margin)
            planned[level.obj] = nxt
            x = np.hstack([current, nxt])[None, :]
            goal = predict(self.load(level.inverse), level.inverse, x,  # type: ignore[arg-type]
                           action_noise=self.action_noise(k))[0]
        robot = self.levels[0]
        nxt = state_plan(robot, self.state(obs, robot), goal, 1.0)
        planned[robot.obj] = nxt
        command = {v: nxt[i] for i, v in enumerate(robot.variables)}
        return {v: (bool(command[v]) if self.p.command[v].type == "bool" else float(command[v]))
                for v in self.p.command}, planned


class PathTracker:
    """Where the top object should head next on a path: as far along it as one step can go, never
    cutting a corner, ending at the last waypoint (paper Sect. 5.1's trajectory following)."""

    def __init__(self, waypoints: np.ndarray, reach: float, spacing: float = 0.5, corner_deg: float = 10.0) -> None:
        self.waypoints = np.asarray(waypoints, dtype=float)
        pts = [self.waypoints[0]]
        for a, b in zip(self.waypoints[:-1], self.waypoints[1:]):
            n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing)))
            pts.extend(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
        self.dense = np.array(pts)
        seg = np.linalg.norm(np.diff(self.dense, axis=0), axis=1)
        self.arc = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(self.arc[-1])
        self.reach = reach
        # corners: waypoints where the heading turns by more than corner_deg
        heading = np.diff(self.waypoints, axis=0)
        corners = []
        wp_arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(heading, axis=1))])
        for i in range(1, len(heading)):
            a, b = heading[i - 1], heading[i]
            if np.linalg.norm(a) > 0 and np.linalg.norm(b) > 0:
                cos = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
                if np.degrees(np.arccos(np.clip(cos, -1, 1))) > corner_deg:
                    corners.append(wp_arc[i])
        self.corners = np.array(corners)
        self.progress = 0.0

    def point_at(self, s: float) -> np.ndarray:
        i = int(np.clip(np.searchsorted(self.arc, s), 0, len(self.dense) - 1))
        return self.dense[i]

    def target(self, position: np.ndarray) -> tuple[np.ndarray, bool]:
        """(the point to head for, whether the path is finished)."""
        window = (self.arc >= self.progress - self.reach) & (self.arc <= self.progress + 2 * self.reach)
        idx = np.flatnonzero(window)
        near = idx[np.argmin(np.linalg.norm(self.dense[idx] - position, axis=1))]
        self.progress = max(self.progress, float(self.arc[near]))
        goal = min(self.progress + self.reach, self.length)
        ahead = self.corners[self.corners > self.progress + 1e-6]
        if ahead.size:
            goal = min(goal, float(ahead[0]))
        done = self.progress >= self.length - 0.5
        return self.point_at(goal), done


def tracking_error(executed: np.ndarray, path: np.ndarray) -> tuple[float, float]:
    """The paper's metric (Sect. 5.1): mean (and max) over executed positions of the distance to the
    discretised commanded path."""
    executed, path = np.asarray(executed, dtype=float), np.asarray(path, dtype=float)
    rows = max(1, (1 << 22) // max(len(path), 1))   # positions per block: about 4M distances (64 MB) at a time
    d = np.concatenate([np.linalg.norm(executed[k:k + rows, None, :] - path[None, :, :], axis=2).min(axis=1)
                        for k in range(0, len(executed), rows)])
    return float(d.mean()), float(d.max())


def plan_levels(levels: list[Level]) -> list[PlanLevel]:
    """The levels as a plan file records them: edge, one-step limits and the fingerprints of their models."""
    return [PlanLevel(object=lv.obj, edge=lv.edge,
                      step_limits={v: float(x) for v, x in zip(lv.variables, lv.limits)},
                      forward_sha256=lv.forward.sha256,
                      inverse_sha256=lv.inverse.sha256 if lv.inverse is not None else None) for lv in levels]


def check_plan_models(plan: Plan | CollapsedPlan, levels: list[Level], shown: str) -> None:
    """Refuse a plan that does not describe the store's chain as it is: another chain, another edge per level,
    models changed since it was made, or recorded step limits that are not the store's (an edited plan:
    execution uses the store's, so a plan saying otherwise would mislead whoever reads it)."""
    again = "make the plan again with ichain plan"
    mine = [lv.obj for lv in levels]
    if plan.chain != mine or [lv.object for lv in plan.levels] != mine:
        raise PlanError(f"the plan's chain {' -> '.join(plan.chain)} (levels "
                        f"{' -> '.join(lv.object for lv in plan.levels)}) is not the store's {' -> '.join(mine)}",
                        file=shown, where="chain", hint=again)
    for k, (old, new) in enumerate(zip(plan.levels, plan_levels(levels))):
        if old.edge != new.edge:
            raise PlanError(f"level {old.object} is driven by {old.edge} in the plan, by {new.edge} in the store",
                            file=shown, where=f"levels[{k}].edge", hint=again)
        if (old.forward_sha256, old.inverse_sha256) != (new.forward_sha256, new.inverse_sha256):
            raise PlanError(f"the models of edge {old.edge} changed since the plan was made", file=shown,
                            where=f"levels[{k}]", hint=again)
        if old.step_limits.keys() != new.step_limits.keys() or any(
                not math.isclose(old.step_limits[v], new.step_limits[v], rel_tol=1e-9, abs_tol=1e-12)
                for v in new.step_limits):
            raise PlanError(f"step limits {old.step_limits} are not the store's {new.step_limits}", file=shown,
                            where=f"levels[{k}].step_limits",
                            hint="they are recorded from the store, not read back: " + again)
    if isinstance(plan, CollapsedPlan) and plan.follow != mine[: len(plan.follow)]:
        raise PlanError(f"follow {plan.follow} is not the start of the chain {mine}", file=shown, where="follow",
                        hint=again)
