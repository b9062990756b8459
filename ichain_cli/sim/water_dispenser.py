"""The hot water dispenser of the paper's Sect. 5.2: a robot hand, a cup, two buttons and a tank, as an interaction graph."""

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
    demonstrations = DemonstrationsOf("ichain_cli.sim.water_dispenser_demos")

    def __init__(self, *, noise_scale: float = 1.0, **params: Any) -> None:
        self.params = make_params(DispenserParams, params, "dispenser")
        super().__init__()
        self.noise_scale = noise_scale
        self._cup_ranges = {v: self.pipeline_spec.objects["cup"].variables[v].range for v in ("x", "y", "z", "theta")}
        self._start_world(interaction_rules)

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
