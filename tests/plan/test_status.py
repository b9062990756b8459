"""The interaction status estimated from observations (plan/status.py), and runs that never read the simulator's labels."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from ichain_cli.execute import run_goal_task
from ichain_cli.learn.fit import learn
from ichain_cli.learn.segment import segment
from ichain_cli.logs.reader import iter_episodes, read_episode
from ichain_cli.plan.status import InteractionFilter
from ichain_cli.record import record_run
from ichain_cli.sim.registry import make_simulator
from ichain_cli.store.store import Store, save_store


@pytest.mark.slow
def test_the_filter_reads_held_out_demonstrations_as_their_labels_say(water, tmp_path):
    """Learned from one log of each kind, the filter replays the other log of each kind from its states
    alone: its status agrees with the hand labels at >= 95 % of (step, edge), the hand's edges nearly always."""
    logs = sorted(Path(water.resolve(water.sample_logs[0])).glob("*.mcap"))
    result = learn(water, segment(water, iter_episodes([g for g in logs if g.stem.endswith("000")], water)))
    st = save_store(tmp_path / "s", result.manifest, result.blobs)
    agree: dict[str, list[bool]] = {e: [] for e in water.labelled_edges}
    for path in (g for g in logs if g.stem.endswith("001")):
        f = read_episode(path, water).frame
        status = InteractionFilter(water, st.manifest, st.model, st.support)
        for t in range(len(f)):
            obs = {o: {v: f[f"{o}.{v}"].iloc[t] for v in water.objects[o].variables} for o in water.objects}
            got = status.reset(obs) if t == 0 else status.update(obs)
            for e, rows in agree.items():
                rows.append(got[e] == bool(f[e].iloc[t]))
    overall = np.mean([a for rows in agree.values() for a in rows])
    assert overall >= 0.95, {e: np.mean(a) for e, a in agree.items()}
    for edge in ("hand/cup", "hand/power_button", "hand/dispense_button", "power_button/tank", "dispense_button/tank"):
        assert np.mean(agree[edge]) >= 0.9, (edge, np.mean(agree[edge]))


def _state(water, path: Path, t: int) -> dict[str, dict[str, float]]:
    f = read_episode(path, water).frame
    return {o: {v: float(f[f"{o}.{v}"].iloc[t]) for v in water.objects[o].variables} for o in water.objects}


def _held(water, store: Store, obs: dict[str, dict[str, float]], steps: int = 6) -> InteractionFilter:
    """A filter that has seen `obs`, unchanged, for `steps` steps."""
    status = InteractionFilter(water, store.manifest, store.model, store.support)
    status.reset(obs)
    for _ in range(steps):
        status.update(obs)
    return status


@pytest.mark.slow
def test_evidence_comes_only_from_what_an_edge_moves(water, water_store):
    """Under the spout the cup's pose jitters with the camera whether water runs or not: dispensing is
    read off the cup's water alone; pouring off the tank's."""
    status = InteractionFilter(water, water_store.manifest, water_store.model, water_store.support)
    outputs = {e.name: e.outputs for e in status.edges}
    assert outputs["tank/cup"] == ["cup.water[t+1]", "cup.dwater[t+1]"]
    assert outputs["cup/tank"] == ["tank.water[t+1]", "tank.dwater[t+1]"]
    assert {"cup.x[t+1]", "cup.theta[t+1]"} <= set(outputs["hand/cup"])


def test_a_cup_less_full_than_any_demonstrated_is_over_the_tank_where_they_were(water, water_store):
    """Every demonstration carried a full cup to the empty tank, so the pouring model may read the tank's
    water off the cup's; with 0.9 of a cup held still over the tank, nothing pours, and that the model
    guessed otherwise is no evidence that the cup is elsewhere."""
    path = Path(water.resolve(water.sample_logs[0])) / "pour_into_tank-000.mcap"
    frame = read_episode(path, water).frame
    obs = _state(water, path, int(frame["cup/tank"].to_numpy(bool).argmax()))
    for water_in_cup in (1.0, 0.95, 0.9):
        obs["cup"]["water"] = water_in_cup
        assert _held(water, water_store, obs).status["cup/tank"], water_in_cup


