"""Known-answer tests of the microwave oven simulator (paper Sect. 4, Fig. 3), one per rule, and its task."""

from __future__ import annotations

import json
import math
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from ichain_cli.cli import app
from ichain_cli.sim.microwave import (
    BUTTON_FACE_X,
    BUTTON_YZ,
    CAVITY_REST_Z,
    DOOR_RADIUS,
    FOOD_REST_Z,
    FOOD_START,
    HANDLE_Z,
    HINGE_XY,
    KNOB_XYZ,
    Microwave,
    depression_at,
    door_angle_at,
    handle_xyz,
    interaction_rules,
)
from ichain_cli.sim.protocol import check_simulator
from ichain_cli.spec import load_pipeline

Obs = dict[str, dict[str, Any]]
Vec3 = tuple[float, float, float]
INSIDE: Vec3 = (0.66, 0.12, CAVITY_REST_Z)
BUTTON_PRESSED_X = BUTTON_FACE_X + 0.02     # depression 5


def hand_at(p: Vec3, theta: float = 0.0, closed: bool = False) -> dict[str, Any]:
    return {"x": p[0], "y": p[1], "z": p[2], "theta": theta, "closed": closed}


def command(p: Vec3, theta: float = 0.0, closed: bool = False) -> dict[str, Any]:
    return {"x": p[0], "y": p[1], "z": p[2], "theta": theta, "closed": closed}


def food_at(p: Vec3, temp: float = 0.0) -> dict[str, float]:
    return {"x": p[0], "y": p[1], "z": p[2], "temp": temp}


def run(env: Microwave, cmd: dict[str, Any], n: int) -> list[tuple[Obs, dict[str, Any]]]:
    """Issue the same command `n` times; the (observation, info) after each step."""
    out = []
    for _ in range(n):
        obs, _, _, _, info = env.step(cmd)
        out.append((obs, info))
    return out


@pytest.fixture
def exact() -> Microwave:
    """A noise-free world, for exact known answers."""
    return Microwave(noise_scale=0.0)


def test_check_simulator_passes() -> None:
    check_simulator(Microwave(), load_pipeline("microwave"), steps=30)


def test_same_seed_same_observations() -> None:
    rng = np.random.default_rng(5)
    commands = [command((float(rng.uniform(0.3, 0.7)), float(rng.uniform(-0.3, 0.3)), float(rng.uniform(0.05, 0.4))),
                        float(rng.uniform(0, 2)), bool(rng.integers(2))) for _ in range(40)]
    traces = []
    for seed in (3, 3, 4):
        env = Microwave()
        obs, _ = env.reset(seed=seed)
        traces.append([obs] + [env.step(c)[0] for c in commands])
    assert traces[0] == traces[1]
    assert traces[0] != traces[2]


def test_door_geometry() -> None:
    assert handle_xyz(0.0) == pytest.approx([HINGE_XY[0], HINGE_XY[1] - DOOR_RADIUS, HANDLE_Z])
    assert handle_xyz(math.pi / 2) == pytest.approx([HINGE_XY[0] - DOOR_RADIUS, HINGE_XY[1], HANDLE_Z])
    for a in (0.0, 0.4, 1.2, 1.6):
        assert door_angle_at(handle_xyz(a)) == pytest.approx(a)
    assert door_angle_at(np.array([0.6, 0.0, 0.15])) == 0.0          # pushed past shut: clipped
    assert door_angle_at(np.array([0.2, 0.4, 0.15])) == 1.6          # pulled past wide open: clipped


