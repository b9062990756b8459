"""The microwave oven's scripted demonstrators: teleoperated skills that `ichain record` writes out as logs."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import gymnasium as gym
import numpy as np

from ichain_cli.logs.frames import Step
from ichain_cli.sim.demos import Demonstration
from ichain_cli.sim.microwave import (BUTTON_FACE_X, CAVITY_REST_Z, DEFAULT, FOOD_REST_Z, HAND_START, HANDLE_HALF_LENGTH,
                                      HANDLE_Z, MAX_LEVEL, METRES_PER_PX, TRIGGER_DEPRESSION, MicrowaveParams,
                                      handle_xyz)
from ichain_cli.sim.teleop import TELEOP_FINE_AIM_M, Leg, Obs, Vec3, here, run_legs, uniform

# The shared teleoperator (teleop.py: `Leg`, `Teleop`): its aim is off by a small error drawn once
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


def _table_spot(rng: np.random.Generator, away_from: tuple[float, float] | None = None) -> tuple[float, float]:
    """A random free spot on the table, at least 8 cm from `away_from`."""
    while True:
        xy = (uniform(rng, (TABLE_AREA[0][0], TABLE_AREA[1][0])), uniform(rng, (TABLE_AREA[0][1], TABLE_AREA[1][1])))
        if away_from is None or math.hypot(xy[0] - away_from[0], xy[1] - away_from[1]) >= 0.08:
            return xy


def _cavity_spot(rng: np.random.Generator) -> tuple[float, float]:
    return (uniform(rng, (CAVITY_SPOT[0][0], CAVITY_SPOT[1][0])), uniform(rng, (CAVITY_SPOT[0][1], CAVITY_SPOT[1][1])))


def _start(rng: np.random.Generator, food: Vec3, temp: float, door: float, running: bool, level: int,
           q: MicrowaveParams) -> dict:
    """Reset options: a randomised hand start, the food at `food` (where it is: the options say where it is
    observed) and the oven as given."""
    hand = {"x": HAND_START[0] + uniform(rng, (-0.05, 0.05)), "y": HAND_START[1] + uniform(rng, (-0.05, 0.05)),
            "z": HAND_START[2] + uniform(rng, (-0.05, 0.05))}
    return {"state": {"hand": hand, "door": {"angle": door}, "button": {"running": running}, "knob": {"level": level},
                      "food": {"x": food[0] + q.camera_offset[0], "y": food[1] + q.camera_offset[1],
                               "z": food[2] + q.camera_offset[2], "temp": temp}}}


# -- food -----------------------------------------------------------------------------------------
def _close_on(target: Callable[[Obs], Vec3], rng: np.random.Generator, miss: Vec3 | None) -> list[Leg]:
    """Reach `target`, close and wait a step; with `miss`, first close that far off it (on nothing) and open."""
    legs = []
    if miss is not None:
        off = miss
        legs += [Leg(lambda o: tuple(float(a + b) for a, b in zip(target(o), off)), aim_m=TELEOP_FINE_AIM_M),
                 Leg(here(), closed=True, hold=1, aim_m=0.0), Leg(here(), aim_m=0.0)]
    return legs + [Leg(target, aim_m=TELEOP_FINE_AIM_M), Leg(here(), closed=True, hold=1, aim_m=0.0)]


def _miss(rng: np.random.Generator, direction: Vec3) -> Vec3 | None:
    """Half the time, where the operator closes too early: 3.5..5 cm short of the target along `direction`."""
    if rng.random() < 0.5:
        return None
    r = uniform(rng, (0.035, 0.05))
    return (r * direction[0], r * direction[1], r * direction[2])


def _grasp_on_table(rng: np.random.Generator, q: MicrowaveParams) -> list[Leg]:
    """Reach the food on the table from above and grasp it (sometimes closing short, above it, first)."""
    food = _food(q)
    return [Leg(lambda o: (*food(o)[:2], CLEAR_Z))] + _close_on(food, rng, _miss(rng, (0.0, 0.0, 1.0)))


def _grasp_in_cavity(rng: np.random.Generator, q: MicrowaveParams) -> list[Leg]:
    """Reach into the open oven from the front at the food's height and grasp it (sometimes closing short)."""
    food = _food(q)
    front = Leg(lambda o: (FRONT_X_WAIT, food(o)[1], food(o)[2] + uniform(rng, (0.0, 0.02))))
    return [front] + _close_on(food, rng, _miss(rng, (-1.0, 0.0, 0.0)))


