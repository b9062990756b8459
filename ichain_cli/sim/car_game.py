"""The car game of the paper's Sect. 5.1: a robot hand on a joystick drives a car in a 30 Hz game."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from ichain_cli.logs.frames import Step
from ichain_cli.sim.base import InteractionEnv
from ichain_cli.sim.demos import Demonstration, rollout

SCREEN = (800.0, 600.0)
CAR_START = (400.0, 300.0)
HAND_LIMIT = 5.0
CURVES = ("tanh", "power")     # the shapes a joystick axis may have (CarGame `curve`)


class CarGame(InteractionEnv):
    """Chain hand -> joystick -> car (paper Sect. 5.1; names and units: pipelines/car_game.yaml).

    The hand is position-controlled: each control step it moves toward the commanded target by at
    most `max_step_cm`, with Gaussian noise. Each joystick axis is a non-linear, saturating function
    of the hand's offset along it, with a dead zone (`joystick_axis`), read with noise. The game runs
    `ticks` frames per control step (30 Hz under 3 Hz control): the car's velocity is the joystick
    deflection times `max_speed` px per frame (holonomic; forward is up the screen), with position
    noise per control step, clipped to the screen. The joystick holds its new position for the whole
    step, so the car's step is driven by the joystick state at t+1 (the paper's timing convention).

    Parameters (the defaults are the game of the sample logs; every one is keyword-only):

    - `max_step_cm` (2.0): the farthest the hand moves toward its target in one control step, cm.
    - `hand_noise_cm` (0.02): standard deviation of the hand's Gaussian landing noise per axis, cm.
    - `joystick_noise` (0.01): standard deviation of the noise on each joystick reading (deflection units).
    - `dead_zone_cm` (0.3): hand offsets up to this size (per axis) leave the stick at 0, cm.
    - `saturation_cm` (4.0): the offset at which an axis reaches full deflection 1, cm (> `dead_zone_cm`).
    - `curve` ("tanh"): the shape of an axis between dead zone and saturation, with excess =
      |offset| - dead_zone_cm and span = saturation_cm - dead_zone_cm: "tanh" is
      tanh(gain * excess) / tanh(gain * span), "power" is (excess / span) ** exponent; both capped at 1
      and signed like the offset.
    - `gain` (0.6): the tanh curve's stiffness, 1/cm (larger: steeper near the dead zone); tanh only.
    - `exponent` (1.0): the power curve's exponent (< 1: steep near the dead zone, > 1: soft); power only.
    - `cross_talk` (0.0): how much each axis's deflection leaks into the other when the hand moves the
      stick: lr' = lr + cross_talk * fb, fb' = fb + cross_talk * lr, after each axis's curve, clipped to
      [-1, 1]; |cross_talk| < 1. A person moving the stick directly (`drive_joystick`) sets it as is.
    - `max_speed_px` (3.0): the car's speed per game frame at full deflection, px.
    - `ticks` (10): game frames per control step.
    - `car_noise_px` (0.5): standard deviation of the car's position noise per control step and axis, px.
    - `rotation_deg` (0.0): the car's motion turned by this angle from the stick's direction
      (counter-clockwise as seen on the screen): a vehicle mounted at an angle behind the same joystick,
      the changed game of `ichain experiment transfer`; 180 mirrors both axes.

    Invalid parameters (a negative noise, an unknown curve, a dead zone not below the saturation, a
    non-positive step, speed, gain or exponent, ...) raise ValueError naming the parameter.
    """

    pipeline: ClassVar[str] = "car_game"

    def __init__(self, *, max_step_cm: float = 2.0, hand_noise_cm: float = 0.02,
                 joystick_noise: float = 0.01, dead_zone_cm: float = 0.3, gain: float = 0.6,
                 saturation_cm: float = 4.0, max_speed_px: float = 3.0, ticks: int = 10,
                 car_noise_px: float = 0.5, curve: str = "tanh", exponent: float = 1.0,
                 cross_talk: float = 0.0, rotation_deg: float = 0.0) -> None:
        _check_parameters(max_step_cm=max_step_cm, hand_noise_cm=hand_noise_cm, joystick_noise=joystick_noise,
                          dead_zone_cm=dead_zone_cm, gain=gain, saturation_cm=saturation_cm,
                          max_speed_px=max_speed_px, ticks=ticks, car_noise_px=car_noise_px, curve=curve,
                          exponent=exponent, cross_talk=cross_talk, rotation_deg=rotation_deg)
        super().__init__()
        self.max_step_cm = float(max_step_cm)
        self.hand_noise_cm = float(hand_noise_cm)
        self.joystick_noise = float(joystick_noise)
        self.dead_zone_cm = float(dead_zone_cm)
        self.gain = float(gain)
        self.saturation_cm = float(saturation_cm)
        self.max_speed_px = float(max_speed_px)
        self.ticks = int(ticks)
        self.car_noise_px = float(car_noise_px)
        self.curve = curve
        self.exponent = float(exponent)
        self.cross_talk = float(cross_talk)
        self.rotation_deg = float(rotation_deg)
        self.hand = np.zeros(2)
        self.stick = np.zeros(2)
        self.car = np.array(CAR_START)
        self.stick_reading = np.zeros(2)

    def joystick_axis(self, offset_cm: float) -> float:
        """Deflection in [-1, 1] for a hand offset along one axis: 0 in the dead zone, then the `curve`
        (tanh-shaped or a power law), saturating at `saturation_cm`. No cross-talk (`stick_for`)."""
        excess = abs(offset_cm) - self.dead_zone_cm
        if excess <= 0:
            return 0.0
        if self.curve == "power":
            return math.copysign(min(1.0, (excess / (self.saturation_cm - self.dead_zone_cm)) ** self.exponent),
                                 offset_cm)
        full = math.tanh(self.gain * (self.saturation_cm - self.dead_zone_cm))
        return math.copysign(min(1.0, math.tanh(self.gain * excess) / full), offset_cm)

    def stick_for(self, hand: np.ndarray) -> np.ndarray:
        """The stick's true deflection (lr, fb) with the hand at `hand` (x, y): each axis's curve, then cross-talk."""
        stick = np.array([self.joystick_axis(v) for v in hand])
        if self.cross_talk != 0.0:  # skipped at 0 so the default game's arithmetic is exactly the old one
            lr, fb = stick
            stick = np.clip([lr + self.cross_talk * fb, fb + self.cross_talk * lr], -1.0, 1.0)
        return stick

    # -- InteractionEnv ----------------------------------------------------------------------
    def _reset_state(self, overrides: dict[str, dict[str, Any]]) -> None:
        hand = overrides.get("hand", {})
        car = overrides.get("car", {})
        self.hand = np.array([hand.get("x", 0.0), hand.get("y", 0.0)], dtype=float)
        self.car = np.array([car.get("x", CAR_START[0]), car.get("y", CAR_START[1])], dtype=float)
        self._set_stick(self.stick_for(self.hand))
        if "joystick" in overrides:
            js = overrides["joystick"]
            self._set_stick(np.array([js.get("lr", self.stick[0]), js.get("fb", self.stick[1])]))

    def _step(self, command: dict[str, Any]) -> None:
        target = np.array([command["x"], command["y"]])
        move = target - self.hand
        dist = float(np.hypot(*move))
        if dist > self.max_step_cm:
            move *= self.max_step_cm / dist
        noise = self.np_random.normal(0.0, self.hand_noise_cm, 2)
        self.hand = np.clip(self.hand + move + noise, -HAND_LIMIT, HAND_LIMIT)
        self._set_stick(self.stick_for(self.hand))
        self._run_game()

    def _observe(self) -> dict[str, dict[str, Any]]:
        return {
            "hand": {"x": float(self.hand[0]), "y": float(self.hand[1])},
            "joystick": {"lr": float(self.stick_reading[0]), "fb": float(self.stick_reading[1])},
            "car": {"x": float(self.car[0]), "y": float(self.car[1])},
        }

    def _interactions(self) -> dict[str, bool]:
        return {"hand/joystick": True, "joystick/car": True}

    # -- the person at the joystick (human-driving demonstrations) ----------------------------
    def drive_joystick(self, lr: float, fb: float):
        """A person moves the joystick directly to (lr, fb) for one control step; the robot hand is not used."""
        self._set_stick(np.clip([lr, fb], -1.0, 1.0))
        self._run_game()
        self.n_steps += 1
        return self._observe(), 0.0, False, False, self._info()

    def _set_stick(self, stick: np.ndarray) -> None:
        self.stick = np.asarray(stick, dtype=float)
        noise = self.np_random.normal(0.0, self.joystick_noise, 2)
        self.stick_reading = np.clip(self.stick + noise, -1.0, 1.0)

    def velocity(self, stick: np.ndarray) -> np.ndarray:
        """The car's velocity on the screen (px per game frame) with the stick at `stick` (lr, fb)."""
        # y grows downward, so forward (fb > 0) is -y
        return self.turned(self.max_speed_px * np.array([stick[0], -stick[1]]), self.rotation_deg)

    @staticmethod
    def turned(v: np.ndarray, degrees: float) -> np.ndarray:
        """Screen vector `v` (y down) turned counter-clockwise as seen on the screen by `degrees`."""
        if degrees == 0.0:  # as is, so the default game's arithmetic is exactly the old one
            return v
        c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
        return np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1]])

    def _run_game(self) -> None:
        # The game integrates at its own frame rate, the stick held for the whole control step.
        velocity = self.velocity(self.stick)
        noise = self.np_random.normal(0.0, self.car_noise_px, 2)
        self.car = np.clip(self.car + self.ticks * velocity + noise, (0.0, 0.0), SCREEN)


