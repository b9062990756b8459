"""Interaction-label suggestions (paper Sect. 4.1): the sample logs' labels recovered, and tiny known answers."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from conftest import FIXTURES

from ichain_cli.learn.suggest import (
    intervals_to_rows,
    iou,
    rows_to_intervals,
    suggest_labels,
)
from ichain_cli.logs.frames import Episode
from ichain_cli.logs.reader import expand_log_paths, read_episode
from ichain_cli.spec import load_pipeline

SEC = 10**9
ROOT = FIXTURES.parent.parent


@pytest.fixture(scope="module")
def graph():
    return load_pipeline(FIXTURES / "graph.yaml")


def episode(p, columns: dict) -> Episode:
    n = len(next(iter(columns.values())))
    frame = pd.DataFrame(columns, index=pd.Index(np.arange(n) * SEC, name="time_ns"))
    objects = tuple(o for o in p.objects if any(c.startswith(o + ".") for c in columns))
    edges = tuple(c for c in columns if "/" in c)
    return Episode(None, p.name, "sim", {}, frame, objects, edges, False, SEC)


def _pushes(n: int = 80, seed: int = 0, moved: tuple[range, ...] = (range(21, 36),)) -> dict[str, np.ndarray]:
    """The hand walks (steps of 2, a third of the time still); `a` sits still (noisy) except at the rows in
    `moved`, where it follows the hand's step (row t follows transition t-1 -> t); `b` only ever shows noise."""
    rng = np.random.default_rng(seed)
    hand = np.zeros(n)
    for t in range(1, n):
        step = rng.choice([-2.0, 0.0, 2.0], p=[0.35, 0.3, 0.35])
        hand[t] = hand[t - 1] + (step if abs(hand[t - 1] + step) <= 9 else -step)
    hand += rng.normal(0, 0.001, n)
    a = np.full(n, 40.0)
    for t in range(1, n):
        a[t] = a[t - 1] + (hand[t] - hand[t - 1] if any(t in r for r in moved) else 0.0)
    return {"hand.x": hand, "a.x": a + rng.normal(0, 0.02, n), "b.x": 10 + rng.normal(0, 0.02, n),
            "b.lit": np.zeros(n, dtype=bool)}


def test_an_object_moved_only_by_its_predecessor(graph):
    ep = episode(graph, _pushes())
    got = suggest_labels(ep, graph)
    assert set(got) == {"hand/a", "hand/b", "a/b"}
    assert got["hand/a"] == [(21.0, 36.0)]    # rows 21..35: the transitions 20 -> 21 ... 34 -> 35
    assert got["hand/b"] == [] and got["a/b"] == []   # b is noisy but never perturbed; a's motion is not b's


def test_a_blip_shorter_than_the_minimum_is_dropped(graph):
    steps = np.abs(np.diff(_pushes()["hand.x"])) > 1
    t = next(t for t in range(50, 75) if steps[t - 1] and steps[t])  # moving before and after row t
    ep = episode(graph, _pushes(moved=(range(21, 36), range(t, t + 1))))   # a follows one step only
    assert suggest_labels(ep, graph, edges=["hand/a"])["hand/a"] == [(21.0, 36.0)]


def test_a_noisy_still_object_gets_no_interval(graph):
    cols = _pushes(moved=())
    assert suggest_labels(episode(graph, cols), graph) == {"hand/a": [], "hand/b": [], "a/b": []}


def test_the_label_columns_are_not_read(graph):
    cols = _pushes()
    plain = suggest_labels(episode(graph, cols), graph)
    n = len(cols["a.x"])
    labelled = dict(cols, **{"hand/a": np.ones(n, dtype=bool), "hand/b": np.arange(n) % 2 == 0,
                             "a/b": np.zeros(n, dtype=bool)})
    assert suggest_labels(episode(graph, labelled), graph) == plain


