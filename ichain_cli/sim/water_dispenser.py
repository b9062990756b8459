"""The hot water dispenser of the paper's Sect. 5.2: a robot hand, a cup, two buttons and a tank, as an interaction graph."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from ichain_cli.sim.base import InteractionEnv
from ichain_cli.sim.demos import Demonstration, Step, rollout

Vec3 = tuple[float, float, float]
Obs = dict[str, dict[str, Any]]

# -- geometry, robot frame, metres (DESIGN.md §4: part of the contract) ---------------------------
TABLE_Z = 0.0
CUP_HEIGHT = 0.10
CUP_REST_Z = TABLE_Z + CUP_HEIGHT / 2        # a cup standing on the table (or the drip tray)
CUP_START: Vec3 = (0.40, -0.20, CUP_REST_Z)
HAND_START: Vec3 = (0.40, 0.00, 0.30)
TANK_XY = (0.55, 0.15)
TANK_MOUTH_Z = 0.40
SPOUT_RADIUS = 0.03                          # cup centre this close (xy) to the tank axis: under the spout
SPOUT_MAX_Z = 0.08                           # ... and this low: standing on the drip tray
ABOVE_TANK_RADIUS = 0.06                     # cup centre this close (xy) to the tank axis: above the tank
ABOVE_TANK_MIN_Z = 0.45                      # ... and at least this high (clear of the mouth)
POWER_XY = (0.65, 0.02)
DISPENSE_XY = (0.65, 0.28)
BUTTON_TOP_Z = 0.20
BUTTON_RADIUS = 0.02                         # hand this close (xy) to a button: above it
BUTTON_HAND_Z = (0.17, 0.23)                 # ... and at a height in this band
METRES_PER_PX = 0.004                        # one pixel of depression in the camera per 4 mm of travel
MAX_DEPRESSION = 6
TRIGGER_DEPRESSION = 3                       # depression > 3 heats / dispenses
GRASP_RADIUS = 0.02                          # cup centre this close to the closed hand: held
FALL_EPS = 0.01                              # a released cup higher than rest + this falls

# -- camera: p_cam = R_z(CAMERA_YAW) @ (p_robot - CAMERA_ORIGIN) ----------------------------------
CAMERA_YAW = 0.4
CAMERA_ORIGIN = np.array([0.5, 0.0, -0.1])
_C, _S = math.cos(CAMERA_YAW), math.sin(CAMERA_YAW)
CAMERA_ROTATION = np.array([[_C, -_S, 0.0], [_S, _C, 0.0], [0.0, 0.0, 1.0]])

# -- dynamics, per control step (1 s) -------------------------------------------------------------
HAND_MAX_STEP_M = 0.05
HAND_MAX_STEP_RAD = 0.3
HAND_NOISE_M = 0.001
HAND_NOISE_RAD = 0.005
POUR_START_RAD = 0.8                         # no water leaves a cup tilted less than this
POUR_FULL_RAD = 1.5                          # ... and POUR_RATE per second from this tilt on
POUR_RATE = 0.25
HEAT_RATE = 1.0 / 80.0                       # 80 s of heating boils a cold tank
DISPENSE_RATE = 1.0 / 16.0                   # 16 s of dispensing empties a full tank
CUP_OBS_NOISE_M = 0.002
CUP_OBS_NOISE_RAD = 0.01


def to_camera(p_robot: Any) -> np.ndarray:
    """Robot-frame point(s) (..., 3) to the camera frame the cup is tracked in."""
    return (np.asarray(p_robot, dtype=float) - CAMERA_ORIGIN) @ CAMERA_ROTATION.T


def to_robot(p_cam: Any) -> np.ndarray:
    """Camera-frame point(s) (..., 3) back to the robot frame (inverse of `to_camera`)."""
    return np.asarray(p_cam, dtype=float) @ CAMERA_ROTATION + CAMERA_ORIGIN


def mix(v_old: float, t_old: float, v_in: float, t_in: float) -> float:
    """Temperature of two volumes of water mixed: their volume-weighted mean (old temp if both are empty)."""
    total = v_old + v_in
    if total <= 0.0:
        return t_old
    return (v_old * t_old + v_in * t_in) / total


def depression_at(hand_z: float) -> int:
    """Button depression in pixels for a hand pressing it from height `hand_z`."""
    return int(np.clip(np.rint((BUTTON_TOP_Z - hand_z) / METRES_PER_PX), 0, MAX_DEPRESSION))


def pour_amount(water: float, tilt: float) -> float:
    """Water leaving a cup tilted by `tilt` in one step: none below 0.8 rad, 0.25 from 1.5 rad."""
    return min(water, POUR_RATE * float(np.clip((tilt - POUR_START_RAD) / (POUR_FULL_RAD - POUR_START_RAD), 0, 1)))


def _xy_within(p: np.ndarray, xy: tuple[float, float], radius: float) -> bool:
    return math.hypot(float(p[0]) - xy[0], float(p[1]) - xy[1]) <= radius


def hand_above_button(hand: np.ndarray, button_xy: tuple[float, float]) -> bool:
    return _xy_within(hand, button_xy, BUTTON_RADIUS) and BUTTON_HAND_Z[0] <= float(hand[2]) <= BUTTON_HAND_Z[1]


def cup_above_tank(cup: np.ndarray) -> bool:
    return _xy_within(cup, TANK_XY, ABOVE_TANK_RADIUS) and float(cup[2]) >= ABOVE_TANK_MIN_Z


def cup_under_spout(cup: np.ndarray) -> bool:
    return _xy_within(cup, TANK_XY, SPOUT_RADIUS) and float(cup[2]) < SPOUT_MAX_Z


@dataclass
class WorldState:
    """The dispenser's true state, robot frame (the observation adds the camera frame and noise)."""

    hand: np.ndarray
    hand_theta: float
    hand_closed: bool
    cup: np.ndarray            # cup centre
    cup_theta: float
    cup_water: float
    cup_temp: float
    cup_dwater: float
    power: int
    dispense: int
    tank_water: float
    tank_temp: float
    tank_dwater: float

    def copy(self) -> WorldState:
        return replace(self, hand=self.hand.copy(), cup=self.cup.copy())


