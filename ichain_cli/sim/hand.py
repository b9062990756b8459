"""The robot hand of the graph simulators: a position-controlled point with a wrist roll and a gripper."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from ichain_cli.sim.base import InteractionEnv

HAND_MAX_STEP_M = 0.05     # toward its commanded position by at most this per control step ...
HAND_MAX_STEP_RAD = 0.3    # ... and its wrist roll by at most this
HAND_NOISE_M = 0.001       # Gaussian noise of each step's move (scaled by the simulator's noise_scale)
HAND_NOISE_RAD = 0.005


class HandState(Protocol):
    hand: np.ndarray
    hand_theta: float
    hand_closed: bool


class HandEnv(InteractionEnv):
    """The frame of the graph simulators: an InteractionEnv whose robot is `hand` (x, y, z, theta, closed
    in its pipeline), commanded by a target position, roll and grip. Subclasses call `_start_world` once
    the spec is loaded, and keep `_obs` (the observation, drawn once per state in reset and step) and
    `_active` (the status of every edge that drove the step just taken)."""

    noise_scale: float
    _obs: dict[str, dict[str, Any]]
    _active: dict[str, bool]
    _state: Any    # the subclass's world state (a dataclass with `copy`)

    @property
    def true_state(self) -> Any:
        """A copy of the true world state (robot frame, no observation noise): for tests and debugging."""
        return self._state.copy()

    def _observe(self) -> dict[str, dict[str, Any]]:
        # drawn once per state, so observing twice agrees and does not disturb the random stream
        return {obj: dict(values) for obj, values in self._obs.items()}

    def _interactions(self) -> dict[str, bool]:
        return {name: bool(self._active[name]) for name in self.pipeline_spec.edges}

    def _start_world(self, rules: Callable[[Any, Any], dict[str, bool]]) -> None:
        """The end of a subclass's __init__: the hand's ranges, the default world (`_default_state`) and the
        status its interaction `rules(state, params)` give that world."""
        self._hand_ranges = {v: self.pipeline_spec.objects["hand"].variables[v].range for v in ("x", "y", "z", "theta")}
        self._state = self._default_state()  # type: ignore[attr-defined]
        self._active = rules(self._state, self.params)  # type: ignore[attr-defined]
        self._obs = {}

    def _clip_hand(self, p: np.ndarray) -> np.ndarray:
        r = self._hand_ranges
        return np.clip(p, [r["x"][0], r["y"][0], r["z"][0]], [r["x"][1], r["y"][1], r["z"][1]])

    def _reset_hand(self, s: HandState, hand: dict[str, Any]) -> None:
        """The hand of a reset state `s` with the overrides given for it (kept inside its ranges)."""
        for i, name in enumerate("xyz"):
            if name in hand:
                s.hand[i] = hand[name]
        s.hand = self._clip_hand(s.hand)
        s.hand_theta = float(np.clip(hand.get("theta", s.hand_theta), *self._hand_ranges["theta"]))
        s.hand_closed = bool(hand.get("closed", s.hand_closed))

    def _move_hand(self, old: HandState, s: HandState, command: dict[str, Any]) -> None:
        """One step of the hand from `old` into `s`: toward the commanded target at a bounded speed, with noise."""
        move = np.array([command["x"], command["y"], command["z"]]) - old.hand
        dist = float(np.linalg.norm(move))
        if dist > HAND_MAX_STEP_M:
            move *= HAND_MAX_STEP_M / dist
        s.hand = self._clip_hand(old.hand + move + self.np_random.normal(0.0, HAND_NOISE_M * self.noise_scale, 3))
        turn = float(np.clip(command["theta"] - old.hand_theta, -HAND_MAX_STEP_RAD, HAND_MAX_STEP_RAD))
        s.hand_theta = float(np.clip(old.hand_theta + turn
                                     + self.np_random.normal(0.0, HAND_NOISE_RAD * self.noise_scale),
                                     *self._hand_ranges["theta"]))
        s.hand_closed = bool(command["closed"])

    @staticmethod
    def _hand_observation(s: HandState) -> dict[str, float | bool]:
        return {"x": float(s.hand[0]), "y": float(s.hand[1]), "z": float(s.hand[2]),
                "theta": float(s.hand_theta), "closed": bool(s.hand_closed)}