def test_gripped_door_follows_the_hand_round_the_hinge_and_stays_when_let_go(exact: Microwave) -> None:
    h = tuple(handle_xyz(0.0))
    # An open hand at the handle does not move the door.
    exact.reset(seed=0, options={"state": {"hand": hand_at(h)}})
    steps = run(exact, command(tuple(handle_xyz(0.5))), 3)
    assert all(obs["door"]["angle"] == 0.0 and not info["interactions"]["hand/door"] for obs, info in steps)
    # Gripped: the door angle is the hand's angle round the hinge at t+1.
    exact.reset(seed=0, options={"state": {"hand": hand_at(h, closed=True)}})
    for a in (0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4):
        (obs, info), = run(exact, command(tuple(handle_xyz(a)), closed=True), 1)
        assert info["interactions"]["hand/door"]
        assert obs["door"]["angle"] == pytest.approx(a, abs=1e-9)
    # Let go: the label still drives the step it opens on; then the door stays where it is.
    (obs, info), = run(exact, command(tuple(handle_xyz(1.4))), 1)
    assert info["interactions"]["hand/door"] and obs["door"]["angle"] == pytest.approx(1.4)
    steps = run(exact, command((0.3, 0.35, 0.15)), 3)
    assert all(obs["door"]["angle"] == pytest.approx(1.4) and not info["interactions"]["hand/door"] for obs, info in steps)
    # A closed hand 4 cm from the handle does not grip it.
    exact.reset(seed=0, options={"state": {"hand": hand_at((h[0] - 0.04, h[1], h[2]), closed=True)}})
    steps = run(exact, command((h[0] - 0.1, h[1] + 0.1, h[2]), closed=True), 3)
    assert all(obs["door"]["angle"] == 0.0 and not info["interactions"]["hand/door"] for obs, info in steps)


def test_the_door_does_not_stop_the_hand(exact: Microwave) -> None:
    """Outside the graph: the door acts on the food's temperature only (Fig. 3)."""
    outside, inside = (0.50, 0.12, 0.12), (0.62, 0.12, 0.12)
    for door in (0.0, 1.3):
        exact.reset(seed=0, options={"state": {"hand": hand_at(outside), "door": {"angle": door}}})
        run(exact, command(inside), 3)
        assert exact.true_state.hand[0] == pytest.approx(inside[0])


def test_button_depression_follows_the_depth_and_pushing_past_3_toggles_the_oven(exact: Microwave) -> None:
    for x, expected in [(BUTTON_FACE_X - 0.01, 0), (BUTTON_FACE_X + 0.008, 2), (BUTTON_FACE_X + 0.012, 3),
                        (BUTTON_FACE_X + 0.016, 4), (BUTTON_FACE_X + 0.024, 6), (BUTTON_FACE_X + 0.03, 6)]:
        assert depression_at(x) == expected
        p = (x, *BUTTON_YZ)
        exact.reset(seed=0, options={"state": {"hand": hand_at(p)}})
        steps = run(exact, command(p), 4)
        assert [obs["button"]["depression"] for obs, _ in steps] == [expected] * 4
        assert all(info["interactions"]["hand/button"] for _, info in steps)
        # One toggle however long it is held; a touch of 3 or less does nothing.
        assert [obs["button"]["running"] for obs, _ in steps] == [expected > 3] * 4
    # Let go, the button springs back; pressed again, the oven stops.
    p = (BUTTON_PRESSED_X, *BUTTON_YZ)
    exact.reset(seed=0, options={"state": {"hand": hand_at(p)}})
    run(exact, command(p), 2)
    steps = run(exact, command((BUTTON_FACE_X - 0.05, *BUTTON_YZ)), 2)
    assert [obs["button"]["depression"] for obs, _ in steps] == [0, 0]
    assert exact.true_state.running
    run(exact, command(p), 1)                      # onto the button: not on it at t, still 0
    assert exact.true_state.depression == 0 and exact.true_state.running
    (obs, _), = run(exact, command(p), 1)
    assert obs["button"]["depression"] == 5 and not obs["button"]["running"]
    # Beside the button (3 cm off, at pressing depth) the hand is not on it.
    q = (BUTTON_PRESSED_X, BUTTON_YZ[0] - 0.03, BUTTON_YZ[1])
    exact.reset(seed=0, options={"state": {"hand": hand_at(q)}})
    steps = run(exact, command(q), 3)
    assert all(obs["button"]["depression"] == 0 and not info["interactions"]["hand/button"] for obs, info in steps)