def interaction_rules(s: WorldState) -> dict[str, bool]:
    """Which edges drive the step t -> t+1, from the configuration at t alone (paper Sect. 5.2).

    A deterministic function of the true states at t, so activation and deactivation classifiers
    over (s_i(t), s_j(t)) can learn it.
    """
    return {
        "hand/cup": bool(s.hand_closed and float(np.linalg.norm(s.hand - s.cup)) <= GRASP_RADIUS),
        "hand/power_button": hand_above_button(s.hand, POWER_XY),
        "hand/dispense_button": hand_above_button(s.hand, DISPENSE_XY),
        "power_button/tank": s.power > TRIGGER_DEPRESSION,
        "dispense_button/tank": s.dispense > TRIGGER_DEPRESSION,
        "cup/tank": cup_above_tank(s.cup),
        "tank/cup": cup_under_spout(s.cup),
    }


class WaterDispenser(InteractionEnv):
    """Interaction graph of the hot water dispenser (paper Sect. 5.2, DESIGN.md §4).

    Edges hand->cup, hand->power_button, hand->dispense_button, power_button->tank,
    dispense_button->tank, cup->tank (pouring) and tank->cup (dispensing). Control at 1 Hz.

    Timing (paper Sect. 3 end and Sect. 4): whether an edge is active for the step t -> t+1 is decided
    by `interaction_rules` on the state at t; an active edge's effect uses its predecessor's state at
    t+1 (e.g. the cup follows the hand's new pose). `info["interactions"]` after a step is the status
    that drove that step.

    Reset overrides use the observation's frames: cup x, y, z are camera-frame coordinates. The
    dynamics use true values; the cup pose is observed with Gaussian noise, everything else exactly.
    `noise_scale` multiplies every noise level (0 gives a noise-free world, for exact checks).
    """

    pipeline: ClassVar[str] = "water_dispenser"
    demonstrations: ClassVar[tuple[Demonstration, ...]] = ()  # set below, after the demonstrators

    def __init__(self, *, noise_scale: float = 1.0) -> None:
        super().__init__()
        self.noise_scale = noise_scale
        self._hand_ranges = {v: self.pipeline_spec.objects["hand"].variables[v].range for v in ("x", "y", "z", "theta")}
        self._cup_ranges = {v: self.pipeline_spec.objects["cup"].variables[v].range for v in ("x", "y", "z", "theta")}
        self._state = self._default_state()
        self._active = interaction_rules(self._state)
        self._obs: Obs = {}

    @property
    def true_state(self) -> WorldState:
        """A copy of the true world state (robot frame, no observation noise): for tests and debugging."""
        return self._state.copy()

    # -- InteractionEnv ----------------------------------------------------------------------
    def _reset_state(self, overrides: dict[str, dict[str, Any]]) -> None:
        s = self._default_state()
        hand = overrides.get("hand", {})
        for i, name in enumerate("xyz"):
            if name in hand:
                s.hand[i] = hand[name]
        s.hand = self._clip_hand(s.hand)
        s.hand_theta = float(np.clip(hand.get("theta", s.hand_theta), *self._hand_ranges["theta"]))
        s.hand_closed = bool(hand.get("closed", s.hand_closed))
        cup = overrides.get("cup", {})
        if any(name in cup for name in "xyz"):
            # The cup's pose variables live in the camera frame, so their overrides do too.
            cam = to_camera(s.cup)
            for i, name in enumerate("xyz"):
                if name in cup:
                    cam[i] = cup[name]
            s.cup = to_robot(cam)
        s.cup_theta = float(np.clip(cup.get("theta", s.cup_theta), 0.0, 2.0))
        s.cup_water = float(np.clip(cup.get("water", s.cup_water), 0.0, 1.0))
        s.cup_temp = float(np.clip(cup.get("temp", s.cup_temp), 0.0, 1.0))
        s.cup_dwater = float(np.clip(cup.get("dwater", 0.0), -1.0, 1.0))
        s.power = int(np.clip(overrides.get("power_button", {}).get("depression", 0), 0, MAX_DEPRESSION))
        s.dispense = int(np.clip(overrides.get("dispense_button", {}).get("depression", 0), 0, MAX_DEPRESSION))
        tank = overrides.get("tank", {})
        s.tank_water = float(np.clip(tank.get("water", s.tank_water), 0.0, 1.0))
        s.tank_temp = float(np.clip(tank.get("temp", s.tank_temp), 0.0, 1.0))
        s.tank_dwater = float(np.clip(tank.get("dwater", 0.0), -1.0, 1.0))
        self._state = s
        # No step has been taken yet; we report the status the reset configuration gives, i.e. the
        # one that will drive the first step, so the labels are `interaction_rules` of the shown state.
        self._active = interaction_rules(s)
        self._obs = self._make_observation()

    def _step(self, command: dict[str, Any]) -> None:
        old = self._state
        active = interaction_rules(old)  # decided by the configuration at t, before anything moves
        s = old.copy()

        # Robot hand: toward the commanded target at a bounded speed, with noise.
        move = np.array([command["x"], command["y"], command["z"]]) - old.hand
        dist = float(np.linalg.norm(move))
        if dist > HAND_MAX_STEP_M:
            move *= HAND_MAX_STEP_M / dist
        s.hand = self._clip_hand(old.hand + move + self.np_random.normal(0.0, HAND_NOISE_M * self.noise_scale, 3))
        turn = float(np.clip(command["theta"] - old.hand_theta, -HAND_MAX_STEP_RAD, HAND_MAX_STEP_RAD))
        s.hand_theta = float(np.clip(old.hand_theta + turn + self.np_random.normal(0.0, HAND_NOISE_RAD * self.noise_scale),
                                     *self._hand_ranges["theta"]))
        s.hand_closed = bool(command["closed"])

        # hand -> cup: a held cup takes the hand's new pose and pours when tilted; a free one rests.
        poured = 0.0
        if active["hand/cup"]:
            s.cup = s.hand.copy()
            s.cup_theta = s.hand_theta
            poured = pour_amount(old.cup_water, s.cup_theta)
        elif s.cup[2] > CUP_REST_Z + FALL_EPS or s.cup[2] < CUP_REST_Z or s.cup_theta > 0.0:
            # A free cup in the air falls onto the table (or tray) below it and lands upright, its water
            # kept; one pushed into the table or left tilted settles upright on it too.
            s.cup[2] = CUP_REST_Z
            s.cup_theta = 0.0
        s.cup_water = old.cup_water - poured

        # hand -> buttons: the hand's new height sets the depression; a button let go springs back.
        s.power = self._button(active["hand/power_button"], s.hand, POWER_XY)
        s.dispense = self._button(active["hand/dispense_button"], s.hand, DISPENSE_XY)

        # Buttons -> tank, by their depression at t.
        dispensed = min(old.tank_water, DISPENSE_RATE) if active["dispense_button/tank"] else 0.0
        s.tank_water = old.tank_water - dispensed
        if active["power_button/tank"]:
            s.tank_temp = min(1.0, old.tank_temp + HEAT_RATE)

        # cup -> tank (pouring): what left the cup enters the tank if the cup was above it, else it is spilt.
        if active["cup/tank"] and poured > 0.0:
            inflow = min(poured, 1.0 - s.tank_water)
            s.tank_temp = mix(s.tank_water, s.tank_temp, inflow, old.cup_temp)
            s.tank_water += inflow

        # tank -> cup (dispensing): what left the tank enters a cup under the spout, else the drip tray.
        if active["tank/cup"] and dispensed > 0.0:
            inflow = min(dispensed, 1.0 - s.cup_water)
            s.cup_temp = mix(s.cup_water, s.cup_temp, inflow, old.tank_temp)
            s.cup_water += inflow

        s.cup_dwater = s.cup_water - old.cup_water
        s.tank_dwater = s.tank_water - old.tank_water
        self._state = s
        self._active = active
        self._obs = self._make_observation()

    def _observe(self) -> Obs:
        # The noisy observation is drawn once per state (in reset/step), so observing twice agrees
        # and does not disturb the random stream.
        return {obj: dict(values) for obj, values in self._obs.items()}

    def _interactions(self) -> dict[str, bool]:
        return {name: bool(self._active[name]) for name in self.pipeline_spec.edges}

    # -- helpers -----------------------------------------------------------------------------
    @staticmethod
    def _default_state() -> WorldState:
        return WorldState(hand=np.array(HAND_START), hand_theta=0.0, hand_closed=False,
                          cup=np.array(CUP_START), cup_theta=0.0, cup_water=1.0, cup_temp=0.0, cup_dwater=0.0,
                          power=0, dispense=0, tank_water=0.0, tank_temp=0.0, tank_dwater=0.0)

    def _clip_hand(self, p: np.ndarray) -> np.ndarray:
        r = self._hand_ranges
        return np.clip(p, [r["x"][0], r["y"][0], r["z"][0]], [r["x"][1], r["y"][1], r["z"][1]])

    @staticmethod
    def _button(active: bool, hand: np.ndarray, button_xy: tuple[float, float]) -> int:
        if active and _xy_within(hand, button_xy, BUTTON_RADIUS):
            return depression_at(float(hand[2]))
        return 0

    def _make_observation(self) -> Obs:
        s = self._state
        r = self._cup_ranges
        cam = to_camera(s.cup) + self.np_random.normal(0.0, CUP_OBS_NOISE_M * self.noise_scale, 3)
        theta = s.cup_theta + self.np_random.normal(0.0, CUP_OBS_NOISE_RAD * self.noise_scale)
        return {
            "hand": {"x": float(s.hand[0]), "y": float(s.hand[1]), "z": float(s.hand[2]),
                     "theta": float(s.hand_theta), "closed": bool(s.hand_closed)},
            "cup": {"x": float(np.clip(cam[0], *r["x"])), "y": float(np.clip(cam[1], *r["y"])),
                    "z": float(np.clip(cam[2], *r["z"])), "theta": float(np.clip(theta, *r["theta"])),
                    "water": float(s.cup_water), "temp": float(s.cup_temp), "dwater": float(s.cup_dwater)},
            "power_button": {"depression": int(s.power)},
            "dispense_button": {"depression": int(s.dispense)},
            "tank": {"water": float(s.tank_water), "temp": float(s.tank_temp), "dwater": float(s.tank_dwater)},
        }


