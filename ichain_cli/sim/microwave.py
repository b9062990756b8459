"""The microwave oven of the paper's Sect. 4 (Fig. 3): a robot hand, a door, an on/off button, a power knob and food."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np

from ichain_cli.sim.base import check_points, make_params
from ichain_cli.sim.demos import DemonstrationsOf
from ichain_cli.sim.hand import HandEnv

Vec3 = tuple[float, float, float]
Obs = dict[str, dict[str, Any]]

# -- geometry, robot frame, metres ----------------------------------------------------------------
# The oven stands on the table facing the robot: its front face is the plane x = FRONT_X, the cavity
# behind the door on the left (y >= 0), the control panel with the button and the knob on the right.
TABLE_Z = 0.0
FOOD_HALF_HEIGHT = 0.03
FOOD_REST_Z = TABLE_Z + FOOD_HALF_HEIGHT          # food standing on the table
FOOD_START: Vec3 = (0.38, -0.20, FOOD_REST_Z)
HAND_START: Vec3 = (0.38, -0.05, 0.25)
FRONT_X = 0.55
CAVITY_X = (0.57, 0.76)                           # food centre in this box: inside the oven
CAVITY_Y = (0.01, 0.24)
CAVITY_Z = (0.05, 0.25)
CAVITY_FLOOR_Z = 0.05
CAVITY_REST_Z = CAVITY_FLOOR_Z + FOOD_HALF_HEIGHT  # food standing on the cavity floor
OVEN_Y = (-0.08, 0.25)                            # the whole oven, panel included
OVEN_BACK_X = 0.78
ROOF_Z = 0.28
# The door turns about a vertical hinge on the cavity's left edge, 3 cm in front of the face (where
# its handle bar stands out); angle 0 is shut, opening swings the free edge toward the robot.
HINGE_XY = (0.52, 0.25)
DOOR_RADIUS = 0.23                                # hinge to handle bar, in the xy plane
HANDLE_Z = 0.15
DOOR_MAX_RAD = 1.6
DOOR_SHUT_RAD = 0.05                              # at most this open: shut, the oven can heat
HANDLE_RADIUS = 0.02                              # closed hand this close (xy) to the handle bar: gripping it
HANDLE_HALF_LENGTH = 0.03                         # ... and within this of its middle in z
BUTTON_YZ = (-0.04, 0.20)
BUTTON_FACE_X = 0.53                              # the button's face, 2 cm proud of the panel
BUTTON_RADIUS = 0.02                              # hand this close (yz) to the button: on it
BUTTON_HAND_X = (BUTTON_FACE_X - 0.02, BUTTON_FACE_X + 0.03)   # ... and at a depth in this band
METRES_PER_PX = 0.004                             # one pixel of depression per 4 mm of travel
MAX_DEPRESSION = 6
TRIGGER_DEPRESSION = 3                            # pushed past 3 (from 3 or less): on/off toggles
KNOB_XYZ: Vec3 = (0.52, -0.04, 0.10)
KNOB_RADIUS = 0.02                                # closed hand this close to the knob ...
KNOB_RAD_PER_LEVEL = 0.3                          # ... with its wrist roll this close to the knob's bar:
KNOB_ALIGN_RAD = 0.16                             # gripping it (more than half a detent, so a turn keeps the grip)
MAX_LEVEL = 5
GRASP_RADIUS = 0.02                               # food centre this close to the closed hand: held
FALL_EPS = 0.01                                   # released food higher than its rest + this falls

# -- dynamics, per control step (1 s) -------------------------------------------------------------
HEAT_PER_LEVEL = 1.0 / 300.0                      # temperature per second per power level: full power (5) heats 0 -> 1 in 60 s
FOOD_OBS_NOISE_M = 0.002


@dataclass(frozen=True)
class MicrowaveParams:
    """The physical constants of one oven; the defaults are the oven of the sample logs.

    - `heat_per_level` (1/300): food temperature gained per second per power level while it heats.
    - `hinge_xy` ((0.52, 0.25)): the door's hinge, robot frame, m (the handle bar swings round it).
    - `button_yz` ((-0.04, 0.20)), `knob_xyz` ((0.52, -0.04, 0.10)): where the button (on the panel's
      face) and the knob are, robot frame, m.
    - `trigger_depression` (3): pushed past this (from it or less) the button toggles the oven (px,
      below MAX_DEPRESSION).
    - `knob_rad_per_level` (0.3): the wrist roll of one detent (at most 2 * KNOB_ALIGN_RAD, so a
      turn keeps the grip).
    - `camera_offset` ((0, 0, 0) m): where the camera that tracks the food puts it, less where it is
      (the food is observed at its position plus this, with noise).

    Invalid values raise ValueError naming the parameter.
    """

    heat_per_level: float = HEAT_PER_LEVEL
    hinge_xy: tuple[float, float] = HINGE_XY
    button_yz: tuple[float, float] = BUTTON_YZ
    knob_xyz: tuple[float, float, float] = KNOB_XYZ
    trigger_depression: int = TRIGGER_DEPRESSION
    knob_rad_per_level: float = KNOB_RAD_PER_LEVEL
    camera_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not 0.0 < self.heat_per_level <= 0.2:
            raise ValueError(f"heat_per_level must be in (0, 0.2], got {self.heat_per_level!r}")
        if not (isinstance(self.trigger_depression, int) and 0 <= self.trigger_depression < MAX_DEPRESSION):
            raise ValueError(f"trigger_depression must be an integer in 0..{MAX_DEPRESSION - 1}, "
                             f"got {self.trigger_depression!r}")
        if not 0.0 < self.knob_rad_per_level <= min(2 * KNOB_ALIGN_RAD, 2.0 / MAX_LEVEL):
            raise ValueError(f"knob_rad_per_level must be in (0, {min(2 * KNOB_ALIGN_RAD, 2.0 / MAX_LEVEL):g}], "
                             f"got {self.knob_rad_per_level!r}")
        check_points(self, [("hinge_xy", 2), ("button_yz", 2), ("knob_xyz", 3), ("camera_offset", 3)])


DEFAULT = MicrowaveParams()


def handle_xyz(angle: float, q: MicrowaveParams = DEFAULT) -> np.ndarray:
    """Where the door's handle bar (its middle) is with the door open by `angle`."""
    return np.array([q.hinge_xy[0] - DOOR_RADIUS * math.sin(angle), q.hinge_xy[1] - DOOR_RADIUS * math.cos(angle),
                     HANDLE_Z])


