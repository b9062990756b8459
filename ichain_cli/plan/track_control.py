"""Following a track down an interaction chain in real time: a feasibility-aware Algorithm 1 and an MPC baseline.

The paper's Algorithm 1 (Sect. 3.2.2) plans the top object's next state, inverts it into the
predecessor's, and recurses down to the robot. Asking the top for a full step along the path fails
where the levels below cannot change fast enough (a slow hand cannot swing a stick round a bend in
one step). `FollowController` keeps every level's next state inside what the levels below can
reach from where they are now:

- what the robot reaches in one step is learned (`Reach`: the per-variable step limits and the shape
  of the observed steps, round or box);
- every level's forward model is compiled into a table (`plan.compiled`), so the whole chain's
  answer to a robot state is a few interpolations: the top's reachable set is the image of the
  robot's reachable set pushed up the chain;
- plans stay where every model was learned (`ChainModel.outside`): a table holds its edge value beyond
  its data, which would make a car whose driver never pushed the stick past 0.9 look no faster at 1.0;
- at plan time a speed profile along the path (`SpeedProfile`, a dynamic programme over arc position
  and speed, standing still included) finds where the path must be taken slowly: consecutive steps
  must ask the robot for states within its reach of each other, so the car slows before bends the
  hand cannot turn through in time, and the path ends where the robot can stop the car;
- each control step picks the best speed from where the robot is now, looks up the robot state for
  that step (the noise-robust inverse as a table) and refines it locally, minimising the expected
  error under the robot's learned execution noise (errors across the path count fully, along it a
  quarter: the metric is the distance to the path);
- what each level's model gets wrong on this run is learned while it runs (`OnlineResidual`) and added
  to its predictions where the run has been.

`MPCController` is what a robotics user would pick instead: a cross-entropy-method model-predictive
controller over the robot's next states, horizon 4, through the same compiled models, with a
contouring cost (squared distance to the path, minus progress along it). `GreedyController` is the
previous Algorithm 1 (per-level step boxes, `follow.ChainController`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ichain_cli.errors import TrackError, UsageError, did_you_mean
from ichain_cli.plan.collapsed import TensorCache
from ichain_cli.plan.compiled import Compiled, Slice, compile_forward, interpolate
from ichain_cli.plan.follow import ChainController, Level, PathTracker, build_levels, chain_to, chain_top
from ichain_cli.spec import Pipeline
from ichain_cli.store.manifest import Manifest, ModelEntry

CONTROLLERS = ("follow", "mpc", "greedy")
DEFAULT_CONTROLLER = "follow"
MARGIN = 0.9            # of the top level's learned step limit: how far the greedy controller heads per step
PLAN_REACH = 0.8        # the speed profile asks the robot for at most this share of its reach per step
OVERREACH_COST = 100.0  # steps a plan would give per share of the robot's reach it asks beyond PLAN_REACH
STOP_COST = 100.0       # steps a plan would give not to reach the end of the path too fast to stop there
OUTSIDE_COST = 1e4      # px^2 per share of a model's span that a plan strays outside its data: a wall, graded
ALONG_WEIGHT = 0.25     # along-path error counts a quarter of cross-path error (the metric ignores it)
SPEEDS = 24
NOISE_SAMPLES = 8
REFINE_SHRINKS = (1.0, 0.25, 0.0625)   # the refinement's successive grids around the best so far, as shares of its radius
BANDWIDTH = 0.05        # the online residuals' kernel width, as a share of the action's range
MIN_SEEN = 8            # steps before the online residuals estimate their bias and noise
MEMORY = 128            # the online residuals keep the latest steps only


@dataclass(frozen=True)
class Reach:
    """What a position-controlled robot reaches in one step, learned from its own level's training steps:
    |delta_i| <= limits_i and |delta / limits|_2 <= norm (norm ~ 1 for a round reach, sqrt(n) for a box)."""

    limits: np.ndarray
    norm: float
    low: np.ndarray         # the robot's variable ranges
    high: np.ndarray

    @classmethod
    def of(cls, level: Level) -> Reach:
        limits = np.where(np.isfinite(level.limits), level.limits, level.high - level.low)
        norm = level.forward.step_norm or float(np.sqrt(len(limits)))
        return cls(np.maximum(limits, 1e-12), float(norm), level.low, level.high)

    def size(self, delta: np.ndarray) -> np.ndarray:
        """How much of the reach each row of `delta` uses (<= 1: reachable)."""
        scaled = np.abs(delta) / self.limits
        return np.maximum(scaled.max(axis=-1), np.linalg.norm(scaled, axis=-1) / self.norm)

    def project(self, current: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """Targets pulled back toward `current` (direction kept) into the reach, within range."""
        delta = targets - current
        used = self.size(delta)
        scale = np.where(used > 1.0, 1.0 / np.maximum(used, 1e-12), 1.0)
        return np.clip(current + delta * scale[..., None], self.low, self.high)


def track_axes(p: Pipeline, top: Level) -> list[int]:
    """Where x and y are among the top level's variables; a TrackError if it has no x and y."""
    if not {"x", "y"} <= set(top.variables):
        raise TrackError(f"a track moves x and y, and '{top.obj}' has {top.variables}", file=p.name)
    return [top.variables.index("x"), top.variables.index("y")]