# -- scripted teleoperation (the demonstrators) ---------------------------------------------------
# The operator's aim is off by a small error drawn once per leg of a motion, plus a little shake
# each step; for presses and grasps the aim is finer, as a careful operator's is.
TELEOP_AIM_M = 0.003
TELEOP_FINE_AIM_M = 0.0015
TELEOP_SHAKE_M = 0.001
TELEOP_SHAKE_RAD = 0.01
ARRIVE_TOL_M = 0.01
ARRIVE_TOL_RAD = 0.05
LEG_SLACK_STEPS = 25          # a leg that has not arrived after this many steps (beyond its hold) is given up
CLEAR_Z = 0.15                # carrying height over the table
POUR_Z = 0.50                 # carrying height over the tank
RETREAT_Z = 0.25
TABLE_AREA = ((0.28, -0.32), (0.50, -0.02))   # free table, away from the dispenser and its buttons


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


def _cup_robot(obs: Obs) -> Vec3:
    """Where the cup is, robot frame, from its camera-frame observation."""
    p = to_robot([obs["cup"]["x"], obs["cup"]["y"], obs["cup"]["z"]])
    return (float(p[0]), float(p[1]), float(p[2]))


def _here(z: float | None = None, dx: float = 0.0) -> Callable[[Obs], Vec3]:
    """A target where the hand is now, optionally at height `z` and shifted by `dx` along x."""
    def target(obs: Obs) -> Vec3:
        h = obs["hand"]
        return (h["x"] + dx, h["y"], h["z"] if z is None else z)
    return target


