"""The registry: built-in ids, pipeline names, user simulators as module:Class, and the protocol checker."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import pytest

from conftest import FIXTURES
from ichain_cli.errors import SimulatorError
from ichain_cli.sim.protocol import check_simulator
from ichain_cli.sim.registry import BUILTIN, make_simulator, register_builtins, simulator_pipeline
from ichain_cli.spec import load_pipeline


@pytest.fixture(autouse=True)
def _fixtures_importable(monkeypatch):
    monkeypatch.syspath_prepend(str(FIXTURES))
    yield
    sys.modules.pop("usersim", None)


@pytest.mark.parametrize("env_id", sorted(BUILTIN))
def test_every_registered_simulator_follows_the_protocol(env_id):
    env = make_simulator(env_id)
    check_simulator(env, load_pipeline(simulator_pipeline(env, env_id)), steps=10)


def test_names_and_gymnasium_registration():
    env = make_simulator("car_game")   # made by gymnasium.make: the wrappers, then the class
    assert type(env.unwrapped).__name__ == "CarGame" and env.spec.id == "ichain/CarGame-v0"
    assert make_simulator("water_dispenser").spec.max_episode_steps == 1000   # hot_water's limit
    assert env.spec.max_episode_steps is None                                  # tracks run to their end
    register_builtins()   # again: nothing twice
    assert gym.make("ichain/CarGame-v0").unwrapped.pipeline == "car_game"


def test_importing_the_package_registers_every_built_in_and_each_passes_check_env():
    """In a fresh interpreter, as a Gymnasium user would: import, gymnasium.make, Gymnasium's own checker."""
    code = ("import warnings; warnings.simplefilter('ignore'); import gymnasium as gym, ichain_cli.sim\n"
            "from gymnasium.utils.env_checker import check_env\n"
            f"for env_id in {sorted(BUILTIN)!r}:\n"
            "    check_env(gym.make(env_id).unwrapped, skip_render_check=True); print(env_id, 'ok')\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == [w for env_id in sorted(BUILTIN) for w in (env_id, "ok")]


def test_user_simulator_by_module_and_class():
    env = make_simulator("usersim:Slider")
    check_simulator(env, load_pipeline(FIXTURES / "slider.yaml"))


def test_checker_catches_unseeded_noise():
    with pytest.raises(SimulatorError, match="check_env: .*Deterministic step observations are not equivalent.*"
                                             "self.np_random seeded by reset"):
        check_simulator(make_simulator("usersim:NoisyUnseeded"), load_pipeline(FIXTURES / "slider.yaml"))


def test_checker_catches_wrong_pipeline(car):
    with pytest.raises(SimulatorError, match="env.pipeline is 'slider', expected 'car_game'"):
        check_simulator(make_simulator("usersim:Slider"), car)


def test_errors_teach():
    with pytest.raises(SimulatorError, match="did you mean 'ichain/CarGame-v0'"):
        make_simulator("ichain/CarGame-v1")
    with pytest.raises(SimulatorError, match="cannot import module 'no_such_module'"):
        make_simulator("no_such_module:Env")
    with pytest.raises(SimulatorError, match="has no 'Slidr' \\(did you mean 'Slider'\\?\\)"):
        make_simulator("usersim:Slidr")
    with pytest.raises(SimulatorError, match="is not a gymnasium.Env"):
        make_simulator("usersim:make_not_an_env")


def test_checker_reports_a_crash_with_its_step():
    with pytest.raises(SimulatorError, match="^step 3: RuntimeError: motor driver fault$"):
        check_simulator(make_simulator("usersim:Crashing"), load_pipeline(FIXTURES / "slider.yaml"))
