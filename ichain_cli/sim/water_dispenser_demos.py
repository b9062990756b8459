"""The water dispenser's scripted demonstrators: teleoperated skills that `ichain record` writes out as logs."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from typing import Any

import gymnasium as gym
import numpy as np

from ichain_cli.logs.frames import Step
from ichain_cli.sim.demos import Demonstration
from ichain_cli.sim.teleop import TELEOP_FINE_AIM_M, Leg, Obs, Vec3, here, run_legs, uniform
from ichain_cli.sim.water_dispenser import (CUP_REST_Z, CUP_START, DEFAULT, HAND_START, DispenserParams, to_camera, to_robot)

# The demonstrations drive the hand with the shared teleoperator (teleop.py: `Leg`, `Teleop`).
#
# Like a real operator's, a demonstration switches its interactions on and off several times (presses
# in a few goes, a pour in goes, a cup nudged into place, a grip retaken), entering and leaving each
# region from varied directions and heights, and passes close by regions without entering them: the
# classifiers of when an edge turns on and off learn from these events. Moves across a region's border
# are short (about one control step), so the first state past it lies clearly on the other side.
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


def _params(env: gym.Env) -> DispenserParams:
    """The constants of the dispenser a demonstration is recorded on (its own rates and places)."""
    params = getattr(env.unwrapped, "params", DEFAULT)
    return params if isinstance(params, DispenserParams) else DEFAULT


def _cup_robot(obs: Obs, q: DispenserParams) -> Vec3:
    """Where the cup is, robot frame, from its camera-frame observation."""
    p = to_robot([obs["cup"]["x"], obs["cup"]["y"], obs["cup"]["z"]], q)
    return (float(p[0]), float(p[1]), float(p[2]))


def _toward(xy: tuple[float, float], angle: float, r: float) -> tuple[float, float]:
    """The point `r` from `xy` in direction `angle` (xy plane)."""
    return (xy[0] + r * math.cos(angle), xy[1] + r * math.sin(angle))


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
                  Leg(here(), closed=True, hold=1, aim_m=0.0), Leg(here(), aim_m=0.0)]
    return reach + [Leg(lambda o: _cup_robot(o, q), aim_m=TELEOP_FINE_AIM_M),
                    Leg(here(), closed=True, hold=1, aim_m=0.0)]


def _grasp_miss(rng: np.random.Generator, approach: str = "above", angle: float = math.pi) -> Vec3 | None:
    """Half the time, where (relative to the cup) the operator closes too early, reaching for it as
    `_grasp` does: 3.5..5 cm above it, or that far short of it on a side approach from `angle`."""
    if rng.random() < 0.5:
        return None
    if approach == "above":
        lateral = rng.uniform(-0.008, 0.008, 2)
        return (float(lateral[0]), float(lateral[1]), uniform(rng, (0.035, 0.05)))
    r = uniform(rng, (0.035, 0.05))
    return (r * math.cos(angle), r * math.sin(angle), 0.0)


def _carry_to(xy: tuple[float, float]) -> list[Leg]:
    """Lift the held cup to the carrying height, carry it over `xy` and set it down there."""
    return [Leg(here(CLEAR_Z), closed=True), Leg((xy[0], xy[1], CLEAR_Z), closed=True),
            Leg((xy[0], xy[1], CUP_REST_Z), closed=True)]


def _release(shift: tuple[float, float] = (0.0, 0.0)) -> list[Leg]:
    """Open the hand and retreat: straight up, or first sideways by `shift` at the cup's height."""
    legs = [Leg(here(), closed=False, aim_m=0.0)]
    if shift != (0.0, 0.0):
        legs.append(Leg(here(dx=shift[0], dy=shift[1])))
    return legs + [Leg(here(RETREAT_Z))]


def _regrip(q: DispenserParams, rng: np.random.Generator, directions: tuple[float, float] = (0.0, 2 * math.pi)) -> list[Leg]:
    """Let go of the standing cup, back off a little (up, or sideways in `directions`), and grip it again."""
    if rng.random() < 0.5:
        off = [Leg(here(CUP_REST_Z + uniform(rng, (0.04, 0.07))))]
    else:
        a = uniform(rng, directions)
        r = uniform(rng, (0.04, 0.06))
        off = [Leg(here(dx=r * math.cos(a), dy=r * math.sin(a)))]
    return ([Leg(here(), closed=False, aim_m=0.0)] + off
            + [Leg(lambda o: _cup_robot(o, q), aim_m=TELEOP_FINE_AIM_M), Leg(here(), closed=True, hold=1, aim_m=0.0)])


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
    return _toward(q.tank_xy, uniform(rng, FRONT), uniform(rng, r))