def _grasp(approach: str = "above") -> list[Leg]:
    """Reach the cup (from above, or from the side at its height), close, and wait a step."""
    if approach == "above":
        reach = [Leg(lambda o: (*_cup_robot(o)[:2], CLEAR_Z))]
    else:
        reach = [Leg(lambda o: (_cup_robot(o)[0] - 0.12, _cup_robot(o)[1], CLEAR_Z)),
                 Leg(lambda o: (_cup_robot(o)[0] - 0.12, _cup_robot(o)[1], _cup_robot(o)[2]))]
    return reach + [Leg(_cup_robot, aim_m=TELEOP_FINE_AIM_M),
                    Leg(_here(), closed=True, hold=1, aim_m=0.0)]


def _carry_to(xy: tuple[float, float], via_z: float = CLEAR_Z) -> list[Leg]:
    """Lift the held cup to `via_z`, carry it over `xy` and set it down there."""
    return [Leg(_here(via_z), closed=True), Leg((xy[0], xy[1], via_z), closed=True),
            Leg((xy[0], xy[1], CUP_REST_Z), closed=True)]


def _release(dx: float = 0.0) -> list[Leg]:
    """Open the hand and retreat: straight up, or first sideways by `dx` at the cup's height."""
    legs = [Leg(_here(), closed=False, aim_m=0.0)]
    if dx:
        legs.append(Leg(_here(dx=dx)))
    return legs + [Leg(_here(RETREAT_Z))]


