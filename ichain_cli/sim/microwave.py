"""The microwave oven of the paper's Sect. 4 (Fig. 3): a robot hand, a door, an on/off button, a power knob and food."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from ichain_cli.logs.frames import Step
from ichain_cli.sim.base import check_points, make_params
from ichain_cli.sim.hand import HandEnv
from ichain_cli.sim.demos import Demonstration, rollout
from ichain_cli.sim.water_dispenser import TELEOP_FINE_AIM_M, Leg, Teleop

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
    demonstrations: ClassVar[tuple[Demonstration, ...]] = ()  # set below, after the demonstrators

    def __init__(self, *, noise_scale: float = 1.0, **params: Any) -> None:
        super().__init__()
        self.noise_scale = noise_scale
        self.params = make_params(MicrowaveParams, params, "microwave")
        self._init_hand()
        self._food_ranges = {v: self.pipeline_spec.objects["food"].variables[v].range for v in ("x", "y", "z")}
        self._state = self._default_state()
        self._active = interaction_rules(self._state, self.params)
        self._obs: Obs = {}

    @property
    def true_state(self) -> WorldState:
        """A copy of the true world state (no observation noise): for tests and debugging."""
        return self._state.copy()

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


# -- scripted teleoperation (the demonstrators) ---------------------------------------------------
# The water dispenser's teleoperator (`Leg`, `Teleop`): its aim is off by a small error drawn once
# per leg, plus a little shake each step. Like a real operator's, each demonstration switches its
# interactions on and off a few times (a door opened in goes and shut again, presses that start and
# stop the oven, a knob turned through 0, food nudged in and out of the cavity, grips retaken),
# comes at each region from varied directions, and passes close by without entering (a grasp closed
# short of the food or handle, a wrist not aligned with the knob, a touch too light to click the
# button): the classifiers of when an edge turns on and off learn from these events.
CLEAR_Z = 0.15                 # carrying height over the table
CARRY_IN_Z = 0.12              # carrying height through the doorway (the cavity floor rest is 0.08)
RETREAT_Z = 0.25
FRONT_X_WAIT = 0.44            # the hand waits in front of the doorway here
TABLE_AREA = ((0.28, -0.32), (0.44, -0.10))   # free table, clear of the oven and of the door's swing
CAVITY_SPOT = ((0.62, 0.06), (0.71, 0.19))    # where food is set down in the cavity
ARC_STEP_RAD = 0.2             # the door is pulled round in legs of this much (4.6 cm of handle travel)
# What each kind of demonstration starts from: that skill's place in the heat-food task, the same in
# every episode. Settings that stay put through an episode and play no part in its interactions would
# otherwise be a per-log constant that the edge classifiers, fitted on two logs of a kind, can tell the
# logs apart by.
COLD = 0.0
HOT = 0.9
LEVEL = 3                      # the knob's level while another skill is shown
HEAT_LEVEL = 4                 # ... and while the button is worked


def _params(env: gym.Env) -> MicrowaveParams:
    """The constants of the oven a demonstration is recorded on (its own rates and places)."""
    params = getattr(env.unwrapped, "params", DEFAULT)
    return params if isinstance(params, MicrowaveParams) else DEFAULT


def _food(q: MicrowaveParams) -> Callable[[Obs], Vec3]:
    """Where the food is, from its observation (the operator knows the camera's offset)."""
    def where(obs: Obs) -> Vec3:
        f = obs["food"]
        return (f["x"] - q.camera_offset[0], f["y"] - q.camera_offset[1], f["z"] - q.camera_offset[2])
    return where


def _here(z: float | None = None, dx: float = 0.0, dy: float = 0.0) -> Callable[[Obs], Vec3]:
    """A target where the hand is now, optionally at height `z` and shifted by (`dx`, `dy`)."""
    def target(obs: Obs) -> Vec3:
        h = obs["hand"]
        return (h["x"] + dx, h["y"] + dy, h["z"] if z is None else z)
    return target


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(*bounds))


def _table_spot(rng: np.random.Generator, away_from: tuple[float, float] | None = None) -> tuple[float, float]:
    """A random free spot on the table, at least 8 cm from `away_from`."""
    while True:
        xy = (_uniform(rng, (TABLE_AREA[0][0], TABLE_AREA[1][0])), _uniform(rng, (TABLE_AREA[0][1], TABLE_AREA[1][1])))
        if away_from is None or math.hypot(xy[0] - away_from[0], xy[1] - away_from[1]) >= 0.08:
            return xy


