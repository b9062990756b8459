"""Random tracks: start, length, screen, curvature and corners over many seeds; determinism; CSV files."""

from __future__ import annotations

import numpy as np
import pytest

from ichain_cli.execute import load_track
from ichain_cli.plan.tracks import curvature_radius, path_length, random_track, save_track, turning_angles
from ichain_cli.spec import load_pipeline

SEEDS = range(50)


@pytest.fixture(scope="module")
def smooth_tracks() -> list[np.ndarray]:
    return [random_track(np.random.default_rng(seed), "smooth") for seed in SEEDS]


@pytest.fixture(scope="module")
def polylines() -> list[np.ndarray]:
    return [random_track(np.random.default_rng(seed), "polyline") for seed in SEEDS]


def _check_common(points: np.ndarray) -> None:
    assert points.ndim == 2 and points.shape[1] == 2 and np.all(np.isfinite(points))
    assert points[0].tolist() == [400.0, 300.0]
    assert 1000.0 <= path_length(points) <= 3000.0
    assert np.all(points >= 30.0) and np.all(points[:, 0] <= 770.0) and np.all(points[:, 1] <= 570.0)
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    assert steps.max() <= 5.0 + 1e-9 and steps.min() > 0.5     # waypoints every ~5 px, none repeated


def test_smooth_tracks_are_closed_and_gentle(smooth_tracks):
    for points in smooth_tracks:
        _check_common(points)
        assert points[-1].tolist() == [400.0, 300.0]
        assert curvature_radius(points).min() >= 40.0
        # the waypoints are spaced evenly along the curve (about 5 px, as the radius test assumes)
        steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
        assert steps.max() - steps.min() < 0.05


def test_smooth_tracks_vary(smooth_tracks):
    lengths = [path_length(p) for p in smooth_tracks]
    assert max(lengths) - min(lengths) > 800.0
    # some curves cross themselves (figure eights, loops in loops) and some do not
    extents = np.array([np.ptp(p, axis=0).max() for p in smooth_tracks])
    assert extents.min() < 250 and extents.max() > 400


def test_polylines_have_sharp_corners_and_long_legs(polylines):
    for points in polylines:
        _check_common(points)
        turns = turning_angles(points)
        assert turns.max() >= 60.0
        assert turns.max() <= 150.0 + 1e-6
        corners = np.flatnonzero(turns > 1.0) + 1            # where the heading changes (corners turn >= 10 deg)
        vertices = points[np.concatenate([[0], corners, [len(points) - 1]])]
        assert np.linalg.norm(np.diff(vertices, axis=0), axis=1).min() >= 60.0 - 1e-6


def test_the_same_seed_gives_the_same_track():
    for kind in ("smooth", "polyline"):
        a = random_track(np.random.default_rng(123), kind)
        b = random_track(np.random.default_rng(123), kind)
        c = random_track(np.random.default_rng(124), kind)
        assert np.array_equal(a, b)
        assert a.shape != c.shape or not np.array_equal(a, c)


def test_other_start_screen_and_lengths():
    rng = np.random.default_rng(5)
    for kind in ("smooth", "polyline"):
        points = random_track(rng, kind, start=(150.0, 120.0), screen=(640.0, 480.0), length=(500.0, 800.0),
                              min_radius=25.0, margin=20.0)
        assert points[0].tolist() == [150.0, 120.0]
        assert 500.0 <= path_length(points) <= 800.0
        assert np.all(points >= 20.0) and np.all(points <= np.array([620.0, 460.0]))
        if kind == "smooth":
            assert curvature_radius(points).min() >= 25.0


def test_impossible_or_invalid_requests_raise():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="unknown track kind 'zigzag' \\(valid: 'smooth', 'polyline'\\)"):
        random_track(rng, "zigzag")
    with pytest.raises(ValueError, match="no smooth closed track"):      # a 40 px radius needs more room
        random_track(rng, "smooth", screen=(120.0, 120.0), start=(60.0, 60.0), margin=10.0)
    with pytest.raises(ValueError, match="no polyline track"):
        random_track(rng, "polyline", screen=(100.0, 100.0), start=(50.0, 50.0), margin=10.0)
    with pytest.raises(ValueError, match="not inside the screen"):
        random_track(rng, "smooth", start=(10.0, 300.0))
    with pytest.raises(ValueError, match="length must be a range"):
        random_track(rng, "polyline", length=(3000.0, 1000.0))


def test_curvature_radius_known_answers():
    theta = np.linspace(0.0, np.pi, 50)
    circle = np.stack([70.0 * np.cos(theta), 70.0 * np.sin(theta)], axis=1)
    np.testing.assert_allclose(curvature_radius(circle), 70.0)
    assert len(curvature_radius(circle)) == 48
    assert np.all(np.isinf(curvature_radius(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]))))
    # a right angle with unit legs: the circle through (0,0), (1,0), (1,1) has the hypotenuse as diameter
    assert curvature_radius(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]))[0] == pytest.approx(np.sqrt(2) / 2)
    assert curvature_radius(np.zeros((2, 2))).shape == (0,)


def test_saved_tracks_load_as_tracks(tmp_path, car):
    for kind in ("smooth", "polyline"):
        points = random_track(np.random.default_rng(9), kind)
        path = save_track(tmp_path / "tracks" / f"{kind}.csv", points)
        assert path.read_text().startswith("x,y\n")
        assert np.array_equal(load_track(path, car, "car"), points)      # exactly, float for float
    save_track(tmp_path / "tracks" / "smooth.csv", np.array([[1.0, 2.0], [3.0, 4.0]]))  # replaces the old file
    assert load_track(tmp_path / "tracks" / "smooth.csv", car, "car").tolist() == [[1.0, 2.0], [3.0, 4.0]]
    assert sorted(p.name for p in (tmp_path / "tracks").iterdir()) == ["polyline.csv", "smooth.csv"]  # no temp left
    with pytest.raises(ValueError, match="non-empty"):
        save_track(tmp_path / "bad.csv", np.array([[np.nan, 1.0]]))
    assert not (tmp_path / "bad.csv").exists()


def test_bundled_tracks_measure_as_expected():
    # the circle of pipelines/tracks is 120 px round: the radius measure agrees on a real track file
    p = load_pipeline("car_game")
    circle = load_track(p.resolve(p.tasks["circle"].track), p, "car")
    assert np.median(curvature_radius(circle)) == pytest.approx(120.0, rel=0.05)
