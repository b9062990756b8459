"""The collapsed graph MDP from a store (Sect. 4.2.1): a tiny hand-built pipeline with known dynamics, learned
into a store, against the GraphMDP built by hand; the classifiers' probabilities as Q_ij; sizes refused."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from conftest import FIXTURES
from typer.testing import CliRunner

from ichain_cli.cli import app
from ichain_cli.errors import PlanError, SpecError
from ichain_cli.learn.fit import learn, predict_proba
from ichain_cli.learn.segment import segment
from ichain_cli.logs.frames import Episode
from ichain_cli.plan.collapsed import TensorCache, object_grids
from ichain_cli.plan.collapsed_graph import (
    PointSet,
    build_graph,
    check_size,
    robot_points,
    subgraph,
)
from ichain_cli.plan.discretize import Grid
from ichain_cli.plan.mdp import GraphEdge, GraphMDP, collapse_graph, solve_graph
from ichain_cli.plan.status import InteractionFilter
from ichain_cli.spec import load_pipeline
from ichain_cli.store.store import save_store

SEC = 10**9


@pytest.fixture(scope="module")
def lamp():
    return load_pipeline(FIXTURES / "lamp.yaml")


def _episodes(p, seed: int = 0) -> list[Episode]:
    """The lamp's dynamics, by the timing convention of docs/log-format.md: the label at t+1 says whether the
    edge drove t -> t+1, decided by the states at t. The hand at x >= 0.5 holds the switch at 1 (let go, it is
    0); the switch at 1 warms the lamp by 0.25 (read with a little noise). Each episode ends when the lamp is
    fully warm."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(12):
        n = 60
        cmd = rng.choice([0.1, 0.3, 0.7, 0.9], size=n) + rng.uniform(-0.05, 0.05, size=n)
        hand, level, heat = np.zeros(n), np.zeros(n, dtype=int), np.zeros(n)
        on_switch, on_lamp = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        hand[0] = 0.2
        for t in range(n - 1):
            hand[t + 1] = cmd[t]
            on_switch[t + 1] = hand[t] >= 0.5
            level[t + 1] = int(on_switch[t + 1])
            on_lamp[t + 1] = level[t] == 1
            heat[t + 1] = min(heat[t] + 0.25 + rng.normal(0.0, 0.01), 1.0) if on_lamp[t + 1] else heat[t]
        end = int(np.argmax(heat >= 1.0)) if (heat >= 1.0).any() else n - 1
        frame = pd.DataFrame({"hand.x": hand, "switch.level": level, "lamp.heat": heat, "command.x": cmd,
                              "hand/switch": on_switch, "switch/lamp": on_lamp}).iloc[: end + 1]
        frame.index = pd.Index(np.arange(len(frame)) * SEC, name="time_ns")
        out.append(Episode(None, p.name, "sim", {}, frame, ("hand", "switch", "lamp"), ("hand/switch", "switch/lamp"),
                           True, SEC, ()))
    return out


@pytest.fixture(scope="module")
def lamp_store(lamp, tmp_path_factory):
    result = learn(lamp, segment(lamp, _episodes(lamp)))
    return save_store(tmp_path_factory.mktemp("lamp") / "store", result.manifest, result.blobs)


def _cells(lamp, points=(0.2, 0.65, 0.9)):
    scale = np.ones(1)
    return [PointSet(("x",), np.array(points)[:, None], scale),
            *object_grids(lamp, ["switch", "lamp"], dict(lamp.tasks["warm"].bins))]