def _nudge(q: DispenserParams, rng: np.random.Generator, spot: tuple[float, float]) -> list[Leg]:
    """Adjust the held cup under the spout: lift it slightly (or slide it out) and set it back at `spot`."""
    if rng.random() < 0.5:
        out = Leg(here(uniform(rng, NUDGE_Z)), closed=True, hold=int(rng.integers(0, 3)), aim_m=TELEOP_FINE_AIM_M)
    else:   # slid out toward the operator (the dispenser's housing is behind and beside the tray)
        xy = _toward(q.tank_xy, uniform(rng, TOWARD_OPERATOR), uniform(rng, SPOUT_OUT_M))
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
    base = uniform(rng, (0.0, 2 * math.pi))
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
    press_z = uniform(rng, PRESS_Z)
    legs: list[Leg] = []
    if approach == "above":
        legs.append(Leg((bx, by, uniform(rng, BUTTON_CLEAR_Z)), aim_m=BUTTON_AIM_M))
    else:
        xy = _toward(button_xy, come, uniform(rng, (0.03, 0.042)))
        dz = uniform(rng, (0.0, 0.006)) if approach == "side" else uniform(rng, (0.02, 0.04))
        legs += [Leg((*xy, uniform(rng, BUTTON_CLEAR_Z)), aim_m=BUTTON_AIM_M),
                 Leg((*xy, press_z + dz), aim_m=BUTTON_AIM_M)]
    legs.append(Leg((bx, by, press_z), hold=hold, until=until, max_hold=max_hold, aim_m=BUTTON_AIM_M))
    if release == "up":
        legs += [Leg((bx, by, uniform(rng, (0.196, 0.21))), aim_m=BUTTON_AIM_M),
                 Leg((bx, by, uniform(rng, BUTTON_LIFT_Z)), aim_m=BUTTON_AIM_M)]
    else:
        if release == "side":
            xy, z = _toward(button_xy, leave, uniform(rng, (0.044, 0.049))), press_z + uniform(rng, (-0.002, 0.006))
        else:
            xy, z = _toward(button_xy, leave, uniform(rng, (0.04, 0.045))), press_z + uniform(rng, (0.01, 0.02))
        legs += [Leg((*xy, z), aim_m=BUTTON_AIM_M), Leg((*xy, uniform(rng, BUTTON_LIFT_Z)), aim_m=BUTTON_AIM_M)]
    return legs


def _hover(button_xy: tuple[float, float], rng: np.random.Generator, over: bool, leaves: list[float | None]) -> list[Leg]:
    """Hover near a button without pressing it past 3: just over it (touching it, depression <= 2), or
    beside it at pressing height (a near miss); then lift away.

    Over it, the hand leaves it once per entry of `leaves`: drifting off sideways toward that angle,
    or (None) lifting straight off; it comes back over between leavings.
    """
    def over_it() -> tuple[tuple[float, float], float]:
        return (_toward(button_xy, uniform(rng, (0.0, 2 * math.pi)), uniform(rng, (0.0, 0.008))),
                uniform(rng, (0.194, 0.22)))

    if over:
        xy, z = over_it()
    else:
        xy, z = _toward(button_xy, uniform(rng, (0.0, 2 * math.pi)), uniform(rng, (0.032, 0.045))), \
            uniform(rng, (0.175, 0.222))
    legs = [Leg((*xy, uniform(rng, BUTTON_CLEAR_Z)), aim_m=BUTTON_AIM_M),
            Leg((*xy, z), hold=int(rng.integers(1, 5)), aim_m=BUTTON_AIM_M)]
    for k, angle in enumerate(leaves if over else []):
        if angle is None:   # lifted clear, not as high as letting go for good, and back down
            legs.append(Leg((*xy, uniform(rng, (0.245, 0.265))), aim_m=BUTTON_AIM_M))
            xy = _toward(xy, uniform(rng, (0.0, 2 * math.pi)), uniform(rng, (0.0, 0.004)))
        else:
            xy = _toward(button_xy, angle, uniform(rng, (0.044, 0.049)))
            legs.append(Leg((*xy, z + uniform(rng, (-0.005, 0.005))), hold=int(rng.integers(0, 2)), aim_m=BUTTON_AIM_M))
        if k < len(leaves) - 1:
            xy, z = over_it()
            legs.append(Leg((*xy, z), hold=int(rng.integers(1, 4)), aim_m=BUTTON_AIM_M))
    return legs + [Leg((*xy, uniform(rng, BUTTON_LIFT_Z)), aim_m=BUTTON_AIM_M)]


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
            legs += (_carry_to(mid) + [Leg(here(), closed=False, aim_m=0.0), Leg(here(CLEAR_Z))]
                     + _grasp(q, miss=_grasp_miss(rng)))
        else:
            legs += [Leg(here(CUP_REST_Z + uniform(rng, (0.03, 0.06))), closed=True),
                     Leg(here(CUP_REST_Z), closed=True)] + _regrip(q, rng)
    legs += _carry_to(goal)
    a = uniform(rng, (0.0, 2 * math.pi))
    legs += _release((0.06 * math.cos(a), 0.06 * math.sin(a)) if rng.random() < 0.5 else (0.0, 0.0))
    yield from run_legs(legs, _start(q, rng, start, cup=cup), env, rng, steps)