def _check_parameters(**params: Any) -> None:
    """ValueError naming the first CarGame parameter that makes no game (see CarGame's docstring)."""
    curve = params.pop("curve")
    if curve not in CURVES:
        raise ValueError(f"CarGame: unknown curve {curve!r} (valid: {', '.join(map(repr, CURVES))})")
    ticks = params.pop("ticks")
    if isinstance(ticks, bool) or not isinstance(ticks, (int, np.integer)) or ticks < 1:
        raise ValueError(f"CarGame: ticks must be a positive whole number of game frames, got {ticks!r}")
    for name, value in params.items():
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
                or not math.isfinite(value):
            raise ValueError(f"CarGame: {name} must be a finite number, got {value!r}")
    for name in ("hand_noise_cm", "joystick_noise", "car_noise_px", "dead_zone_cm"):
        if params[name] < 0:
            raise ValueError(f"CarGame: {name} must be >= 0, got {params[name]!r}")
    for name in ("max_step_cm", "max_speed_px", "gain", "exponent", "saturation_cm"):
        if params[name] <= 0:
            raise ValueError(f"CarGame: {name} must be > 0, got {params[name]!r}")
    if params["dead_zone_cm"] >= params["saturation_cm"]:
        raise ValueError(f"CarGame: dead_zone_cm ({params['dead_zone_cm']!r}) must be below saturation_cm "
                         f"({params['saturation_cm']!r}), or the stick jumps from 0 to full deflection")
    if params["dead_zone_cm"] >= HAND_LIMIT:
        raise ValueError(f"CarGame: dead_zone_cm ({params['dead_zone_cm']!r}) must be below the hand's reach "
                         f"({HAND_LIMIT} cm), or the stick never moves")
    if not -1.0 < params["cross_talk"] < 1.0:
        raise ValueError(f"CarGame: cross_talk must lie in (-1, 1), got {params['cross_talk']!r} "
                         "(at +-1 the two axes can no longer be told apart)")