def _by_hand(lamp, lamp_store, cells) -> GraphMDP:
    """The lamp's GraphMDP from its definition: the switch held at 1 when its edge is active and back at 0
    when not, the lamp 0.25 (one cell) warmer a step with its edge active, else as it was — each active
    transition passive where the status filter does not believe the edge working (`seen_working`); the bits'
    moves from the stored classifiers' probabilities, an activation only where the filter believes it
    (`seen_switching`); -1 a step until the lamp is warm and the switch let go."""
    points, switch, heat = cells
    A = points.size
    T0 = np.zeros((A, A, A))
    for a in range(A):
        T0[a, :, a] = 1.0
    passive_switch = np.zeros((2, 2))
    passive_switch[:, 0] = 1.0
    press = np.zeros((A, 2, 2))
    press[:, :, 1] = 1.0
    warm = np.zeros((2, 4, 4))
    for j in range(4):
        warm[:, j, min(j + 1, 3)] = 1.0
    manifest = lamp_store.manifest
    believed = InteractionFilter(lamp, manifest, lamp_store.model, lamp_store.support)

    def proba(edge: str, role: str, sources: np.ndarray, values: np.ndarray, cells: list[np.ndarray]) -> np.ndarray:
        """The classifier at each (source, cell value); an activation 0 unless some state of the cell (`cells`:
        a fine sweep of each) is one the filter believes the edge switches on at."""
        entry = manifest.edges[edge].models[role]
        X = np.array([[*s, v] for s in sources for v in values])
        p = predict_proba(lamp_store.model(entry), entry, X).reshape(len(sources), len(values))
        if role == "activation":
            p = p * np.array([[believed.seen_switching(edge, np.array([[*s, v] for v in c])).any() for c in cells]
                              for s in sources])
        return p

    def working(edge: str, sources: np.ndarray, values: np.ndarray, active: np.ndarray, passive: np.ndarray
                ) -> np.ndarray:
        w = believed.seen_working(edge, np.array([[v, *s] for s in sources for v in values]))
        w = w.reshape(len(sources), len(values))[..., None]
        return w * active + (1 - w) * passive[None]

    levels, heats = np.array([[0], [1]]), heat.centres()[:, 0]
    level_cells = [np.array([0.0]), np.array([1.0])]
    heat_cells = [np.linspace(lo, hi, 401) for lo, hi in zip(heat.edges[0][:-1], heat.edges[0][1:])]
    edges = [GraphEdge(0, 1, working("hand/switch", points.points, levels[:, 0], press, passive_switch),
                       np.zeros(press.shape), proba("hand/switch", "activation", points.points, levels[:, 0], level_cells),
                       proba("hand/switch", "deactivation", points.points, levels[:, 0], level_cells)),
             GraphEdge(1, 2, working("switch/lamp", levels, heats, warm, np.eye(4)), np.zeros(warm.shape),
                       proba("switch/lamp", "activation", levels, heats, heat_cells),
                       proba("switch/lamp", "deactivation", levels, heats, heat_cells))]
    landing = -np.ones((A, 2, 4))
    landing[:, 0, 3] = 0.0
    return GraphMDP(T=[T0, passive_switch, np.eye(4)], R=[np.zeros((A, A, A)), np.zeros((2, 2)), np.zeros((4, 4))],
                    edges=edges, landing=landing)


def test_a_graph_mdp_from_a_store_matches_the_one_built_by_hand(lamp, lamp_store, tmp_path):
    objects, edges = subgraph(lamp, "warm")
    assert objects == ["hand", "switch", "lamp"] and [e.name for e in edges] == ["hand/switch", "switch/lamp"]
    cells = _cells(lamp)
    built = build_graph(lamp, "warm", objects, edges, lamp_store.manifest, lamp_store.model, lamp_store.support, cells,
                        TensorCache(tmp_path / "cache"), within=1)
    hand = _by_hand(lamp, lamp_store, cells)
    for got, want in zip(built.mdp.T, hand.T):
        np.testing.assert_allclose(got, want, atol=1e-6)
    for got, want in zip(built.mdp.edges, hand.edges):
        assert (got.src, got.dst) == (want.src, want.dst)
        np.testing.assert_allclose(got.T, want.T, atol=1e-6)
        np.testing.assert_allclose(got.activate, want.activate, atol=1e-9)
        np.testing.assert_allclose(got.deactivate, want.deactivate, atol=1e-9)
    np.testing.assert_array_equal(built.mdp.landing, hand.landing)
    V, policy = solve_graph(built.mdp, gamma=0.9, tol=1e-9)
    V_hand, policy_hand = solve_graph(hand, gamma=0.9, tol=1e-9)
    np.testing.assert_allclose(V, V_hand, atol=1e-6)
    np.testing.assert_array_equal(policy, policy_hand)
    # known answers: from the hand away (x 0.2), the switch up, the lamp cold, no edge on: go press (x 0.9);
    # the lamp warm, the switch held: let go (x 0.2)
    assert policy[0, 0, 0, 0, 0] == 2
    assert policy[2, 1, 3, 1, 1] == 0
    # the tables came through the cache: a second build computes nothing
    again = build_graph(lamp, "warm", objects, edges, lamp_store.manifest, lamp_store.model, lamp_store.support, cells,
                        TensorCache(tmp_path / "cache"), within=1)
    assert (built.misses, again.misses, again.hits) == (8, 0, 8)