def door_angle_at(hand: np.ndarray, q: MicrowaveParams = DEFAULT) -> float:
    """The door angle that puts its handle bar in line with a hand at `hand` (seen from the hinge)."""
    return float(np.clip(math.atan2(q.hinge_xy[0] - float(hand[0]), q.hinge_xy[1] - float(hand[1])), 0.0, DOOR_MAX_RAD))


def depression_at(hand_x: float) -> int:
    """Button depression in pixels for a hand pushing it at depth `hand_x`."""
    return int(np.clip(np.rint((hand_x - BUTTON_FACE_X) / METRES_PER_PX), 0, MAX_DEPRESSION))


def knob_level_at(theta: float, q: MicrowaveParams = DEFAULT) -> int:
    """The power level a gripped knob clicks to when the wrist is rolled to `theta`."""
    return int(np.clip(np.rint(theta / q.knob_rad_per_level), 0, MAX_LEVEL))


def food_inside(food: np.ndarray) -> bool:
    return (CAVITY_X[0] <= float(food[0]) <= CAVITY_X[1] and CAVITY_Y[0] <= float(food[1]) <= CAVITY_Y[1]
            and CAVITY_Z[0] <= float(food[2]) <= CAVITY_Z[1])


def door_shut(angle: float) -> bool:
    return angle <= DOOR_SHUT_RAD


def hand_at_handle(hand: np.ndarray, angle: float, q: MicrowaveParams = DEFAULT) -> bool:
    h = handle_xyz(angle, q)
    return (math.hypot(float(hand[0] - h[0]), float(hand[1] - h[1])) <= HANDLE_RADIUS
            and abs(float(hand[2]) - HANDLE_Z) <= HANDLE_HALF_LENGTH)


def hand_on_button(hand: np.ndarray, q: MicrowaveParams = DEFAULT) -> bool:
    return (math.hypot(float(hand[1]) - q.button_yz[0], float(hand[2]) - q.button_yz[1]) <= BUTTON_RADIUS
            and BUTTON_HAND_X[0] <= float(hand[0]) <= BUTTON_HAND_X[1])


def hand_grips_knob(hand: np.ndarray, theta: float, closed: bool, level: int, q: MicrowaveParams = DEFAULT) -> bool:
    return (closed and float(np.linalg.norm(hand - np.array(q.knob_xyz))) <= KNOB_RADIUS
            and abs(theta - q.knob_rad_per_level * level) <= KNOB_ALIGN_RAD)


