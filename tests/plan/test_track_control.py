"""Track controllers on a hand-built linear chain whose reachable sets are known exactly; compiled tables."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sklearn.linear_model import LinearRegression

from conftest import FIXTURES
from ichain_cli.errors import UsageError
from ichain_cli.plan.compiled import DirectModel, Table, compile_forward, interpolate
from ichain_cli.plan.follow import build_levels, chain_to, tracking_error
from ichain_cli.plan.track_control import PLAN_REACH, ChainModel, FollowController, GreedyController, MPCController, \
    OnlineResidual, Reach, check_controller
from ichain_cli.spec import load_pipeline
from ichain_cli.store.manifest import EdgeEntry, Manifest, ModelEntry, OutputType

HAND_STEP = 0.5        # cm per step: slow next to the puck's 4 px per cm of hand
PUCK_PER_CM = 4.0      # puck step = 20 px * stick, stick = 0.2 * hand


@pytest.fixture(scope="module")
def plane():
    return load_pipeline(FIXTURES / "plane.yaml")


def _entry(name: str, inputs: list[str], outputs: list[str], ranges, limits=None, norm=None) -> ModelEntry:
    return ModelEntry(role="forward", file=name, sha256="-", estimator="linear", inputs=inputs, outputs=outputs,
                      output_types=[OutputType(type="float", range=r) for r in ranges], n_samples=50,
                      data_hash="-", config_hash="-", step_limits=limits, step_norm=norm)


def plane_models(plane):
    """Exact linear models of the plane chain; the hand reaches a disc of radius HAND_STEP."""
    rng = np.random.default_rng(0)
    hand, stick, puck = rng.uniform(-5, 5, (60, 2)), rng.uniform(-1, 1, (60, 2)), rng.uniform(100, 700, (60, 2))
    specs = {
        "command/hand": ("hf", np.hstack([hand, hand]), hand, ["hand.x[t]", "hand.y[t]", "command.x[t]", "command.y[t]"],
                         ["hand.x[t+1]", "hand.y[t+1]"], [(-5, 5)] * 2, {"hand.x": HAND_STEP, "hand.y": HAND_STEP}, 1.0),
        "hand/stick": ("sf", np.hstack([stick, hand]), 0.2 * hand, ["stick.lr[t]", "stick.fb[t]", "hand.x[t+1]",
                       "hand.y[t+1]"], ["stick.lr[t+1]", "stick.fb[t+1]"], [(-1, 1)] * 2,
                       {"stick.lr": 2.0, "stick.fb": 2.0}, None),
        "stick/puck": ("pf", np.hstack([puck, stick]), puck + 20 * stick, ["puck.x[t]", "puck.y[t]", "stick.lr[t+1]",
                       "stick.fb[t+1]"], ["puck.x[t+1]", "puck.y[t+1]"], [(0, 800), (0, 600)],
                       {"puck.x": 20.0, "puck.y": 20.0}, None),
    }
    inverses = {   # exact inverses, for the greedy controller: (s(t), s(t+1)) -> the predecessor's s(t+1)
        "hand/stick": ("si", np.hstack([stick, 0.2 * hand]), hand, ["stick.lr[t]", "stick.fb[t]", "stick.lr[t+1]",
                       "stick.fb[t+1]"], ["hand.x[t+1]", "hand.y[t+1]"], [(-5, 5)] * 2),
        "stick/puck": ("pi", np.hstack([puck, puck + 20 * stick]), stick, ["puck.x[t]", "puck.y[t]", "puck.x[t+1]",
                       "puck.y[t+1]"], ["stick.lr[t+1]", "stick.fb[t+1]"], [(-1, 1)] * 2),
    }
    models, edges = {}, {}
    for edge, (name, X, Y, ins, outs, ranges, limits, norm) in specs.items():
        models[name] = LinearRegression().fit(X, Y)
        source, target = edge.split("/")
        edges[edge] = EdgeEntry(**{"from": source}, to=target, schema_fingerprints={},
                                models={"forward": _entry(name, ins, outs, ranges, limits, norm)})
        if edge in inverses:
            name, X, Y, ins, outs, ranges = inverses[edge]
            models[name] = LinearRegression().fit(X, Y)
            edges[edge].models["inverse"] = _entry(name, ins, outs, ranges).model_copy(update={"role": "inverse"})
    manifest = Manifest(pipeline="plane", versions={}, edges=edges)
    return manifest, (lambda e: models[e.file])


def square(side: float = 160.0, start=(400.0, 300.0)) -> np.ndarray:
    x, y = start
    return np.array([[x, y], [x + side, y], [x + side, y - side], [x, y - side], [x, y]])


def run_plane(controller, steps: int = 400):
    """The plane chain stepped exactly (the hand moves toward its target by at most HAND_STEP); every planned
    next state checked against what each level can reach from where it is."""
    hand, stick, puck = np.zeros(2), np.zeros(2), np.array([400.0, 300.0])
    executed, asked_too_much = [puck.copy()], 0
    for _ in range(steps):
        obs = {"hand": dict(zip("xy", hand)), "stick": dict(zip(("lr", "fb"), stick)), "puck": dict(zip("xy", puck))}
        command, planned = controller.command(obs)
        if command is None:
            break
        target = np.array([command["x"], command["y"]])
        # reachable now: the hand within HAND_STEP of itself, the stick 0.2 x that, the puck 4 px per cm of it
        if np.linalg.norm(planned["hand"] - hand) > HAND_STEP * (1 + 1e-6):
            asked_too_much += 1
        elif np.linalg.norm(planned["puck"] - (puck + PUCK_PER_CM * planned["hand"])) > 1e-3:
            asked_too_much += 1
        move = target - hand
        hand = hand + move * min(1.0, HAND_STEP / max(np.linalg.norm(move), 1e-12))
        stick = 0.2 * hand
        puck = puck + 20 * stick
        executed.append(puck.copy())
    return np.array(executed), asked_too_much


def test_the_follow_controller_asks_each_level_only_what_it_can_reach_and_follows_the_path(plane):
    manifest, load = plane_models(plane)
    chain = ChainModel(plane, build_levels(plane, manifest, chain_to(plane, "puck")), load)
    assert chain.reach.norm == 1.0
    ctrl = FollowController(chain, square())
    executed, asked_too_much = run_plane(ctrl)
    mean, worst = tracking_error(executed, ctrl.tracker.dense)
    assert asked_too_much == 0
    assert ctrl.tracker.progress / ctrl.tracker.length > 0.99
    assert mean < 0.5 and worst < 3.0      # a noiseless chain: only the tables' and the search's resolution
    # it slowed for the corners: the puck ran at up to 4 px/cm x 5 cm = 20 px per step on the sides
    speeds = np.linalg.norm(np.diff(executed, axis=0), axis=1)
    assert speeds.max() > 10.0 and speeds.min() < 3.0


def test_the_path_ends_with_the_robot_able_to_stop_the_top_there(plane):
    manifest, load = plane_models(plane)
    ctrl = FollowController(ChainModel(plane, build_levels(plane, manifest, chain_to(plane, "puck")), load), square())
    executed, _ = run_plane(ctrl)
    # the hand ends within PLAN_REACH of a standing stick: the last step moves the puck at most that far
    last = float(np.linalg.norm(executed[-1] - executed[-2]))
    assert last <= PLAN_REACH * HAND_STEP * PUCK_PER_CM + 1e-6
    assert np.linalg.norm(executed[-1] - square()[-1]) < 1.0


def test_a_biased_model_is_corrected_while_running(plane):
    """The robot believes the stick is softer than it is (0.17 x hand, not 0.2): the online residuals learn the
    difference from what each step did: the path is followed more closely, and the worst step (the overshoot
    at a corner the robot believed it could take faster) shrinks to a quarter."""
    manifest, load = plane_models(plane)
    rng = np.random.default_rng(0)
    hand, stick = rng.uniform(-5, 5, (60, 2)), rng.uniform(-1, 1, (60, 2))
    soft = LinearRegression().fit(np.hstack([stick, hand]), 0.17 * hand)
    errors = {}
    for adapt in (False, True):
        chain = ChainModel(plane, build_levels(plane, manifest, chain_to(plane, "puck")),
                           lambda e: soft if e.file == "sf" else load(e))
        ctrl = FollowController(chain, square(), adapt=adapt)
        executed, _ = run_plane(ctrl)
        assert ctrl.tracker.progress / ctrl.tracker.length > 0.99
        errors[adapt] = tracking_error(executed, ctrl.tracker.dense)
    assert errors[True][0] < 0.85 * errors[False][0]
    assert errors[True][1] < 0.4 * errors[False][1]


def test_online_residuals_learn_a_bias_and_leave_noise_alone():
    rng = np.random.default_rng(0)
    biased, noisy = OnlineResidual(np.array([10.0, 10.0]), 2), OnlineResidual(np.array([10.0, 10.0]), 2)
    assert biased(np.zeros((3, 2))).shape == (3, 2) and np.allclose(biased(np.zeros((3, 2))), 0.0)  # none seen yet
    for t in range(40):
        where = np.array([0.05 * t, 0.0])                       # a run creeping along x
        biased.add(where, np.array([0.05, -0.02]) + rng.normal(0.0, 0.005, 2))
        noisy.add(where, rng.normal(0.0, 0.05, 2))
    assert np.allclose(biased(np.array([[1.0, 0.0]]))[0], [0.05, -0.02], atol=0.01)
    assert np.allclose(biased(np.array([[1.0, 8.0]]))[0], 0.0, atol=1e-3)     # far from where the run has been
    assert np.all(np.abs(noisy(np.array([[1.0, 0.0]]))) < 0.02)              # white noise: shrunk toward zero


def test_plans_stay_where_the_models_were_learned(plane):
    """The puck's model was learned from sticks within +-0.5 only: its table holds the edge value beyond, so
    asking for more would look free. Neither controller plans the stick out there."""
    manifest, load = plane_models(plane)
    rng = np.random.default_rng(3)
    seen = np.hstack([rng.uniform(100, 700, (200, 2)), rng.uniform(-0.5, 0.5, (200, 2))])
    for make in (FollowController, MPCController):
        chain = ChainModel(plane, build_levels(plane, manifest, chain_to(plane, "puck")), load,
                           lambda e: seen if e.file == "pf" else None)
        ctrl = make(chain, square())
        sticks = []
        ask = ctrl.command

        def command(obs, ask=ask, sticks=sticks):
            out = ask(obs)
            if out[1]:
                sticks.append(out[1]["stick"])
            return out

        ctrl.command = command
        executed, asked_too_much = run_plane(ctrl)
        assert asked_too_much == 0 and ctrl.tracker.progress / ctrl.tracker.length > 0.99
        assert np.abs(np.array(sticks)).max() <= 0.5 + 1e-6, make.__name__
        assert tracking_error(executed, ctrl.tracker.dense)[0] < 0.5


def test_the_greedy_controller_overshoots_the_slow_chain_where_follow_does_not(plane):
    manifest, load = plane_models(plane)
    levels = build_levels(plane, manifest, chain_to(plane, "puck"))
    greedy = GreedyController(plane, levels, load, square())
    executed, _ = run_plane(greedy)
    _, worst = tracking_error(executed, greedy.tracker.dense)
    assert worst > 5.0   # the box of one step ignores that the hand cannot swing the stick round in time


def test_mpc_runs_the_same_chain(plane):
    manifest, load = plane_models(plane)
    chain = ChainModel(plane, build_levels(plane, manifest, chain_to(plane, "puck")), load)
    ctrl = MPCController(chain, square(), samples=64, iterations=3)
    executed, asked_too_much = run_plane(ctrl)
    assert asked_too_much == 0
    assert ctrl.tracker.progress / ctrl.tracker.length > 0.99


def test_reach_is_round_or_a_box_as_learned():
    disc = Reach(np.array([1.0, 1.0]), 1.0, np.full(2, -5.0), np.full(2, 5.0))
    box = Reach(np.array([1.0, 1.0]), float(np.sqrt(2)), np.full(2, -5.0), np.full(2, 5.0))
    corner = np.array([[1.0, 1.0]])
    assert box.size(corner)[0] == pytest.approx(1.0)
    assert disc.size(corner)[0] == pytest.approx(np.sqrt(2))
    pulled = disc.project(np.zeros(2), np.array([[3.0, 3.0]]))[0]
    assert np.linalg.norm(pulled) == pytest.approx(1.0) and pulled[0] == pytest.approx(pulled[1])
    assert np.allclose(box.project(np.zeros(2), corner), corner)


def test_tables_interpolate_exactly_between_nodes_and_drop_inputs_that_do_not_matter():
    axes = [np.linspace(0, 1, 3), np.linspace(-1, 1, 5)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    values = (2 * grid[..., 0] + 3 * grid[..., 1] + 1)[..., None]    # bilinear: reproduced exactly
    X = np.random.default_rng(0).uniform([0, -1], [1, 1], (50, 2))
    assert np.allclose(interpolate(axes, values, X)[:, 0], 2 * X[:, 0] + 3 * X[:, 1] + 1)
    # a puck model: the change is 20 x the stick, wherever the puck is -> one node on the puck's axes
    rng = np.random.default_rng(1)
    puck, stick = rng.uniform(0, 800, (40, 2)), rng.uniform(-1, 1, (40, 2))
    model = LinearRegression().fit(np.hstack([puck, stick]), puck + 20 * stick)
    entry = _entry("p", ["puck.x[t]", "puck.y[t]", "stick.lr[t+1]", "stick.fb[t+1]"], ["puck.x[t+1]", "puck.y[t+1]"],
                   [(0, 800), (0, 800)])
    table = compile_forward(model, entry, [(0, 800), (0, 800), (-1, 1), (-1, 1)])
    assert isinstance(table, Table)
    assert [len(a) for a in table.axes[:2]] == [1, 1] and len(table.axes[2]) > 100
    got = table.at(np.array([100.0, 200.0]))(np.array([[0.5, -0.25]]))
    assert np.allclose(got, [[110.0, 195.0]], atol=1e-6)
    # a model with a six-variable action cannot be tabulated finely: it is called directly
    wide = LinearRegression().fit(rng.uniform(-1, 1, (40, 7)), rng.uniform(-1, 1, (40, 1)))
    entry7 = _entry("w", ["a.x[t]"] + [f"b.v{i}[t+1]" for i in range(6)], ["a.x[t+1]"], [(-1, 1)])
    assert isinstance(compile_forward(wide, entry7, [(-1, 1)] * 7), DirectModel)


def test_unknown_controllers_are_named_with_the_closest():
    with pytest.raises(UsageError, match="did you mean 'mpc'"):
        check_controller("mcp", "--controller")


@pytest.mark.slow
def test_a_member_of_the_car_game_family_is_learned_and_followed_end_to_end(tmp_path, car):
    """A car game drawn from the benchmark's family (bench/car_family.py), demonstrated on itself as much as
    the sample logs (5 self-play, 5 human-driving logs of 100 steps), learned, and followed on a random
    smooth track with the default controller."""
    import sys
    sys.path.insert(0, str(Path(__file__).parents[2] / "bench"))
    from car_family import draw_game

    from ichain_cli.execute import follow_track
    from ichain_cli.learn.fit import learn
    from ichain_cli.learn.segment import segment
    from ichain_cli.logs.reader import iter_episodes
    from ichain_cli.plan.tracks import random_track
    from ichain_cli.plan.track_control import build_track_controller
    from ichain_cli.record import record_demonstrations
    from ichain_cli.sim.car_game import CarGame
    from ichain_cli.store.store import open_store, save_store

    params = draw_game(np.random.default_rng(2026))
    record_demonstrations(CarGame(**params), car, tmp_path / "logs", episodes=5, seed=7, steps=100)
    result = learn(car, segment(car, iter_episodes([tmp_path / "logs"], car)))
    st = save_store(tmp_path / "store", result.manifest, result.blobs)
    st = open_store(tmp_path / "store")
    waypoints = random_track(np.random.default_rng(5), "smooth")
    controller = build_track_controller(car, st.manifest, st.model, waypoints, support=st.support)
    m = follow_track(CarGame(**params), car, controller, seed=3).metrics
    assert m["success"] and m["coverage"] >= 0.99, (params, m)
    assert m["mean_error_px"] <= 1.2 and m["max_error_px"] < 6.0, (params, m)
    assert m["compute_ms_p99"] > 0.0
