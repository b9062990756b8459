"""The simulator protocol (docs/simulator-protocol.md): spaces from a pipeline spec, and check_simulator."""

from __future__ import annotations

import math
import queue
import threading
import warnings
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ichain_cli.errors import SimulatorError, shown
from ichain_cli.spec import Pipeline, Variable


def variable_space(var: Variable) -> spaces.Space:
    """float -> Box with shape (), int -> Discrete over its range, bool -> Discrete(2)."""
    if var.type == "bool":
        return spaces.Discrete(2)
    low, high = var.range  # type: ignore[misc]
    if var.type == "int":
        return spaces.Discrete(int(high) - int(low) + 1, start=int(low))
    return spaces.Box(low=low, high=high, shape=(), dtype=np.float64)


def observation_space(p: Pipeline) -> spaces.Dict:
    return spaces.Dict({o: spaces.Dict({v: variable_space(var) for v, var in spec.variables.items()})
                        for o, spec in p.objects.items()})


def action_space(p: Pipeline) -> spaces.Dict:
    return spaces.Dict({v: variable_space(var) for v, var in p.command.items()})


def sample_command(p: Pipeline, rng: np.random.Generator) -> dict[str, float | int | bool]:
    """A uniformly random robot command within the spec's ranges."""
    out: dict[str, float | int | bool] = {}
    for name, var in p.command.items():
        if var.type == "bool":
            out[name] = bool(rng.integers(2))
        elif var.type == "int":
            out[name] = int(rng.integers(int(var.range[0]), int(var.range[1]) + 1))  # type: ignore[index]
        else:
            out[name] = float(rng.uniform(*var.range))  # type: ignore[misc]
    return out


def check_observation(p: Pipeline, obs: Any, where: str) -> None:
    """Raise SimulatorError unless `obs` is {object: {variable: value}} with every object and variable of `p`."""
    if not isinstance(obs, dict):
        raise SimulatorError(f"observation is {type(obs).__name__}, not a dict of objects", where=where)
    missing = set(p.objects) - set(obs)
    if missing:
        raise SimulatorError(f"observation lacks object(s) {sorted(missing)}", where=where)
    for obj, spec in p.objects.items():
        state = obs[obj]
        if not isinstance(state, dict):
            raise SimulatorError(f"observation['{obj}'] is not a dict of variables", where=where)
        for name, var in spec.variables.items():
            if name not in state:
                raise SimulatorError(f"observation['{obj}'] lacks variable '{name}'", where=where)
            _check_value(state[name], var, f"observation['{obj}']['{name}']", where)


def _check_value(value: Any, var: Variable, what: str, where: str) -> None:
    if var.type == "bool":
        if not isinstance(value, (bool, np.bool_)):
            raise SimulatorError(f"{what} = {shown(value)} is not a bool", where=where)
        return
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise SimulatorError(f"{what} = {shown(value)} is not a number", where=where)
    if not math.isfinite(float(value)):
        raise SimulatorError(f"{what} = {shown(value)} is not finite", where=where)
    if var.type == "int" and float(value) != int(value):
        raise SimulatorError(f"{what} = {shown(value)} is not an integer", where=where)


def check_info(p: Pipeline, info: Any, where: str, labels: bool = True) -> None:
    """Raise SimulatorError unless `info` has a float `time` and, if it reports `interactions` (optional: a
    real robot has no ground truth), a bool for every edge. With `labels` off the interactions are not
    looked at (a run that estimates them itself)."""
    if not isinstance(info, dict):
        raise SimulatorError("info is not a dict", where=where)
    t = info.get("time")
    if isinstance(t, bool) or not isinstance(t, (int, float, np.floating)) or not math.isfinite(float(t)):
        raise SimulatorError(f'info["time"] = {shown(t)} is not a number of seconds', where=where)
    if not labels or "interactions" not in info:
        return
    inter = info["interactions"]
    if not isinstance(inter, dict):
        raise SimulatorError('info["interactions"] is not a mapping {"<from>/<to>": bool}', where=where)
    missing = set(p.edges) - set(inter)
    if missing:
        raise SimulatorError(f'info["interactions"] lacks edge(s) {sorted(missing)}', where=where)
    for name, active in inter.items():
        if not isinstance(active, (bool, np.bool_)):
            raise SimulatorError(f'info["interactions"]["{name}"] = {shown(active)} is not a bool', where=where)


GYMNASIUM_API = ("the Gymnasium API (docs/simulator-protocol.md): reset(seed=, options=) returns (observation, info) "
                 "and step(action) returns (observation, reward, terminated, truncated, info)")


def gymnasium_answer(answer: Any, call: Literal["reset", "step"], where: str) -> tuple[Any, ...]:
    """A simulator's answer to reset or step, checked to be Gymnasium's (observation, info) or its five
    values — old gym's four (observation, reward, done, info) named as such."""
    want = 2 if call == "reset" else 5
    if isinstance(answer, tuple) and len(answer) == want:
        return answer
    got = f"{len(answer)} values" if isinstance(answer, tuple) else f"a {type(answer).__name__}"
    if call == "reset":
        raise SimulatorError(f"reset returned {got}, not (observation, info)", where=where,
                             hint="old gym's reset returned the observation alone; follow " + GYMNASIUM_API)
    old = " (old gym's observation, reward, done, info)" if isinstance(answer, tuple) and len(answer) == 4 else ""
    raise SimulatorError(f"step returned {got}{old}, not (observation, reward, terminated, truncated, info)",
                         where=where, hint="follow " + GYMNASIUM_API)