def test_a_cup_let_go_off_every_demonstrated_place_is_not_under_the_spout(water, water_store):
    """Where the demonstrations left the cup under the spout it is believed there; 6 cm off, where the
    classifier's border (drawn from a few switches) may still say so, nothing was ever seen dispensed."""
    path = Path(water.resolve(water.sample_logs[0])) / "press_dispense-000.mcap"
    obs = _state(water, path, 1)
    assert _held(water, water_store, obs).status["tank/cup"]
    obs["cup"]["y"] += 0.06
    assert not _held(water, water_store, obs).status["tank/cup"]


def test_a_cup_let_go_2cm_off_is_not_under_the_spout_as_the_tank_heats(water, water_store):
    """The cup was only seen dispensed into from a hot full tank. Let go 2 cm beyond every place the
    demonstrations left it under the spout, it is not believed there as the tank heats toward that state
    (the distance over every input, the tank's included, would let it); where they left it, it is."""
    path = Path(water.resolve(water.sample_logs[0])) / "press_dispense-000.mcap"
    start = _state(water, path, 0)
    for dy, believed in ((0.0, True), (0.02, False)):
        obs = {o: dict(v) for o, v in start.items()}
        obs["cup"]["y"] += dy
        obs["tank"].update(water=0.96, temp=0.0)
        status = InteractionFilter(water, water_store.manifest, water_store.model, water_store.support)
        status.reset(obs)
        on = []
        for temp in np.linspace(0.0, 1.0, 40):
            obs["tank"]["temp"] = float(temp)
            on.append(status.update(obs)["tank/cup"])
        assert on[-1] is believed and (believed or not any(on)), (dy, on)


class Unlabelled(gym.Wrapper):
    """The dispenser as a robot sees it: its info has no ground-truth "interactions"."""

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return obs, {k: v for k, v in info.items() if k != "interactions"}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {k: v for k, v in info.items() if k != "interactions"}


class Untouchable(dict):
    """A simulator's info whose "interactions" raise when read: looked up, tested for, or iterated over."""

    def __getitem__(self, key: str) -> Any:
        if key == "interactions":
            raise AssertionError("execution read the simulator's ground-truth labels")
        return super().__getitem__(key)

    def get(self, key: str, default: Any = None) -> Any:
        return self[key] if super().__contains__(key) else default

    def __contains__(self, key: object) -> bool:
        if key == "interactions":
            raise AssertionError("execution looked for the simulator's ground-truth labels")
        return super().__contains__(key)

    def __iter__(self):
        raise AssertionError("execution iterated over the simulator's info")

    def keys(self):
        raise AssertionError("execution listed the simulator's info")

    items = values = keys


class Guarded(gym.Wrapper):
    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return obs, Untouchable(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, Untouchable(info)


@pytest.mark.slow
def test_hot_water_on_a_simulator_without_labels(water, water_store, tmp_path):
    """The labels come from the filter: the run reaches the goal (seed 0, as measured), and its recording
    carries the estimated labels and says so."""
    env = Unlabelled(make_simulator("water_dispenser"))
    result = run_goal_task(env, water, "hot_water", water_store.manifest, water_store.model, water_store.support,
                           seed=0)
    assert result.failure is None and result.metrics["success"], result.metrics["goals"]
    assert any(s.interactions["hand/cup"] for s in result.steps) and any(s.interactions["tank/cup"] for s in result.steps)
    record_run(tmp_path / "run.mcap", water, result.steps, result.infos, 0, "estimated labels")
    episode = read_episode(tmp_path / "run.mcap", water)
    assert episode.metadata["labels"] == "estimated"
    held = episode.frame["hand/cup"].to_numpy(bool)
    assert np.array_equal(held, [s.interactions["hand/cup"] for s in result.steps])


def test_execution_with_estimated_labels_never_reads_the_simulators(water, water_store):
    """Every info the simulator returns raises if its "interactions" are read; 60 steps of hot_water run."""
    env = Guarded(make_simulator("water_dispenser"))
    result = run_goal_task(env, water, "hot_water", water_store.manifest, water_store.model, water_store.support,
                           seed=1, max_steps=60)
    assert result.failure is None and result.metrics["steps"] == 60
    with pytest.raises(AssertionError, match="ground-truth"):   # the guard does guard
        result.infos[0]["interactions"]