class ChainModel:
    """The chain's compiled forward models: robot states pushed up to the top, level by level."""

    def __init__(self, p: Pipeline, levels: list[Level], load: Callable[[ModelEntry], Any],
                 support: Callable[[ModelEntry], np.ndarray | None] | None = None,
                 cache: TensorCache | None = None) -> None:
        self.p = p
        self.levels = levels
        self.reach = Reach.of(levels[0])
        self.tables: list[Compiled] = []
        for k in range(1, len(levels)):
            level, below = levels[k], levels[k - 1]
            ranges = [(float(lo), float(hi)) for lo, hi in zip(level.low, level.high)]
            ranges += [(float(lo), float(hi)) for lo, hi in zip(below.low, below.high)]
            self.tables.append(compile_forward(load(level.forward), level.forward, ranges,
                                               support=support(level.forward) if support else None,
                                               cache=cache))
        cov = levels[0].forward.execution_noise_covariance
        d = len(levels[0].variables)
        cov = np.asarray(cov, dtype=float) if cov is not None else np.zeros((d, d))
        w, v = np.linalg.eigh((cov + cov.T) / 2)
        z = np.random.default_rng(0).standard_normal((NOISE_SAMPLES // 2, d))
        self.noise = np.vstack([z, -z]) @ (v * np.sqrt(np.clip(w, 0.0, None))).T   # fixed, antithetic draws
        self.xy = track_axes(p, levels[-1])
        self._step_map: StepMap | None = None
        self._slices: dict[bytes, list[Slice]] = {}

    @property
    def step_map(self) -> StepMap:
        """The chain's step map (built once, on first use: it depends on the models, not on a track)."""
        if self._step_map is None:
            self._step_map = StepMap(self, reference_states(self))
        return self._step_map

    def states(self, obs: dict[str, dict[str, Any]]) -> list[np.ndarray]:
        return [np.array([float(obs[lv.obj][v]) for v in lv.variables]) for lv in self.levels]

    def slices(self, states: list[np.ndarray]) -> list[Slice]:
        """Each level's table with its own state fixed at `states` (kept for the last two sets of states: a
        control step asks for the same ones many times, and the next step for the previous ones)."""
        key = b"".join(np.asarray(s, dtype=float).tobytes() for s in states[1:])
        if key not in self._slices:
            if len(self._slices) >= 2:
                del self._slices[next(iter(self._slices))]
            self._slices[key] = [table.at(states[k]) for k, table in enumerate(self.tables, start=1)]
        return self._slices[key]

    def up(self, states: list[np.ndarray], robot: np.ndarray,
           offsets: list[np.ndarray] | None = None) -> list[np.ndarray]:
        """Every level's next state (rows) for robot next states `robot` (rows), from the current `states`;
        `offsets` (one per level above the robot, rows or one row) are added to each level's prediction."""
        out = [robot]
        for k, table in enumerate(self.slices(states), start=1):
            nxt = table(out[-1])
            if offsets is not None:
                nxt = np.clip(nxt + offsets[k - 1], self.levels[k].low, self.levels[k].high)
            out.append(nxt)
        return out

    def outside(self, chain: list[np.ndarray]) -> np.ndarray:
        """Per row of a pass up the chain (`up`'s or `rollout_step`'s answer), how far the levels' next states
        lie outside where the models above them were learned (in shares of those spans; 0: inside). The
        models are not trusted there: a table holds its edge value beyond its data, so a car whose driver
        never pushed the stick past 0.9 looks as if it went no faster at 1.0."""
        total = np.zeros(len(chain[0]))
        for k, table in enumerate(self.tables, start=1):
            a = chain[k - 1]
            span = np.maximum(table.action_high - table.action_low, 1e-12)
            total += np.sum((np.maximum(table.action_low - a, 0.0) + np.maximum(a - table.action_high, 0.0)) / span,
                            axis=1)
        return total

    def corrections(self, states: list[np.ndarray], robot: np.ndarray, residuals: list[OnlineResidual]
                    ) -> list[np.ndarray]:
        """Per level above the robot, what its online residuals add to its prediction for robot next states
        `robot` (rows), each level read where the corrected level below lands."""
        out, below = [], robot
        for k, table in enumerate(self.slices(states), start=1):
            fix = residuals[k - 1](below)
            out.append(fix)
            below = np.clip(table(below) + fix, self.levels[k].low, self.levels[k].high)
        return out

    def residuals(self) -> list[OnlineResidual]:
        """A fresh online residual model per level above the robot, its kernel scaled by the level below's range."""
        return [OnlineResidual(self.levels[k - 1].high - self.levels[k - 1].low, len(self.levels[k].variables))
                for k in range(1, len(self.levels))]

    def rollout_step(self, states: list[np.ndarray], robot: np.ndarray) -> list[np.ndarray]:
        """Like `up`, with each row's own current states (rows of `states[k]`): one step of many rollouts."""
        out = [robot]
        for k, table in enumerate(self.tables, start=1):
            out.append(table(states[k], out[-1]))
        return out


class OnlineResidual:
    """What one level's compiled model gets wrong on this run, learned while it runs: the residuals
    r = observed s(t+1) - predicted s(t+1), kernel-averaged over the action (the level below's next state)
    and shrunk toward zero by the ratio of noise to bias variance, both estimated from the residuals
    themselves (bias persists from one step to the next, noise does not: the lag-one covariance of the
    residuals is the bias's variance). A model that is right, or a level whose residuals are noise, gets no
    correction; a biased one is corrected where the run has been.

    Offline models come from little data (the paper's 500 steps per edge); the run visits a narrow part of
    the action space over and over, and observes every level after every step.
    """

    def __init__(self, scale: np.ndarray, outputs: int, *, bandwidth: float = BANDWIDTH, min_seen: int = MIN_SEEN
                 ) -> None:
        self.scale = np.maximum(np.asarray(scale, dtype=float), 1e-12) * bandwidth
        self.outputs = outputs
        self.min_seen = min_seen
        self.x: list[np.ndarray] = []
        self.r: list[np.ndarray] = []
        self._prior: np.ndarray | None = None

    def add(self, action: np.ndarray, residual: np.ndarray) -> None:
        self.x.append(np.asarray(action, dtype=float) / self.scale)
        self.r.append(np.asarray(residual, dtype=float))
        del self.x[:-MEMORY], self.r[:-MEMORY]     # a bounded cost per control step
        self._prior = None

    def prior(self) -> np.ndarray:
        """Per output, the pseudo-count noise/bias variance (inf: no correction)."""
        if self._prior is None:
            if len(self.r) < self.min_seen:
                self._prior = np.full(self.outputs, np.inf)
            else:
                r = np.array(self.r)
                bias = np.maximum(np.mean(r[1:] * r[:-1], axis=0), 0.0)
                noise = np.maximum(np.mean(r**2, axis=0) - bias, 1e-18)
                self._prior = np.where(bias > 0, noise / np.maximum(bias, 1e-300), np.inf)
        return self._prior

    def __call__(self, actions: np.ndarray) -> np.ndarray:
        prior = self.prior()
        if not np.isfinite(prior).any():
            return np.zeros((len(actions), len(prior)))
        X, R = np.array(self.x), np.array(self.r)
        d2 = np.sum((actions[:, None, :] / self.scale - X[None, :, :]) ** 2, axis=2)
        w = np.exp(-0.5 * d2)
        return np.where(np.isfinite(prior), (w @ R) / (w.sum(axis=1)[:, None] + prior), 0.0)


def _robot_grid(reach: Reach, samples: int = 20000) -> tuple[np.ndarray, np.ndarray]:
    """(robot states covering its range, the spacing between neighbours per variable): a grid for up to three
    variables (81 or 31 nodes each), random draws beyond."""
    d = len(reach.low)
    if d <= 3:
        per = 81 if d <= 2 else 31
        axes = [np.linspace(lo, hi, per) for lo, hi in zip(reach.low, reach.high)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d), (reach.high - reach.low) / (per - 1)
    return np.random.default_rng(0).uniform(reach.low, reach.high, (samples, d)), (reach.high - reach.low) / 20


class StepMap:
    """The top level's one-step displacement (x, y) as a function of the robot's next state, with the other
    levels at reference states, and its inverse as a table: for a wanted displacement the robot state
    nearest the robot's rest state among those that give it (the least deflected, so the most responsive),
    or the closest one can get."""

    def __init__(self, chain: ChainModel, reference: list[np.ndarray], *, nodes: int = 61) -> None:
        self.chain = chain
        robot, cell = _robot_grid(chain.reach)
        passed = chain.up(reference, robot)
        inside = chain.outside(passed) <= 0.0
        if inside.any():    # only where every model was learned (else: all, and the models' edges)
            robot, passed = robot[inside], [s[inside] for s in passed]
        top = passed[-1]
        disp = top[:, chain.xy] - reference[-1][chain.xy]
        centre = (chain.reach.low + chain.reach.high) / 2
        scale = chain.reach.limits
        still = np.linalg.norm(disp, axis=1)
        rest_cost = still / max(float(still.max()), 1e-12) + 1e-3 * np.linalg.norm((robot - centre) / scale, axis=1)
        self.rest = robot[int(np.argmin(rest_cost))]
        self.vmax = float(np.max(np.abs(disp))) + 1e-9
        self.axis = np.linspace(-self.vmax, self.vmax, nodes)
        wanted = np.stack(np.meshgrid(self.axis, self.axis, indexing="ij"), axis=-1).reshape(-1, 2)
        self.resolution = float(self.axis[1] - self.axis[0])
        noise = chain.levels[-1].forward.noise_covariance
        tol = max(self.resolution / 4, 0.25 * float(np.sqrt(np.mean(np.diag(np.asarray(noise))[chain.xy])))
                  if noise else self.resolution / 4)
        deflection = np.linalg.norm((robot - self.rest) / scale, axis=1)
        best = np.zeros((len(wanted), robot.shape[1]))
        for start in range(0, len(wanted), 128):
            part = wanted[start:start + 128]
            err = np.linalg.norm(disp[None, :, :] - part[:, None, :], axis=2)
            cost = np.maximum(err - tol, 0.0) ** 2 * 1e6 + deflection[None, :] ** 2
            best[start:start + 128] = robot[np.argmin(cost, axis=1)]
        # the grid is coarse where the chain is steep: refine each pick locally, twice, through the chain
        offsets = np.stack(np.meshgrid(*[np.linspace(-1, 1, 9)] * robot.shape[1], indexing="ij"),
                           axis=-1).reshape(-1, robot.shape[1]) if robot.shape[1] <= 3 else \
            np.random.default_rng(1).uniform(-1, 1, (128, robot.shape[1]))
        for shrink in (1.0, 1 / 8):
            cands = np.clip(best[:, None, :] + offsets[None, :, :] * cell * shrink, chain.reach.low, chain.reach.high)
            flat = cands.reshape(-1, robot.shape[1])
            passed = chain.up(reference, flat)
            got = passed[-1][:, chain.xy] - reference[-1][chain.xy]
            err = np.linalg.norm(got.reshape(len(wanted), len(offsets), 2) - wanted[:, None, :], axis=2)
            err = err + OUTSIDE_COST * chain.outside(passed).reshape(len(wanted), len(offsets))
            dev = np.linalg.norm((cands - self.rest) / scale, axis=2)
            pick = np.argmin(np.maximum(err - tol, 0.0) ** 2 * 1e6 + dev**2, axis=1)
            best = cands[np.arange(len(wanted)), pick]
            miss = err[np.arange(len(wanted)), pick]
        self.robot = best.reshape(nodes, nodes, -1)
        self.miss = miss.reshape(nodes, nodes)
        self.table = np.concatenate([self.robot, self.miss[..., None]], axis=-1)
        self.tol = tol

    def inverse(self, disp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(robot state, how far its displacement misses the wanted one) for wanted displacements (rows)."""
        out = interpolate([self.axis, self.axis], self.table, disp)
        outside = np.maximum(np.abs(disp) - self.vmax, 0.0).max(axis=1)
        return out[:, :-1], out[:, -1] + outside


class SpeedProfile:
    """How fast to take each part of the path (a dynamic programme over arc position and speed).

    A step from arc position i at speed j asks the robot for the state `robot[i, j]` that moves the top
    from P[i] to P[i + n_j]. From arriving at i with speed j_in (the robot at the state that step asked
    for), the next step's robot state should lie within PLAN_REACH of the robot's reach (beyond, each
    share of the reach costs OVERREACH_COST steps); `cost[i, j_in]` is the least number of steps (plus a
    small price on the robot's moves) to the end of the path.
    Speed 0 stands still for a step (the robot at rest): a sharp bend can need it where the robot cannot
    swing from one side of a dead zone to the other in one step.
    """

    def __init__(self, points: np.ndarray, step_map: StepMap, reach: Reach, *, speeds: int = SPEEDS,
                 smooth: float = 0.05) -> None:
        m = len(points) - 1
        self.speeds = np.arange(0, speeds + 1) * step_map.vmax / speeds
        self.n = np.concatenate([[0], np.maximum(1, np.round(self.speeds[1:]).astype(int))])
        count = speeds + 1
        i = np.arange(m + 1)
        self.next = np.minimum(i[:, None] + self.n[None, :], m)                     # (M+1, J)
        disp = (points[self.next] - points[i][:, None, :]).reshape(-1, 2)
        robot, miss = step_map.inverse(disp)
        self.robot = robot.reshape(m + 1, count, -1)
        self.robot[:, 0] = step_map.rest
        self.tolerance = max(2 * step_map.tol, 0.5 * step_map.resolution)    # how far a step may miss, px
        self.valid = (miss <= self.tolerance).reshape(m + 1, count)
        self.valid[:, 0] = True
        self.reach = reach
        self.smooth = smooth
        previous = np.maximum(i[:, None] - self.n[None, :], 0)
        arriving = self.robot[previous, np.arange(count)[None, :]]                   # (M+1, J_in, d)
        arriving[i[:, None] - self.n[None, :] < 0] = step_map.rest
        # the last step must leave the robot able to stop the top there: a car that reaches the end of its track
        # at full speed lands past it whenever it falls a little short and needs one more step
        self.end = m
        self.stop = np.where(reach.size(step_map.rest - self.robot) <= PLAN_REACH, 0.0, STOP_COST)
        cost = np.full((m + 1, count), np.inf)
        cost[m] = 0.0
        for k in range(m - 1, -1, -1):
            cost[k, 0] = self._best(k, arriving[k, :1], cost, stay=False)[1][0]   # after standing still: moving on
            cost[k, 1:] = self._best(k, arriving[k, 1:], cost)[1]
        self.cost = cost

    def _best(self, k: int, robot_now: np.ndarray, cost: np.ndarray, stay: bool = True
              ) -> tuple[np.ndarray, np.ndarray]:
        """(best speed index, its cost) per row of `robot_now` at arc index k."""
        ahead = cost[self.next[k], np.arange(len(self.speeds))]
        ahead = np.where(self.next[k] == self.end, self.stop[k], ahead)
        ahead = np.where(self.valid[k], ahead, np.inf)
        if not stay:
            ahead[0] = np.inf
        delta = self.robot[k][None, :, :] - robot_now[:, None, :]
        used = self.reach.size(delta)
        scaled = (delta / self.reach.limits) ** 2
        # asking for more than PLAN_REACH is priced, not forbidden: where a bend is too sharp for any plan
        # (a wide dead zone to swing the hand across), the least bad one is still the plan
        total = 1.0 + self.smooth * scaled.sum(axis=-1) + ahead[None, :] \
            + OVERREACH_COST * np.maximum(used - PLAN_REACH, 0.0)
        pick = np.argmin(total, axis=1)
        return pick, total[np.arange(len(robot_now)), pick]

    def choose(self, k: int, robot_now: np.ndarray) -> int:
        """The speed index to take from arc index k with the robot at `robot_now`: the best feasible one;
        where none is (the robot is behind the plan), the one whose robot state is nearest in reach."""
        pick, value = self._best(k, robot_now[None, :], self.cost)
        if np.isfinite(value[0]):
            return int(pick[0])
        used = self.reach.size(self.robot[k] - robot_now)
        ahead = np.where(np.isfinite(self.cost[self.next[k], np.arange(len(self.speeds))]), 0.0, 1.0)
        return int(np.argmin(used + ahead + np.where(self.valid[k], 0.0, 10.0)))


class TrackController(Protocol):
    """Follows one track: `command(obs)` is (the robot command, the next state planned per object), or
    (None, {}) once the path is finished; `tracker` says how far along the path the top object (`top`) is."""

    top: str
    tracker: PathTracker

    def command(self, obs: dict[str, dict[str, Any]]) -> tuple[dict[str, Any] | None, dict[str, np.ndarray]]: ...


def _as_command(p: Pipeline, robot: Level, state: np.ndarray) -> dict[str, Any]:
    values = {v: state[i] for i, v in enumerate(robot.variables)}
    return {v: (bool(values[v]) if p.command[v].type == "bool" else float(values[v])) for v in p.command}


def _progress(chain: ChainModel, tracker: PathTracker, obs: dict[str, dict[str, Any]]
              ) -> tuple[list[np.ndarray], np.ndarray, int] | None:
    """(every level's state, the top's x and y, its arc position in whole px) with the tracker moved on to
    where the top is; None once the path is finished."""
    states = chain.states(obs)
    here = states[-1][chain.xy]
    _, done = tracker.target(here)
    return None if done else (states, here, int(round(tracker.progress)))


def _resample(dense: np.ndarray, arc: np.ndarray, spacing: float = 1.0) -> np.ndarray:
    at = np.arange(0.0, arc[-1] + 1e-9, spacing)
    if at[-1] < arc[-1]:
        at = np.append(at, arc[-1])
    return np.column_stack([np.interp(at, arc, dense[:, 0]), np.interp(at, arc, dense[:, 1])])


class FollowController:
    """The feasibility-aware Algorithm 1 (see the module's docstring)."""

    def __init__(self, chain: ChainModel, waypoints: np.ndarray, *, refine: float = 0.2, adapt: bool = True) -> None:
        self.chain = chain
        self.residuals = chain.residuals() if adapt else None
        self._last: list[np.ndarray] | None = None
        self.levels = chain.levels
        self.top = chain.levels[-1].obj
        self.p = chain.p
        self.step_map = chain.step_map
        self.tracker = PathTracker(waypoints, self.step_map.vmax)
        self.points = _resample(self.tracker.dense, self.tracker.arc)
        self.profile = SpeedProfile(self.points, self.step_map, chain.reach)
        self.refine = refine
        axis = np.linspace(-1.0, 1.0, 7)
        d = len(chain.reach.limits)
        self.offsets = np.stack(np.meshgrid(*[axis] * d, indexing="ij"), axis=-1).reshape(-1, d) if d <= 3 else \
            np.random.default_rng(0).uniform(-1.0, 1.0, (256, d))

    def _score(self, states: list[np.ndarray], cands: np.ndarray, target: np.ndarray, tangent: np.ndarray
               ) -> np.ndarray:
        """Expected weighted squared error at the target of each candidate robot state, under the learned
        execution noise (the robot lands around where it is sent, within its range)."""
        reach = self.chain.reach
        noisy = np.clip((cands[:, None, :] + self.chain.noise[None, :, :]).reshape(-1, cands.shape[1]),
                        reach.low, reach.high)
        offsets = None
        if self.residuals is not None:
            # read at each candidate, not at each noisy landing: the noise is far below the kernel's width
            offsets = [np.repeat(c, len(self.chain.noise), axis=0)
                       for c in self.chain.corrections(states, cands, self.residuals)]
        passed = self.chain.up(states, noisy, offsets)
        top = passed[-1][:, self.chain.xy] - target
        along = top @ tangent
        across = top - along[:, None] * tangent
        err = np.sum(across**2, axis=1) + ALONG_WEIGHT * along**2 + OUTSIDE_COST * self.chain.outside(passed)
        return err.reshape(len(cands), -1).mean(axis=1)

    def command(self, obs: dict[str, dict[str, Any]]) -> tuple[dict[str, Any] | None, dict[str, np.ndarray]]:
        chain, profile = self.chain, self.profile
        where = _progress(chain, self.tracker, obs)
        if where is None:
            return None, {}
        states, here, k = where
        self._learn(states)
        m = len(self.points) - 1
        k = min(k, m - 1)
        reach = chain.reach
        j = profile.choose(k, states[0])
        goal_index = int(profile.next[k, j])
        target = self.points[goal_index]
        tangent = self.points[min(goal_index + 1, m)] - self.points[max(goal_index - 1, 0)]
        tangent = tangent / max(float(np.linalg.norm(tangent)), 1e-12)
        wanted, miss = self.step_map.inverse((target - here)[None, :])
        # a displacement the chain cannot make (the car lags the plan at its top speed) would send the robot as
        # deep as it goes for a sliver more, too deep to turn at the next bend: start from the plan's own state
        seed = reach.project(states[0], wanted if miss[0] <= profile.tolerance else profile.robot[k, j][None, :])[0]
        radius = self.refine * reach.limits
        best = seed
        for shrink in REFINE_SHRINKS:
            cands = reach.project(states[0], best + self.offsets * radius * shrink)
            cands = np.vstack([best[None, :], cands])
            best = cands[int(np.argmin(self._score(states, cands, target, tangent)))]
        offsets = chain.corrections(states, best[None, :], self.residuals) if self.residuals is not None else None
        planned = {lv.obj: s[0] for lv, s in zip(self.levels, chain.up(states, best[None, :], offsets))}
        return _as_command(self.p, self.levels[0], best), planned

    def _learn(self, states: list[np.ndarray]) -> None:
        """Feed the online residuals what each level's model would have predicted for the step just made,
        given where the level below actually went."""
        if self.residuals is not None and self._last is not None:
            for k, table in enumerate(self.chain.slices(self._last), start=1):
                self.residuals[k - 1].add(states[k - 1], states[k] - table(states[k - 1][None, :])[0])
        self._last = states


class MPCController:
    """Sampling MPC (the cross-entropy method) over the robot's next states for `horizon` steps, through the
    compiled models; cost: squared distance of the top to the path at each step, minus `progress_weight`
    times the arc gained by the end of the horizon. The first state of the best plan is sent; the plan is
    shifted to warm-start the next step."""

    def __init__(self, chain: ChainModel, waypoints: np.ndarray, *, horizon: int = 4, samples: int = 128,
                 iterations: int = 4, elites: int = 12, progress_weight: float = 0.1, seed: int = 0) -> None:
        self.chain = chain
        self.levels = chain.levels
        self.top = chain.levels[-1].obj
        self.p = chain.p
        vmax = chain.step_map.vmax
        self.tracker = PathTracker(waypoints, vmax)
        self.points = _resample(self.tracker.dense, self.tracker.arc)
        self.vmax = vmax
        self.horizon, self.samples, self.iterations, self.elites = horizon, samples, iterations, elites
        self.progress_weight = progress_weight
        self.rng = np.random.default_rng(seed)
        self.mean: np.ndarray | None = None

    def command(self, obs: dict[str, dict[str, Any]]) -> tuple[dict[str, Any] | None, dict[str, np.ndarray]]:
        chain = self.chain
        where = _progress(chain, self.tracker, obs)
        if where is None:
            return None, {}
        states, _, k = where
        m = len(self.points) - 1
        k = min(k, m)
        window = self.points[max(0, k - 5): min(m, k + int(self.horizon * self.vmax) + 10) + 1]
        base = max(0, k - 5)
        reach = chain.reach
        d = len(reach.limits)
        mean = np.zeros((self.horizon, d)) if self.mean is None else np.vstack([self.mean[1:], self.mean[-1:] * 0])
        std = np.tile(0.5 * reach.limits, (self.horizon, 1))
        best_plan, best_cost = None, np.inf
        for _ in range(self.iterations):
            moves = mean[None] + std[None] * self.rng.standard_normal((self.samples, self.horizon, d))
            moves[0] = mean
            cost = np.zeros(self.samples)
            now = [np.repeat(s[None, :], self.samples, 0) for s in states]
            robot = now[0]
            for h in range(self.horizon):
                robot = reach.project(robot, robot + moves[:, h])
                moves[:, h] = robot - now[0]
                now = chain.rollout_step(now, robot)
                top = now[-1][:, chain.xy]
                dist = np.sum((top[:, None, :] - window[None, :, :]) ** 2, axis=2)
                nearest = np.argmin(dist, axis=1)
                cost += dist[np.arange(self.samples), nearest] + OUTSIDE_COST * chain.outside(now)
            cost -= self.progress_weight * (base + nearest - k)
            order = np.argsort(cost)[: self.elites]
            if cost[order[0]] < best_cost:
                best_cost, best_plan = float(cost[order[0]]), moves[order[0]].copy()
            mean = moves[order].mean(axis=0)
            std = moves[order].std(axis=0) + 1e-3 * reach.limits
        assert best_plan is not None
        self.mean = best_plan
        target = reach.project(states[0], states[0] + best_plan[0][None, :])[0]
        planned = {lv.obj: s[0] for lv, s in zip(self.levels, chain.up(states, target[None, :]))}
        return _as_command(self.p, self.levels[0], target), planned


class GreedyController:
    """The previous Algorithm 1: per-level step boxes, heading as far along the path as one step goes
    (`follow.ChainController` with `PathTracker`)."""

    def __init__(self, p: Pipeline, levels: list[Level], load: Callable[[ModelEntry], Any],
                 waypoints: np.ndarray, margin: float = MARGIN) -> None:
        self.inner = ChainController(p, levels, load, margin=margin)
        self.levels = levels
        self.top = levels[-1].obj
        self.tracker = PathTracker(waypoints, float(np.min(levels[-1].limits)) * margin)
        self.xy = track_axes(p, levels[-1])

    def command(self, obs: dict[str, dict[str, Any]]) -> tuple[dict[str, Any] | None, dict[str, np.ndarray]]:
        top = self.levels[-1]
        current = self.inner.state(obs, top)
        goal, done = self.tracker.target(current[self.xy])
        if done:
            return None, {}
        full = current.copy()
        full[self.xy] = goal
        return self.inner.command(obs, full)


def reference_states(chain: ChainModel) -> list[np.ndarray]:
    """Each level's state where the step map is drawn: the middle of its range."""
    return [(lv.low + lv.high) / 2 for lv in chain.levels]


def check_controller(kind: str, where: str | None = None) -> str:
    """`kind` if it names a controller, else a UsageError naming the choices and the closest one."""
    if kind not in CONTROLLERS:
        raise UsageError(f"unknown controller '{kind}' ({did_you_mean(kind, CONTROLLERS)})", where=where)
    return kind


def build_track_controller(p: Pipeline, manifest: Manifest, load: Callable[[ModelEntry], Any],
                           waypoints: np.ndarray, kind: str = DEFAULT_CONTROLLER, *,
                           support: Callable[[ModelEntry], np.ndarray | None] | None = None,
                           chain: ChainModel | None = None, cache: TensorCache | None = None) -> TrackController:
    """A controller of `kind` (follow | mpc | greedy) for the pipeline's chain, from the store's models.
    `chain` reuses compiled models across tracks; `cache` keeps the compiled tables between runs."""
    check_controller(kind)
    levels = chain.levels if chain is not None else \
        build_levels(p, manifest, chain_to(p, chain_top(p)), inverses=kind == "greedy")
    if kind == "greedy":
        return GreedyController(p, levels, load, waypoints)
    chain = chain or ChainModel(p, levels, load, support, cache)
    if kind == "mpc":
        return MPCController(chain, waypoints)
    return FollowController(chain, waypoints)


__all__ = ["CONTROLLERS", "track_axes", "ChainModel", "DEFAULT_CONTROLLER", "FollowController", "GreedyController",
           "MPCController", "Reach", "SpeedProfile", "StepMap", "TrackController", "build_track_controller",
           "check_controller", "reference_states"]