def test_the_classifiers_probabilities_enter_as_q_ij(lamp, lamp_store, tmp_path):
    """Sect. 4.2.1: the bits move with the classifiers' probabilities (calibrated, not hard labels): in the flat
    MDP, from the hand near the border (x 0.65) with the switch up, the chance the hand/switch bit is on next
    is the activation classifier's probability there, whatever the action; far from every demonstrated
    switch (x 0.2), none, whatever the classifier says."""
    objects, edges = subgraph(lamp, "warm")
    cells = _cells(lamp)
    mdp = build_graph(lamp, "warm", objects, edges, lamp_store.manifest, lamp_store.model, lamp_store.support, cells,
                      TensorCache(None), within=1).mdp
    entry = lamp_store.manifest.edges["hand/switch"].models["activation"]
    q = float(predict_proba(lamp_store.model(entry), entry, np.array([[0.65, 0]]))[0])
    assert 0.5 < q < 0.95                                # a probability, not a label
    P, _ = collapse_graph(mdp)
    sizes = mdp.sizes                                    # (hand 3, switch 2, lamp 4, bit 2, bit 2)
    x = int(np.ravel_multi_index((1, 0, 0, 0, 0), sizes))
    nxt = P[:, x].reshape(mdp.actions, *sizes)
    np.testing.assert_allclose(nxt[..., 1, :].sum(axis=(1, 2, 3, 4)), q, atol=1e-9)
    far = float(predict_proba(lamp_store.model(entry), entry, np.array([[0.2, 0]]))[0])
    assert far > 0.01                                    # the logistic classifier's tail ...
    y = int(np.ravel_multi_index((0, 0, 0, 0, 0), sizes))
    assert P[:, y].reshape(mdp.actions, *sizes)[..., 1, :].sum() == 0.0   # ... no demonstration switched near


def test_the_robot_points_are_where_its_edges_were_demonstrated(lamp, lamp_store):
    _, edges = subgraph(lamp, "warm")
    points = robot_points(lamp, lamp_store.manifest, lamp_store.support, edges)
    xs = points.points[:, 0]
    assert (xs >= 0.5).any() and (xs < 0.5).any()      # somewhere that presses the switch, and somewhere that does not
    assert points.cell(np.array([0.95])) == int(np.argmax(xs))


def test_a_problem_too_large_is_refused_with_its_size_before_anything_is_built(lamp):
    cells = [PointSet(("x",), np.zeros((40, 1)), np.ones(1)), Grid(("level",), (np.arange(-0.5, 2.0),)),
             Grid(("heat",), (np.linspace(0, 1, 10**6 + 1),))]
    with pytest.raises(PlanError) as err:
        check_size(cells, ["hand", "switch", "lamp"], 2, where="--bins")
    assert "320,000,000 joint states" in str(err.value) and "40 actions" in str(err.value)


def test_a_subgraph_names_its_objects_and_keeps_their_edges(water):
    objects, edges = subgraph(water, "heat_tank")
    assert objects == ["hand", "power_button", "tank"]
    assert [e.name for e in edges] == ["hand/power_button", "power_button/tank"]
    every, all_edges = subgraph(water, "hot_water")          # the goal's objects and all that drive them
    assert set(every) == set(water.objects) and len(all_edges) == len(water.interactions)
    with pytest.raises(SpecError, match="did you mean .tank."):
        subgraph(water, "heat_tank", ["hand", "tnak"])


