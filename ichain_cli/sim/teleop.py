"""The scripted teleoperator the graph simulators' demonstrators share: a motion as legs, followed with an operator's aim and shake."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from ichain_cli.logs.frames import Step
from ichain_cli.sim.demos import rollout

Vec3 = tuple[float, float, float]
Obs = dict[str, dict[str, Any]]

# The operator's aim is off by a small error drawn once per leg of a motion, plus a little shake
# each step; for presses and grasps the aim is finer, as a careful operator's is.
TELEOP_AIM_M = 0.003
TELEOP_FINE_AIM_M = 0.0015
TELEOP_SHAKE_M = 0.001
TELEOP_SHAKE_RAD = 0.01
ARRIVE_TOL_M = 0.01
ARRIVE_TOL_RAD = 0.05
LEG_SLACK_STEPS = 25          # a leg that has not arrived after this many steps (beyond its hold) is given up


@dataclass
class Leg:
    """One leg of a scripted motion: drive the hand to `target` with `theta` and `closed`, then hold.

    `target` may be a function of the observation when the leg starts (e.g. where the cup is). The
    leg ends once the hand has arrived and held `hold` more steps, and `until` (if given) holds or
    `max_hold` steps have passed.
    """

    target: Vec3 | Callable[[Obs], Vec3]
    theta: float = 0.0
    closed: bool = False
    hold: int = 0
    until: Callable[[Obs], bool] | None = None
    max_hold: int = 0
    aim_m: float = TELEOP_AIM_M


class Teleop:
    """A policy(obs, info) that follows a list of legs like a teleoperator, and returns None when done."""

    def __init__(self, legs: list[Leg], rng: np.random.Generator) -> None:
        self.legs = legs
        self.rng = rng
        self.i = 0
        self.aim: np.ndarray | None = None
        self.arrived = 0
        self.taken = 0

    def __call__(self, obs: Obs, info: dict[str, Any]) -> dict[str, Any] | None:
        hand = _hand_xyz(obs)
        while self.i < len(self.legs):
            leg = self.legs[self.i]
            if self.aim is None:
                base = leg.target(obs) if callable(leg.target) else leg.target
                self.aim = np.asarray(base, dtype=float) + self.rng.normal(0.0, leg.aim_m, 3)
                self.arrived = self.taken = 0
            at = (float(np.linalg.norm(hand - self.aim)) <= ARRIVE_TOL_M
                  and abs(obs["hand"]["theta"] - leg.theta) <= ARRIVE_TOL_RAD and obs["hand"]["closed"] == leg.closed)
            self.arrived += at
            held = self.arrived > leg.hold
            waited = leg.until is None or leg.until(obs) or self.arrived > max(leg.hold, leg.max_hold)
            if (held and waited) or self.taken >= max(leg.hold, leg.max_hold) + LEG_SLACK_STEPS:
                self.i += 1
                self.aim = None
                continue
            self.taken += 1
            aim = self.aim + self.rng.normal(0.0, TELEOP_SHAKE_M, 3)
            theta = leg.theta + self.rng.normal(0.0, TELEOP_SHAKE_RAD) if leg.theta > 0 else 0.0
            return {"x": float(aim[0]), "y": float(aim[1]), "z": float(aim[2]),
                    "theta": float(np.clip(theta, 0.0, 2.0)), "closed": bool(leg.closed)}
        return None


def _hand_xyz(obs: Obs) -> np.ndarray:
    return np.array([obs["hand"]["x"], obs["hand"]["y"], obs["hand"]["z"]])


def here(z: float | None = None, dx: float = 0.0, dy: float = 0.0) -> Callable[[Obs], Vec3]:
    """A target where the hand is now, optionally at height `z` and shifted by (`dx`, `dy`)."""
    def target(obs: Obs) -> Vec3:
        h = obs["hand"]
        return (h["x"] + dx, h["y"] + dy, h["z"] if z is None else z)
    return target


def uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    """A float drawn uniformly within `bounds` (one draw of `rng`)."""
    return float(rng.uniform(*bounds))


def run_legs(legs: list[Leg], options: dict, env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """Reset `env` with `options` (the seed drawn from `rng`) and follow `legs` with a Teleop, for at most `steps` steps."""
    seed = int(rng.integers(2**31))
    yield from rollout(env, Teleop(legs, rng), seed=seed, steps=steps, options=options)
