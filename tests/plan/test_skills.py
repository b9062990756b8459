"""Activation skills and interaction choice on hand-built classifiers and forward models with known answers."""

from __future__ import annotations

import pytest

import numpy as np

from ichain_cli.plan.skills import find_switch
from ichain_cli.spec import Variable

HAND = [Variable(type="float", range=(0.0, 1.0)), Variable(type="float", range=(0.0, 1.0)), Variable(type="bool")]
CUP = np.array([0.7, 0.6])
RADIUS = 0.05


def grasp(X: np.ndarray) -> np.ndarray:
    """hand (x, y, closed), cup (x, y): the cup is held next step when the closed hand is within 5 cm."""
    return (np.hypot(X[:, 0] - X[:, 3], X[:, 1] - X[:, 4]) < RADIUS) & (X[:, 2] > 0.5)


def test_activation_finds_the_nearest_state_in_the_accept_region():
    hand = np.array([0.2, 0.2, 0.0])
    target = find_switch(grasp, hand, CUP, HAND, want=True)
    assert target is not None and grasp(np.hstack([target, CUP])[None, :])[0]
    assert target[2] == 1.0  # it must close the hand
    # the nearest accepted hand position is on the circle around the cup, on the line from the hand
    reach = np.hypot(*(CUP - hand[:2])) - RADIUS
    assert np.hypot(*(target[:2] - hand[:2])) < reach + 0.01
    assert np.hypot(*(target[:2] - CUP)) > RADIUS - 0.01


def test_deactivation_leaves_the_region_the_short_way_and_fixed_variables_stay():
    hand = np.array([0.71, 0.6, 1.0])  # holding the cup
    target = find_switch(grasp, hand, CUP, HAND, want=False)
    assert not grasp(np.hstack([target, CUP])[None, :])[0]
    # opening the hand costs 1 (a whole boolean); sliding out of the 5 cm circle costs ~0.04
    assert target[2] == 1.0 and np.hypot(*(target[:2] - hand[:2])) < 0.06
    stuck = find_switch(grasp, np.array([0.2, 0.2, 0.0]), CUP, HAND, want=True, fixed=[False, False, True])
    assert stuck is None  # the hand may not close: nothing activates the grasp


def test_support_keeps_the_search_where_the_edge_was_seen_to_switch():
    def spurious(X):  # right near the cup, but also "accepts" a corner no demonstration came near
        return grasp(X) | ((X[:, 0] < 0.1) & (X[:, 1] < 0.1))

    hand = np.array([0.15, 0.15, 0.0])
    assert find_switch(spurious, hand, CUP, HAND, want=True)[:2].max() < 0.1  # lured into the corner
    rng = np.random.default_rng(0)
    angles = rng.uniform(0, 2 * np.pi, 40)
    seen = np.column_stack([CUP[0] + 0.03 * np.cos(angles), CUP[1] + 0.03 * np.sin(angles), np.ones(40),
                            np.repeat(CUP[None, :], 40, 0)])  # grasps in the demonstrations
    target = find_switch(spurious, hand, CUP, HAND, want=True, support=seen, successor=HAND[:2])
    assert np.hypot(*(target[:2] - CUP)) < RADIUS and target[2] == 1.0
    elsewhere = CUP + 0.3  # a cup where no grasp was ever seen: nothing is trusted
    assert find_switch(spurious, hand, elsewhere, HAND, want=True, support=seen, successor=HAND[:2]) is None


def run_skill(env, p, controller, obs, info, edge, want, target, max_steps):
    """Drive the robot to `target` until the simulator's ground truth reports `edge` as `want` (a test may
    judge by the truth; execution never reads it)."""
    for _ in range(max_steps):
        if bool(info["interactions"][edge]) == want:
            return True, obs, info
        command, _ = controller.command(obs, target)
        obs, _, _, _, info = env.step(command)
    return bool(info["interactions"][edge]) == want, obs, info