@pytest.mark.parametrize(("pipeline", "task", "fixture", "goal", "steps"), [
    ("water_dispenser", "heat_tank", "water_store",
     lambda last: last["tank.temp"] >= 0.9 and last["power_button.depression"] == 0
     and last["dispense_button.depression"] == 0, 120),
    ("microwave", "set_power", "microwave_store", lambda last: last["knob.level"] >= 3 and not last["hand.closed"], 40),
])
def test_a_graph_task_planned_collapsed_and_executed(pipeline, task, fixture, goal, steps, request, tmp_path):
    """The issue's line, on the sample logs' stores: the plan, then the run judged from its recorded log."""
    store = request.getfixturevalue(fixture)
    runner = CliRunner()
    plan = tmp_path / "plan.json"
    made = runner.invoke(app, ["plan", pipeline, "--task", task, "--method", "collapsed", "--store", str(store.root),
                               "--out", str(plan), "--json", "--cache", str(tmp_path / "cache")])
    assert made.exit_code == 0, made.output
    report = json.loads(made.stdout)
    objects, _ = subgraph(load_pipeline(pipeline), task)
    assert report["method"] == "collapsed_graph" and report["objects"] == objects
    run = tmp_path / "run.mcap"
    done = runner.invoke(app, ["execute", pipeline, "--plan", str(plan), "--store", str(store.root), "--seed", "3",
                               "--record", str(run), "--json"])
    assert done.exit_code == 0, done.output
    from ichain_cli.logs.reader import read_episode
    assert goal(read_episode(run, load_pipeline(pipeline)).frame.iloc[-1])
    assert json.loads(done.stdout)["steps"] < steps


def test_the_joint_state_count_is_that_of_the_grids(water_store, tmp_path):
    made = CliRunner().invoke(app, ["plan", "water_dispenser", "--task", "heat_tank", "--method", "collapsed",
                                    "--store", str(water_store.root), "--out", str(tmp_path / "p.json"), "--json",
                                    "--cache", str(tmp_path / "cache")])
    report = json.loads(made.stdout)
    assert report["joint_states"] == report["robot_points"] * 7 * 80 * 4    # hand x button x tank x 2 bits
    assert json.loads((tmp_path / "p.json").read_text())["policy"]["shape"] == [report["robot_points"], 7, 80, 2, 2]


def test_collapse_top_on_a_graph_says_what_to_do_instead(water_store, tmp_path):
    result = CliRunner().invoke(app, ["plan", "water_dispenser", "--task", "heat_tank", "--method", "collapsed",
                                      "--store", str(water_store.root), "--collapse-top", "1",
                                      "--out", str(tmp_path / "p.json")])
    assert result.exit_code == 2 and "--objects" in result.output


@pytest.mark.parametrize("policy", [np.array([[0, 1], [2, -1]], dtype=np.int32), np.array([[0, 3]], dtype=np.int32),
                                    np.array([[0.0, 1.0]])])
def test_a_policy_that_indexes_no_action_is_refused(policy, tmp_path):
    """A policy entry is an action's index: a negative one would index from the end, a large one past it."""
    import hashlib

    from ichain_cli.cli.collapsed import load_policy
    from ichain_cli.plan.planfile import PolicyFile
    side = tmp_path / "p.policy.npy"
    np.save(side, policy, allow_pickle=False)
    entry = PolicyFile(file=side.name, sha256=hashlib.sha256(side.read_bytes()).hexdigest(), shape=list(policy.shape))
    with pytest.raises(PlanError, match=r"policy entries must be action indices 0\.\.2"):
        load_policy(entry, tmp_path / "p.json", actions=3)
    ok = np.array([[0, 2]], dtype=np.int32)
    np.save(side, ok, allow_pickle=False)
    good = PolicyFile(file=side.name, sha256=hashlib.sha256(side.read_bytes()).hexdigest(), shape=[1, 2])
    assert load_policy(good, tmp_path / "p.json", actions=3).tolist() == [[0, 2]]


def test_a_policy_file_that_is_a_fifo_or_too_large_is_refused_unread(tmp_path):
    import os

    from ichain_cli.cli.collapsed import load_policy
    from ichain_cli.plan.planfile import PolicyFile
    fifo = tmp_path / "f.policy.npy"
    os.mkfifo(fifo)
    with pytest.raises(PlanError, match="not a regular file"):
        load_policy(PolicyFile(file=fifo.name, sha256="0" * 64, shape=[2]), tmp_path / "f.json", actions=3)
    big = tmp_path / "b.policy.npy"
    big.write_bytes(b"\0" * 100_000)
    with pytest.raises(PlanError, match="100,000 bytes, more than an int32 array of shape"):
        load_policy(PolicyFile(file=big.name, sha256="0" * 64, shape=[2]), tmp_path / "b.json", actions=3)