POUR = """
name: pour
rate_hz: 1
robot: hand
objects:
  hand:
    variables:
      x: {type: float, range: [-10, 10]}
  cup:
    variables:
      x: {type: float, range: [-100, 100]}
      water: {type: float, range: [0, 1]}
command:
  x: {type: float, range: [-10, 10]}
interactions:
  - {from: hand, to: cup}
"""


def test_doing_more_than_the_predecessor_explains_is_no_contradiction(tmp_path):
    """The cup follows the hand through rows 21..45 and pours at rows 28..35 by itself, moving or not: the
    steps where it follows and pours are unexplained in part, yet it followed, so the edge stays on (judged
    by the share of the whole perturbation explained, they split the interval at the pour)."""
    (tmp_path / "pour.yaml").write_text(POUR)
    p = load_pipeline(tmp_path / "pour.yaml")
    cols = _pushes(moved=(range(21, 46),))
    water = np.ones(len(cols["a.x"]))
    for t in range(28, 36):
        water[t:] -= 0.1
    ep = episode(p, {"hand.x": cols["hand.x"], "cup.x": cols["a.x"], "cup.water": water})
    assert suggest_labels(ep, p) == {"hand/cup": [(21.0, 46.0)]}


def test_iou_and_intervals():
    assert iou(np.array([1, 1, 0, 0], bool), np.array([0, 1, 1, 0], bool)) == pytest.approx(1 / 3)
    assert iou(np.zeros(3, bool), np.zeros(3, bool)) == 1.0
    times = np.arange(6) * 0.5
    rows = np.array([0, 1, 1, 0, 0, 1], bool)
    spans = rows_to_intervals(rows, times, 0.5)
    assert spans == [(0.5, 1.5), (2.5, 3.0)]          # half-open; the last row ends one period later
    np.testing.assert_array_equal(intervals_to_rows(spans, times), rows)


@pytest.fixture(scope="module")
def water_logs():
    p = load_pipeline("water_dispenser")
    return p, [read_episode(f, p) for f in expand_log_paths([ROOT / "sample_logs" / "water_dispenser"])]


@pytest.mark.parametrize("edge", ["hand/cup", "cup/tank", "tank/cup"])
def test_sample_logs_labels_are_recovered(water_logs, edge):
    p, eps = water_logs
    assert len(eps) == 12
    inter = union = 0
    for ep in eps:
        got = intervals_to_rows(suggest_labels(ep, p, edges=[edge], context=eps)[edge], ep.times_s)
        truth = ep.frame[edge].to_numpy(dtype=bool)
        inter += int((got & truth).sum())
        union += int((got | truth).sum())
    assert inter / union >= 0.9


def test_no_step_of_the_cups_water_is_left_to_its_passive_dynamics(water_logs):
    """Every row where a cup's water changes (pouring, dispensing) is proposed for an edge into the cup: a
    pour left unlabelled is a passive sample of a cup that empties by itself, and a store learned from
    such labels finds nothing that pours (no plan for hot_water)."""
    p, eps = water_logs
    left = 0
    for ep in eps:
        got = suggest_labels(ep, p, edges=["hand/cup", "tank/cup"], context=eps)
        into = intervals_to_rows(got["hand/cup"], ep.times_s) | intervals_to_rows(got["tank/cup"], ep.times_s)
        changed = np.r_[False, np.abs(np.diff(ep.frame["cup.water"].to_numpy())) > 1e-3]
        assert changed.any() or "pour" not in ep.path.name
        left += int((changed & ~into).sum())
    assert left == 0


def test_always_active_edges_get_no_proposals():
    p = load_pipeline("car_game")
    eps = [read_episode(f, p) for f in expand_log_paths([ROOT / "sample_logs" / "car_game"])]
    assert all(suggest_labels(ep, p, context=eps) == {} for ep in eps)
    assert suggest_labels(eps[0], p, edges=[e.name for e in p.interactions], context=eps) == {}