def rest_z(food: np.ndarray) -> float:
    """Height at which free food comes to rest: on the cavity floor, on the oven's roof, or on the table."""
    in_footprint = FRONT_X <= float(food[0]) <= OVEN_BACK_X and OVEN_Y[0] <= float(food[1]) <= OVEN_Y[1]
    if not in_footprint:
        return FOOD_REST_Z
    if float(food[2]) >= ROOF_Z:
        return ROOF_Z + FOOD_HALF_HEIGHT
    return CAVITY_REST_Z


@dataclass
class WorldState:
    """The oven's true state, robot frame (the observation adds noise to the food's position)."""

    hand: np.ndarray
    hand_theta: float
    hand_closed: bool
    door: float                # door angle, rad
    depression: int            # button depression, px
    running: bool              # the oven is on
    level: int                 # power level, 0..5
    food: np.ndarray           # food centre
    temp: float

    def copy(self) -> WorldState:
        return replace(self, hand=self.hand.copy(), food=self.food.copy())


def interaction_rules(s: WorldState, q: MicrowaveParams = DEFAULT) -> dict[str, bool]:
    """Which edges drive the step t -> t+1, from the configuration at t alone.

    Each is a function of its two objects' true states at t, so activation and deactivation
    classifiers over (s_i(t), s_j(t)) can learn it.
    """
    inside = food_inside(s.food)
    return {
        "hand/door": bool(s.hand_closed and hand_at_handle(s.hand, s.door, q)),
        "hand/button": hand_on_button(s.hand, q),
        "hand/knob": hand_grips_knob(s.hand, s.hand_theta, s.hand_closed, s.level, q),
        "hand/food": bool(s.hand_closed and float(np.linalg.norm(s.hand - s.food)) <= GRASP_RADIUS),
        "door/food": bool(inside and door_shut(s.door)),
        "button/food": bool(inside and s.running),
        "knob/food": bool(inside and s.level > 0),
    }


