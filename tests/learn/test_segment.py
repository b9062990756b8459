"""Segmentation on tiny hand-built episodes with known answers: the t+1 convention, labels, several parents."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from conftest import FIXTURES
from ichain_cli.learn.segment import segment
from ichain_cli.logs.frames import Episode, Gap
from ichain_cli.spec import load_pipeline

SEC = 10**9


@pytest.fixture(scope="module")
def slider():
    return load_pipeline(FIXTURES / "slider.yaml")


@pytest.fixture(scope="module")
def graph():
    return load_pipeline(FIXTURES / "graph.yaml")


def episode(p, columns: dict, period: int = SEC, gaps=()) -> Episode:
    frame = pd.DataFrame(columns, index=pd.Index(np.arange(len(next(iter(columns.values())))) * period,
                                                 name="time_ns"))
    objects = tuple(o for o in p.objects if any(c.startswith(o + ".") for c in columns))
    edges = tuple(c for c in columns if "/" in c)
    return Episode(None, p.name, "sim", {}, frame, objects, edges, any(c.startswith("command.") for c in columns),
                   period, tuple(gaps))


def test_chain_uses_the_predecessor_state_at_t_plus_1(slider):
    ep = episode(slider, {"hand.x": [0.0, 1.0, 2.0, 3.0], "block.x": [10.0, 11.0, 13.0, 16.0],
                          "command.x": [1.0, 2.0, 3.0, 3.0]}, period=SEC // 2)
    seg = segment(slider, [ep])
    fwd, inv = seg.edges["hand/block"].forward, seg.edges["hand/block"].inverse
    assert fwd.inputs == ["block.x[t]", "hand.x[t+1]"] and fwd.outputs == ["block.x[t+1]"]
    np.testing.assert_array_equal(fwd.x, [[10, 1], [11, 2], [13, 3]])
    np.testing.assert_array_equal(fwd.y, [[11], [13], [16]])
    np.testing.assert_array_equal(inv.x, [[10, 11], [11, 13], [13, 16]])
    np.testing.assert_array_equal(inv.y, [[1], [2], [3]])
    # level 1: the command stamped t drives the robot from t to t+1
    robot = seg.edges["command/hand"].forward
    assert robot.inputs == ["hand.x[t]", "command.x[t]"]
    np.testing.assert_array_equal(robot.x, [[0, 1], [1, 2], [2, 3]])
    np.testing.assert_array_equal(robot.y, [[1], [2], [3]])
    assert seg.passive["block"].n == 0  # an always-active edge leaves no passive transitions


def test_a_log_contributes_only_where_it_covers_both_objects(slider):
    seg = segment(slider, [episode(slider, {"block.x": [0.0, 1.0, 2.0]})])
    assert seg.edges["hand/block"].forward.n == 0 and seg.passive["block"].n == 0
    assert seg.skipped["block"] == 2  # its cause (the uncovered hand) is unknown


def _graph_episode(graph):
    # rows:          0      1      2      3      4      5
    return episode(graph, {
        "hand.x":   [0.0, 1.0, 2.0, 3.0, 4.0, 5.0],
        "a.x":      [0.0, 10.0, 20.0, 30.0, 40.0, 50.0],
        "b.x":      [0.0, 100.0, 200.0, 300.0, 400.0, 500.0],
        "b.lit":     [False, True, True, False, True, True],
        "hand/a":   [False, True, True, False, False, False],
        "hand/b":   [False, False, True, True, False, False],
        "a/b":      [False, False, True, False, False, True],
    })


def test_labels_at_t_plus_1_attribute_each_transition(graph):
    seg = segment(graph, [_graph_episode(graph)])
    # hand/a active at rows 1, 2: transitions 0->1 and 1->2, action hand(t+1)
    np.testing.assert_array_equal(seg.edges["hand/a"].forward.x, [[0, 1], [10, 2]])
    np.testing.assert_array_equal(seg.edges["hand/a"].forward.y, [[10], [20]])
    # a's passive transitions: 2->3, 3->4, 4->5
    np.testing.assert_array_equal(seg.passive["a"].x, [[20], [30], [40]])
    # b: only hand/b at row 3 (2->3); only a/b at row 5 (4->5); nothing at 1 and 4 (passive)
    np.testing.assert_array_equal(seg.edges["hand/b"].forward.x, [[200, 1, 3]])
    np.testing.assert_array_equal(seg.edges["a/b"].forward.x, [[400, 1, 50]])
    np.testing.assert_array_equal(seg.passive["b"].x, [[0, 0], [300, 0]])
    np.testing.assert_array_equal(seg.passive["b"].y, [[100, 1], [400, 1]])


def test_several_active_parents_make_a_joint_action(graph):
    seg = segment(graph, [_graph_episode(graph)])
    # row 2: hand/b and a/b both active for b's transition 1->2: the action is (hand(t+1), a(t+1)) (Eq. 4)
    assert list(seg.joint) == ["hand+a/b"]
    joint = seg.joint["hand+a/b"]
    assert joint.inputs == ["b.x[t]", "b.lit[t]", "hand.x[t+1]", "a.x[t+1]"]
    np.testing.assert_array_equal(joint.x, [[100, 1, 2, 20]])
    np.testing.assert_array_equal(joint.y, [[200, 1]])


def test_activation_and_deactivation_samples(graph):
    seg = segment(graph, [_graph_episode(graph)])
    act, deact = seg.edges["hand/a"].activation, seg.edges["hand/a"].deactivation
    assert act.inputs == ["hand.x[t]", "a.x[t]"]
    # inactive at rows 0, 3, 4 -> label at t+1: True, False, False
    np.testing.assert_array_equal(act.x, [[0, 0], [3, 30], [4, 40]])
    np.testing.assert_array_equal(act.y.ravel(), [True, False, False])
    # active at rows 1, 2 -> deactivated at t+1: False, True
    np.testing.assert_array_equal(deact.x, [[1, 10], [2, 20]])
    np.testing.assert_array_equal(deact.y.ravel(), [False, True])


def test_no_transition_across_a_gap(slider):
    ep = episode(slider, {"hand.x": [0.0, 1.0, 2.0, 3.0, 4.0], "block.x": [0.0, 1.0, 1.0, 1.0, 4.0]},
                 period=SEC // 2, gaps=[Gap("/ichain/state/block", SEC // 2, 2 * SEC, ("block",))])
    seg = segment(slider, [ep])
    # block rows 2 and 3 were held through the gap: only transition 0->1 remains
    np.testing.assert_array_equal(seg.edges["hand/block"].forward.x, [[0, 1]])


def test_digest_changes_with_the_data(slider):
    a = segment(slider, [episode(slider, {"hand.x": [0.0, 1.0, 2.0], "block.x": [0.0, 1.0, 2.0]})])
    b = segment(slider, [episode(slider, {"hand.x": [0.0, 1.0, 2.0], "block.x": [0.0, 1.0, 2.5]})])
    c = segment(slider, [episode(slider, {"hand.x": [0.0, 1.0, 2.0], "block.x": [0.0, 1.0, 2.0]})])
    assert a.edges["hand/block"].digest() == c.edges["hand/block"].digest() != b.edges["hand/block"].digest()