def reset_simulator(env: gym.Env, where: str = "reset", **kwargs: Any) -> tuple[Any, ...]:
    """env.reset through `call_simulator`, its answer checked (`gymnasium_answer`)."""
    return gymnasium_answer(call_simulator(env.reset, where, **kwargs), "reset", where)


def step_simulator(env: gym.Env, where: str, action: Any, timeout: float | None = None) -> tuple[Any, ...]:
    """env.step through `call_simulator`, its answer checked (`gymnasium_answer`)."""
    return gymnasium_answer(call_simulator(env.step, where, action, timeout=timeout), "step", where)


def call_simulator(fn: Any, where: str, *args: Any, timeout: float | None = None, **kwargs: Any) -> Any:
    """Call into a simulator, turning whatever it raises into a SimulatorError that says where; with
    `timeout` (seconds), a call that has not returned by then is a SimulatorError too (the call is left
    running in a daemon thread: Python cannot stop it, but the run need not wait for it)."""
    if timeout is None:
        try:
            return fn(*args, **kwargs)
        except SimulatorError:
            raise
        except Exception as err:  # user simulators may raise anything
            raise SimulatorError(f"{type(err).__name__}: {err}", where=where) from err
    box: queue.Queue[tuple[bool, Any]] = queue.Queue(maxsize=1)

    def run() -> None:
        try:
            box.put((True, fn(*args, **kwargs)))
        except BaseException as err:  # handed to the caller, which translates it below
            box.put((False, err))

    threading.Thread(target=run, name=f"simulator {where}", daemon=True).start()
    try:
        ok, value = box.get(timeout=timeout)
    except queue.Empty:
        raise SimulatorError(f"the simulator did not answer within {timeout:g} s", where=where,
                             hint="is it stuck? raise --step-timeout if its steps are just slow") from None
    if ok:
        return value
    if isinstance(value, SimulatorError):
        raise value
    raise SimulatorError(f"{type(value).__name__}: {value}", where=where) from value


def check_simulator(env: gym.Env, p: Pipeline, *, steps: int = 5, seed: int = 0) -> None:
    """Check `env` against the simulator protocol (docs/simulator-protocol.md): a first reset and step
    answering Gymnasium's shapes, Gymnasium's own `check_env`, then dict observations of every variable inside the spec's ranges, the info,
    `pipeline`, seeded determinism.

    Raises SimulatorError naming the first broken rule. Runs two seeded rollouts of `steps` steps.
    """
    name = getattr(env.unwrapped, "pipeline", None)
    if not p.names_this_domain(name):
        raise SimulatorError(f"env.pipeline is {name!r}, expected {p.name!r}",
                             hint="give the simulator class an attribute pipeline = '<name>'")
    # the answers' shape first: gymnasium's checker unpacks old gym's four values into a bare ValueError
    reset_simulator(env, seed=seed)
    step_simulator(env, "step 1", sample_command(p, np.random.default_rng(seed)))
    _check_env(env)
    rollouts = []
    for _ in range(2):
        rng = np.random.default_rng(seed)
        obs, info = reset_simulator(env, seed=seed)
        check_observation(p, obs, "reset")
        _check_ranges(p, obs, "reset")
        check_info(p, info, "reset")
        trace = [(obs, info.get("interactions"), float(info["time"]))]
        for k in range(steps):
            where = f"step {k + 1}"
            obs, reward, terminated, truncated, info = step_simulator(env, where, sample_command(p, rng))
            check_observation(p, obs, where)
            _check_ranges(p, obs, where)
            check_info(p, info, where)
            if float(info["time"]) <= trace[-1][2]:
                raise SimulatorError('info["time"] does not increase', where=where)
            trace.append((obs, info.get("interactions"), float(info["time"])))
            if terminated or truncated:
                break
        rollouts.append(trace)
    if rollouts[0] != rollouts[1]:
        raise SimulatorError(f"two rollouts after reset(seed={seed}) with the same actions differ",
                             hint="draw all randomness from self.np_random, seeded by reset(seed=...)")


def _check_env(env: gym.Env) -> None:
    """Gymnasium's environment checker (spaces, reset and step signatures, seeding), its failures as one
    SimulatorError. Observations are plain Python numbers by the protocol: Gymnasium's note that it casts
    them to arrays is not a fault."""
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*Casting input x to numpy array.*")
        try:
            check_env(env.unwrapped, skip_render_check=True)
        except Exception as err:  # a user simulator may fail Gymnasium's checks in any way
            raise SimulatorError(f"gymnasium's check_env: {type(err).__name__}: {err}",
                                 hint="spaces that describe what reset and step take and return "
                                      "(protocol.observation_space builds them from a pipeline), all randomness "
                                      "from self.np_random seeded by reset(seed=...); docs/simulator-protocol.md"
                                 ) from err


def _check_ranges(p: Pipeline, obs: dict[str, dict[str, Any]], where: str) -> None:
    """Every numeric variable of an observation inside its range in the spec."""
    for obj, spec in p.objects.items():
        for name, var in spec.variables.items():
            if var.type == "bool" or not var.range:
                continue
            low, high = var.range
            value = float(obs[obj][name])
            if not low - 1e-9 * (high - low) <= value <= high + 1e-9 * (high - low):
                raise SimulatorError(f"observation['{obj}']['{name}'] = {value:g} is outside its range "
                                     f"[{low:g}, {high:g}] in pipeline {p.name}", where=where)
