"""Track following with a monolithic policy (`learn.monolithic`): the baselines' controller, in the same closed
loop and with the same metrics as the chain's (`execute.TrackPolicy`)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ichain_cli.plan.follow import PathTracker
from ichain_cli.plan.track_control import MARGIN
from ichain_cli.spec import Pipeline

# (every object's state at t, robot first, as rows; the top's wanted next state, rows) -> commands (rows)
ChainPolicy = Callable[[list[np.ndarray], np.ndarray], np.ndarray]


def learned_reach(top_steps: np.ndarray, margin: float = MARGIN) -> float:
    """How far along the path to head each step: `margin` of the top's step limit along x and y, learned as a
    forward model's is (the 99th percentile of |top(t+1) - top(t)| per variable; the smaller of the two), as
    Algorithm 1's greedy controller heads `margin` of its top level's limit."""
    limits = np.percentile(np.abs(np.asarray(top_steps, dtype=float)), 99, axis=0)
    return margin * float(np.min(limits))


class PolicyController:
    """A TrackController from a chain policy: each step the point `reach` along the path from the top
    (`PathTracker`, never cutting a corner), and the command the policy gives for getting the top there."""

    def __init__(self, p: Pipeline, chain: list[str], policy: ChainPolicy, waypoints: np.ndarray, reach: float) -> None:
        self.p = p
        self.chain = list(chain)
        self.top = self.chain[-1]
        self.policy = policy
        self.tracker = PathTracker(waypoints, reach)
        self.variables = {obj: list(p.objects[obj].variables) for obj in self.chain}
        top_vars = self.variables[self.top]
        self.xy = [top_vars.index("x"), top_vars.index("y")]

    def command(self, obs: dict[str, dict[str, Any]]) -> tuple[dict[str, Any] | None, dict[str, np.ndarray]]:
        states = [np.array([float(obs[obj][v]) for v in self.variables[obj]]) for obj in self.chain]
        goal, done = self.tracker.target(states[-1][self.xy])
        if done:
            return None, {}
        wanted = states[-1].copy()
        wanted[self.xy] = goal
        out = self.policy([s[None, :] for s in states], wanted[None, :])[0]
        command = {v: (bool(out[k]) if var.type == "bool" else float(out[k]))
                   for k, (v, var) in enumerate(self.p.command.items())}
        return command, {self.top: wanted}


__all__ = ["ChainPolicy", "PolicyController", "learned_reach"]