class Microwave(HandEnv):
    """Interaction graph of the microwave oven (paper Sect. 4, Fig. 3).

    Edges hand->door, hand->button, hand->knob, hand->food, door->food, button->food, knob->food:
    the three oven parts each influence the food's temperature but not one another. Control at 1 Hz.

    - hand->door: the closed hand grips the handle bar (within 2 cm of it in xy, 3 cm in z); the door
      angle then follows the hand's new position round the hinge, clipped to [0, 1.6] rad. A door let
      go stays where it is. The door does not stop the hand: in the paper's graph (Fig. 3) the door acts
      on the food's temperature only, and a constraint outside the graph could not be learned from it
      (the demonstrations open it before reaching in all the same, as an operator would).
    - hand->button: the hand on the button (within 2 cm of it across the panel, from 2 cm in front of
      its face to 3 cm in) pushes it in by its depth (4 mm a pixel, 0..6); pushed past 3 from 3 or less, the
      oven's on/off state toggles. A button let go springs back out.
    - hand->knob: the closed hand grips the knob's bar (within 2 cm, its wrist roll within 0.16 rad of
      the bar's 0.3 rad per level); the level then clicks to the detent nearest the new roll, 0..5.
    - hand->food: food within 2 cm of the closed hand is held and takes the hand's new position; free
      food above its rest height falls onto what is below it (cavity floor, oven roof or table).
    - door->food: the food is in the cavity and the door shut (<= 0.05 rad): the door lets the oven
      work on the food; open, it keeps the food's temperature from changing.
    - button->food: the food is in the cavity and the oven is on.
    - knob->food: the food is in the cavity and the power level is above 0.
    The food heats only where all three oven edges drive the step: by 1/150 per second per power
    level, up to 1, with the door shut, the oven on and the level as they are at t+1.

    Timing (paper Sect. 3 end and Sect. 4): whether an edge is active for the step t -> t+1 is decided
    by `interaction_rules` on the state at t; an active edge's effect uses its predecessor's state at
    t+1 (the food follows the hand's new position, the heat the oven's new settings).
    `info["interactions"]` after a step is the status that drove that step.

    Every pose is in the robot frame. The food's position is observed with Gaussian noise (and the
    camera's offset), everything else exactly; `noise_scale` multiplies every noise level (0: a
    noise-free world). The oven's constants are keyword arguments (`MicrowaveParams`: heating rate,
    where the door's hinge, the button and the knob are, the button's trigger, the knob's detent, the
    food camera's offset); the scripted demonstrators follow the instance's values. Reset overrides
    of the food's position are where it is observed (camera offset included), as the task's are.
    """

    pipeline: ClassVar[str] = "microwave"
    demonstrations = DemonstrationsOf("ichain_cli.sim.microwave_demos")

    def __init__(self, *, noise_scale: float = 1.0, **params: Any) -> None:
        super().__init__()
        self.noise_scale = noise_scale
        self.params = make_params(MicrowaveParams, params, "microwave")
        self._food_ranges = {v: self.pipeline_spec.objects["food"].variables[v].range for v in ("x", "y", "z")}
        self._start_world(interaction_rules)

    # -- InteractionEnv ----------------------------------------------------------------------
    def _reset_state(self, overrides: dict[str, dict[str, Any]]) -> None:
        s = self._default_state()
        self._reset_hand(s, overrides.get("hand", {}))
        s.door = float(np.clip(overrides.get("door", {}).get("angle", s.door), 0.0, DOOR_MAX_RAD))
        button = overrides.get("button", {})
        s.depression = int(np.clip(button.get("depression", 0), 0, MAX_DEPRESSION))
        s.running = bool(button.get("running", s.running))
        s.level = int(np.clip(overrides.get("knob", {}).get("level", s.level), 0, MAX_LEVEL))
        food = overrides.get("food", {})
        for i, name in enumerate("xyz"):
            if name in food:
                s.food[i] = food[name] - self.params.camera_offset[i]
        s.temp = float(np.clip(food.get("temp", s.temp), 0.0, 1.0))
        self._state = s
        # No step has been taken yet; we report the status that will drive the first step.
        self._active = interaction_rules(s, self.params)
        self._obs = self._make_observation()

    def _step(self, command: dict[str, Any]) -> None:
        q = self.params
        old = self._state
        active = interaction_rules(old, q)  # decided by the configuration at t, before anything moves
        s = old.copy()

        self._move_hand(old, s, command)

        # hand -> door: the gripped handle follows the hand round the hinge; a door let go stays put.
        if active["hand/door"]:
            s.door = door_angle_at(s.hand, q)

        # hand -> button: the hand's new depth sets the depression; pushing it past 3 toggles the oven.
        if active["hand/button"] and hand_on_button(s.hand, q):
            s.depression = depression_at(float(s.hand[0]))
        else:
            s.depression = 0
        if old.depression <= q.trigger_depression < s.depression:
            s.running = not old.running

        # hand -> knob: the gripped knob clicks to the detent nearest the wrist's new roll.
        if active["hand/knob"]:
            s.level = knob_level_at(s.hand_theta, q)

        # hand -> food: held food takes the hand's new position; free food rests or falls.
        if active["hand/food"]:
            s.food = s.hand.copy()
        else:
            z = rest_z(s.food)
            if s.food[2] > z + FALL_EPS or s.food[2] < z:
                s.food[2] = z

        # door, button, knob -> food: heating needs all three, with their settings at t+1.
        if active["door/food"] and active["button/food"] and active["knob/food"] and door_shut(s.door) and s.running:
            s.temp = min(1.0, old.temp + q.heat_per_level * s.level)

        self._state = s
        self._active = active
        self._obs = self._make_observation()

    # -- helpers -----------------------------------------------------------------------------
    @staticmethod
    def _default_state() -> WorldState:
        return WorldState(hand=np.array(HAND_START), hand_theta=0.0, hand_closed=False, door=0.0, depression=0,
                          running=False, level=0, food=np.array(FOOD_START), temp=0.0)

    def _make_observation(self) -> Obs:
        s = self._state
        r = self._food_ranges
        food = s.food + np.array(self.params.camera_offset) + self.np_random.normal(0.0, FOOD_OBS_NOISE_M * self.noise_scale, 3)
        return {
            "hand": self._hand_observation(s),
            "door": {"angle": float(s.door)},
            "button": {"depression": int(s.depression), "running": bool(s.running)},
            "knob": {"level": int(s.level)},
            "food": {"x": float(np.clip(food[0], *r["x"])), "y": float(np.clip(food[1], *r["y"])),
                     "z": float(np.clip(food[2], *r["z"])), "temp": float(s.temp)},
        }
