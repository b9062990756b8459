"""The car game simulator (docs/simulator-protocol.md): its dynamics, its parameters, determinism, and its demonstrators."""

from __future__ import annotations

import math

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
    assert set(kinds) == {"self_play", "human_drive", "end_to_end"}
    assert [d.kind for d in env.demonstrations if d.default] == ["self_play", "human_drive"]   # the paper's two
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


def _old_joystick_axis(offset_cm: float) -> float:
    """The default game's stick as it was before the curve was a parameter (the sample logs' game)."""
    excess = abs(offset_cm) - 0.3
    if excess <= 0:
        return 0.0
    full = math.tanh(0.6 * (4.0 - 0.3))
    return math.copysign(min(1.0, math.tanh(0.6 * excess) / full), offset_cm)


def test_default_parameters_reproduce_the_old_stick_exactly():
    env = CarGame()
    assert (env.curve, env.exponent, env.cross_talk) == ("tanh", 1.0, 0.0)
    for v in np.linspace(-5.0, 5.0, 1001):
        assert env.joystick_axis(float(v)) == _old_joystick_axis(float(v))
    # hand-computed: tanh(0.6 * 1.7) / tanh(0.6 * 3.7), and 0.7 cm of excess backwards
    assert env.joystick_axis(2.0) == pytest.approx(0.7882459348, abs=1e-9)
    assert env.joystick_axis(-1.0) == pytest.approx(-0.4064065456, abs=1e-9)
    hand = np.array([2.0, -1.0])
    assert env.stick_for(hand).tolist() == [_old_joystick_axis(2.0), _old_joystick_axis(-1.0)]


def test_power_law_with_known_answers():
    env = CarGame(curve="power", exponent=2.0, dead_zone_cm=0.5, saturation_cm=4.5)
    axis = env.joystick_axis
    assert axis(0.4) == 0.0 and axis(-0.5) == 0.0             # dead zone
    assert axis(2.5) == pytest.approx(0.25)                   # (2 / 4) ** 2
    assert axis(-3.5) == pytest.approx(-0.5625)               # -(3 / 4) ** 2
    assert axis(4.5) == pytest.approx(1.0) and axis(-5.0) == -1.0   # saturated
    root = CarGame(curve="power", exponent=0.5, dead_zone_cm=0.5, saturation_cm=4.5).joystick_axis
    assert root(1.5) == pytest.approx(0.5)                    # (1 / 4) ** 0.5: steep near the dead zone
    linear = CarGame(curve="power", dead_zone_cm=0.0, saturation_cm=4.0).joystick_axis
    assert linear(1.0) == pytest.approx(0.25) and linear(-3.0) == pytest.approx(-0.75)
    # the tanh gain has no say in the power law
    assert CarGame(curve="power", gain=5.0).joystick_axis(2.0) == CarGame(curve="power").joystick_axis(2.0)


def test_cross_talk_mixes_the_axes_with_known_answers():
    # a linear stick with no dead zone (offset / 4) and no noise, so the readings are the true deflection
    env = CarGame(curve="power", dead_zone_cm=0.0, saturation_cm=4.0, cross_talk=0.1, max_step_cm=10.0,
                  hand_noise_cm=0.0, joystick_noise=0.0)
    np.testing.assert_allclose(env.stick_for(np.array([2.0, 1.0])), [0.5 + 0.1 * 0.25, 0.25 + 0.1 * 0.5])
    np.testing.assert_allclose(env.stick_for(np.array([4.0, -2.0])), [0.95, -0.4])
    np.testing.assert_allclose(env.stick_for(np.array([4.0, 4.0])), [1.0, 1.0])      # 1.1 clipped
    np.testing.assert_allclose(env.stick_for(np.array([-4.0, 0.0])), [-1.0, -0.1])
    env.reset(seed=0)
    obs, *_ = env.step({"x": 2.0, "y": 1.0})
    assert (obs["joystick"]["lr"], obs["joystick"]["fb"]) == pytest.approx((0.525, 0.30))
    # a person moving the stick directly sets it as is: the leak is in the hand's grip on it
    obs, *_ = env.drive_joystick(0.5, 0.25)
    assert (obs["joystick"]["lr"], obs["joystick"]["fb"]) == (0.5, 0.25)
    obs, _ = env.reset(seed=0, options={"state": {"hand": {"x": 0.0, "y": 2.0}}})
    assert (obs["joystick"]["lr"], obs["joystick"]["fb"]) == pytest.approx((0.05, 0.5))


