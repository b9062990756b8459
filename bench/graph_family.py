"""Families of graph simulators nobody tuned for: WaterDispenser and Microwave constants drawn at random (issue #16).

`draw(sim, rng)` gives a simulator's keyword arguments; `FamilyDispenser` / `FamilyMicrowave` serve a
drawn member to the command line, which constructs simulators with no arguments: they read it from the
environment variable GRAPH_FAMILY_MEMBER, a JSON object of parameters or the path of a file holding one
(the `member.json` that bench_graph_family.py writes per member, parameters under "params"):

    GRAPH_FAMILY_MEMBER=work/water_dispenser-03/member.json PYTHONPATH=bench \\
        ichain execute water_dispenser --task hot_water --store work/water_dispenser-03/store \\
        --sim graph_family:FamilyDispenser
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from car_family import params_from_env  # noqa: E402  (beside this file, on the bench's path)

from ichain_cli.sim import microwave as mw
from ichain_cli.sim import water_dispenser as wd

ENV_VAR = "GRAPH_FAMILY_MEMBER"

# The dispenser family's ranges (uniform draws), as issue #16 states them.
HEAT_RATE = (1 / 120, 1 / 40)       # per second
DISPENSE_RATE = (1 / 24, 1 / 8)     # share of a full tank per second
POUR_RATE = (0.15, 0.4)             # per second at full tilt
MOVE_M = 0.05                       # buttons and tank: moved up to this far (uniform in a disc)
CAMERA_YAW = (0.2, 0.6)             # rad
CAMERA_MOVE_M = 0.05                # camera origin: moved up to this far (uniform in a ball)


def _disc(rng: np.random.Generator, radius: float) -> np.ndarray:
    angle, r = rng.uniform(0.0, 2 * math.pi), radius * math.sqrt(rng.uniform())
    return np.array([r * math.cos(angle), r * math.sin(angle)])


def _ball(rng: np.random.Generator, radius: float) -> np.ndarray:
    v = rng.normal(size=3)
    return radius * rng.uniform() ** (1 / 3) * v / np.linalg.norm(v)


def draw_dispenser(rng: np.random.Generator) -> dict[str, Any]:
    """WaterDispenser keyword arguments of one dispenser of the family."""
    q = wd.DEFAULT
    return {
        "heat_rate": float(rng.uniform(*HEAT_RATE)),
        "dispense_rate": float(rng.uniform(*DISPENSE_RATE)),
        "pour_rate": float(rng.uniform(*POUR_RATE)),
        "tank_xy": [float(v) for v in np.add(q.tank_xy, _disc(rng, MOVE_M))],
        "power_xy": [float(v) for v in np.add(q.power_xy, _disc(rng, MOVE_M))],
        "dispense_xy": [float(v) for v in np.add(q.dispense_xy, _disc(rng, MOVE_M))],
        "camera_yaw": float(rng.uniform(*CAMERA_YAW)),
        "camera_origin": [float(v) for v in np.add(q.camera_origin, _ball(rng, CAMERA_MOVE_M))],
    }


def _moved_cm(params: dict[str, Any], default: Any, name: str) -> float:
    """How far a drawn place is from the default's, cm."""
    return 100 * float(np.linalg.norm(np.subtract(params[name], getattr(default, name))))


def describe_dispenser(params: dict[str, Any]) -> str:
    """One line naming a dispenser: its rates, how far things moved, its camera."""
    def moved(name: str) -> float:
        return _moved_cm(params, wd.DEFAULT, name)

    return (f"heat 1/{1 / params['heat_rate']:.0f} dispense 1/{1 / params['dispense_rate']:.1f} "
            f"pour {params['pour_rate']:.2f}; tank {moved('tank_xy'):.1f} cm, power {moved('power_xy'):.1f} cm, "
            f"dispense {moved('dispense_xy'):.1f} cm off; camera yaw {params['camera_yaw']:.2f}, "
            f"origin {moved('camera_origin'):.1f} cm off")


# The microwave family's ranges (the issue leaves them to us: the same spirit, each drawn uniformly).
HEAT_PER_LEVEL = (1 / 600, 1 / 150)   # per second per power level (the sample logs' oven: 1/300)
HINGE_MOVE_M = 0.02                   # the door's hinge: moved up to this far (in the xy plane)
PANEL_MOVE_M = 0.03                   # the button and the knob: moved up to this far on the panel (y, z)
TRIGGER = (2, 4)                      # px the button toggles past
DETENT_RAD = (0.25, 0.3)              # the knob's wrist roll per level
FOOD_CAMERA_MOVE_M = 0.03             # the food camera's offset: up to this far (a ball)


def draw_microwave(rng: np.random.Generator) -> dict[str, Any]:
    """Microwave keyword arguments of one oven of the family."""
    q = mw.DEFAULT
    knob = np.add(q.knob_xyz, [0.0, *_disc(rng, PANEL_MOVE_M)])
    return {
        "heat_per_level": float(rng.uniform(*HEAT_PER_LEVEL)),
        "hinge_xy": [float(v) for v in np.add(q.hinge_xy, _disc(rng, HINGE_MOVE_M))],
        "button_yz": [float(v) for v in np.add(q.button_yz, _disc(rng, PANEL_MOVE_M))],
        "knob_xyz": [float(v) for v in knob],
        "trigger_depression": int(rng.integers(TRIGGER[0], TRIGGER[1] + 1)),
        "knob_rad_per_level": float(rng.uniform(*DETENT_RAD)),
        "camera_offset": [float(v) for v in _ball(rng, FOOD_CAMERA_MOVE_M)],
    }


def describe_microwave(params: dict[str, Any]) -> str:
    """One line naming an oven: its heating, how far things moved, its button and knob, its camera."""
    def moved(name: str) -> float:
        return _moved_cm(params, mw.DEFAULT, name)

    return (f"heat 1/{1 / params['heat_per_level']:.0f} per level; hinge {moved('hinge_xy'):.1f} cm, button "
            f"{moved('button_yz'):.1f} cm, knob {moved('knob_xyz'):.1f} cm off; trigger {params['trigger_depression']}, "
            f"detent {params['knob_rad_per_level']:.2f} rad; food camera {moved('camera_offset'):.1f} cm off")


FAMILIES = {"water_dispenser": (draw_dispenser, describe_dispenser), "microwave": (draw_microwave, describe_microwave)}


def draw(sim: str, rng: np.random.Generator) -> dict[str, Any]:
    return FAMILIES[sim][0](rng)


def describe(sim: str, params: dict[str, Any]) -> str:
    return FAMILIES[sim][1](params)


class FamilyDispenser(wd.WaterDispenser):
    """The family dispenser named by GRAPH_FAMILY_MEMBER (for `--sim graph_family:FamilyDispenser`)."""

    def __init__(self, **overrides: Any) -> None:
        super().__init__(**{**params_from_env(ENV_VAR), **overrides})


class FamilyMicrowave(mw.Microwave):
    """The family oven named by GRAPH_FAMILY_MEMBER (for `--sim graph_family:FamilyMicrowave`)."""

    def __init__(self, **overrides: Any) -> None:
        super().__init__(**{**params_from_env(ENV_VAR), **overrides})