def _table_spot(rng: np.random.Generator, away_from: tuple[float, float] | None = None) -> tuple[float, float]:
    """A random free spot on the table, at least 8 cm from `away_from`."""
    while True:
        xy = (float(rng.uniform(TABLE_AREA[0][0], TABLE_AREA[1][0])), float(rng.uniform(TABLE_AREA[0][1], TABLE_AREA[1][1])))
        if away_from is None or math.hypot(xy[0] - away_from[0], xy[1] - away_from[1]) >= 0.08:
            return xy


def _spout_spot(rng: np.random.Generator) -> tuple[float, float]:
    return (TANK_XY[0] + float(rng.uniform(-0.01, 0.01)), TANK_XY[1] + float(rng.uniform(-0.01, 0.01)))


def _start(rng: np.random.Generator, cup_xy: tuple[float, float] | None = None, **objects: dict[str, Any]) -> dict:
    """Reset options: a randomised hand start, the cup at `cup_xy` on the table (camera frame), and `objects`."""
    hand = {"x": HAND_START[0] + float(rng.uniform(-0.05, 0.05)), "y": HAND_START[1] + float(rng.uniform(-0.05, 0.05)),
            "z": HAND_START[2] + float(rng.uniform(-0.05, 0.05))}
    state: dict[str, dict[str, Any]] = {"hand": hand, **{k: dict(v) for k, v in objects.items()}}
    if cup_xy is not None:
        cam = to_camera([cup_xy[0], cup_xy[1], CUP_REST_Z])
        state.setdefault("cup", {}).update({"x": float(cam[0]), "y": float(cam[1]), "z": float(cam[2])})
    return {"state": state}