def _cavity_spot(rng: np.random.Generator) -> tuple[float, float]:
    return (_uniform(rng, (CAVITY_SPOT[0][0], CAVITY_SPOT[1][0])), _uniform(rng, (CAVITY_SPOT[0][1], CAVITY_SPOT[1][1])))


def _start(rng: np.random.Generator, food: Vec3, temp: float, door: float, running: bool, level: int,
           q: MicrowaveParams) -> dict:
    """Reset options: a randomised hand start, the food at `food` (where it is: the options say where it is
    observed) and the oven as given."""
    hand = {"x": HAND_START[0] + _uniform(rng, (-0.05, 0.05)), "y": HAND_START[1] + _uniform(rng, (-0.05, 0.05)),
            "z": HAND_START[2] + _uniform(rng, (-0.05, 0.05))}
    return {"state": {"hand": hand, "door": {"angle": door}, "button": {"running": running}, "knob": {"level": level},
                      "food": {"x": food[0] + q.camera_offset[0], "y": food[1] + q.camera_offset[1],
                               "z": food[2] + q.camera_offset[2], "temp": temp}}}


def _run(legs: list[Leg], options: dict, env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    seed = int(rng.integers(2**31))
    yield from rollout(env, Teleop(legs, rng), seed=seed, steps=steps, options=options)


# -- food -----------------------------------------------------------------------------------------
def _close_on(target: Callable[[Obs], Vec3], rng: np.random.Generator, miss: Vec3 | None) -> list[Leg]:
    """Reach `target`, close and wait a step; with `miss`, first close that far off it (on nothing) and open."""
    legs = []
    if miss is not None:
        off = miss
        legs += [Leg(lambda o: tuple(float(a + b) for a, b in zip(target(o), off)), aim_m=TELEOP_FINE_AIM_M),
                 Leg(_here(), closed=True, hold=1, aim_m=0.0), Leg(_here(), aim_m=0.0)]
    return legs + [Leg(target, aim_m=TELEOP_FINE_AIM_M), Leg(_here(), closed=True, hold=1, aim_m=0.0)]


def _miss(rng: np.random.Generator, direction: Vec3) -> Vec3 | None:
    """Half the time, where the operator closes too early: 3.5..5 cm short of the target along `direction`."""
    if rng.random() < 0.5:
        return None
    r = _uniform(rng, (0.035, 0.05))
    return (r * direction[0], r * direction[1], r * direction[2])


def _grasp_on_table(rng: np.random.Generator, q: MicrowaveParams) -> list[Leg]:
    """Reach the food on the table from above and grasp it (sometimes closing short, above it, first)."""
    food = _food(q)
    return [Leg(lambda o: (*food(o)[:2], CLEAR_Z))] + _close_on(food, rng, _miss(rng, (0.0, 0.0, 1.0)))


def _grasp_in_cavity(rng: np.random.Generator, q: MicrowaveParams) -> list[Leg]:
    """Reach into the open oven from the front at the food's height and grasp it (sometimes closing short)."""
    food = _food(q)
    front = Leg(lambda o: (FRONT_X_WAIT, food(o)[1], food(o)[2] + _uniform(rng, (0.0, 0.02))))
    return [front] + _close_on(food, rng, _miss(rng, (-1.0, 0.0, 0.0)))


def _release_on_table(rng: np.random.Generator) -> list[Leg]:
    a = _uniform(rng, (0.0, 2 * math.pi))
    legs = [Leg(_here(), closed=False, aim_m=0.0)]
    if rng.random() < 0.5:   # first sideways at the food's height
        legs.append(Leg(_here(dx=0.06 * math.cos(a), dy=0.06 * math.sin(a))))
    return legs + [Leg(_here(RETREAT_Z))]


def _release_in_cavity() -> list[Leg]:
    """Let go, back straight out of the oven, and up."""
    return [Leg(_here(), closed=False, aim_m=0.0), Leg(_here(dx=-0.05)), Leg(lambda o: (FRONT_X_WAIT, o["hand"]["y"], CARRY_IN_Z)),
            Leg(_here(RETREAT_Z))]


def _regrip(rng: np.random.Generator, back: Vec3, q: MicrowaveParams) -> list[Leg]:
    """Let go of the standing food, back off 4..6 cm along `back`, and grip it again."""
    r = _uniform(rng, (0.04, 0.06))

    def off(o: Obs) -> Vec3:
        h = o["hand"]
        return (h["x"] + r * back[0], h["y"] + r * back[1], h["z"] + r * back[2])
    return [Leg(_here(), closed=False, aim_m=0.0), Leg(off), Leg(_food(q), aim_m=TELEOP_FINE_AIM_M),
            Leg(_here(), closed=True, hold=1, aim_m=0.0)]


def _nudge_in_cavity(rng: np.random.Generator, spot: tuple[float, float]) -> list[Leg]:
    """Adjust the held food in the oven: slide it out past the cavity's front (or lift it a little) and set it back."""
    if rng.random() < 0.6:
        out = Leg((_uniform(rng, (0.51, 0.55)), spot[1] + _uniform(rng, (-0.01, 0.01)), CAVITY_REST_Z + _uniform(rng, (0.0, 0.02))),
                  closed=True, hold=int(rng.integers(0, 3)), aim_m=TELEOP_FINE_AIM_M)
    else:
        out = Leg(_here(CAVITY_REST_Z + _uniform(rng, (0.015, 0.03))), closed=True, hold=int(rng.integers(0, 3)),
                  aim_m=TELEOP_FINE_AIM_M)
    return [out, Leg((spot[0], spot[1], CAVITY_REST_Z), closed=True, aim_m=TELEOP_FINE_AIM_M)]


def carry_food(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """Pick the food up from a table spot, carry it to another, put it down, let go; the grip is
    retaken two or three times on the way (set down and gripped again, or let go where it stands)."""
    q = _params(env)
    start = _table_spot(rng)
    goal = _table_spot(rng, away_from=start)
    legs = _grasp_on_table(rng, q)
    for _ in range(int(rng.integers(2, 4))):
        if rng.random() < 0.5:
            mid = _table_spot(rng, away_from=goal)
            legs += [Leg(_here(CLEAR_Z), closed=True), Leg((*mid, CLEAR_Z), closed=True), Leg((*mid, FOOD_REST_Z), closed=True),
                     Leg(_here(), closed=False, aim_m=0.0), Leg(_here(CLEAR_Z))] + _grasp_on_table(rng, q)
        else:
            legs += _regrip(rng, (0.0, 0.0, 1.0), q)
    legs += [Leg(_here(CLEAR_Z), closed=True), Leg((*goal, CLEAR_Z), closed=True), Leg((*goal, FOOD_REST_Z), closed=True)]
    legs += _release_on_table(rng)
    yield from _run(legs, _start(rng, (*start, FOOD_REST_Z), COLD, 0.0, False, LEVEL, q), env, rng, steps)


def put_food_in(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """With the door open, carry the food from the table into the oven and set it on the cavity floor,
    nudge it into place two to four times (slid out past the cavity's front and back, or lifted a
    little), sometimes retake the grip, let go and back out."""
    q = _params(env)
    start = _table_spot(rng)
    spot = _cavity_spot(rng)
    legs = _grasp_on_table(rng, q) + [Leg(_here(CLEAR_Z), closed=True),
                                   Leg((FRONT_X_WAIT, spot[1], CARRY_IN_Z), closed=True, hold=int(rng.integers(0, 3)))]
    if rng.random() < 0.5:   # up to the cavity's mouth and back first, not quite in
        legs += [Leg((_uniform(rng, (0.52, 0.55)), spot[1], CARRY_IN_Z), closed=True, hold=int(rng.integers(0, 2)),
                     aim_m=TELEOP_FINE_AIM_M), Leg((FRONT_X_WAIT + 0.03, spot[1], CARRY_IN_Z), closed=True)]
    legs += [Leg((spot[0], spot[1], CARRY_IN_Z), closed=True), Leg((spot[0], spot[1], CAVITY_REST_Z), closed=True)]
    regrip = int(rng.integers(1, 4)) if rng.random() < 0.5 else -1
    for k in range(int(rng.integers(2, 5))):
        legs += _nudge_in_cavity(rng, spot) + (_regrip(rng, (-1.0, 0.0, 0.0), q) if k + 1 == regrip else [])
    legs += _release_in_cavity()
    options = _start(rng, (*start, FOOD_REST_Z), COLD, _uniform(rng, (1.35, 1.6)), False, LEVEL, q)
    yield from _run(legs, options, env, rng, steps)


def take_food_out(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """With the door open (the oven paused, still on), take the hot food out: grip it from the front,
    adjust it two or three times (slid out and back, or lifted), bring it out and set it on the table."""
    q = _params(env)
    spot = _cavity_spot(rng)
    end = _table_spot(rng)
    legs = _grasp_in_cavity(rng, q)
    for _ in range(int(rng.integers(2, 4))):
        legs += _nudge_in_cavity(rng, spot)
    if rng.random() < 0.5:
        legs += _regrip(rng, (-1.0, 0.0, 0.0), q)
    legs += [Leg(_here(CARRY_IN_Z), closed=True), Leg((FRONT_X_WAIT, spot[1], CARRY_IN_Z), closed=True),
             Leg((*end, CLEAR_Z), closed=True), Leg((*end, FOOD_REST_Z), closed=True)] + _release_on_table(rng)
    options = _start(rng, (*spot, CAVITY_REST_Z), HOT, _uniform(rng, (1.35, 1.6)), True, LEVEL, q)
    yield from _run(legs, options, env, rng, steps)


# -- door -----------------------------------------------------------------------------------------
def _door_normal(angle: float) -> tuple[float, float]:
    """The door's outward normal (xy) at `angle`: the side its handle is on."""
    return (-math.cos(angle), math.sin(angle))


def _grip_handle(rng: np.random.Generator, angle: float, z: float, q: MicrowaveParams) -> list[Leg]:
    """Come at the handle from its outward side and grip it (sometimes closing 3.5..5 cm short first)."""
    n = _door_normal(angle)
    h = handle_xyz(angle, q)
    side = _uniform(rng, (-0.6, 0.6))   # the approach comes in at an angle to the normal
    d = (n[0] * math.cos(side) - n[1] * math.sin(side), n[0] * math.sin(side) + n[1] * math.cos(side))
    r = _uniform(rng, (0.07, 0.1))
    legs = [Leg((h[0] + r * d[0], h[1] + r * d[1], z + _uniform(rng, (-0.03, 0.05))))]
    return legs + _close_on(lambda o: (float(h[0]), float(h[1]), z), rng, _miss(rng, (d[0], d[1], 0.0)))


def _swing(start: float, end: float, z: float, q: MicrowaveParams) -> list[Leg]:
    """Turn the gripped door from `start` to `end`, the hand following the handle's arc."""
    n = max(1, math.ceil(abs(end - start) / ARC_STEP_RAD))
    return [Leg((*handle_xyz(float(a), q)[:2], z), closed=True, aim_m=TELEOP_FINE_AIM_M)
            for a in np.linspace(start, end, n + 1)[1:]]


def _let_go_of_handle(rng: np.random.Generator, angle: float) -> list[Leg]:
    """Open the hand and back away from the handle: along the door's normal, or lifting off it."""
    legs = [Leg(_here(), closed=False, aim_m=0.0)]
    if rng.random() < 0.3:
        return legs + [Leg(_here(HANDLE_Z + HANDLE_HALF_LENGTH + _uniform(rng, (0.03, 0.06))))]
    n = _door_normal(angle)
    r = _uniform(rng, (0.06, 0.09))
    return legs + [Leg(_here(dx=r * n[0], dy=r * n[1]))]


def _work_door(rng: np.random.Generator, angles: list[float], regrips: set[int], q: MicrowaveParams) -> list[Leg]:
    """Grip the handle at angles[0] and swing the door through `angles`, letting go and gripping
    again before the goes in `regrips`; then let go."""
    z = HANDLE_Z + _uniform(rng, (-0.015, 0.015))
    legs = _grip_handle(rng, angles[0], z, q)
    for k in range(1, len(angles)):
        if k in regrips:
            legs += _let_go_of_handle(rng, angles[k - 1]) + _grip_handle(rng, angles[k - 1], z, q)
        legs += _swing(angles[k - 1], angles[k], z, q)
    return legs + _let_go_of_handle(rng, angles[-1]) + [Leg((FRONT_X_WAIT - 0.08, _uniform(rng, (-0.1, 0.05)), RETREAT_Z))]


def open_door(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """Open the shut door (the food inside) in goes: part way and shut again two or three times, then wide;
    the grip is sometimes let go and retaken between goes."""
    q = _params(env)
    angles = [0.0]
    for _ in range(int(rng.integers(2, 4))):
        angles += [_uniform(rng, (0.3, 0.9)), 0.0]
    angles.append(_uniform(rng, (1.35, 1.55)))
    regrips = {k for k in range(1, len(angles)) if rng.random() < 0.3}
    options = _start(rng, (*_cavity_spot(rng), CAVITY_REST_Z), COLD, 0.0, False, LEVEL, q)
    yield from _run(_work_door(rng, angles, regrips, q), options, env, rng, steps)


def close_door(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """Shut the open door (the food inside) in goes: part way, sometimes back open a little, then shut;
    then opened a crack and shut again one to three times; the grip is sometimes retaken between goes."""
    q = _params(env)
    angles = [_uniform(rng, (1.3, 1.6)), _uniform(rng, (0.5, 0.9))]
    if rng.random() < 0.5:
        angles.append(_uniform(rng, (1.0, 1.3)))
    angles.append(0.0)
    for _ in range(int(rng.integers(1, 4))):
        angles += [_uniform(rng, (0.15, 0.4)), 0.0]
    regrips = {k for k in range(1, len(angles)) if rng.random() < 0.3}
    options = _start(rng, (*_cavity_spot(rng), CAVITY_REST_Z), COLD, angles[0], False, LEVEL, q)
    yield from _run(_work_door(rng, angles, regrips, q), options, env, rng, steps)


# -- button ---------------------------------------------------------------------------------------
BUTTON_AIM_M = TELEOP_FINE_AIM_M / 2
PRESS_X = (BUTTON_FACE_X + 0.018, BUTTON_FACE_X + 0.022)   # pressing depth: depression 4..6 with room for shake


def _press_x(q: MicrowaveParams) -> tuple[float, float]:
    """PRESS_X for the oven's own trigger: as far past it as the sample logs' operator pressed past 3."""
    deeper = (q.trigger_depression - TRIGGER_DEPRESSION) * METRES_PER_PX
    return (PRESS_X[0] + deeper, PRESS_X[1] + deeper)
SHALLOW_X = (BUTTON_FACE_X - 0.01, BUTTON_FACE_X + 0.006)  # on the button, not pushed past 1
# In front of the button, clear of its band; one step (5 cm) from pressing depth, so leaving straight
# back the first state off the button is a centimetre or more clear of it.
FRONT_OF_BUTTON_X = (BUTTON_FACE_X - 0.06, BUTTON_FACE_X - 0.04)
WAIT_SPOT: Vec3 = (0.42, -0.10, 0.24)


def _beside(centre: tuple[float, float], angle: float, r: float) -> tuple[float, float]:
    """The point `r` from `centre` (in the panel's y-z plane) toward `angle`."""
    return (centre[0] + r * math.cos(angle), centre[1] + r * math.sin(angle))


def _spread(rng: np.random.Generator, n: int) -> Iterator[float]:
    """`n` directions spread evenly round the circle from a random start, each jittered, in random order
    (then random ones): the sideways ways off the button surround it, as the classifiers need."""
    base = _uniform(rng, (0.0, 2 * math.pi))
    for k in rng.permutation(n):
        yield base + 2 * math.pi * (k + _uniform(rng, (-0.2, 0.2))) / n
    while True:
        yield _uniform(rng, (0.0, 2 * math.pi))


def _off_button(rng: np.random.Generator, x: float, ways: Iterator[float], q: MicrowaveParams) -> list[Leg]:
    """Come off the button from depth `x`: straight back, or sliding off sideways 3..4 cm (toward the
    next of `ways`) and then back."""
    if rng.random() < 0.4:
        return [Leg((_uniform(rng, FRONT_OF_BUTTON_X), *q.button_yz), aim_m=BUTTON_AIM_M)]
    y, z = _beside(q.button_yz, next(ways), _uniform(rng, (0.03, 0.04)))
    return [Leg((x, y, z), aim_m=BUTTON_AIM_M), Leg((_uniform(rng, FRONT_OF_BUTTON_X), y, z), aim_m=BUTTON_AIM_M)]


def _press(rng: np.random.Generator, hold: int, ways: Iterator[float], q: MicrowaveParams) -> list[Leg]:
    """One press: come onto the button (straight in, or sliding on at depth from beside it), push it
    past 3, hold (at least a step: the depth the hand reaches while on the button is what counts),
    sometimes ease off to a light touch a moment, and come off (straight back, or sliding off sideways)."""
    x = _uniform(rng, _press_x(q))
    legs: list[Leg] = []
    if rng.random() < 0.5:
        legs.append(Leg((_uniform(rng, FRONT_OF_BUTTON_X), *q.button_yz), aim_m=BUTTON_AIM_M))
    else:
        y, z = _beside(q.button_yz, next(ways), _uniform(rng, (0.03, 0.04)))
        legs += [Leg((_uniform(rng, FRONT_OF_BUTTON_X), y, z), aim_m=BUTTON_AIM_M), Leg((x, y, z), aim_m=BUTTON_AIM_M)]
    legs.append(Leg((x, *q.button_yz), hold=hold, aim_m=BUTTON_AIM_M))
    if rng.random() < 0.5:
        x = _uniform(rng, SHALLOW_X)
        legs.append(Leg((x, *q.button_yz), hold=int(rng.integers(0, 3)), aim_m=BUTTON_AIM_M))
    return legs + _off_button(rng, x, ways, q)


def _hover_button(rng: np.random.Generator, ways: Iterator[float], q: MicrowaveParams) -> list[Leg]:
    """Rest on the button too lightly to click it, coming off and back on once or twice; or come up
    beside it at pressing depth: near misses."""
    if rng.random() < 0.3:
        y, z = _beside(q.button_yz, next(ways), _uniform(rng, (0.028, 0.04)))
        x = _uniform(rng, _press_x(q))
        return [Leg((_uniform(rng, FRONT_OF_BUTTON_X), y, z), aim_m=BUTTON_AIM_M),
                Leg((x, y, z), hold=int(rng.integers(1, 4)), aim_m=BUTTON_AIM_M),
                Leg((_uniform(rng, FRONT_OF_BUTTON_X), y, z), aim_m=BUTTON_AIM_M)]
    legs = [Leg((_uniform(rng, FRONT_OF_BUTTON_X), *q.button_yz), aim_m=BUTTON_AIM_M)]
    for k in range(int(rng.integers(2, 4))):
        y, z = _beside(q.button_yz, _uniform(rng, (0.0, 2 * math.pi)), _uniform(rng, (0.0, 0.008)))
        x = _uniform(rng, SHALLOW_X)
        legs.append(Leg((x, y, z), hold=int(rng.integers(1, 5)), aim_m=BUTTON_AIM_M))
        legs += _off_button(rng, x, ways, q)
    return legs


def _wait(rng: np.random.Generator, steps: tuple[int, int]) -> Leg:
    p = np.array(WAIT_SPOT) + rng.uniform(-0.03, 0.03, 3)
    return Leg((float(p[0]), float(p[1]), float(p[2])), hold=int(rng.integers(*steps)))


def press_start(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """With the food in the shut oven, start and stop it with the button three times (six presses), letting it
    heat 3..9 s between them; touch the button lightly or come up beside it twice without a click."""
    q = _params(env)
    ways = _spread(rng, 12)
    presses = [_press(rng, int(rng.integers(1, 4)), ways, q) for _ in range(6)]
    parts: list[list[Leg]] = []
    for k, press in enumerate(presses):
        parts.append(press + [_wait(rng, (3, 10) if k % 2 == 0 else (1, 4))])
    for _ in range(2):
        parts.insert(int(rng.integers(0, len(parts) + 1)), _hover_button(rng, ways, q))
    legs = [leg for part in parts for leg in part]
    options = _start(rng, (*_cavity_spot(rng), CAVITY_REST_Z), COLD, 0.0, False, HEAT_LEVEL, q)
    yield from _run(legs, options, env, rng, steps)


# -- knob -----------------------------------------------------------------------------------------
def _turn_knob(rng: np.random.Generator, level: int, target: int, q: MicrowaveParams) -> list[Leg]:
    """Come at the knob from the front with the wrist aligned to its bar (sometimes first closing on it
    misaligned, or short of it: near misses), grip it, turn it to `target`, let go and back off."""
    aligned = q.knob_rad_per_level * level
    front = (q.knob_xyz[0] - _uniform(rng, (0.06, 0.09)), q.knob_xyz[1] + _uniform(rng, (-0.02, 0.02)),
             q.knob_xyz[2] + _uniform(rng, (-0.02, 0.02)))
    legs = [Leg(front, theta=aligned)]
    r = rng.random()
    if r < 0.3:   # misaligned: the fingers close beside the bar
        wrong = float(np.clip(aligned + rng.choice([-1, 1]) * _uniform(rng, (0.3, 0.5)), 0.0, 2.0))
        if abs(wrong - aligned) < 0.3:
            wrong = aligned + _uniform(rng, (0.3, 0.5))
        legs += [Leg(q.knob_xyz, theta=wrong, aim_m=TELEOP_FINE_AIM_M), Leg(_here(), theta=wrong, closed=True, hold=1, aim_m=0.0),
                 Leg(_here(), theta=wrong, aim_m=0.0)]
    elif r < 0.55:   # short of the knob
        legs += [Leg((q.knob_xyz[0] - _uniform(rng, (0.035, 0.05)), q.knob_xyz[1], q.knob_xyz[2]), theta=aligned,
                     aim_m=TELEOP_FINE_AIM_M),
                 Leg(_here(), theta=aligned, closed=True, hold=1, aim_m=0.0), Leg(_here(), theta=aligned, aim_m=0.0)]
    legs += [Leg(q.knob_xyz, theta=aligned, aim_m=TELEOP_FINE_AIM_M), Leg(_here(), theta=aligned, closed=True, hold=1, aim_m=0.0),
             Leg(q.knob_xyz, theta=q.knob_rad_per_level * target, closed=True, hold=int(rng.integers(0, 2)), aim_m=0.0),
             Leg(_here(), theta=q.knob_rad_per_level * target, aim_m=0.0),
             Leg(front, theta=q.knob_rad_per_level * target)]
    return legs


def turn_knob(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """With the food heating in the shut, running oven, set the power in 4..5 turns, through 0 and up
    again at least once, waiting a few seconds between turns."""
    q = _params(env)
    start = int(rng.integers(1, MAX_LEVEL + 1))
    n = int(rng.integers(4, 6))
    targets = [int(t) for t in rng.integers(1, MAX_LEVEL + 1, n)]
    for k in rng.choice(np.arange(n - 1), size=int(rng.integers(1, 3)), replace=False):
        targets[int(k)] = 0          # off, and (the next one is above 0) back on
    legs: list[Leg] = []
    level = start
    for target in targets:
        if target == level:
            target = (target + 1) % (MAX_LEVEL + 1)
        legs += _turn_knob(rng, level, target, q) + [_wait(rng, (1, 5))]
        level = target
    options = _start(rng, (*_cavity_spot(rng), CAVITY_REST_Z), COLD, 0.0, True, start, q)
    yield from _run(legs, options, env, rng, steps)


Microwave.demonstrations = (
    Demonstration("carry_food", "robot", "teleoperated: carry the food from one table spot to another",
                  carry_food, steps=100),
    Demonstration("put_food_in", "robot", "teleoperated: put the food into the open oven",
                  put_food_in, steps=120),
    Demonstration("take_food_out", "robot", "teleoperated: take the hot food out of the open oven onto the table",
                  take_food_out, steps=120),
    Demonstration("open_door", "robot", "teleoperated: open the oven door, in goes",
                  open_door, steps=120),
    Demonstration("close_door", "robot", "teleoperated: shut the oven door, in goes",
                  close_door, steps=120),
    Demonstration("press_start", "robot", "teleoperated: start and stop the oven with its button, the food inside",
                  press_start, steps=150),
    Demonstration("turn_knob", "robot", "teleoperated: turn the power knob while the food heats",
                  turn_knob, steps=150),
)
