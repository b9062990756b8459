"""The simulator registry: built-in ids, pipeline names, and `module:Class` loading (DESIGN.md §5)."""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium as gym

from ichain_cli.errors import SimulatorError, did_you_mean

BUILTIN: dict[str, str] = {
    "ichain/CarGame-v0": "ichain_cli.sim.car_game:CarGame",
    "ichain/WaterDispenser-v0": "ichain_cli.sim.water_dispenser:WaterDispenser",
    "ichain/Microwave-v0": "ichain_cli.sim.microwave:Microwave",
}
BY_PIPELINE: dict[str, str] = {
    "car_game": "ichain/CarGame-v0",
    "water_dispenser": "ichain/WaterDispenser-v0",
    "microwave": "ichain/Microwave-v0",
}


def register_builtins() -> None:
    """Register the built-in simulators with gymnasium, so `gymnasium.make('ichain/CarGame-v0')` works too."""
    for env_id, entry in BUILTIN.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry)


def _load_entry(entry: str, shown: str) -> Any:
    module_name, _, attr = entry.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise SimulatorError(f"cannot import module '{module_name}': {err}", file=shown,
                             hint="is the module on PYTHONPATH? use --sim package.module:Class") from err
    try:
        return getattr(module, attr)
    except AttributeError:
        names = [n for n in vars(module) if not n.startswith("_")]
        raise SimulatorError(f"module '{module_name}' has no '{attr}' ({did_you_mean(attr, names)})",
                             file=shown) from None


def make_simulator(name: str) -> gym.Env:
    """A simulator from a registered id (`ichain/CarGame-v0`), a pipeline name (`car_game`), or `module:Class`.

    `module:Class` may name a class or a factory; it is called with no arguments.
    """
    entry = BUILTIN.get(BY_PIPELINE.get(name, name))
    if entry is None and ":" not in name:
        raise SimulatorError("unknown simulator", file=name,
                             hint=did_you_mean(name, [*BUILTIN, *BY_PIPELINE]) + ", or package.module:Class")
    factory = _load_entry(entry or name, name)
    try:
        env = factory()
    except Exception as err:  # a user simulator may raise anything while constructing
        raise SimulatorError(f"constructing the simulator failed: {type(err).__name__}: {err}", file=name) from err
    if not isinstance(env, gym.Env):
        raise SimulatorError(f"{type(env).__name__} is not a gymnasium.Env", file=name,
                             hint="a simulator subclasses gymnasium.Env (DESIGN.md §5)")
    return env


def simulator_pipeline(env: gym.Env, shown: str) -> str:
    """The pipeline name a simulator declares in its `pipeline` attribute."""
    name = getattr(env.unwrapped, "pipeline", None)
    if not isinstance(name, str) or not name:
        raise SimulatorError("the simulator has no `pipeline` attribute naming its pipeline", file=shown,
                             hint="set pipeline = '<name>' on the class (DESIGN.md §5)")
    return name
