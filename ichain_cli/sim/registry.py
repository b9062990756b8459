"""The simulator registry: built-in ids, pipeline names, and `module:Class` loading (docs/simulator-protocol.md)."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym

from ichain_cli.errors import SimulatorError, did_you_mean
from ichain_cli.spec import load_pipeline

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
    """Register the built-in simulators with Gymnasium (importing `ichain_cli.sim` does), so that
    `gymnasium.make("ichain/CarGame-v0")` works: each with `max_episode_steps` the longest of its
    pipeline's tasks allows (none where a task has no limit, as a track followed to its end)."""
    for pipeline, env_id in BY_PIPELINE.items():
        if env_id in gym.registry:
            continue
        limits = [t.max_steps for t in load_pipeline(pipeline).tasks.values()]
        longest = None if not limits or None in limits else max(limits)
        gym.register(id=env_id, entry_point=BUILTIN[env_id], max_episode_steps=longest)


def _load_entry(entry: str, shown: str, near: Path | None = None) -> Any:
    """`module:attr`, imported from sys.path, or else from the folder `near` (a spec's, naming its simulator)."""
    module_name, _, attr = entry.partition(":")
    try:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as missing:
            top = module_name.split(".")[0]
            if near is None or missing.name != top or not ((near / f"{top}.py").is_file() or (near / top).is_dir()):
                raise
            sys.path.insert(0, str(near))
            try:
                module = importlib.import_module(module_name)
            finally:
                sys.path.remove(str(near))
    except ImportError as err:
        raise SimulatorError(f"cannot import module '{module_name}': {err}", file=shown,
                             hint="is the module on PYTHONPATH? use --sim package.module:Class") from err
    try:
        return getattr(module, attr)
    except AttributeError:
        names = [n for n in vars(module) if not n.startswith("_")]
        raise SimulatorError(f"module '{module_name}' has no '{attr}' ({did_you_mean(attr, names)})",
                             file=shown) from None


def make_simulator(name: str, near: Path | None = None) -> gym.Env:
    """A simulator from a registered id (`ichain/CarGame-v0`), a pipeline name (`car_game`), or `module:Class`.

    A built-in is made by `gymnasium.make` (its time limit and order checks; Gymnasium's passive checker
    is left to `check_simulator`). `module:Class` may name a class or a factory; it is called with no
    arguments. Its module is imported from sys.path, or else from the folder `near` (the spec's, when
    the spec's `simulator:` names it: `mysim:RoverSim` beside `rover.yaml`).
    """
    env_id = BY_PIPELINE.get(name, name)
    if env_id in BUILTIN:
        register_builtins()
        return gym.make(env_id, disable_env_checker=True)
    if ":" not in name:
        raise SimulatorError("unknown simulator", file=name,
                             hint=did_you_mean(name, [*BUILTIN, *BY_PIPELINE]) + ", or package.module:Class")
    factory = _load_entry(name, name, near)
    try:
        env = factory()
    except Exception as err:  # a user simulator may raise anything while constructing
        raise SimulatorError(f"constructing the simulator failed: {type(err).__name__}: {err}", file=name) from err
    if not isinstance(env, gym.Env):
        raise SimulatorError(f"{type(env).__name__} is not a gymnasium.Env", file=name,
                             hint="a simulator subclasses gymnasium.Env (docs/simulator-protocol.md)")
    return env


def simulator_pipeline(env: gym.Env, shown: str) -> str:
    """The pipeline name a simulator declares in its `pipeline` attribute."""
    name = getattr(env.unwrapped, "pipeline", None)
    if not isinstance(name, str) or not name:
        raise SimulatorError("the simulator has no `pipeline` attribute naming its pipeline", file=shown,
                             hint="set pipeline = '<name>' on the class (docs/simulator-protocol.md)")
    return name