def test_knob_turns_with_the_wrist_only_when_gripped_aligned(exact: Microwave) -> None:
    # Aligned with level 2 (0.6 rad): gripped; rolling the wrist to 1.5 rad clicks it up a level a step.
    exact.reset(seed=0, options={"state": {"hand": hand_at(KNOB_XYZ, theta=0.6, closed=True), "knob": {"level": 2}}})
    steps = run(exact, command(KNOB_XYZ, theta=1.5, closed=True), 4)
    assert [obs["knob"]["level"] for obs, _ in steps] == [3, 4, 5, 5]
    assert all(info["interactions"]["hand/knob"] for _, info in steps)
    steps = run(exact, command(KNOB_XYZ, theta=0.0, closed=True), 6)
    assert [obs["knob"]["level"] for obs, _ in steps] == [4, 3, 2, 1, 0, 0]
    # Misaligned by 0.3 rad, or open: the knob stays.
    for theta, closed in [(0.9, True), (0.6, False)]:
        exact.reset(seed=0, options={"state": {"hand": hand_at(KNOB_XYZ, theta=theta, closed=closed), "knob": {"level": 2}}})
        steps = run(exact, command(KNOB_XYZ, theta=1.5, closed=closed), 3)
        assert all(obs["knob"]["level"] == 2 and not info["interactions"]["hand/knob"] for obs, info in steps)


def test_food_is_grasped_only_in_the_closed_hand_and_falls_onto_what_is_below(exact: Microwave) -> None:
    near = (FOOD_START[0] + 0.04, FOOD_START[1], FOOD_START[2])
    exact.reset(seed=0, options={"state": {"hand": hand_at(near, closed=True)}})
    steps = run(exact, command((near[0], near[1], 0.3), closed=True), 4)
    assert not any(info["interactions"]["hand/food"] for _, info in steps)
    assert exact.true_state.food == pytest.approx(np.array(FOOD_START))
    exact.reset(seed=0, options={"state": {"hand": hand_at(FOOD_START)}})
    (_, info), = run(exact, command(FOOD_START, closed=True), 1)
    assert not info["interactions"]["hand/food"]          # still open at t
    steps = run(exact, command((0.4, -0.1, 0.2), closed=True), 6)
    assert all(info["interactions"]["hand/food"] for _, info in steps[1:])
    assert exact.true_state.food == pytest.approx(np.array([0.4, -0.1, 0.2]))
    run(exact, command((0.4, -0.1, 0.2)), 1)                  # opens: held at t, so it moves with the hand once more
    run(exact, command((0.4, -0.1, 0.3)), 1)
    assert exact.true_state.food == pytest.approx(np.array([0.4, -0.1, FOOD_REST_Z]))
    # Let go in the cavity, it lands on the cavity floor.
    exact.reset(seed=0, options={"state": {"hand": hand_at((0.66, 0.12, 0.15), closed=True), "door": {"angle": 1.5},
                                           "food": food_at((0.66, 0.12, 0.15))}})
    run(exact, command((0.66, 0.12, 0.15)), 2)
    assert exact.true_state.food == pytest.approx(np.array([0.66, 0.12, CAVITY_REST_Z]))


def heat(env: Microwave, n: int, *, level: int = 5, door: float = 0.0, running: bool = True,
         food: Vec3 = INSIDE) -> list[tuple[Obs, dict[str, Any]]]:
    """Reset with the oven set as given and the hand away from it, then wait `n` steps."""
    away = (0.35, -0.2, 0.3)
    env.reset(seed=0, options={"state": {"hand": hand_at(away), "door": {"angle": door}, "knob": {"level": level},
                                         "button": {"running": running}, "food": food_at(food)}})
    return run(env, command(away), n)


