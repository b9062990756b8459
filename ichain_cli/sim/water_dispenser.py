"""The hot water dispenser of the paper's Sect. 5.2: a robot hand, a cup, two buttons and a tank, as an interaction graph."""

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

Vec3 = tuple[float, float, float]
Obs = dict[str, dict[str, Any]]

# -- geometry, robot frame, metres (the domain of pipelines/water_dispenser.yaml) ------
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
CAMERA_ORIGIN = (0.5, 0.0, -0.1)

# -- dynamics, per control step (1 s) -------------------------------------------------------------
POUR_START_RAD = 0.8                         # no water leaves a cup tilted less than this
POUR_FULL_RAD = 1.5                          # ... and POUR_RATE per second from this tilt on
POUR_RATE = 0.25
HEAT_RATE = 1.0 / 80.0                       # 80 s of heating boils a cold tank
DISPENSE_RATE = 1.0 / 16.0                   # 16 s of dispensing empties a full tank
CUP_OBS_NOISE_M = 0.002
CUP_OBS_NOISE_RAD = 0.01


@dataclass(frozen=True)
class DispenserParams:
    """The physical constants of one dispenser; the defaults are the dispenser of the sample logs.

    - `heat_rate` (1/80): tank temperature gained per second while the power button is down.
    - `dispense_rate` (1/16): share of a full tank dispensed per second while the dispense button is down.
    - `pour_rate` (0.25): water leaving a cup per second tilted `pour_full_rad` or more (none below
      `pour_start_rad`, linear between).
    - `pour_start_rad` (0.8), `pour_full_rad` (1.5): the tilts where pouring starts and is full.
    - `tank_xy` ((0.55, 0.15)): the tank's axis, robot frame, m (the spout and drip tray are under it).
    - `power_xy` ((0.65, 0.02)), `dispense_xy` ((0.65, 0.28)): the buttons' centres, robot frame, m.
    - `trigger_depression` (3): a button acts while depressed more than this (px, below MAX_DEPRESSION).
    - `camera_yaw` (0.4 rad), `camera_origin` ((0.5, 0.0, -0.1) m): the camera frame the cup is
      tracked in, p_cam = R_z(camera_yaw) @ (p_robot - camera_origin).

    Invalid values (a non-positive rate, pouring that is full before it starts, a trigger outside
    0..MAX_DEPRESSION - 1) raise ValueError naming the parameter.
    """

    heat_rate: float = HEAT_RATE
    dispense_rate: float = DISPENSE_RATE
    pour_rate: float = POUR_RATE
    pour_start_rad: float = POUR_START_RAD
    pour_full_rad: float = POUR_FULL_RAD
    tank_xy: tuple[float, float] = TANK_XY
    power_xy: tuple[float, float] = POWER_XY
    dispense_xy: tuple[float, float] = DISPENSE_XY
    trigger_depression: int = TRIGGER_DEPRESSION
    camera_yaw: float = CAMERA_YAW
    camera_origin: tuple[float, float, float] = CAMERA_ORIGIN

    def __post_init__(self) -> None:
        for name in ("heat_rate", "dispense_rate", "pour_rate"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {getattr(self, name)!r}")
        if not 0.0 <= self.pour_start_rad < self.pour_full_rad <= 2.0:
            raise ValueError(f"pour_start_rad < pour_full_rad within [0, 2] rad, got {self.pour_start_rad!r}, "
                             f"{self.pour_full_rad!r}")
        if not (isinstance(self.trigger_depression, int) and 0 <= self.trigger_depression < MAX_DEPRESSION):
            raise ValueError(f"trigger_depression must be an integer in 0..{MAX_DEPRESSION - 1}, "
                             f"got {self.trigger_depression!r}")
        check_points(self, [("tank_xy", 2), ("power_xy", 2), ("dispense_xy", 2), ("camera_origin", 3)])

    @property
    def rotation(self) -> np.ndarray:
        c, s = math.cos(self.camera_yaw), math.sin(self.camera_yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


DEFAULT = DispenserParams()


def to_camera(p_robot: Any, q: DispenserParams = DEFAULT) -> np.ndarray:
    """Robot-frame point(s) (..., 3) to the camera frame the cup is tracked in."""
    return (np.asarray(p_robot, dtype=float) - np.asarray(q.camera_origin)) @ q.rotation.T


def to_robot(p_cam: Any, q: DispenserParams = DEFAULT) -> np.ndarray:
    """Camera-frame point(s) (..., 3) back to the robot frame (inverse of `to_camera`)."""
    return np.asarray(p_cam, dtype=float) @ q.rotation + np.asarray(q.camera_origin)


def mix(v_old: float, t_old: float, v_in: float, t_in: float) -> float:
    """Temperature of two volumes of water mixed: their volume-weighted mean (old temp if both are empty)."""
    total = v_old + v_in
    if total <= 0.0:
        return t_old
    return (v_old * t_old + v_in * t_in) / total


def depression_at(hand_z: float) -> int:
    """Button depression in pixels for a hand pressing it from height `hand_z`."""
    return int(np.clip(np.rint((BUTTON_TOP_Z - hand_z) / METRES_PER_PX), 0, MAX_DEPRESSION))


def pour_amount(water: float, tilt: float, q: DispenserParams = DEFAULT) -> float:
    """Water leaving a cup tilted by `tilt` in one step: none below pour_start_rad, pour_rate from pour_full_rad."""
    share = float(np.clip((tilt - q.pour_start_rad) / (q.pour_full_rad - q.pour_start_rad), 0, 1))
    return min(water, q.pour_rate * share)


def _xy_within(p: np.ndarray, xy: tuple[float, float], radius: float) -> bool:
    return math.hypot(float(p[0]) - xy[0], float(p[1]) - xy[1]) <= radius


def hand_above_button(hand: np.ndarray, button_xy: tuple[float, float]) -> bool:
    return _xy_within(hand, button_xy, BUTTON_RADIUS) and BUTTON_HAND_Z[0] <= float(hand[2]) <= BUTTON_HAND_Z[1]


def cup_above_tank(cup: np.ndarray, q: DispenserParams = DEFAULT) -> bool:
    return _xy_within(cup, q.tank_xy, ABOVE_TANK_RADIUS) and float(cup[2]) >= ABOVE_TANK_MIN_Z


def cup_under_spout(cup: np.ndarray, q: DispenserParams = DEFAULT) -> bool:
    return _xy_within(cup, q.tank_xy, SPOUT_RADIUS) and float(cup[2]) < SPOUT_MAX_Z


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


def interaction_rules(s: WorldState, q: DispenserParams = DEFAULT) -> dict[str, bool]:
    """Which edges drive the step t -> t+1, from the configuration at t alone (paper Sect. 5.2).

    A deterministic function of the true states at t, so activation and deactivation classifiers
    over (s_i(t), s_j(t)) can learn it.
    """
    return {
        "hand/cup": bool(s.hand_closed and float(np.linalg.norm(s.hand - s.cup)) <= GRASP_RADIUS),
        "hand/power_button": hand_above_button(s.hand, q.power_xy),
        "hand/dispense_button": hand_above_button(s.hand, q.dispense_xy),
        "power_button/tank": s.power > q.trigger_depression,
        "dispense_button/tank": s.dispense > q.trigger_depression,
        "cup/tank": cup_above_tank(s.cup, q),
        "tank/cup": cup_under_spout(s.cup, q),
    }


class WaterDispenser(HandEnv):
    """Interaction graph of the hot water dispenser (paper Sect. 5.2; names and units: pipelines/water_dispenser.yaml).

    Edges hand->cup, hand->power_button, hand->dispense_button, power_button->tank,
    dispense_button->tank, cup->tank (pouring) and tank->cup (dispensing). Control at 1 Hz.

    Timing (paper Sect. 3 end and Sect. 4): whether an edge is active for the step t -> t+1 is decided
    by `interaction_rules` on the state at t; an active edge's effect uses its predecessor's state at
    t+1 (e.g. the cup follows the hand's new pose). `info["interactions"]` after a step is the status
    that drove that step.

    Reset overrides use the observation's frames: cup x, y, z are camera-frame coordinates. The
    dynamics use true values; the cup pose is observed with Gaussian noise, everything else exactly.
    `noise_scale` multiplies every noise level (0 gives a noise-free world, for exact checks). The
    other keyword arguments are the dispenser's physical constants (`DispenserParams`: rates, where
    the tank and buttons stand, the trigger depression, the camera pose); the scripted demonstrators
    follow the instance's values. Unknown or invalid ones raise ValueError naming the parameter.
    """

    pipeline: ClassVar[str] = "water_dispenser"
    demonstrations: ClassVar[tuple[Demonstration, ...]] = ()  # set below, after the demonstrators

    def __init__(self, *, noise_scale: float = 1.0, **params: Any) -> None:
        self.params = make_params(DispenserParams, params, "dispenser")
        super().__init__()
        self.noise_scale = noise_scale
        self._init_hand()
        self._cup_ranges = {v: self.pipeline_spec.objects["cup"].variables[v].range for v in ("x", "y", "z", "theta")}
        self._state = self._default_state()
        self._active = interaction_rules(self._state, self.params)
        self._obs: Obs = {}

    @property
    def true_state(self) -> WorldState:
        """A copy of the true world state (robot frame, no observation noise): for tests and debugging."""
        return self._state.copy()

    # -- InteractionEnv ----------------------------------------------------------------------
    def _reset_state(self, overrides: dict[str, dict[str, Any]]) -> None:
        s = self._default_state()
        self._reset_hand(s, overrides.get("hand", {}))
        cup = overrides.get("cup", {})
        if any(name in cup for name in "xyz"):
            # The cup's pose variables live in the camera frame, so their overrides do too.
            cam = to_camera(s.cup, self.params)
            for i, name in enumerate("xyz"):
                if name in cup:
                    cam[i] = cup[name]
            s.cup = to_robot(cam, self.params)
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
        self._active = interaction_rules(s, self.params)
        self._obs = self._make_observation()

    def _step(self, command: dict[str, Any]) -> None:
        old, q = self._state, self.params
        active = interaction_rules(old, q)  # decided by the configuration at t, before anything moves
        s = old.copy()

        self._move_hand(old, s, command)

        # hand -> cup: a held cup takes the hand's new pose and pours when tilted; a free one rests.
        poured = 0.0
        if active["hand/cup"]:
            s.cup = s.hand.copy()
            s.cup_theta = s.hand_theta
            poured = pour_amount(old.cup_water, s.cup_theta, q)
        elif s.cup[2] > CUP_REST_Z + FALL_EPS or s.cup[2] < CUP_REST_Z or s.cup_theta > 0.0:
            # A free cup in the air falls onto the table (or tray) below it and lands upright, its water
            # kept; one pushed into the table or left tilted settles upright on it too.
            s.cup[2] = CUP_REST_Z
            s.cup_theta = 0.0
        s.cup_water = old.cup_water - poured

        # hand -> buttons: the hand's new height sets the depression; a button let go springs back.
        s.power = self._button(active["hand/power_button"], s.hand, q.power_xy)
        s.dispense = self._button(active["hand/dispense_button"], s.hand, q.dispense_xy)

        # Buttons -> tank, by their depression at t.
        dispensed = min(old.tank_water, q.dispense_rate) if active["dispense_button/tank"] else 0.0
        s.tank_water = old.tank_water - dispensed
        if active["power_button/tank"]:
            s.tank_temp = min(1.0, old.tank_temp + q.heat_rate)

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

    # -- helpers -----------------------------------------------------------------------------
    @staticmethod
    def _default_state() -> WorldState:
        return WorldState(hand=np.array(HAND_START), hand_theta=0.0, hand_closed=False,
                          cup=np.array(CUP_START), cup_theta=0.0, cup_water=1.0, cup_temp=0.0, cup_dwater=0.0,
                          power=0, dispense=0, tank_water=0.0, tank_temp=0.0, tank_dwater=0.0)

    @staticmethod
    def _button(active: bool, hand: np.ndarray, button_xy: tuple[float, float]) -> int:
        if active and _xy_within(hand, button_xy, BUTTON_RADIUS):
            return depression_at(float(hand[2]))
        return 0

    def _make_observation(self) -> Obs:
        s = self._state
        r = self._cup_ranges
        cam = to_camera(s.cup, self.params) + self.np_random.normal(0.0, CUP_OBS_NOISE_M * self.noise_scale, 3)
        theta = s.cup_theta + self.np_random.normal(0.0, CUP_OBS_NOISE_RAD * self.noise_scale)
        return {
            "hand": self._hand_observation(s),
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
#
# Like a real operator's, a demonstration switches its interactions on and off several times (presses
# in a few goes, a pour in goes, a cup nudged into place, a grip retaken), entering and leaving each
# region from varied directions and heights, and passes close by regions without entering them: the
# classifiers of when an edge turns on and off learn from these events. Moves across a region's border
# are short (about one control step), so the first state past it lies clearly on the other side.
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
BUTTON_AIM_M = TELEOP_FINE_AIM_M / 2          # on a button the aim is finer still
PRESS_Z = (0.175, 0.18)                       # hand heights pressing a button to depression 5..6, with room for shake
BUTTON_CLEAR_Z = (0.24, 0.265)                # over a button, clear of its band, about to come down
BUTTON_LIFT_Z = (0.25, 0.28)                  # where the hand lifts to, letting a button go
NUDGE_Z = (0.095, 0.11)                       # a held cup lifted slightly off the drip tray (out from under the spout)
SPOUT_BESIDE_M = (0.045, 0.05)                # a cup this far (xy) from the tank axis stands beside the spout
SPOUT_OUT_M = (0.05, 0.058)                   # a cup slid out from under the spout, this far from the axis
TANK_BESIDE_M = (0.09, 0.10)                  # a cup this far (xy) from the tank axis is beside, not above, it
FRONT = (0.55 * math.pi, 1.45 * math.pi)      # directions (xy angle) toward the operator's side of the dispenser
TOWARD_OPERATOR = (0.8 * math.pi, 1.2 * math.pi)     # ... and within 36 degrees of straight toward the operator
# What the cup and tank hold in each kind of demonstration: what they hold at that skill's place in the
# hot-water task, the same in every episode. Contents that stay put through an episode and play no part
# in its interactions would otherwise be a per-log constant that the edge classifiers, fitted on two
# logs of a kind, can tell the logs apart by (and, standardised, extrapolate wildly on a new value).
CARRIED_CUP = {"water": 1.0, "temp": 0.0}     # carried around, and poured into the tank
EMPTY_CUP = {"water": 0.0, "temp": 0.0}       # put under the spout, filled there
HOT_CUP = {"water": 1.0, "temp": 1.0}         # brought back from under the spout
EMPTY_TANK = {"water": 0.0, "temp": 0.0}      # poured into
FULL_TANK = {"water": 1.0}                    # heated
HOT_TANK = {"water": 1.0, "temp": 1.0}        # dispensed from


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


def _params(env: gym.Env) -> DispenserParams:
    """The constants of the dispenser a demonstration is recorded on (its own rates and places)."""
    params = getattr(env.unwrapped, "params", DEFAULT)
    return params if isinstance(params, DispenserParams) else DEFAULT


def _hand_xyz(obs: Obs) -> np.ndarray:
    return np.array([obs["hand"]["x"], obs["hand"]["y"], obs["hand"]["z"]])


def _cup_robot(obs: Obs, q: DispenserParams) -> Vec3:
    """Where the cup is, robot frame, from its camera-frame observation."""
    p = to_robot([obs["cup"]["x"], obs["cup"]["y"], obs["cup"]["z"]], q)
    return (float(p[0]), float(p[1]), float(p[2]))


def _here(z: float | None = None, dx: float = 0.0, dy: float = 0.0) -> Callable[[Obs], Vec3]:
    """A target where the hand is now, optionally at height `z` and shifted by (`dx`, `dy`)."""
    def target(obs: Obs) -> Vec3:
        h = obs["hand"]
        return (h["x"] + dx, h["y"] + dy, h["z"] if z is None else z)
    return target


def _toward(xy: tuple[float, float], angle: float, r: float) -> tuple[float, float]:
    """The point `r` from `xy` in direction `angle` (xy plane)."""
    return (xy[0] + r * math.cos(angle), xy[1] + r * math.sin(angle))


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(*bounds))


def _grasp(q: DispenserParams, approach: str = "above", angle: float = math.pi, miss: Vec3 | None = None) -> list[Leg]:
    """Reach the cup (from above, or from the side at its height, coming from direction `angle`), close,
    and wait a step.

    With `miss`, the operator first closes that far off the cup (on nothing: a near miss), opens again
    and then reaches the cup.
    """
    if approach == "above":
        reach = [Leg(lambda o: (*_cup_robot(o, q)[:2], CLEAR_Z))]
    else:
        def beside(z: float | None) -> Callable[[Obs], Vec3]:
            def target(o: Obs) -> Vec3:
                c = _cup_robot(o, q)
                return (*_toward(c[:2], angle, 0.12), c[2] if z is None else z)
            return target
        reach = [Leg(beside(CLEAR_Z)), Leg(beside(None))]
    if miss is not None:
        off = miss
        reach += [Leg(lambda o: (_cup_robot(o, q)[0] + off[0], _cup_robot(o, q)[1] + off[1], _cup_robot(o, q)[2] + off[2]),
                      aim_m=TELEOP_FINE_AIM_M),
                  Leg(_here(), closed=True, hold=1, aim_m=0.0), Leg(_here(), aim_m=0.0)]
    return reach + [Leg(lambda o: _cup_robot(o, q), aim_m=TELEOP_FINE_AIM_M),
                    Leg(_here(), closed=True, hold=1, aim_m=0.0)]


def _grasp_miss(rng: np.random.Generator, approach: str = "above", angle: float = math.pi) -> Vec3 | None:
    """Half the time, where (relative to the cup) the operator closes too early, reaching for it as
    `_grasp` does: 3.5..5 cm above it, or that far short of it on a side approach from `angle`."""
    if rng.random() < 0.5:
        return None
    if approach == "above":
        lateral = rng.uniform(-0.008, 0.008, 2)
        return (float(lateral[0]), float(lateral[1]), _uniform(rng, (0.035, 0.05)))
    r = _uniform(rng, (0.035, 0.05))
    return (r * math.cos(angle), r * math.sin(angle), 0.0)


def _carry_to(xy: tuple[float, float]) -> list[Leg]:
    """Lift the held cup to the carrying height, carry it over `xy` and set it down there."""
    return [Leg(_here(CLEAR_Z), closed=True), Leg((xy[0], xy[1], CLEAR_Z), closed=True),
            Leg((xy[0], xy[1], CUP_REST_Z), closed=True)]


def _release(shift: tuple[float, float] = (0.0, 0.0)) -> list[Leg]:
    """Open the hand and retreat: straight up, or first sideways by `shift` at the cup's height."""
    legs = [Leg(_here(), closed=False, aim_m=0.0)]
    if shift != (0.0, 0.0):
        legs.append(Leg(_here(dx=shift[0], dy=shift[1])))
    return legs + [Leg(_here(RETREAT_Z))]


def _regrip(q: DispenserParams, rng: np.random.Generator, directions: tuple[float, float] = (0.0, 2 * math.pi)) -> list[Leg]:
    """Let go of the standing cup, back off a little (up, or sideways in `directions`), and grip it again."""
    if rng.random() < 0.5:
        off = [Leg(_here(CUP_REST_Z + _uniform(rng, (0.04, 0.07))))]
    else:
        a = _uniform(rng, directions)
        r = _uniform(rng, (0.04, 0.06))
        off = [Leg(_here(dx=r * math.cos(a), dy=r * math.sin(a)))]
    return ([Leg(_here(), closed=False, aim_m=0.0)] + off
            + [Leg(lambda o: _cup_robot(o, q), aim_m=TELEOP_FINE_AIM_M), Leg(_here(), closed=True, hold=1, aim_m=0.0)])


def _table_spot(rng: np.random.Generator, away_from: tuple[float, float] | None = None) -> tuple[float, float]:
    """A random free spot on the table, at least 8 cm from `away_from`."""
    while True:
        xy = (float(rng.uniform(TABLE_AREA[0][0], TABLE_AREA[1][0])), float(rng.uniform(TABLE_AREA[0][1], TABLE_AREA[1][1])))
        if away_from is None or math.hypot(xy[0] - away_from[0], xy[1] - away_from[1]) >= 0.08:
            return xy


def _spout_spot(q: DispenserParams, rng: np.random.Generator) -> tuple[float, float]:
    """A spot on the drip tray right under the spout (within 7 mm of the tank axis on each axis)."""
    return (q.tank_xy[0] + float(rng.uniform(-0.007, 0.007)), q.tank_xy[1] + float(rng.uniform(-0.007, 0.007)))


def _beside_spout(q: DispenserParams, rng: np.random.Generator, r: tuple[float, float] = SPOUT_BESIDE_M) -> tuple[float, float]:
    """A spot on the drip tray just beside the spout, on the operator's side."""
    return _toward(q.tank_xy, _uniform(rng, FRONT), _uniform(rng, r))


def _nudge(q: DispenserParams, rng: np.random.Generator, spot: tuple[float, float]) -> list[Leg]:
    """Adjust the held cup under the spout: lift it slightly (or slide it out) and set it back at `spot`."""
    if rng.random() < 0.5:
        out = Leg(_here(_uniform(rng, NUDGE_Z)), closed=True, hold=int(rng.integers(0, 3)), aim_m=TELEOP_FINE_AIM_M)
    else:   # slid out toward the operator (the dispenser's housing is behind and beside the tray)
        xy = _toward(q.tank_xy, _uniform(rng, TOWARD_OPERATOR), _uniform(rng, SPOUT_OUT_M))
        out = Leg((xy[0], xy[1], CUP_REST_Z), closed=True, hold=int(rng.integers(0, 3)), aim_m=TELEOP_FINE_AIM_M)
    return [out, Leg((spot[0], spot[1], CUP_REST_Z), closed=True, aim_m=TELEOP_FINE_AIM_M)]


def _start(q: DispenserParams, rng: np.random.Generator, cup_xy: tuple[float, float] | None = None, **objects: dict[str, Any]) -> dict:
    """Reset options: a randomised hand start, the cup at `cup_xy` on the table (camera frame), and `objects`."""
    hand = {"x": HAND_START[0] + float(rng.uniform(-0.05, 0.05)), "y": HAND_START[1] + float(rng.uniform(-0.05, 0.05)),
            "z": HAND_START[2] + float(rng.uniform(-0.05, 0.05))}
    state: dict[str, dict[str, Any]] = {"hand": hand, **{k: dict(v) for k, v in objects.items()}}
    if cup_xy is not None:
        cam = to_camera([cup_xy[0], cup_xy[1], CUP_REST_Z], q)
        state.setdefault("cup", {}).update({"x": float(cam[0]), "y": float(cam[1]), "z": float(cam[2])})
    return {"state": state}


def _spread(rng: np.random.Generator, n: int) -> list[float]:
    """`n` directions (xy angles) spread round the circle from a random start, each jittered, in random order."""
    base = _uniform(rng, (0.0, 2 * math.pi))
    step = 2 * math.pi / max(n, 1)
    return [base + step * k + float(rng.uniform(-0.2, 0.2)) * step for k in rng.permutation(n)]


def _press(button_xy: tuple[float, float], rng: np.random.Generator, hold: int, approach: str, release: str,
           come: float, leave: float, until: Callable[[Obs], bool] | None = None, max_hold: int = 0) -> list[Leg]:
    """One press cycle on a button: come onto it, press to depression 5..6, hold, let go and lift clear.

    `approach`: "above" (straight down onto it), "side" (down beside it on the side toward angle `come`,
    then slide on at pressing height) or "diagonal" (down beside it, then in and down together).
    `release`: "up" (ease off, then lift), "side" (slide off toward angle `leave` at pressing height)
    or "diagonal" (off and up together). Ends 2..5 cm above the button's band.
    """
    bx, by = button_xy
    press_z = _uniform(rng, PRESS_Z)
    legs: list[Leg] = []
    if approach == "above":
        legs.append(Leg((bx, by, _uniform(rng, BUTTON_CLEAR_Z)), aim_m=BUTTON_AIM_M))
    else:
        xy = _toward(button_xy, come, _uniform(rng, (0.03, 0.042)))
        dz = _uniform(rng, (0.0, 0.006)) if approach == "side" else _uniform(rng, (0.02, 0.04))
        legs += [Leg((*xy, _uniform(rng, BUTTON_CLEAR_Z)), aim_m=BUTTON_AIM_M),
                 Leg((*xy, press_z + dz), aim_m=BUTTON_AIM_M)]
    legs.append(Leg((bx, by, press_z), hold=hold, until=until, max_hold=max_hold, aim_m=BUTTON_AIM_M))
    if release == "up":
        legs += [Leg((bx, by, _uniform(rng, (0.196, 0.21))), aim_m=BUTTON_AIM_M),
                 Leg((bx, by, _uniform(rng, BUTTON_LIFT_Z)), aim_m=BUTTON_AIM_M)]
    else:
        if release == "side":
            xy, z = _toward(button_xy, leave, _uniform(rng, (0.044, 0.049))), press_z + _uniform(rng, (-0.002, 0.006))
        else:
            xy, z = _toward(button_xy, leave, _uniform(rng, (0.04, 0.045))), press_z + _uniform(rng, (0.01, 0.02))
        legs += [Leg((*xy, z), aim_m=BUTTON_AIM_M), Leg((*xy, _uniform(rng, BUTTON_LIFT_Z)), aim_m=BUTTON_AIM_M)]
    return legs


def _hover(button_xy: tuple[float, float], rng: np.random.Generator, over: bool, leaves: list[float | None]) -> list[Leg]:
    """Hover near a button without pressing it past 3: just over it (touching it, depression <= 2), or
    beside it at pressing height (a near miss); then lift away.

    Over it, the hand leaves it once per entry of `leaves`: drifting off sideways toward that angle,
    or (None) lifting straight off; it comes back over between leavings.
    """
    def over_it() -> tuple[tuple[float, float], float]:
        return (_toward(button_xy, _uniform(rng, (0.0, 2 * math.pi)), _uniform(rng, (0.0, 0.008))),
                _uniform(rng, (0.194, 0.22)))

    if over:
        xy, z = over_it()
    else:
        xy, z = _toward(button_xy, _uniform(rng, (0.0, 2 * math.pi)), _uniform(rng, (0.032, 0.045))), \
            _uniform(rng, (0.175, 0.222))
    legs = [Leg((*xy, _uniform(rng, BUTTON_CLEAR_Z)), aim_m=BUTTON_AIM_M),
            Leg((*xy, z), hold=int(rng.integers(1, 5)), aim_m=BUTTON_AIM_M)]
    for k, angle in enumerate(leaves if over else []):
        if angle is None:   # lifted clear, not as high as letting go for good, and back down
            legs.append(Leg((*xy, _uniform(rng, (0.245, 0.265))), aim_m=BUTTON_AIM_M))
            xy = _toward(xy, _uniform(rng, (0.0, 2 * math.pi)), _uniform(rng, (0.0, 0.004)))
        else:
            xy = _toward(button_xy, angle, _uniform(rng, (0.044, 0.049)))
            legs.append(Leg((*xy, z + _uniform(rng, (-0.005, 0.005))), hold=int(rng.integers(0, 2)), aim_m=BUTTON_AIM_M))
        if k < len(leaves) - 1:
            xy, z = over_it()
            legs.append(Leg((*xy, z), hold=int(rng.integers(1, 4)), aim_m=BUTTON_AIM_M))
    return legs + [Leg((*xy, _uniform(rng, BUTTON_LIFT_Z)), aim_m=BUTTON_AIM_M)]


def _button_session(button_xy: tuple[float, float], rng: np.random.Generator, holds: list[int],
                    last_until: Callable[[Obs], bool] | None = None, last_max_hold: int = 0) -> list[Leg]:
    """Press a button once per entry of `holds` (held that many steps; the last one also until
    `last_until`), with two hovers near it in between, like an operator working it in goes.

    Approaches and releases vary in style (each used before any repeats); the first hover is over
    the button, leaving it and coming back over a few times, the second over or beside it. The ways
    onto and off the button sideways are spread round it; some leavings (not a hover's first) lift straight off.
    """
    n = len(holds)
    kinds = ["above", "side", "diagonal"]
    approaches = [str(k) for k in list(rng.permutation(kinds)) + list(rng.choice(kinds, max(0, n - 3)))][:n]
    kinds = ["up", "side", "diagonal"]
    releases = [str(k) for k in list(rng.permutation(kinds)) + list(rng.choice(kinds, max(0, n - 3)))][:n]
    hovers = [(True, int(rng.integers(3, 6)))]
    hovers.append((True, int(rng.integers(2, 5))) if rng.random() < 0.75 else (False, 0))
    lifts = [[j > 0 and bool(rng.random() < 0.45) for j in range(m)] for _, m in hovers]   # leavings straight up?
    leaves = _spread(rng, sum(r != "up" for r in releases) + sum(not up for ups in lifts for up in ups))
    comes = _spread(rng, sum(a != "above" for a in approaches))
    parts = []
    for k, (hold, approach, release) in enumerate(zip(holds, approaches, releases)):
        last = k == n - 1
        parts.append(_press(button_xy, rng, hold, approach, release,
                            come=comes.pop() if approach != "above" else 0.0,
                            leave=leaves.pop() if release != "up" else 0.0,
                            until=last_until if last else None, max_hold=last_max_hold if last else 0))
    for (over, _), ups in zip(hovers, lifts):
        # anywhere before the last press (which may have to wait for an effect to finish)
        parts.insert(int(rng.integers(0, len(parts))),
                     _hover(button_xy, rng, over, [None if up else leaves.pop() for up in ups]))
    return [leg for part in parts for leg in part]


def _leave_buttons(rng: np.random.Generator) -> Leg:
    """Back off toward the robot's side of the table."""
    return Leg((0.45 + float(rng.uniform(-0.03, 0.03)), float(rng.uniform(-0.05, 0.05)), 0.30))


def _run(legs: list[Leg], options: dict, env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    seed = int(rng.integers(2**31))
    yield from rollout(env, Teleop(legs, rng), seed=seed, steps=steps, options=options)


def carry_cup(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """Pick the cup up from a random table spot, carry it to another, put it down, let go.

    The grip is retaken once or twice: the cup set down on the way and grasped again, or let go where
    it stands (just set down) and gripped again. (In every demonstration a grasp sometimes first
    closes too early, short of the cup: a near miss.)
    """
    q = _params(env)
    start = _table_spot(rng)
    goal = _table_spot(rng, away_from=start)
    cup = dict(CARRIED_CUP)
    legs = _grasp(q, miss=_grasp_miss(rng))
    for _ in range(int(rng.integers(1, 3))):
        if rng.random() < 0.5:
            mid = _table_spot(rng, away_from=goal)
            legs += (_carry_to(mid) + [Leg(_here(), closed=False, aim_m=0.0), Leg(_here(CLEAR_Z))]
                     + _grasp(q, miss=_grasp_miss(rng)))
        else:
            legs += [Leg(_here(CUP_REST_Z + _uniform(rng, (0.03, 0.06))), closed=True),
                     Leg(_here(CUP_REST_Z), closed=True)] + _regrip(q, rng)
    legs += _carry_to(goal)
    a = _uniform(rng, (0.0, 2 * math.pi))
    legs += _release((0.06 * math.cos(a), 0.06 * math.sin(a)) if rng.random() < 0.5 else (0.0, 0.0))
    yield from _run(legs, _start(q, rng, start, cup=cup), env, rng, steps)


def _over_tank(q: DispenserParams, rng: np.random.Generator, z: float) -> Vec3:
    return (q.tank_xy[0] + float(rng.uniform(-0.004, 0.004)), q.tank_xy[1] + float(rng.uniform(-0.004, 0.004)), z)


def _leave_tank(q: DispenserParams, rng: np.random.Generator, angle: float, z: float) -> list[Leg]:
    """Move the held cup from over the tank to beside it, in direction `angle`, at height `z`: toward
    the rim first (rising or sinking to `z`), then straight out, so it is clearly out once it crosses."""
    rim = _toward(q.tank_xy, angle, _uniform(rng, (0.038, 0.045)))
    out = _toward(q.tank_xy, angle, _uniform(rng, TANK_BESIDE_M))
    return [Leg((*rim, z), closed=True, aim_m=TELEOP_FINE_AIM_M), Leg((*out, z), closed=True, aim_m=TELEOP_FINE_AIM_M)]


def pour_into_tank(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """Lift the cup over the tank and empty it in 4..5 goes, moving it aside between them, then put it
    back on the table.

    It comes up beside the tank (where it pauses: a near miss), sometimes first sweeps across the tank
    to its far side; each go tilts it (all but the last less, pouring part of the water), untilts it
    and moves it aside; before a go the cup is sometimes brought over and moved aside again. The ways
    out are spread round the tank, the last toward where the cup is put down.
    """
    q = _params(env)
    cup, tank = dict(CARRIED_CUP), dict(EMPTY_TANK)
    start, end = _table_spot(rng), _table_spot(rng)
    to_start = math.atan2(start[1] - q.tank_xy[1], start[0] - q.tank_xy[0])
    to_end = math.atan2(end[1] - q.tank_xy[1], end[0] - q.tank_xy[0])
    pour_z = POUR_Z + float(rng.uniform(-0.01, 0.02))
    goes = 4 if rng.random() < 0.7 else 5
    left = [cup["water"] * float(f) for f in sorted(rng.uniform(0.1, 0.75, goes - 1), reverse=True)] + [1e-9]
    again = [bool(rng.random() < 0.4) for _ in range(goes)]   # over the tank, moved aside and brought back first
    n_out = goes + sum(again)
    step = 2 * math.pi / n_out
    exits = [to_end + step * k + float(rng.uniform(-0.2, 0.2)) * step for k in rng.permutation(np.arange(1, n_out))]
    exits.append(to_end + float(rng.uniform(-0.5, 0.5)))   # the last one out toward where the cup goes down
    side = _toward(q.tank_xy, to_start + float(rng.uniform(-0.4, 0.4)), _uniform(rng, TANK_BESIDE_M))
    # up and over to beside the tank in one sweep (it comes from the table's side, clear of the tank)
    legs = _grasp(q, miss=_grasp_miss(rng)) + [Leg(_here(CLEAR_Z), closed=True),
                       Leg((*side, pour_z), closed=True, hold=int(rng.integers(0, 3)), aim_m=TELEOP_FINE_AIM_M)]
    if rng.random() < 0.6:   # across the tank to its far side first
        far = to_start + math.pi + float(rng.uniform(-0.5, 0.5))
        legs += _leave_tank(q, rng, far, pour_z + float(rng.uniform(-0.02, 0.03)))
    for go, target in enumerate(left):
        last = go == goes - 1
        if again[go]:
            legs += [Leg(_over_tank(q, rng, pour_z + float(rng.uniform(-0.01, 0.01))), closed=True,
                         hold=int(rng.integers(0, 2)), aim_m=TELEOP_FINE_AIM_M)]
            legs += _leave_tank(q, rng, exits.pop(0), pour_z + float(rng.uniform(-0.03, 0.04)))
        over = _over_tank(q, rng, pour_z + float(rng.uniform(-0.01, 0.01)))
        tilt = float(rng.uniform(1.55, 1.7)) if last else float(rng.uniform(0.95, 1.2))
        legs += [Leg(over, closed=True, aim_m=TELEOP_FINE_AIM_M),
                 Leg(_here(), theta=tilt, closed=True, until=lambda o, w=target: o["cup"]["water"] <= w,
                     max_hold=15 if last else 5, aim_m=0.0),
                 Leg(_here(), theta=0.0, closed=True, aim_m=0.0)]
        legs += _leave_tank(q, rng, exits.pop(0), pour_z + float(rng.uniform(-0.03, 0.04)))
        legs[-1].hold = 0 if last else int(rng.integers(0, 3))   # and wait there a moment
    # and down and away to the table in one sweep (leaving toward it, so clear of the tank)
    legs += [Leg((*end, CLEAR_Z), closed=True), Leg((*end, CUP_REST_Z), closed=True)] + _release()
    yield from _run(legs, _start(q, rng, start, cup=cup, tank=tank), env, rng, steps)


def place_under_spout(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """Carry the cup from a random table spot to under the spout, set it on the drip tray, let go.

    The cup is lowered straight onto the tray, or set down beside the spout and slid in; then it is
    nudged into place two to four times (lifted slightly, or slid out, and set back; the grip perhaps
    retaken in between) before the hand lets go and retreats sideways and up.
    """
    q = _params(env)
    cup = dict(EMPTY_CUP)
    spot = _spout_spot(q, rng)
    legs = _grasp(q, miss=_grasp_miss(rng))
    if rng.random() < 0.5:
        legs += _carry_to(spot)
    else:
        beside = _beside_spout(q, rng)
        legs += _carry_to(beside) + [Leg((spot[0], spot[1], CUP_REST_Z), closed=True, aim_m=TELEOP_FINE_AIM_M)]
    regrip = int(rng.integers(1, 4)) if rng.random() < 0.5 else -1   # the grip retaken after this many nudges
    for k in range(int(rng.integers(2, 5))):
        legs += _nudge(q, rng, _spout_spot(q, rng)) + (_regrip(q, rng, FRONT) if k + 1 == regrip else [])
    a = _uniform(rng, FRONT)
    legs += _release((0.12 * math.cos(a), 0.12 * math.sin(a)))
    yield from _run(legs, _start(q, rng, _table_spot(rng), cup=cup), env, rng, steps)


def hold_power_button(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """Heat the tank by holding the power button down in 3..4 presses of 2..12 s (at least 14 s in all),
    coming onto it and letting it go in varied ways; hover near it twice without pressing."""
    q = _params(env)
    tank = {"water": FULL_TANK["water"], "temp": float(rng.uniform(0.0, 0.5))}   # part-heated already, or not
    holds = [int(rng.integers(2, 13)) for _ in range(int(rng.integers(3, 5)))]
    holds[int(rng.integers(len(holds)))] += max(0, 14 - sum(holds))
    legs = _button_session(q.power_xy, rng, holds) + [_leave_buttons(rng)]
    yield from _run(legs, _start(q, rng, tank=tank), env, rng, steps)


def press_dispense(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """Set the cup right under the spout, then press the dispense button in 3..4 goes until the tank is empty.

    The cup stands under the spout or just beside it; the hand grips it from the side, slides or lifts
    it in if it is beside, nudges it into place (lifts it slightly or slides it out, and sets it back),
    sometimes retakes its grip, lets go and backs off. The presses come onto and leave the button in
    varied ways, the last held until the tank is empty; two hovers near the button come in between.
    """
    q = _params(env)
    cup, tank = dict(EMPTY_CUP), dict(HOT_TANK)
    spot = _spout_spot(q, rng)
    beside = rng.random() < 0.5
    start = _beside_spout(q, rng) if beside else _spout_spot(q, rng)
    a = _uniform(rng, FRONT)
    legs = _grasp(q, "side", angle=a, miss=_grasp_miss(rng, "side", a))
    if beside:
        if rng.random() < 0.5:
            legs.append(Leg((spot[0], spot[1], CUP_REST_Z), closed=True, aim_m=TELEOP_FINE_AIM_M))
        else:
            legs += [Leg(_here(_uniform(rng, NUDGE_Z)), closed=True, aim_m=TELEOP_FINE_AIM_M),
                     Leg((spot[0], spot[1], _uniform(rng, NUDGE_Z)), closed=True, aim_m=TELEOP_FINE_AIM_M),
                     Leg((spot[0], spot[1], CUP_REST_Z), closed=True, aim_m=TELEOP_FINE_AIM_M)]
    for _ in range(int(rng.integers(1, 3)) if not beside or rng.random() < 0.5 else 0):
        legs += _nudge(q, rng, spot)
    if rng.random() < 0.5:
        legs += _regrip(q, rng, FRONT)
    legs += _release((0.12 * math.cos(a), 0.12 * math.sin(a)))
    shots = math.ceil(tank["water"] / q.dispense_rate)       # steps of dispensing that empty the tank
    n = int(rng.integers(3, 5))
    # a few steps each (held at least a step, so that even a press slid onto from the side gets down
    # past 3), leaving most of the tank to the last press
    holds = [int(rng.integers(1, max(2, (shots - 2) // n))) for _ in range(n - 1)] + [0]
    legs += _button_session(q.dispense_xy, rng, holds, last_until=lambda o: o["tank"]["water"] <= 1e-9, last_max_hold=20)
    legs.append(_leave_buttons(rng))
    yield from _run(legs, _start(q, rng, start, cup=cup, tank=tank), env, rng, steps)


def return_cup(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """Take the cup from under the spout (reaching in from the side) back to its start spot.

    The cup is first lifted slightly (or slid out) and set back one to three times, sometimes the grip is
    retaken; it comes out lifted off the tray or slid out toward the operator, then is carried to its
    start.
    """
    q = _params(env)
    cup = dict(HOT_CUP)
    spot = _spout_spot(q, rng)
    a = _uniform(rng, FRONT)
    legs = _grasp(q, "side", angle=a, miss=_grasp_miss(rng, "side", a))
    for _ in range(int(rng.integers(1, 4))):
        legs += _nudge(q, rng, spot)
    if rng.random() < 0.5:
        legs += _regrip(q, rng, FRONT)
    if rng.random() < 0.5:
        out = _toward(q.tank_xy, _uniform(rng, TOWARD_OPERATOR), _uniform(rng, (0.08, 0.1)))
        legs.append(Leg((out[0], out[1], CUP_REST_Z), closed=True, aim_m=TELEOP_FINE_AIM_M))
    legs += _carry_to(CUP_START[:2]) + _release()
    yield from _run(legs, _start(q, rng, spot, cup=cup), env, rng, steps)


WaterDispenser.demonstrations = (
    Demonstration("carry_cup", "robot", "teleoperated: carry the cup from one table spot to another",
                  carry_cup, steps=100),
    Demonstration("pour_into_tank", "robot", "teleoperated: pour the cup's water into the tank",
                  pour_into_tank, steps=150),
    Demonstration("place_under_spout", "robot", "teleoperated: put the cup on the drip tray under the spout",
                  place_under_spout, steps=100),
    Demonstration("hold_power_button", "robot", "teleoperated: hold the power button down to heat the tank",
                  hold_power_button, steps=150),
    Demonstration("press_dispense", "robot", "teleoperated: hold the dispense button to fill the cup under the spout",
                  press_dispense, steps=150),
    Demonstration("return_cup", "robot", "teleoperated: bring the cup from under the spout back to its start",
                  return_cup, steps=100),
)