def _press(button_xy: tuple[float, float], rng: np.random.Generator, hold: int, until: Callable[[Obs], bool] | None = None,
           max_hold: int = 0) -> list[Leg]:
    """Come down on a button to depression 5..6 (hand z in [0.175, 0.182]), hold, and come back up."""
    press_z = float(rng.uniform(0.175, 0.182))
    top = (button_xy[0], button_xy[1], RETREAT_Z)
    return [Leg(top), Leg((button_xy[0], button_xy[1], press_z), hold=hold, until=until, max_hold=max_hold,
                          aim_m=TELEOP_FINE_AIM_M / 2),
            Leg(top)]


def _hover(button_xy: tuple[float, float], rng: np.random.Generator) -> list[Leg]:
    """Hover near a button without pressing it past 3: just over it, or a little beside it."""
    off = rng.uniform(-0.035, 0.035, 2)
    xy = (button_xy[0] + float(off[0]), button_xy[1] + float(off[1]))
    # Over the button only heights giving depression <= 2; well beside it (clear of its 2 cm even with
    # the operator's aim error) any height of the pressing band.
    beside = math.hypot(*off) > BUTTON_RADIUS + 0.005
    z = float(rng.uniform(0.175, 0.22)) if beside else float(rng.uniform(0.194, 0.22))
    return [Leg((xy[0], xy[1], RETREAT_Z)), Leg((xy[0], xy[1], z), hold=int(rng.integers(2, 7)), aim_m=TELEOP_FINE_AIM_M),
            Leg((xy[0], xy[1], RETREAT_Z))]


