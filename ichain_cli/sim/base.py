"""InteractionEnv: the shared frame of ichain's built-in simulators (docs/simulator-protocol.md)."""

from __future__ import annotations

import difflib
import math
from abc import ABC, abstractmethod
from dataclasses import fields
from typing import Any, ClassVar, TypeVar

import gymnasium as gym

from ichain_cli.errors import SimulatorError, did_you_mean
from ichain_cli.sim.protocol import action_space, observation_space
from ichain_cli.spec import Pipeline, coerce, load_pipeline

P = TypeVar("P")


def make_params(cls: type[P], params: dict[str, Any], what: str) -> P:
    """The dataclass `cls` of a simulator's constants from keyword arguments; an unknown name is a
    ValueError naming the closest one (`what`: "dispenser", "microwave")."""
    names = [f.name for f in fields(cls)]
    for name in params:
        if name not in names:
            close = difflib.get_close_matches(name, names, n=1)
            raise ValueError(f"unknown {what} parameter {name!r}"
                             + (f" (did you mean {close[0]!r}?)" if close else f"; known: {', '.join(names)}"))
    return cls(**params)


def check_points(params: Any, names: list[tuple[str, int]]) -> None:
    """Each named field of a frozen params dataclass as a tuple of that many finite floats (in place), or
    a ValueError naming it."""
    for name, n in names:
        value = tuple(float(v) for v in getattr(params, name))
        if len(value) != n or not all(math.isfinite(v) for v in value):
            raise ValueError(f"{name} must be {n} finite numbers, got {getattr(params, name)!r}")
        object.__setattr__(params, name, value)


class InteractionEnv(gym.Env, ABC):
    """A gymnasium Env whose spaces come from a built-in pipeline spec.

    Subclasses set `pipeline` and implement `_reset_state`, `_step`, `_observe` and `_interactions`.
    One `step` is one control step; `info` carries the ground-truth `interactions` and `time`.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}
    pipeline: ClassVar[str] = ""
    demonstrations: ClassVar[tuple] = ()

    def __init__(self) -> None:
        super().__init__()
        self.pipeline_spec: Pipeline = load_pipeline(self.pipeline)
        self.observation_space = observation_space(self.pipeline_spec)
        self.action_space = action_space(self.pipeline_spec)
        self.dt = 1.0 / self.pipeline_spec.rate_hz
        self.n_steps = 0

    # -- gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        overrides = self._check_overrides((options or {}).get("state") or {})
        self.n_steps = 0
        self._reset_state(overrides)
        return self._observe(), self._info()

    def step(self, action: dict[str, Any]):
        self._step(self._check_action(action))
        self.n_steps += 1
        return self._observe(), 0.0, False, False, self._info()

    # -- for subclasses --------------------------------------------------------------------
    @abstractmethod
    def _reset_state(self, overrides: dict[str, dict[str, Any]]) -> None:
        """Set the state for a new episode; `overrides` come from reset(options={'state': ...})."""

    @abstractmethod
    def _step(self, command: dict[str, Any]) -> None:
        """Advance the world by one control step under the robot `command`."""

    @abstractmethod
    def _observe(self) -> dict[str, dict[str, Any]]:
        """The observation: {object: {variable: value}} for every object of the pipeline."""

    @abstractmethod
    def _interactions(self) -> dict[str, bool]:
        """Ground-truth labels {'<from>/<to>': bool}: did each edge drive the last step."""

    # -- shared ----------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self.n_steps * self.dt

    def _info(self) -> dict[str, Any]:
        return {"interactions": self._interactions(), "time": self.time_s}

    def _check_overrides(self, state: dict[str, Any]) -> dict[str, dict[str, Any]]:
        p = self.pipeline_spec
        out: dict[str, dict[str, Any]] = {}
        for obj, values in state.items():
            if obj not in p.objects:
                raise SimulatorError(f"reset state names unknown object '{obj}' ({did_you_mean(obj, p.objects)})")
            variables = p.objects[obj].variables
            for name, value in values.items():
                if name not in variables:
                    raise SimulatorError(f"reset state: object '{obj}' has no variable '{name}' "
                                         f"({did_you_mean(name, variables)})")
                out.setdefault(obj, {})[name] = coerce(value, variables[name])
        return out

    def _check_action(self, action: dict[str, Any]) -> dict[str, Any]:
        p = self.pipeline_spec
        if not isinstance(action, dict):
            raise SimulatorError(f"action must be a dict of {sorted(p.command)}, got {type(action).__name__}")
        unknown = set(action) - set(p.command)
        if unknown:
            name = sorted(unknown)[0]
            raise SimulatorError(f"action has unknown variable '{name}' ({did_you_mean(name, p.command)})")
        missing = set(p.command) - set(action)
        if missing:
            raise SimulatorError(f"action lacks variable(s) {sorted(missing)}")
        out = {}
        for name, var in p.command.items():
            value = coerce(action[name], var)
            if var.range is not None and var.type != "bool":
                value = type(value)(min(max(value, var.range[0]), var.range[1]))
            out[name] = value
        return out