def _release_on_table(rng: np.random.Generator) -> list[Leg]:
    a = uniform(rng, (0.0, 2 * math.pi))
    legs = [Leg(here(), closed=False, aim_m=0.0)]
    if rng.random() < 0.5:   # first sideways at the food's height
        legs.append(Leg(here(dx=0.06 * math.cos(a), dy=0.06 * math.sin(a))))
    return legs + [Leg(here(RETREAT_Z))]


def _release_in_cavity() -> list[Leg]:
    """Let go, back straight out of the oven, and up."""
    return [Leg(here(), closed=False, aim_m=0.0), Leg(here(dx=-0.05)), Leg(lambda o: (FRONT_X_WAIT, o["hand"]["y"], CARRY_IN_Z)),
            Leg(here(RETREAT_Z))]


def _regrip(rng: np.random.Generator, back: Vec3, q: MicrowaveParams) -> list[Leg]:
    """Let go of the standing food, back off 4..6 cm along `back`, and grip it again."""
    r = uniform(rng, (0.04, 0.06))

    def off(o: Obs) -> Vec3:
        h = o["hand"]
        return (h["x"] + r * back[0], h["y"] + r * back[1], h["z"] + r * back[2])
    return [Leg(here(), closed=False, aim_m=0.0), Leg(off), Leg(_food(q), aim_m=TELEOP_FINE_AIM_M),
            Leg(here(), closed=True, hold=1, aim_m=0.0)]