def _self_play(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """The robot tries random hand positions, holding each target until reached or for a few steps."""
    state = {"target": None, "held": 0}

    def policy(obs: dict, info: dict) -> dict[str, float]:
        hand = np.array([obs["hand"]["x"], obs["hand"]["y"]])
        target = state["target"]
        if target is None or state["held"] >= 4 or np.hypot(*(hand - target)) < 0.1:
            target = state["target"] = rng.uniform(-HAND_LIMIT, HAND_LIMIT, 2)
            state["held"] = 0
        state["held"] += 1
        return {"x": float(target[0]), "y": float(target[1])}

    yield from rollout(env, policy, seed=int(rng.integers(2**31)), steps=steps)


def _human_drive(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """A person drives toward random screen spots with varying stick deflections and a shaky hand."""
    game: CarGame = env.unwrapped  # type: ignore[assignment]
    start = {"car": {"x": float(rng.uniform(150, 650)), "y": float(rng.uniform(120, 480))}}
    obs, info = env.reset(seed=int(rng.integers(2**31)), options={"state": start})
    stick = np.zeros(2)
    goal = rng.uniform((60, 60), (740, 540))
    strength = rng.uniform(0.1, 1.0)
    for _ in range(steps):
        yield Step(float(info["time"]), obs, dict(info["interactions"]), None)
        car = np.array([obs["car"]["x"], obs["car"]["y"]])
        error = goal - car
        if np.hypot(*error) < 30 or rng.random() < 0.05:
            goal = rng.uniform((60, 60), (740, 540))
            strength = rng.uniform(0.1, 1.0)
        # A person who sees the car move at an angle to the stick steers at that angle (a rotated game).
        error = game.turned(error, -game.rotation_deg)
        # Screen y points down and forward is up: the stick's fb axis is -error_y.
        wanted = strength * np.clip(np.array([error[0], -error[1]]) / 60.0, -1.0, 1.0)
        stick = np.clip(0.5 * stick + 0.5 * wanted + rng.normal(0.0, 0.05, 2), -1.0, 1.0)
        obs, _, _, _, info = game.drive_joystick(float(stick[0]), float(stick[1]))
    yield Step(float(info["time"]), obs, dict(info["interactions"]), None)


END_TO_END_WALL_PX = 100.0   # the babbling robot steers away from a screen edge nearer than this


def _end_to_end(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """The robot babbles with the joystick while the car moves, everything logged: random hand targets held
    for a few steps as in self-play, the car started at a random spot. A target that would drive the car
    into a screen edge it is near is drawn again (the car would only stand against the edge): a babbler
    that watches the screen, not one that knows how to follow a path."""
    game: CarGame = env.unwrapped  # type: ignore[assignment]
    state: dict[str, Any] = {"target": None, "held": 0}
    low, high = np.full(2, END_TO_END_WALL_PX), np.array(SCREEN) - END_TO_END_WALL_PX

    def into_a_wall(car: np.ndarray, target: np.ndarray) -> bool:
        move = game.velocity(game.stick_for(target))
        return bool(np.any((car < low) & (move < 0)) or np.any((car > high) & (move > 0)))

    def policy(obs: dict, info: dict) -> dict[str, float]:
        hand = np.array([obs["hand"]["x"], obs["hand"]["y"]])
        car = np.array([obs["car"]["x"], obs["car"]["y"]])
        target = state["target"]
        if target is None or state["held"] >= 4 or np.hypot(*(hand - target)) < 0.1 or into_a_wall(car, target):
            for _ in range(20):
                target = rng.uniform(-HAND_LIMIT, HAND_LIMIT, 2)
                if not into_a_wall(car, target):
                    break
            state["target"], state["held"] = target, 0
        state["held"] += 1
        return {"x": float(target[0]), "y": float(target[1])}

    start = {"car": {"x": float(rng.uniform(150, 650)), "y": float(rng.uniform(120, 480))}}
    yield from rollout(env, policy, seed=int(rng.integers(2**31)), steps=steps, options={"state": start})


CarGame.demonstrations = (
    Demonstration("self_play", "robot", "the robot plays with the joystick: random hand positions",
                  _self_play, objects=("hand", "joystick"), log_command=True, steps=100),
    Demonstration("human_drive", "human", "a person drives the car with the joystick, the robot watches",
                  _human_drive, objects=("joystick", "car"), log_command=False, steps=100),
    Demonstration("end_to_end", "robot", "the robot babbles with the joystick while the car moves, everything "
                  "logged (the monolithic baselines' data; recorded only when asked for with --kind)",
                  _end_to_end, steps=100, default=False),
)