def _run(legs: list[Leg], options: dict, env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    seed = int(rng.integers(2**31))
    yield from rollout(env, Teleop(legs, rng), seed=seed, steps=steps, options=options)


def carry_cup(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """Pick the cup up from a random table spot, carry it to another, put it down, let go."""
    start = _table_spot(rng)
    goal = _table_spot(rng, away_from=start)
    cup = {"water": float(rng.uniform(0, 1)), "temp": float(rng.uniform(0, 1))}
    legs = _grasp() + _carry_to(goal) + _release()
    yield from _run(legs, _start(rng, start, cup=cup), env, rng, steps)


def pour_into_tank(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """Lift the cup over the tank, tilt it until empty, untilt, and put it back on the table."""
    cup = {"water": float(rng.uniform(0.5, 1.0)), "temp": float(rng.uniform(0.0, 0.3))}
    tank = {"water": float(rng.uniform(0.0, 0.4)), "temp": float(rng.uniform(0.0, 1.0))}
    over = (TANK_XY[0] + float(rng.uniform(-0.01, 0.01)), TANK_XY[1] + float(rng.uniform(-0.01, 0.01)),
            POUR_Z + float(rng.uniform(-0.01, 0.02)))
    tilt = float(rng.uniform(1.55, 1.7))
    legs = (_grasp() + [Leg(_here(over[2]), closed=True), Leg(over, closed=True),
                        Leg(_here(), theta=tilt, closed=True, until=lambda o: o["cup"]["water"] <= 1e-9, max_hold=15,
                            aim_m=0.0),
                        Leg(_here(), theta=0.0, closed=True, aim_m=0.0)]
            + _carry_to(_table_spot(rng), via_z=over[2]) + _release())
    yield from _run(legs, _start(rng, _table_spot(rng), cup=cup, tank=tank), env, rng, steps)


def place_under_spout(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """Carry the cup from a random table spot to under the spout, set it on the drip tray, let go."""
    legs = _grasp() + _carry_to(_spout_spot(rng)) + _release(dx=-0.12)
    cup = {"water": float(rng.uniform(0, 1)), "temp": float(rng.uniform(0, 1))}
    yield from _run(legs, _start(rng, _table_spot(rng), cup=cup), env, rng, steps)


def hold_power_button(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """Sometimes hover near the power button first; press it and hold 10..40 s; let go and retreat."""
    tank = {"water": float(rng.uniform(0.3, 1.0)), "temp": float(rng.uniform(0.0, 0.5))}
    legs = _hover(POWER_XY, rng) if rng.random() < 0.5 else []
    legs += _press(POWER_XY, rng, hold=int(rng.integers(10, 41)))
    legs.append(Leg((0.45 + float(rng.uniform(-0.03, 0.03)), float(rng.uniform(-0.05, 0.05)), 0.30)))
    yield from _run(legs, _start(rng, tank=tank), env, rng, steps)


def press_dispense(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """A cup waits under the spout; press the dispense button until the tank is empty (at most 20 s)."""
    cup = {"water": float(rng.uniform(0.0, 0.2)), "temp": float(rng.uniform(0.0, 1.0))}
    tank = {"water": float(rng.uniform(0.4, 1.0)), "temp": float(rng.uniform(0.5, 1.0))}
    legs = _press(DISPENSE_XY, rng, hold=0, until=lambda o: o["tank"]["water"] <= 1e-9, max_hold=20)
    legs.append(Leg((0.45 + float(rng.uniform(-0.03, 0.03)), float(rng.uniform(-0.05, 0.05)), 0.30)))
    yield from _run(legs, _start(rng, _spout_spot(rng), cup=cup, tank=tank), env, rng, steps)


def return_cup(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """Take the cup from under the spout (reaching in from the side) back to its start spot."""
    cup = {"water": float(rng.uniform(0, 1)), "temp": float(rng.uniform(0, 1))}
    legs = _grasp(approach="side") + _carry_to(CUP_START[:2]) + _release()
    yield from _run(legs, _start(rng, _spout_spot(rng), cup=cup), env, rng, steps)


WaterDispenser.demonstrations = (
    Demonstration("carry_cup", "robot", "teleoperated: carry the cup from one table spot to another",
                  carry_cup, steps=60),
    Demonstration("pour_into_tank", "robot", "teleoperated: pour the cup's water into the tank",
                  pour_into_tank, steps=120),
    Demonstration("place_under_spout", "robot", "teleoperated: put the cup on the drip tray under the spout",
                  place_under_spout, steps=70),
    Demonstration("hold_power_button", "robot", "teleoperated: hold the power button down to heat the tank",
                  hold_power_button, steps=100),
    Demonstration("press_dispense", "robot", "teleoperated: hold the dispense button to fill the cup under the spout",
                  press_dispense, steps=60),
    Demonstration("return_cup", "robot", "teleoperated: bring the cup from under the spout back to its start",
                  return_cup, steps=70),
)