@pytest.mark.slow
def test_skills_learned_from_unordered_demonstrations_press_the_button_and_grasp_the_cup(tmp_path):
    """End to end: classifiers and support learned from the hold_power_button and carry_cup logs, the
    robot level's controller, the water dispenser simulator from resets the demonstrations never
    started from; the skill stops on the simulator's own report that the edge switched."""
    from ichain_cli.learn.fit import learn, predict
    from ichain_cli.learn.segment import segment
    from ichain_cli.logs.reader import iter_episodes
    from ichain_cli.plan.follow import ChainController, build_levels
    from ichain_cli.sim.registry import make_simulator
    from ichain_cli.spec import load_pipeline
    from ichain_cli.store.store import save_store

    p = load_pipeline("water_dispenser")
    logs = [p.resolve(p.sample_logs[0]) / f"{kind}-00{k}.mcap" for kind in ("carry_cup", "hold_power_button")
            for k in (1, 0)]
    result = learn(p, segment(p, iter_episodes(logs, p)))
    st = save_store(tmp_path / "s", result.manifest, result.blobs)
    controller = ChainController(p, build_levels(p, st.manifest, ["hand"]), st.model)
    for edge in ("hand/power_button", "hand/cup"):
        act = st.manifest.edges[edge].models["activation"]
        src, dst = edge.split("/")
        for seed in (1, 2, 3):
            env = make_simulator("water_dispenser")
            obs, info = env.reset(seed=seed)
            s_i = np.array([float(obs[src][v]) for v in p.objects[src].variables])
            s_j = np.array([float(obs[dst][v]) for v in p.objects[dst].variables])
            target = find_switch(lambda X: predict(st.model(act), act, X), s_i, s_j,
                                 list(p.objects[src].variables.values()), True, support=st.support(act),
                                 successor=list(p.objects[dst].variables.values()))
            assert target is not None, (edge, seed)
            switched, done_obs, done_info = run_skill(env, p, controller, obs, info, edge, True, target, max_steps=30)
            assert switched and not info["interactions"][edge], (edge, seed)
            if edge == "hand/cup":  # and let go: the deactivation classifier says True where it switches off
                off = st.manifest.edges[edge].models["deactivation"]
                s_i = np.array([float(done_obs[src][v]) for v in p.objects[src].variables])
                s_j = np.array([float(done_obs[dst][v]) for v in p.objects[dst].variables])
                release = find_switch(lambda X: predict(st.model(off), off, X), s_i, s_j,
                                      list(p.objects[src].variables.values()), True, support=st.support(off),
                                      successor=list(p.objects[dst].variables.values()))
                assert release is not None and release[4] == 0.0  # open the hand
                let_go, _, end = run_skill(env, p, controller, done_obs, done_info, edge, False, release, max_steps=10)
                assert let_go and not end["interactions"][edge]


def test_the_typical_switch_follows_the_successor_between_demonstrations():
    from ichain_cli.plan.skills import typical_switch

    # grasps seen with the cup at x = 0.2 and 0.4 (camera frame); the hand, in its own frame, at x + 0.3
    cups = np.array([[0.2, 0.1], [0.4, 0.1], [0.2, 0.12], [0.4, 0.12]])
    support = np.column_stack([cups[:, 0] + 0.3, cups[:, 1] - 0.05, np.ones(4), cups])
    hand = typical_switch(support, np.array([0.3, 0.11]), 3, np.array([1.0, 1.0]))
    np.testing.assert_allclose(hand, [0.6, 0.06, 1.0], atol=1e-9)
    assert typical_switch(support, np.array([0.9, 0.9]), 3, np.array([1.0, 1.0])) is None  # nowhere near


def test_the_typical_switch_carries_the_relation_across_the_span_of_the_demonstrations():
    """Food heated where no demonstration had it, 0.25 of the ranges from every grasp but inside the span
    of them all, is taken by the relation the grasps kept; as far outside that span, nothing is proposed."""
    from ichain_cli.plan.skills import typical_switch

    food = np.array([[0.3, 0.1], [0.3, 0.15], [0.8, 0.1], [0.8, 0.15], [0.3, 0.6], [0.8, 0.6]])
    support = np.column_stack([food[:, 0] - 0.01, food[:, 1] + 0.02, np.ones(len(food)), food])
    hand = typical_switch(support, np.array([0.55, 0.35]), 3, np.array([1.0, 1.0]))
    np.testing.assert_allclose(hand, [0.54, 0.37, 1.0], atol=1e-9)
    assert typical_switch(support, np.array([0.55, 1.3]), 3, np.array([1.0, 1.0])) is None