def _over_tank(q: DispenserParams, rng: np.random.Generator, z: float) -> Vec3:
    return (q.tank_xy[0] + float(rng.uniform(-0.004, 0.004)), q.tank_xy[1] + float(rng.uniform(-0.004, 0.004)), z)


def _leave_tank(q: DispenserParams, rng: np.random.Generator, angle: float, z: float) -> list[Leg]:
    """Move the held cup from over the tank to beside it, in direction `angle`, at height `z`: toward
    the rim first (rising or sinking to `z`), then straight out, so it is clearly out once it crosses."""
    rim = _toward(q.tank_xy, angle, uniform(rng, (0.038, 0.045)))
    out = _toward(q.tank_xy, angle, uniform(rng, TANK_BESIDE_M))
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
    side = _toward(q.tank_xy, to_start + float(rng.uniform(-0.4, 0.4)), uniform(rng, TANK_BESIDE_M))
    # up and over to beside the tank in one sweep (it comes from the table's side, clear of the tank)
    legs = _grasp(q, miss=_grasp_miss(rng)) + [Leg(here(CLEAR_Z), closed=True),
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
                 Leg(here(), theta=tilt, closed=True, until=lambda o, w=target: o["cup"]["water"] <= w,
                     max_hold=15 if last else 5, aim_m=0.0),
                 Leg(here(), theta=0.0, closed=True, aim_m=0.0)]
        legs += _leave_tank(q, rng, exits.pop(0), pour_z + float(rng.uniform(-0.03, 0.04)))
        legs[-1].hold = 0 if last else int(rng.integers(0, 3))   # and wait there a moment
    # and down and away to the table in one sweep (leaving toward it, so clear of the tank)
    legs += [Leg((*end, CLEAR_Z), closed=True), Leg((*end, CUP_REST_Z), closed=True)] + _release()
    yield from run_legs(legs, _start(q, rng, start, cup=cup, tank=tank), env, rng, steps)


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
    a = uniform(rng, FRONT)
    legs += _release((0.12 * math.cos(a), 0.12 * math.sin(a)))
    yield from run_legs(legs, _start(q, rng, _table_spot(rng), cup=cup), env, rng, steps)


def hold_power_button(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """Heat the tank by holding the power button down in 3..4 presses of 2..12 s (at least 14 s in all),
    coming onto it and letting it go in varied ways; hover near it twice without pressing."""
    q = _params(env)
    tank = {"water": FULL_TANK["water"], "temp": float(rng.uniform(0.0, 0.5))}   # part-heated already, or not
    holds = [int(rng.integers(2, 13)) for _ in range(int(rng.integers(3, 5)))]
    holds[int(rng.integers(len(holds)))] += max(0, 14 - sum(holds))
    legs = _button_session(q.power_xy, rng, holds) + [_leave_buttons(rng)]
    yield from run_legs(legs, _start(q, rng, tank=tank), env, rng, steps)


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
    a = uniform(rng, FRONT)
    legs = _grasp(q, "side", angle=a, miss=_grasp_miss(rng, "side", a))
    if beside:
        if rng.random() < 0.5:
            legs.append(Leg((spot[0], spot[1], CUP_REST_Z), closed=True, aim_m=TELEOP_FINE_AIM_M))
        else:
            legs += [Leg(here(uniform(rng, NUDGE_Z)), closed=True, aim_m=TELEOP_FINE_AIM_M),
                     Leg((spot[0], spot[1], uniform(rng, NUDGE_Z)), closed=True, aim_m=TELEOP_FINE_AIM_M),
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
    yield from run_legs(legs, _start(q, rng, start, cup=cup, tank=tank), env, rng, steps)


def return_cup(env: gym.Env, rng: np.random.Generator, steps: int) -> Iterator[Step]:
    """Take the cup from under the spout (reaching in from the side) back to its start spot.

    The cup is first lifted slightly (or slid out) and set back one to three times, sometimes the grip is
    retaken; it comes out lifted off the tray or slid out toward the operator, then is carried to its
    start.
    """
    q = _params(env)
    cup = dict(HOT_CUP)
    spot = _spout_spot(q, rng)
    a = uniform(rng, FRONT)
    legs = _grasp(q, "side", angle=a, miss=_grasp_miss(rng, "side", a))
    for _ in range(int(rng.integers(1, 4))):
        legs += _nudge(q, rng, spot)
    if rng.random() < 0.5:
        legs += _regrip(q, rng, FRONT)
    if rng.random() < 0.5:
        out = _toward(q.tank_xy, uniform(rng, TOWARD_OPERATOR), uniform(rng, (0.08, 0.1)))
        legs.append(Leg((out[0], out[1], CUP_REST_Z), closed=True, aim_m=TELEOP_FINE_AIM_M))
    legs += _carry_to(CUP_START[:2]) + _release()
    yield from run_legs(legs, _start(q, rng, spot, cup=cup), env, rng, steps)


DEMONSTRATIONS: tuple[Demonstration, ...] = (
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