def test_heating_rate_follows_the_knob(exact: Microwave) -> None:
    for level in range(6):
        steps = heat(exact, 10, level=level)
        assert [obs["food"]["temp"] for obs, _ in steps] == pytest.approx([level * k / 300 for k in range(1, 11)])
        labels = steps[-1][1]["interactions"]
        assert labels["door/food"] and labels["button/food"] and labels["knob/food"] == (level > 0)
    steps = heat(exact, 70, level=5)
    temp = [obs["food"]["temp"] for obs, _ in steps]
    assert temp[47] == pytest.approx(0.8) and temp[59] == pytest.approx(1.0) and max(temp) == 1.0


def test_the_door_open_the_oven_off_or_the_food_outside_stop_the_heating(exact: Microwave) -> None:
    steps = heat(exact, 10, door=0.3)
    assert all(obs["food"]["temp"] == 0.0 for obs, _ in steps)
    assert all(not info["interactions"]["door/food"] and info["interactions"]["button/food"] for _, info in steps)
    steps = heat(exact, 10, door=0.05)   # 0.05 rad counts as shut
    assert steps[-1][0]["food"]["temp"] == pytest.approx(50 / 300)
    steps = heat(exact, 10, running=False)
    assert all(obs["food"]["temp"] == 0.0 and not info["interactions"]["button/food"] for obs, info in steps)
    assert all(info["interactions"]["door/food"] and info["interactions"]["knob/food"] for _, info in steps)
    steps = heat(exact, 10, food=FOOD_START)
    assert all(obs["food"]["temp"] == 0.0 for obs, _ in steps)
    assert not any(info["interactions"][e] for _, info in steps for e in ("door/food", "button/food", "knob/food"))


def test_labels_are_the_rules_on_the_state_before_the_step() -> None:
    """info after step t -> t+1 is the status the configuration at t gave; at reset, that of the reset state."""
    env = Microwave()
    _, info = env.reset(seed=4, options={"state": {"food": food_at(INSIDE), "knob": {"level": 2}}})
    assert info["interactions"] == interaction_rules(env.true_state)
    h0, h1 = tuple(handle_xyz(0.0)), tuple(handle_xyz(0.3))
    route = ([command((BUTTON_FACE_X - 0.05, *BUTTON_YZ))] * 4 + [command((BUTTON_PRESSED_X, *BUTTON_YZ))] * 3
             + [command((BUTTON_FACE_X - 0.05, *BUTTON_YZ))] * 3 + [command((0.45, -0.04, 0.10), theta=0.6)] * 4
             + [command(KNOB_XYZ, theta=0.6)] * 2 + [command(KNOB_XYZ, theta=0.6, closed=True)] * 2
             + [command(KNOB_XYZ, theta=0.0, closed=True)] * 3 + [command(KNOB_XYZ, theta=0.0)]
             + [command((0.45, 0.02, 0.15))] * 4 + [command(h0)] * 2 + [command(h0, closed=True)] * 2
             + [command(h1, closed=True)] * 2 + [command(h1)] + [command((0.4, -0.2, 0.1))] * 5)
    seen: dict[str, set[bool]] = {name: set() for name in info["interactions"]}
    for cmd in route:
        before = env.true_state
        _, _, _, _, info = env.step(cmd)
        assert info["interactions"] == interaction_rules(before)
        for name, active in info["interactions"].items():
            seen[name].add(active)
    # every edge switches but hand->food (the food stays in the oven; its grasp has its own test)
    assert {name for name, values in seen.items() if values != {True, False}} == {"hand/food"}, seen


def switches(steps: list, edge: str) -> tuple[int, int]:
    v = [s.interactions[edge] for s in steps]
    return (sum(not a and b for a, b in pairwise(v)), sum(a and not b for a, b in pairwise(v)))