@pytest.mark.parametrize("params, words", [
    ({"hand_noise_cm": -0.1}, "hand_noise_cm must be >= 0"),
    ({"joystick_noise": -1e-3}, "joystick_noise must be >= 0"),
    ({"car_noise_px": -0.5}, "car_noise_px must be >= 0"),
    ({"dead_zone_cm": -0.1}, "dead_zone_cm must be >= 0"),
    ({"curve": "cubic"}, "unknown curve 'cubic' (valid: 'tanh', 'power')"),
    ({"dead_zone_cm": 4.0}, "dead_zone_cm (4.0) must be below saturation_cm (4.0)"),
    ({"dead_zone_cm": 5.0, "saturation_cm": 6.0}, "below the hand's reach"),
    ({"saturation_cm": 0.0}, "saturation_cm must be > 0"),
    ({"max_step_cm": 0.0}, "max_step_cm must be > 0"),
    ({"max_speed_px": -3.0}, "max_speed_px must be > 0"),
    ({"gain": 0.0}, "gain must be > 0"),
    ({"curve": "power", "exponent": -1.0}, "exponent must be > 0"),
    ({"cross_talk": 1.0}, "cross_talk must lie in (-1, 1)"),
    ({"ticks": 0}, "ticks must be a positive whole number"),
    ({"ticks": 2.5}, "ticks must be a positive whole number"),
    ({"rotation_deg": float("inf")}, "rotation_deg must be a finite number"),
    ({"gain": float("nan")}, "gain must be a finite number"),
    ({"max_step_cm": "2"}, "max_step_cm must be a finite number"),
])
def test_invalid_parameters_raise(params, words):
    with pytest.raises(ValueError) as err:
        CarGame(**params)
    assert words in str(err.value)


@pytest.mark.parametrize("params", [
    {"curve": "power", "exponent": 0.6, "cross_talk": 0.08, "dead_zone_cm": 0.2, "saturation_cm": 3.2},
    {"curve": "power", "exponent": 1.4, "max_step_cm": 1.3, "max_speed_px": 2.1, "car_noise_px": 0.2},
    {"gain": 1.2, "dead_zone_cm": 0.6, "saturation_cm": 4.5, "cross_talk": 0.1, "joystick_noise": 0.02,
     "hand_noise_cm": 0.03, "max_speed_px": 4.0},
    {"hand_noise_cm": 0.0, "joystick_noise": 0.0, "car_noise_px": 0.0, "ticks": 3, "cross_talk": -0.05},
    {"rotation_deg": 90.0, "max_speed_px": 1.5},
])
def test_non_default_games_follow_the_protocol(car, params):
    check_simulator(CarGame(**params), car, steps=30)
    env = CarGame(**params)
    for kind in env.demonstrations:   # the demonstrators run on any game of the family
        assert len(list(kind.run(env, np.random.default_rng(1), 20))) == 21


def test_end_to_end_demonstrations_log_everything_and_keep_the_car_off_the_edges():
    env = CarGame()
    kind = next(d for d in env.demonstrations if d.kind == "end_to_end")
    assert kind.objects is None and kind.log_command and kind.source == "robot"
    steps = list(kind.run(env, np.random.default_rng(0), 300))
    assert len(steps) == 301 and all(s.command is not None for s in steps[:-1])
    car = np.array([[s.obs["car"]["x"], s.obs["car"]["y"]] for s in steps])
    hand = np.array([[s.obs["hand"]["x"], s.obs["hand"]["y"]] for s in steps])
    assert hand.min() < -3.5 and hand.max() > 3.5                    # babbles over the workspace
    assert np.ptp(car[:, 0]) > 300 and np.ptp(car[:, 1]) > 200        # the car goes places
    at_edge = (car[:, 0] <= 1) | (car[:, 0] >= 799) | (car[:, 1] <= 1) | (car[:, 1] >= 599)
    assert at_edge.mean() < 0.05                                       # and seldom stands against an edge


@pytest.mark.parametrize("degrees, expected", [(90.0, (0.0, -3.0)), (180.0, (-3.0, 0.0)), (-90.0, (0.0, 3.0))])
def test_a_rotated_game_turns_the_cars_motion_counter_clockwise_on_the_screen(degrees, expected):
    game = CarGame(rotation_deg=degrees)
    np.testing.assert_allclose(game.velocity(np.array([1.0, 0.0])), expected, atol=1e-12)   # stick right
    np.testing.assert_allclose(CarGame().velocity(np.array([0.5, 0.5])), (1.5, -1.5))       # unrotated: fb up


def test_the_person_driving_a_rotated_game_steers_at_its_angle():
    """A person sees the car move at right angles to the stick and steers accordingly: the car goes places
    and never ends against an edge (the transfer experiment's new human-driving logs; a driver steering as
    on the sample game circled its goals into the walls)."""
    def drive(game):
        kind = next(d for d in game.demonstrations if d.kind == "human_drive")
        car = np.array([[s.obs["car"]["x"], s.obs["car"]["y"]] for s in kind.run(game, np.random.default_rng(3), 300)])
        at_edge = (car[:, 0] <= 1) | (car[:, 0] >= 799) | (car[:, 1] <= 1) | (car[:, 1] >= 599)
        return at_edge.mean(), np.ptp(car, axis=0)
    edge, spread = drive(CarGame(rotation_deg=90.0))
    assert edge == 0.0 and spread.min() > 200
