"""The experiments' pieces: the games they run on (built-in, a user's, changed), their tracks and run lengths."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import FIXTURES
from ichain_cli.errors import UsageError
from ichain_cli.experiments.grid import Game, check_game, experiment_tracks, max_steps_for
from ichain_cli.sim.car_game import CarGame


def test_the_built_in_game_and_its_changes(car):
    check_game(car, Game())
    assert type(Game()()) is CarGame
    rotated = Game().changed("rotated")()
    assert rotated.rotation_deg == 90.0 and rotated.max_speed_px == 3.0
    half = Game().changed("half_speed")()
    assert half.max_speed_px == 1.5 and half.rotation_deg == 0.0
    with pytest.raises(UsageError, match="did you mean 'mirrored'"):
        Game().changed("mirored")


def test_a_users_car_game_runs_and_one_that_takes_no_parameters_cannot_be_changed(car, monkeypatch):
    monkeypatch.syspath_prepend(str(FIXTURES))
    game = Game("othercar:OtherCarGame")
    check_game(car, game)
    assert type(game()).__name__ == "OtherCarGame" and game().dead_zone_cm == 0.6
    with pytest.raises(UsageError, match=r"OtherCarGame does not take the changed game's parameters \['rotation_deg'\]"):
        game.changed("rotated")()


def test_a_simulator_of_another_pipeline_is_refused(car, monkeypatch):
    monkeypatch.syspath_prepend(str(FIXTURES))
    with pytest.raises(UsageError, match="the experiments run on the car game; this simulator is for pipeline 'slider'"):
        check_game(car, Game("usersim:Slider"))


def test_tracks_are_the_bundled_ones_then_random_ones_the_same_for_a_seed(car):
    tracks = experiment_tracks(car, 3)
    assert [t.name for t in tracks] == ["circle", "square", "figure_eight", "random-0-smooth", "random-1-polyline",
                                        "random-2-smooth"]
    assert [t.bundled for t in tracks] == [True] * 3 + [False] * 3
    again = experiment_tracks(car, 3)
    assert all(np.array_equal(a.waypoints, b.waypoints) for a, b in zip(tracks, again))
    assert not np.array_equal(tracks[3].waypoints, experiment_tracks(car, 1, seed=1)[3].waypoints)


def test_a_run_gets_three_times_the_steps_the_track_takes_at_full_speed():
    straight = np.array([[100.0, 300.0], [700.0, 300.0]])          # 600 px at 30 px per step: 20 steps
    assert max_steps_for(CarGame(), straight) == 3 * 20 + 20
    assert max_steps_for(CarGame(max_speed_px=1.5), straight) == 3 * 40 + 20
    assert max_steps_for(object(), straight) == 1000               # a game that does not say its speed