@pytest.mark.parametrize("kind", [d.kind for d in Microwave.demonstrations])
def test_demonstrators_complete_and_show_their_interaction(kind: str) -> None:
    env = Microwave()
    demo = {d.kind: d for d in Microwave.demonstrations}[kind]
    assert demo.source == "robot" and demo.log_command and demo.steps <= 150
    own = {"carry_food": ["hand/food"], "put_food_in": ["hand/food", "knob/food"],
           "take_food_out": ["hand/food", "button/food", "knob/food"], "open_door": ["hand/door", "door/food"],
           "close_door": ["hand/door", "door/food"], "press_start": ["hand/button", "button/food"],
           "turn_knob": ["hand/knob", "knob/food"]}[kind]
    for i in range(3):
        steps = list(demo.run(env, np.random.default_rng([7, i]), demo.steps))
        assert steps[-1].command is None and len(steps) < demo.steps, "the demonstration ran out of steps"
        assert [s.time_s for s in steps] == [float(k) for k in range(len(steps))]
        first, last, s = steps[0].obs, steps[-1].obs, env.true_state
        assert not last["hand"]["closed"]
        for edge in own:
            assert min(switches(steps, edge)) >= 1, (edge, i)
        if kind == "carry_food":
            assert min(switches(steps, "hand/food")) >= 3 and s.food[2] == pytest.approx(FOOD_REST_Z, abs=0.011)
        elif kind == "put_food_in":
            assert steps[-1].interactions["knob/food"] and s.food[2] == pytest.approx(CAVITY_REST_Z, abs=0.011)
        elif kind == "take_food_out":
            assert not steps[-1].interactions["knob/food"] and s.food[2] == pytest.approx(FOOD_REST_Z, abs=0.011)
        elif kind == "open_door":
            assert s.door > 1.3 and min(switches(steps, "door/food")) >= 2
        elif kind == "close_door":
            assert s.door <= 0.05 and steps[-1].interactions["door/food"]
        elif kind == "press_start":
            assert switches(steps, "button/food") == (3, 3) and last["food"]["temp"] > first["food"]["temp"] + 0.3
        elif kind == "turn_knob":
            assert any(st.obs["knob"]["level"] == 0 for st in steps) and last["knob"]["level"] > 0


def test_sample_recording_turns_every_edge_on_and_off_often() -> None:
    """`ichain record microwave --episodes 2 --seed 1` (the sample logs): every edge turns on and off at
    least 7 times over the 14 logs, for its classifiers to learn from, in under 1200 steps."""
    env = Microwave()
    edges = load_pipeline("microwave").labelled_edges
    on, off = dict.fromkeys(edges, 0), dict.fromkeys(edges, 0)
    total = 0
    for k, demo in enumerate(Microwave.demonstrations):
        for i in range(2):
            steps = list(demo.run(env, np.random.default_rng([1, k, i]), demo.steps))   # as `record` seeds them
            total += len(steps)
            for edge in edges:
                up, down = switches(steps, edge)
                on[edge] += up
                off[edge] += down
    assert min(on.values()) >= 7 and min(off.values()) >= 9, (on, off)
    assert total < 1200


# -- the heat_food task, solved with ground truth -------------------------------------------------
def goto(env: Microwave, target: Vec3, theta: float = 0.0, closed: bool = False, tol: float = 0.003) -> int:
    """Command `target` until the true hand is within `tol` of it (and the wrist at `theta`); steps taken."""
    for n in range(1, 40):
        env.step(command(target, theta, closed))
        s = env.true_state
        if float(np.linalg.norm(s.hand - np.array(target))) <= tol and abs(s.hand_theta - theta) <= 0.02:
            return n
    raise AssertionError(f"the hand did not reach {target}")


def swing_door(env: Microwave, start: float, end: float) -> int:
    n = goto(env, (0.44, 0.02, HANDLE_Z) if start == 0.0 else (0.30, 0.32, HANDLE_Z))
    n += goto(env, tuple(handle_xyz(start))) + goto(env, tuple(handle_xyz(start)), closed=True)
    for a in np.linspace(start, end, 9)[1:]:
        n += goto(env, tuple(handle_xyz(float(a))), closed=True)
    n += goto(env, tuple(handle_xyz(end)))
    return n + goto(env, (0.44, 0.02, HANDLE_Z) if end == 0.0 else (0.30, 0.32, HANDLE_Z))


