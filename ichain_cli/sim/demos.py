"""Scripted demonstrators: how `ichain record` turns a simulator into labelled demonstration logs."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from ichain_cli.logs.frames import Command, Step
from ichain_cli.sim.protocol import gymnasium_answer, sample_command
from ichain_cli.spec import Pipeline

Policy = Callable[[dict[str, dict[str, Any]], dict[str, Any]], "Command | None"]


@dataclass(frozen=True)
class Demonstration:
    """A kind of demonstration a domain offers, like the paper's data sources (Sect. 5).

    `run(env, rng, steps)` yields the episode's Steps; `objects` are the objects its logs cover (None:
    all), `log_command` whether the robot command is logged, `steps` the default episode length,
    `default` whether `ichain record` writes it when no --kind is given.
    """

    kind: str
    source: Literal["robot", "human", "sim"]
    description: str
    run: Callable[[gym.Env, np.random.Generator, int], Iterator[Step]]
    objects: tuple[str, ...] | None = None
    log_command: bool = True
    steps: int = 100
    default: bool = True


class DemonstrationsOf:
    """A simulator class's `demonstrations`, read from the `DEMONSTRATIONS` of the module its scripted
    demonstrators live in, imported when first asked for: the demonstrators import the simulator, so the
    simulator's own module cannot import them."""

    def __init__(self, module: str) -> None:
        self.module = module

    def __get__(self, obj: object, owner: type | None = None) -> tuple[Demonstration, ...]:
        return importlib.import_module(self.module).DEMONSTRATIONS


def rollout(env: gym.Env, policy: Policy, *, seed: int, steps: int,
            options: dict[str, Any] | None = None) -> Iterator[Step]:
    """Reset with `seed` and `options`, then follow `policy(obs, info)` until it returns None or `steps` pass.

    Every state is yielded, the last one with no command.
    """
    obs, info = gymnasium_answer(env.reset(seed=seed, options=options), "reset", "reset")
    for k in range(steps):
        command = policy(obs, info)
        if command is None:
            break
        yield Step(float(info["time"]), obs, _labels(info), command)
        obs, _, terminated, truncated, info = gymnasium_answer(env.step(command), "step", f"step {k + 1}")
        if terminated or truncated:
            break
    yield Step(float(info["time"]), obs, _labels(info), None)


def _labels(info: dict[str, Any]) -> dict[str, bool] | None:
    """The simulator's ground-truth labels, which a recording keeps (None where it reports none)."""
    return dict(info["interactions"]) if "interactions" in info else None


def babbling(p: Pipeline) -> Demonstration:
    """For simulators without demonstrators of their own: random commands, everything logged."""

    def run(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
        seed = int(rng.integers(2**31))
        yield from rollout(env, lambda obs, info: sample_command(p, rng), seed=seed, steps=steps)

    return Demonstration("babbling", "sim", "random robot commands within the spec's ranges", run)
