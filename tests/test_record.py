"""Recording demonstrations: one log per kind and episode, deterministic under a seed, readable back."""

from __future__ import annotations

from mcap.reader import make_reader

from conftest import FIXTURES
from ichain_cli.logs.reader import read_episode
from ichain_cli.record import record_demonstrations
from ichain_cli.sim.registry import make_simulator
from ichain_cli.spec import load_pipeline


def _messages(path):
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]


def test_car_game_logs_cover_the_paper_sources(tmp_path, car):
    logs = record_demonstrations(make_simulator("car_game"), car, tmp_path, episodes=2, seed=4, steps=20)
    assert [l.path.name for l in logs] == ["self_play-000.mcap", "self_play-001.mcap",
                                           "human_drive-000.mcap", "human_drive-001.mcap"]
    robot = read_episode(logs[0].path, car)
    human = read_episode(logs[2].path, car)
    assert robot.objects == ("hand", "joystick") and robot.has_command and robot.source == "robot"
    assert human.objects == ("joystick", "car") and not human.has_command and human.source == "human"
    assert robot.n_transitions == human.n_transitions == 20
    assert robot.metadata["seed"] == "4"
    assert not list(tmp_path.glob(".*tmp"))  # no temporary files left behind


def test_same_seed_same_message_data(tmp_path, car):
    a = record_demonstrations(make_simulator("car_game"), car, tmp_path / "a", episodes=2, seed=9, steps=15)
    b = record_demonstrations(make_simulator("car_game"), car, tmp_path / "b", episodes=2, seed=9, steps=15)
    c = record_demonstrations(make_simulator("car_game"), car, tmp_path / "c", episodes=2, seed=10, steps=15)
    for x, y in zip(a, b):
        assert _messages(x.path) == _messages(y.path)
        assert x.path.read_bytes() == y.path.read_bytes()
    assert _messages(a[0].path) != _messages(c[0].path)
    assert _messages(a[0].path) != _messages(a[1].path)  # episodes differ from each other


def test_user_simulator_without_demonstrators_babbles(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(FIXTURES))
    spec = load_pipeline(FIXTURES / "slider.yaml")
    logs = record_demonstrations(make_simulator("usersim:Slider"), spec, tmp_path, episodes=3, seed=0, steps=12)
    assert [l.kind for l in logs] == ["babbling"] * 3
    ep = read_episode(logs[0].path, spec)
    assert ep.objects == ("hand", "block") and ep.has_command and ep.n_transitions == 12
    # the command at t is what the hand reached at t+1 in this simulator
    assert list(ep.frame["hand.x"].iloc[1:]) == list(ep.frame["command.x"].iloc[:-1])


def test_a_crashing_user_simulator_is_one_error_and_keeps_the_steps(tmp_path, monkeypatch):
    import pytest

    from ichain_cli.errors import SimulatorError
    monkeypatch.syspath_prepend(str(FIXTURES))
    spec = load_pipeline(FIXTURES / "slider.yaml")
    with pytest.raises(SimulatorError, match="recording babbling #0: RuntimeError: motor driver fault"):
        record_demonstrations(make_simulator("usersim:Crashing"), spec, tmp_path, episodes=1, seed=0, steps=10)
    kept = read_episode(tmp_path / "babbling-000.mcap", spec)
    assert kept.n_transitions == 2   # the reset state and the two steps before the fault