def press(env: Microwave) -> int:
    return (goto(env, (BUTTON_FACE_X - 0.05, *BUTTON_YZ)) + goto(env, (BUTTON_PRESSED_X, *BUTTON_YZ))
            + goto(env, (BUTTON_PRESSED_X, *BUTTON_YZ)) + goto(env, (BUTTON_FACE_X - 0.05, *BUTTON_YZ)))


def test_heat_food_is_solvable_well_within_its_step_budget() -> None:
    spec = load_pipeline("microwave")
    task = spec.tasks["heat_food"]
    env = Microwave()
    obs, _ = env.reset(seed=11, options={"state": task.initial})
    start = np.array([obs["food"][v] for v in "xyz"])
    n = swing_door(env, 0.0, 1.5)
    food = tuple(env.true_state.food)
    n += goto(env, (food[0], food[1], 0.15)) + goto(env, food) + goto(env, food, closed=True)
    for p in [(food[0], food[1], 0.12), (0.44, 0.12, 0.12), (0.66, 0.12, 0.12), INSIDE]:
        n += goto(env, p, closed=True)
    n += goto(env, INSIDE) + goto(env, (0.44, 0.12, 0.12))
    assert env.true_state.food == pytest.approx(np.array(INSIDE), abs=0.003)
    n += swing_door(env, 1.5, 0.0)
    n += goto(env, (0.45, *KNOB_XYZ[1:])) + goto(env, KNOB_XYZ) + goto(env, KNOB_XYZ, closed=True)
    n += goto(env, KNOB_XYZ, theta=1.5, closed=True) + goto(env, KNOB_XYZ, theta=1.5)
    assert env.true_state.level == 5
    n += press(env)
    assert env.true_state.running
    while env.true_state.temp < 0.8:
        env.step(command((0.45, -0.1, 0.25)))
        n += 1
    n += press(env)
    assert not env.true_state.running
    n += swing_door(env, 0.0, 1.5)
    n += goto(env, (0.44, 0.12, INSIDE[2])) + goto(env, INSIDE) + goto(env, INSIDE, closed=True)
    for p in [(0.66, 0.12, 0.12), (0.44, 0.12, 0.12), (start[0], start[1], 0.12), tuple(start)]:
        n += goto(env, p, closed=True)
    n += goto(env, tuple(start)) + goto(env, (start[0], start[1], 0.25))
    n += swing_door(env, 1.5, 0.0)
    obs = env._observe()
    for cond in spec.conditions("heat_food"):
        value = obs[cond.object][cond.variable]
        assert {"<=": value <= cond.value, ">=": value >= cond.value, "==": value == cond.value}[cond.op], cond
    final = np.array([obs["food"][v] for v in "xyz"])
    assert np.abs(final - start).max() <= task.tolerance
    assert n < 300 < task.max_steps


# -- learning from the sample logs ----------------------------------------------------------------
@pytest.mark.slow
def test_learned_classifiers_score_on_logs_recorded_with_another_seed(tmp_path: Path) -> None:
    """`ichain learn microwave` on the sample logs, scored by `ichain evaluate` on logs of seed 2."""
    runner = CliRunner()
    held = tmp_path / "held"
    assert runner.invoke(app, ["record", "microwave", "--episodes", "2", "--seed", "2", "--out", str(held)]).exit_code == 0
    learned = runner.invoke(app, ["learn", "microwave", "--store", str(tmp_path / "store"), "--json"])
    assert learned.exit_code == 0, learned.output
    assert json.loads(learned.stdout)["logs"] == 14
    result = runner.invoke(app, ["evaluate", "microwave", str(held), "--store", str(tmp_path / "store"), "--json"])
    assert result.exit_code == 0, result.output
    scores = {f"{e['from']}/{e['to']} {role}": e[role]["balanced_accuracy"]
              for e in json.loads(result.stdout)["edges"] for role in ("activation", "deactivation")
              if e.get(role) and "balanced_accuracy" in e[role]}
    assert len(scores) == 14
    assert min(scores.values()) >= 0.95, scores
