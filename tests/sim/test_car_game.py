"""The car game simulator: the dynamics of DESIGN.md §4, determinism, and its demonstrators."""

from __future__ import annotations

import numpy as np
import pytest

from ichain_cli.sim.car_game import CarGame
from ichain_cli.sim.protocol import check_simulator


def test_follows_the_protocol(car):
    check_simulator(CarGame(), car, steps=30)


def test_reset_defaults_and_options():
    env = CarGame()
    obs, info = env.reset(seed=1)
    assert (obs["car"]["x"], obs["car"]["y"]) == (400.0, 300.0)
    assert (obs["hand"]["x"], obs["hand"]["y"]) == (0.0, 0.0)
    assert info == {"interactions": {"hand/joystick": True, "joystick/car": True}, "time": 0.0}
    obs, _ = env.reset(seed=1, options={"state": {"car": {"x": 100.0, "y": 50.0}, "hand": {"x": 3.0}}})
    assert (obs["car"]["x"], obs["car"]["y"], obs["hand"]["x"]) == (100.0, 50.0, 3.0)


def test_same_seed_same_rollout_and_different_seed_differs():
    def rollout(seed):
        env = CarGame()
        env.reset(seed=seed)
        return [env.step({"x": 4.0, "y": -2.0})[0] for _ in range(10)]

    assert rollout(7) == rollout(7)
    assert rollout(7) != rollout(8)


def test_hand_moves_at_most_two_cm_per_step():
    env = CarGame(hand_noise_cm=0.0)
    env.reset(seed=0)
    obs, *_ = env.step({"x": 5.0, "y": 5.0})
    assert np.hypot(obs["hand"]["x"], obs["hand"]["y"]) == pytest.approx(2.0)
    obs, *_ = env.step({"x": 2.0, "y": 1.0})
    assert (obs["hand"]["x"], obs["hand"]["y"]) == pytest.approx((2.0, 1.0))


def test_joystick_is_nonlinear_saturating_with_dead_zone():
    env = CarGame()
    axis = env.joystick_axis
    assert axis(0.2) == 0.0 and axis(-0.29) == 0.0      # dead zone
    assert axis(4.0) == pytest.approx(1.0) and axis(5.0) == 1.0 and axis(-5.0) == -1.0   # saturation
    assert axis(2.0) == pytest.approx(-axis(-2.0))
    x = np.linspace(-5, 5, 201)
    y = np.array([axis(v) for v in x])
    slope, intercept = np.polyfit(x, y, 1)
    residual = y - (slope * x + intercept)
    assert np.sqrt(np.mean(residual**2)) > 0.08          # a straight line leaves visible error
    assert np.max(np.abs(residual)) > 0.15


def test_car_velocity_set_by_joystick_with_noise():
    env = CarGame()
    env.reset(seed=3)
    moves = []
    for _ in range(200):
        before = env.car.copy()
        obs, *_ = env.drive_joystick(1.0, 1.0)
        moves.append(env.car - before)
    moves = np.array(moves[:5])  # before reaching the screen edge
    # full right and forward: +30 px in x, -30 px in y (screen y points down) per control step
    np.testing.assert_allclose(moves.mean(axis=0), [30.0, -30.0], atol=1.0)
    assert (obs["car"]["x"], obs["car"]["y"]) == (800.0, 0.0)   # clipped to the screen


def test_noise_levels():
    env = CarGame()
    env.reset(seed=11)
    hand_err, stick_err, car_err = [], [], []
    for _ in range(400):
        before = env.car.copy()
        obs, *_ = env.step({"x": 0.0, "y": 0.0})
        hand_err.append(obs["hand"]["x"] - 0.0)
        stick_err.append(obs["joystick"]["lr"] - env.stick[0])
        car_err.append(env.car[0] - before[0] - 30 * env.stick[0])
    # the hand drifts (noise accumulates only while the target is not reached); readings are unbiased
    assert np.std(stick_err) == pytest.approx(0.01, rel=0.2)
    assert np.std(car_err) == pytest.approx(0.5, rel=0.2)
    assert np.std(hand_err) == pytest.approx(0.02, rel=0.2)


def test_demonstrators_cover_their_levels():
    env = CarGame()
    kinds = {d.kind: d for d in env.demonstrations}
    assert set(kinds) == {"self_play", "human_drive"}
    play = list(kinds["self_play"].run(env, np.random.default_rng(0), 100))
    assert kinds["self_play"].objects == ("hand", "joystick") and kinds["self_play"].log_command
    hand = np.array([[s.obs["hand"]["x"], s.obs["hand"]["y"]] for s in play])
    assert hand.min() < -3.5 and hand.max() > 3.5      # explores the workspace
    drive = list(kinds["human_drive"].run(env, np.random.default_rng(0), 100))
    assert kinds["human_drive"].objects == ("joystick", "car") and not kinds["human_drive"].log_command
    assert all(s.command is None for s in drive)
    stick = np.array([[s.obs["joystick"]["lr"], s.obs["joystick"]["fb"]] for s in drive])
    assert np.abs(stick).max() > 0.6
    assert len(play) == len(drive) == 101
