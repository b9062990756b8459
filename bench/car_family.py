"""A family of car games nobody tuned for: CarGame parameters drawn at random (issue #15).

`draw_game(rng)` gives CarGame keyword arguments; `game_class(params)` a CarGame subclass with them
as defaults. `FamilyCarGame` serves a drawn game to the command line, which constructs simulators
with no arguments: it reads the game from the environment variable CAR_FAMILY_GAME, a JSON object of
parameters or the path of a file holding one (the `game.json` that bench_family.py writes per game):

    CAR_FAMILY_GAME=work/game-03/game.json PYTHONPATH=bench \\
        ichain execute car_game --track work/game-03/tracks/track-0-smooth.csv --store work/game-03/store \\
        --sim car_family:FamilyCarGame
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from ichain_cli.sim.car_game import CarGame

ENV_VAR = "CAR_FAMILY_GAME"

# The family's ranges (uniform draws), around the sample logs' game (2.0, 3.0, 0.075 of 4.0, tanh 0.6, ...).
MAX_STEP_CM = (1.2, 2.5)
MAX_SPEED_PX = (2.0, 4.0)          # per game frame; 10 frames per control step
SATURATION_CM = (3.0, 4.5)
DEAD_ZONE_FRACTION = (0.02, 0.15)  # of the saturation offset
POWER_EXPONENT = (0.5, 1.5)
TANH_GAIN = (0.4, 1.2)
CROSS_TALK = (0.0, 0.10)
CAR_NOISE_PX = (0.2, 0.8)
JOYSTICK_NOISE = (0.005, 0.02)
HAND_NOISE_CM = (0.01, 0.03)
TICKS = 10


def draw_game(rng: np.random.Generator) -> dict[str, float | int | str]:
    """CarGame keyword arguments of one game of the family. Every draw is made whatever the curve, so
    the same generator state gives the same game in every field."""
    saturation = float(rng.uniform(*SATURATION_CM))
    fraction = float(rng.uniform(*DEAD_ZONE_FRACTION))
    power = bool(rng.random() < 0.5)
    exponent = float(rng.uniform(*POWER_EXPONENT))
    gain = float(rng.uniform(*TANH_GAIN))
    params: dict[str, float | int | str] = {
        "max_step_cm": float(rng.uniform(*MAX_STEP_CM)),
        "max_speed_px": float(rng.uniform(*MAX_SPEED_PX)),
        "saturation_cm": saturation,
        "dead_zone_cm": fraction * saturation,
        "curve": "power" if power else "tanh",
        "cross_talk": float(rng.uniform(*CROSS_TALK)),
        "car_noise_px": float(rng.uniform(*CAR_NOISE_PX)),
        "joystick_noise": float(rng.uniform(*JOYSTICK_NOISE)),
        "hand_noise_cm": float(rng.uniform(*HAND_NOISE_CM)),
        "ticks": TICKS,
    }
    # only the parameter the curve uses, so a game reads as what it is
    if power:
        params["exponent"] = exponent
    else:
        params["gain"] = gain
    return params


def describe(params: dict[str, Any]) -> str:
    """One line naming a game: its curve and the numbers that set how hard it is to drive."""
    shape = f"power^{params['exponent']:.2f}" if params.get("curve") == "power" else f"tanh*{params.get('gain', 0.6):.2f}"
    return (f"{shape} dz {params['dead_zone_cm']:.2f}/{params['saturation_cm']:.2f} cm, "
            f"hand {params['max_step_cm']:.2f} cm/step, car {params['max_speed_px']:.2f} px/frame, "
            f"x-talk {params.get('cross_talk', 0.0):.3f}, noise hand {params['hand_noise_cm']:.3f} "
            f"stick {params['joystick_noise']:.3f} car {params['car_noise_px']:.2f}")


def game_class(params: dict[str, Any], name: str = "FamilyCarGame") -> type[CarGame]:
    """A CarGame subclass whose defaults are `params` (checked now: a bad game fails here, not later);
    keyword arguments given to it still override them."""
    frozen = dict(params)
    CarGame(**frozen)

    def __init__(self: CarGame, **overrides: Any) -> None:
        CarGame.__init__(self, **{**frozen, **overrides})

    return type(name, (CarGame,), {"__init__": __init__, "game_params": frozen,
                                   "__doc__": f"CarGame with {describe(frozen)}."})


def params_from_env(var: str = ENV_VAR) -> dict[str, Any]:
    """The parameters environment variable `var` names (CAR_FAMILY_GAME: a game): inline JSON, or a JSON file
    (a bench game.json or member.json holds them under "params")."""
    text = os.environ.get(var)
    if not text:
        raise ValueError(f"{var} is not set: give a JSON object of simulator parameters or the path of a bench "
                         "game.json / member.json")
    if not text.lstrip().startswith("{"):
        text = Path(text).read_text(encoding="utf-8")
    data = json.loads(text)
    return dict(data.get("params", data))


class FamilyCarGame(CarGame):
    """The family game named by CAR_FAMILY_GAME (for `--sim car_family:FamilyCarGame`)."""

    def __init__(self, **overrides: Any) -> None:
        super().__init__(**{**params_from_env(), **overrides})