def _nudge_in_cavity(rng: np.random.Generator, spot: tuple[float, float]) -> list[Leg]:
    """Adjust the held food in the oven: slide it out past the cavity's front (or lift it a little) and set it back."""
    if rng.random() < 0.6:
        out = Leg((uniform(rng, (0.51, 0.55)), spot[1] + uniform(rng, (-0.01, 0.01)), CAVITY_REST_Z + uniform(rng, (0.0, 0.02))),
                  closed=True, hold=int(rng.integers(0, 3)), aim_m=TELEOP_FINE_AIM_M)
    else:
        out = Leg(here(CAVITY_REST_Z + uniform(rng, (0.015, 0.03))), closed=True, hold=int(rng.integers(0, 3)),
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
            legs += [Leg(here(CLEAR_Z), closed=True), Leg((*mid, CLEAR_Z), closed=True), Leg((*mid, FOOD_REST_Z), closed=True),
                     Leg(here(), closed=False, aim_m=0.0), Leg(here(CLEAR_Z))] + _grasp_on_table(rng, q)
        else:
            legs += _regrip(rng, (0.0, 0.0, 1.0), q)
    legs += [Leg(here(CLEAR_Z), closed=True), Leg((*goal, CLEAR_Z), closed=True), Leg((*goal, FOOD_REST_Z), closed=True)]
    legs += _release_on_table(rng)
    yield from run_legs(legs, _start(rng, (*start, FOOD_REST_Z), COLD, 0.0, False, LEVEL, q), env, rng, steps)


def put_food_in(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """With the door open, carry the food from the table into the oven and set it on the cavity floor,
    nudge it into place two to four times (slid out past the cavity's front and back, or lifted a
    little), sometimes retake the grip, let go and back out."""
    q = _params(env)
    start = _table_spot(rng)
    spot = _cavity_spot(rng)
    legs = _grasp_on_table(rng, q) + [Leg(here(CLEAR_Z), closed=True),
                                   Leg((FRONT_X_WAIT, spot[1], CARRY_IN_Z), closed=True, hold=int(rng.integers(0, 3)))]
    if rng.random() < 0.5:   # up to the cavity's mouth and back first, not quite in
        legs += [Leg((uniform(rng, (0.52, 0.55)), spot[1], CARRY_IN_Z), closed=True, hold=int(rng.integers(0, 2)),
                     aim_m=TELEOP_FINE_AIM_M), Leg((FRONT_X_WAIT + 0.03, spot[1], CARRY_IN_Z), closed=True)]
    legs += [Leg((spot[0], spot[1], CARRY_IN_Z), closed=True), Leg((spot[0], spot[1], CAVITY_REST_Z), closed=True)]
    regrip = int(rng.integers(1, 4)) if rng.random() < 0.5 else -1
    for k in range(int(rng.integers(2, 5))):
        legs += _nudge_in_cavity(rng, spot) + (_regrip(rng, (-1.0, 0.0, 0.0), q) if k + 1 == regrip else [])
    legs += _release_in_cavity()
    options = _start(rng, (*start, FOOD_REST_Z), COLD, uniform(rng, (1.35, 1.6)), False, LEVEL, q)
    yield from run_legs(legs, options, env, rng, steps)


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
    legs += [Leg(here(CARRY_IN_Z), closed=True), Leg((FRONT_X_WAIT, spot[1], CARRY_IN_Z), closed=True),
             Leg((*end, CLEAR_Z), closed=True), Leg((*end, FOOD_REST_Z), closed=True)] + _release_on_table(rng)
    options = _start(rng, (*spot, CAVITY_REST_Z), HOT, uniform(rng, (1.35, 1.6)), True, LEVEL, q)
    yield from run_legs(legs, options, env, rng, steps)


# -- door -----------------------------------------------------------------------------------------
def _door_normal(angle: float) -> tuple[float, float]:
    """The door's outward normal (xy) at `angle`: the side its handle is on."""
    return (-math.cos(angle), math.sin(angle))


def _grip_handle(rng: np.random.Generator, angle: float, z: float, q: MicrowaveParams) -> list[Leg]:
    """Come at the handle from its outward side and grip it (sometimes closing 3.5..5 cm short first)."""
    n = _door_normal(angle)
    h = handle_xyz(angle, q)
    side = uniform(rng, (-0.6, 0.6))   # the approach comes in at an angle to the normal
    d = (n[0] * math.cos(side) - n[1] * math.sin(side), n[0] * math.sin(side) + n[1] * math.cos(side))
    r = uniform(rng, (0.07, 0.1))
    legs = [Leg((h[0] + r * d[0], h[1] + r * d[1], z + uniform(rng, (-0.03, 0.05))))]
    return legs + _close_on(lambda o: (float(h[0]), float(h[1]), z), rng, _miss(rng, (d[0], d[1], 0.0)))


def _swing(start: float, end: float, z: float, q: MicrowaveParams) -> list[Leg]:
    """Turn the gripped door from `start` to `end`, the hand following the handle's arc."""
    n = max(1, math.ceil(abs(end - start) / ARC_STEP_RAD))
    return [Leg((*handle_xyz(float(a), q)[:2], z), closed=True, aim_m=TELEOP_FINE_AIM_M)
            for a in np.linspace(start, end, n + 1)[1:]]


def _let_go_of_handle(rng: np.random.Generator, angle: float) -> list[Leg]:
    """Open the hand and back away from the handle: along the door's normal, or lifting off it."""
    legs = [Leg(here(), closed=False, aim_m=0.0)]
    if rng.random() < 0.3:
        return legs + [Leg(here(HANDLE_Z + HANDLE_HALF_LENGTH + uniform(rng, (0.03, 0.06))))]
    n = _door_normal(angle)
    r = uniform(rng, (0.06, 0.09))
    return legs + [Leg(here(dx=r * n[0], dy=r * n[1]))]


def _work_door(rng: np.random.Generator, angles: list[float], regrips: set[int], q: MicrowaveParams) -> list[Leg]:
    """Grip the handle at angles[0] and swing the door through `angles`, letting go and gripping
    again before the goes in `regrips`; then let go."""
    z = HANDLE_Z + uniform(rng, (-0.015, 0.015))
    legs = _grip_handle(rng, angles[0], z, q)
    for k in range(1, len(angles)):
        if k in regrips:
            legs += _let_go_of_handle(rng, angles[k - 1]) + _grip_handle(rng, angles[k - 1], z, q)
        legs += _swing(angles[k - 1], angles[k], z, q)
    return legs + _let_go_of_handle(rng, angles[-1]) + [Leg((FRONT_X_WAIT - 0.08, uniform(rng, (-0.1, 0.05)), RETREAT_Z))]


def open_door(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """Open the shut door (the food inside) in goes: part way and shut again two or three times, then wide;
    the grip is sometimes let go and retaken between goes."""
    q = _params(env)
    angles = [0.0]
    for _ in range(int(rng.integers(2, 4))):
        angles += [uniform(rng, (0.3, 0.9)), 0.0]
    angles.append(uniform(rng, (1.35, 1.55)))
    regrips = {k for k in range(1, len(angles)) if rng.random() < 0.3}
    options = _start(rng, (*_cavity_spot(rng), CAVITY_REST_Z), COLD, 0.0, False, LEVEL, q)
    yield from run_legs(_work_door(rng, angles, regrips, q), options, env, rng, steps)


def close_door(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """Shut the open door (the food inside) in goes: part way, sometimes back open a little, then shut;
    then opened a crack and shut again one to three times; the grip is sometimes retaken between goes."""
    q = _params(env)
    angles = [uniform(rng, (1.3, 1.6)), uniform(rng, (0.5, 0.9))]
    if rng.random() < 0.5:
        angles.append(uniform(rng, (1.0, 1.3)))
    angles.append(0.0)
    for _ in range(int(rng.integers(1, 4))):
        angles += [uniform(rng, (0.15, 0.4)), 0.0]
    regrips = {k for k in range(1, len(angles)) if rng.random() < 0.3}
    options = _start(rng, (*_cavity_spot(rng), CAVITY_REST_Z), COLD, angles[0], False, LEVEL, q)
    yield from run_legs(_work_door(rng, angles, regrips, q), options, env, rng, steps)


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
    base = uniform(rng, (0.0, 2 * math.pi))
    for k in rng.permutation(n):
        yield base + 2 * math.pi * (k + uniform(rng, (-0.2, 0.2))) / n
    while True:
        yield uniform(rng, (0.0, 2 * math.pi))


def _off_button(rng: np.random.Generator, x: float, ways: Iterator[float], q: MicrowaveParams) -> list[Leg]:
    """Come off the button from depth `x`: straight back, or sliding off sideways 3..4 cm (toward the
    next of `ways`) and then back."""
    if rng.random() < 0.4:
        return [Leg((uniform(rng, FRONT_OF_BUTTON_X), *q.button_yz), aim_m=BUTTON_AIM_M)]
    y, z = _beside(q.button_yz, next(ways), uniform(rng, (0.03, 0.04)))
    return [Leg((x, y, z), aim_m=BUTTON_AIM_M), Leg((uniform(rng, FRONT_OF_BUTTON_X), y, z), aim_m=BUTTON_AIM_M)]


def _press(rng: np.random.Generator, hold: int, ways: Iterator[float], q: MicrowaveParams) -> list[Leg]:
    """One press: come onto the button (straight in, or sliding on at depth from beside it), push it
    past 3, hold (at least a step: the depth the hand reaches while on the button is what counts),
    sometimes ease off to a light touch a moment, and come off (straight back, or sliding off sideways)."""
    x = uniform(rng, _press_x(q))
    legs: list[Leg] = []
    if rng.random() < 0.5:
        legs.append(Leg((uniform(rng, FRONT_OF_BUTTON_X), *q.button_yz), aim_m=BUTTON_AIM_M))
    else:
        y, z = _beside(q.button_yz, next(ways), uniform(rng, (0.03, 0.04)))
        legs += [Leg((uniform(rng, FRONT_OF_BUTTON_X), y, z), aim_m=BUTTON_AIM_M), Leg((x, y, z), aim_m=BUTTON_AIM_M)]
    legs.append(Leg((x, *q.button_yz), hold=hold, aim_m=BUTTON_AIM_M))
    if rng.random() < 0.5:
        x = uniform(rng, SHALLOW_X)
        legs.append(Leg((x, *q.button_yz), hold=int(rng.integers(0, 3)), aim_m=BUTTON_AIM_M))
    return legs + _off_button(rng, x, ways, q)


def _hover_button(rng: np.random.Generator, ways: Iterator[float], q: MicrowaveParams) -> list[Leg]:
    """Rest on the button too lightly to click it, coming off and back on once or twice; or come up
    beside it at pressing depth: near misses."""
    if rng.random() < 0.3:
        y, z = _beside(q.button_yz, next(ways), uniform(rng, (0.028, 0.04)))
        x = uniform(rng, _press_x(q))
        return [Leg((uniform(rng, FRONT_OF_BUTTON_X), y, z), aim_m=BUTTON_AIM_M),
                Leg((x, y, z), hold=int(rng.integers(1, 4)), aim_m=BUTTON_AIM_M),
                Leg((uniform(rng, FRONT_OF_BUTTON_X), y, z), aim_m=BUTTON_AIM_M)]
    legs = [Leg((uniform(rng, FRONT_OF_BUTTON_X), *q.button_yz), aim_m=BUTTON_AIM_M)]
    for k in range(int(rng.integers(2, 4))):
        y, z = _beside(q.button_yz, uniform(rng, (0.0, 2 * math.pi)), uniform(rng, (0.0, 0.008)))
        x = uniform(rng, SHALLOW_X)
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
    yield from run_legs(legs, options, env, rng, steps)


# -- knob -----------------------------------------------------------------------------------------
def _turn_knob(rng: np.random.Generator, level: int, target: int, q: MicrowaveParams) -> list[Leg]:
    """Come at the knob from the front with the wrist aligned to its bar (sometimes first closing on it
    misaligned, or short of it: near misses), grip it, turn it to `target`, let go and back off."""
    aligned = q.knob_rad_per_level * level
    front = (q.knob_xyz[0] - uniform(rng, (0.06, 0.09)), q.knob_xyz[1] + uniform(rng, (-0.02, 0.02)),
             q.knob_xyz[2] + uniform(rng, (-0.02, 0.02)))
    legs = [Leg(front, theta=aligned)]
    r = rng.random()
    if r < 0.3:   # misaligned: the fingers close beside the bar
        wrong = float(np.clip(aligned + rng.choice([-1, 1]) * uniform(rng, (0.3, 0.5)), 0.0, 2.0))
        if abs(wrong - aligned) < 0.3:
            wrong = aligned + uniform(rng, (0.3, 0.5))
        legs += [Leg(q.knob_xyz, theta=wrong, aim_m=TELEOP_FINE_AIM_M), Leg(here(), theta=wrong, closed=True, hold=1, aim_m=0.0),
                 Leg(here(), theta=wrong, aim_m=0.0)]
    elif r < 0.55:   # short of the knob
        legs += [Leg((q.knob_xyz[0] - uniform(rng, (0.035, 0.05)), q.knob_xyz[1], q.knob_xyz[2]), theta=aligned,
                     aim_m=TELEOP_FINE_AIM_M),
                 Leg(here(), theta=aligned, closed=True, hold=1, aim_m=0.0), Leg(here(), theta=aligned, aim_m=0.0)]
    legs += [Leg(q.knob_xyz, theta=aligned, aim_m=TELEOP_FINE_AIM_M), Leg(here(), theta=aligned, closed=True, hold=1, aim_m=0.0),
             Leg(q.knob_xyz, theta=q.knob_rad_per_level * target, closed=True, hold=int(rng.integers(0, 2)), aim_m=0.0),
             Leg(here(), theta=q.knob_rad_per_level * target, aim_m=0.0),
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
    yield from run_legs(legs, options, env, rng, steps)


DEMONSTRATIONS: tuple[Demonstration, ...] = (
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

