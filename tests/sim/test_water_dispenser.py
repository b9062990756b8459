"""Known-answer tests of the water dispenser simulator, one per rule of the paper's Sect. 5.2."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from ichain_cli.sim.protocol import check_simulator
from ichain_cli.sim.water_dispenser import (ABOVE_TANK_MIN_Z, ABOVE_TANK_RADIUS, BUTTON_HAND_Z, BUTTON_RADIUS, CUP_REST_Z,
                                            CUP_START, DISPENSE_XY, POWER_XY, SPOUT_MAX_Z, SPOUT_RADIUS, TANK_XY,
                                            WaterDispenser, depression_at, interaction_rules, to_camera, to_robot)
from ichain_cli.spec import load_pipeline

Obs = dict[str, dict[str, Any]]


def cup_at(p_robot: tuple[float, float, float], **values: float) -> dict[str, float]:
    """A cup reset override at a robot-frame position (the cup's pose variables are camera-frame)."""
    cam = to_camera(p_robot)
    return {"x": float(cam[0]), "y": float(cam[1]), "z": float(cam[2]), **values}


def hand_at(p: tuple[float, float, float], theta: float = 0.0, closed: bool = False) -> dict[str, Any]:
    return {"x": p[0], "y": p[1], "z": p[2], "theta": theta, "closed": closed}


def command(p: tuple[float, float, float], theta: float = 0.0, closed: bool = False) -> dict[str, Any]:
    return {"x": p[0], "y": p[1], "z": p[2], "theta": theta, "closed": closed}


def run(env: WaterDispenser, cmd: dict[str, Any], n: int) -> list[tuple[Obs, dict[str, Any]]]:
    """Issue the same command `n` times; the (observation, info) after each step."""
    out = []
    for _ in range(n):
        obs, _, _, _, info = env.step(cmd)
        out.append((obs, info))
    return out


@pytest.fixture
def exact() -> WaterDispenser:
    """A noise-free world, for exact known answers."""
    return WaterDispenser(noise_scale=0.0)


def press_button(env: WaterDispenser, button_xy: tuple[float, float], n: int, **state: dict[str, Any]) -> list:
    """Reset with the hand holding a button at depression 6, then keep holding it for `n` steps."""
    which = "power_button" if button_xy == POWER_XY else "dispense_button"
    p = (button_xy[0], button_xy[1], 0.176)
    env.reset(seed=0, options={"state": {"hand": hand_at(p), which: {"depression": 6}, **state}})
    return run(env, command(p), n)


def test_check_simulator_passes() -> None:
    check_simulator(WaterDispenser(), load_pipeline("water_dispenser"), steps=30)


def test_same_seed_same_observations() -> None:
    rng = np.random.default_rng(5)
    commands = [command((float(rng.uniform(0.3, 0.7)), float(rng.uniform(-0.3, 0.3)), float(rng.uniform(0.05, 0.5))),
                        float(rng.uniform(0, 2)), bool(rng.integers(2))) for _ in range(40)]
    traces = []
    for seed in (3, 3, 4):
        env = WaterDispenser()
        obs, _ = env.reset(seed=seed)
        traces.append([obs] + [env.step(c)[0] for c in commands])
    assert traces[0] == traces[1]
    assert traces[0] != traces[2]


def test_dispensing_16_s_empties_a_full_tank_and_without_a_cup_the_water_is_lost(exact: WaterDispenser) -> None:
    steps = press_button(exact, DISPENSE_XY, 17, tank={"water": 1.0, "temp": 0.3})
    water = [obs["tank"]["water"] for obs, _ in steps]
    assert water[14] == pytest.approx(1 / 16)
    assert water[15] == 0.0 and water[16] == 0.0
    assert all(obs["tank"]["dwater"] == pytest.approx(-1 / 16) for obs, _ in steps[:16])
    assert all(info["interactions"]["dispense_button/tank"] for _, info in steps)
    # The cup stands at its start, not under the spout: nothing reaches it.
    assert not any(info["interactions"]["tank/cup"] for _, info in steps)
    assert all(obs["cup"]["water"] == 1.0 for obs, _ in steps)


def test_dispensing_beside_the_spout_loses_the_water(exact: WaterDispenser) -> None:
    beside = (TANK_XY[0] - 0.05, TANK_XY[1], CUP_REST_Z)
    steps = press_button(exact, DISPENSE_XY, 8, cup=cup_at(beside, water=0.2), tank={"water": 0.5, "temp": 0.9})
    obs = steps[-1][0]
    assert obs["tank"]["water"] == pytest.approx(0.0)
    assert obs["cup"]["water"] == pytest.approx(0.2)
    assert not any(info["interactions"]["tank/cup"] for _, info in steps)


def test_dispensing_into_a_cup_under_the_spout_moves_and_mixes_water(exact: WaterDispenser) -> None:
    under = (TANK_XY[0] + 0.01, TANK_XY[1] - 0.01, CUP_REST_Z)
    steps = press_button(exact, DISPENSE_XY, 10, cup=cup_at(under, water=0.25, temp=0.0),
                         tank={"water": 0.5, "temp": 0.8})
    obs = steps[-1][0]
    assert obs["tank"]["water"] == pytest.approx(0.0)
    assert obs["cup"]["water"] == pytest.approx(0.75)
    assert obs["cup"]["temp"] == pytest.approx(0.5 * 0.8 / 0.75)
    assert all(info["interactions"]["tank/cup"] for _, info in steps)
    # Dispensing is the one interaction where the two water changes are opposite (paper Sect. 5.2).
    assert steps[0][0]["cup"]["dwater"] == pytest.approx(-steps[0][0]["tank"]["dwater"]) == pytest.approx(1 / 16)


def test_cup_overflow_is_lost(exact: WaterDispenser) -> None:
    under = (TANK_XY[0], TANK_XY[1], CUP_REST_Z)
    steps = press_button(exact, DISPENSE_XY, 16, cup=cup_at(under, water=0.9, temp=0.0),
                         tank={"water": 1.0, "temp": 1.0})
    assert steps[-1][0]["cup"]["water"] == pytest.approx(1.0)
    assert steps[-1][0]["tank"]["water"] == pytest.approx(0.0)


def test_heating_80_s_boils_the_tank_and_40_s_half(exact: WaterDispenser) -> None:
    steps = press_button(exact, POWER_XY, 100, tank={"water": 0.6, "temp": 0.0})
    temp = [obs["tank"]["temp"] for obs, _ in steps]
    assert temp[39] == pytest.approx(0.5)
    assert temp[78] < 1.0
    assert temp[79] == pytest.approx(1.0)
    assert temp[99] == pytest.approx(1.0) and max(temp) <= 1.0
    assert all(info["interactions"]["power_button/tank"] for _, info in steps)
    assert all(obs["tank"]["water"] == 0.6 for obs, _ in steps)


def test_button_depression_follows_hand_height_and_only_more_than_3_triggers(exact: WaterDispenser) -> None:
    for z, expected in [(0.23, 0), (0.20, 0), (0.192, 2), (0.188, 3), (0.184, 4), (0.180, 5), (0.176, 6), (0.17, 6)]:
        p = (POWER_XY[0], POWER_XY[1], z)
        exact.reset(seed=0, options={"state": {"hand": hand_at(p), "tank": {"water": 0.5}}})
        steps = run(exact, command(p), 3)
        assert depression_at(z) == expected
        assert [obs["power_button"]["depression"] for obs, _ in steps] == [expected] * 3
        assert all(info["interactions"]["hand/power_button"] for _, info in steps)
        heated = steps[-1][0]["tank"]["temp"]
        # Depression at t drives heating for t -> t+1: the first step still saw depression 0.
        assert heated == pytest.approx(2 / 80 if expected > 3 else 0.0)
        assert [info["interactions"]["power_button/tank"] for _, info in steps] == [False] + [expected > 3] * 2
    # Below the pressing band, or beside the button, the hand is not on it and the button stays up.
    for p in [(POWER_XY[0], POWER_XY[1], 0.16), (POWER_XY[0] + 0.03, POWER_XY[1], 0.18)]:
        exact.reset(seed=0, options={"state": {"hand": hand_at(p)}})
        steps = run(exact, command(p), 2)
        assert [obs["power_button"]["depression"] for obs, _ in steps] == [0, 0]
        assert not any(info["interactions"]["hand/power_button"] for _, info in steps)
    # Let go, the button springs back.
    steps = press_button(exact, DISPENSE_XY, 1)
    assert steps[-1][0]["dispense_button"]["depression"] == 6
    steps = run(exact, command((DISPENSE_XY[0], DISPENSE_XY[1], 0.30)), 3)
    assert [obs["dispense_button"]["depression"] for obs, _ in steps] == [0, 0, 0]


def test_cup_is_grasped_only_inside_the_closed_hand_follows_it_and_is_released_when_it_opens(exact: WaterDispenser) -> None:
    # A closed hand 5 cm away from the cup does not hold it.
    near = (CUP_START[0] + 0.05, CUP_START[1], CUP_START[2])
    exact.reset(seed=0, options={"state": {"hand": hand_at(near, closed=True)}})
    steps = run(exact, command((near[0], near[1], 0.3), closed=True), 5)
    assert not any(info["interactions"]["hand/cup"] for _, info in steps)
    assert exact.true_state.cup == pytest.approx(np.array(CUP_START))

    # An open hand around the cup: close, wait a step, lift.
    obs, info = exact.reset(seed=0, options={"state": {"hand": hand_at(CUP_START)}})
    assert not info["interactions"]["hand/cup"]
    (obs, info), = run(exact, command(CUP_START, closed=True), 1)
    assert obs["hand"]["closed"] and not info["interactions"]["hand/cup"]  # it was still open at t
    run(exact, command(CUP_START, closed=True), 1)
    carried = run(exact, command((0.5, 0.0, 0.3), theta=0.5, closed=True), 8)
    for obs, info in carried:
        assert info["interactions"]["hand/cup"]
        hand = np.array([obs["hand"]["x"], obs["hand"]["y"], obs["hand"]["z"]])
        assert to_robot([obs["cup"]["x"], obs["cup"]["y"], obs["cup"]["z"]]) == pytest.approx(hand)
        assert obs["cup"]["theta"] == pytest.approx(obs["hand"]["theta"])
    assert exact.true_state.cup == pytest.approx(np.array([0.5, 0.0, 0.3]))
    assert exact.true_state.cup_theta == pytest.approx(0.5)
    assert obs["cup"]["water"] == 1.0  # 0.5 rad is below the pouring tilt

    # Open: the cup was held at t, so it still takes the hand's pose at t+1; then, free, it falls upright.
    (obs, info), = run(exact, command((0.5, 0.0, 0.3), closed=False), 1)
    assert info["interactions"]["hand/cup"] and not obs["hand"]["closed"]
    (obs, info), = run(exact, command((0.5, 0.0, 0.4), closed=False), 1)
    assert not info["interactions"]["hand/cup"]
    assert exact.true_state.cup == pytest.approx(np.array([0.5, 0.0, CUP_REST_Z]))
    assert exact.true_state.cup_theta == 0.0 and obs["cup"]["water"] == 1.0


def test_cup_pose_is_reported_in_the_camera_frame() -> None:
    assert to_camera((0.5, 0.0, -0.1)) == pytest.approx(np.zeros(3))
    assert to_camera((0.6, 0.0, -0.1)) == pytest.approx([0.1 * math.cos(0.4), 0.1 * math.sin(0.4), 0.0])
    p = np.array([[0.3, -0.2, 0.05], [0.7, 0.35, 0.55]])
    assert to_robot(to_camera(p)) == pytest.approx(p)
    env = WaterDispenser()
    obs, _ = env.reset(seed=1)
    for _ in range(10):
        cam = [obs["cup"]["x"], obs["cup"]["y"], obs["cup"]["z"]]
        assert to_robot(cam) == pytest.approx(env.true_state.cup, abs=0.01)
        assert not np.allclose(cam, env.true_state.cup, atol=0.05)  # the frames really differ
        obs = env.step(command((0.4, 0.0, 0.3)))[0]
    assert to_robot([obs["cup"]["x"], obs["cup"]["y"], obs["cup"]["z"]]) == pytest.approx(CUP_START, abs=0.01)


def tilt_held_cup(env: WaterDispenser, p: tuple[float, float, float], n: int, **state: dict[str, Any]) -> list:
    """Reset with the closed hand holding the cup at `p`, then tilt it to 1.6 rad and hold for `n` steps."""
    env.reset(seed=0, options={"state": {"hand": hand_at(p, closed=True), **state}})
    return run(env, command(p, theta=1.6, closed=True), n)


def test_pouring_above_the_tank_mixes_temperatures_by_volume(exact: WaterDispenser) -> None:
    above = (TANK_XY[0], TANK_XY[1], 0.50)
    steps = tilt_held_cup(exact, above, 10, cup=cup_at(above, water=0.5, temp=0.0),
                          tank={"water": 0.5, "temp": 1.0})
    obs = steps[-1][0]
    assert obs["cup"]["water"] == pytest.approx(0.0)
    assert obs["tank"]["water"] == pytest.approx(1.0)
    assert obs["tank"]["temp"] == pytest.approx(0.5)
    assert obs["cup"]["temp"] == 0.0  # pouring leaves the cup's temperature alone
    assert all(info["interactions"]["cup/tank"] and info["interactions"]["hand/cup"] for _, info in steps)
    # Water leaves at 0.25 * clip((tilt - 0.8) / 0.7, 0, 1) per second; tilt grows 0.3 rad per step.
    poured = [-o["cup"]["dwater"] for o, _ in steps[:5]]
    assert poured == pytest.approx([0.0, 0.0, 0.25 / 7, 0.25 * 4 / 7, 0.25])
    assert [o["tank"]["dwater"] for o, _ in steps[:5]] == pytest.approx(poured)


def test_tilting_elsewhere_spills_the_water(exact: WaterDispenser) -> None:
    elsewhere = (0.40, -0.20, 0.30)
    steps = tilt_held_cup(exact, elsewhere, 10, cup=cup_at(elsewhere, water=0.8, temp=0.2),
                          tank={"water": 0.3, "temp": 0.7})
    obs = steps[-1][0]
    assert obs["cup"]["water"] == pytest.approx(0.0)
    assert obs["tank"]["water"] == 0.3 and obs["tank"]["temp"] == 0.7
    assert all(o["tank"]["dwater"] == 0.0 for o, _ in steps)
    assert not any(info["interactions"]["cup/tank"] for _, info in steps)


def test_dwater_is_the_change_since_the_last_step() -> None:
    env = WaterDispenser()
    above = (TANK_XY[0], TANK_XY[1], 0.50)
    obs, _ = env.reset(seed=2, options={"state": {"hand": hand_at(above, closed=True),
                                                  "cup": cup_at(above, water=0.9), "tank": {"water": 0.05}}})
    assert obs["cup"]["dwater"] == 0.0 and obs["tank"]["dwater"] == 0.0
    previous = obs
    for obs, _ in run(env, command(above, theta=1.7, closed=True), 8):
        for obj in ("cup", "tank"):
            assert obs[obj]["dwater"] == pytest.approx(obs[obj]["water"] - previous[obj]["water"])
        previous = obs
    assert previous["cup"]["water"] == 0.0 and previous["tank"]["water"] == pytest.approx(0.95)


def test_labels_are_the_rules_on_the_state_before_the_step() -> None:
    """info after step t -> t+1 is the status the configuration at t gave; at reset, that of the reset state."""
    env = WaterDispenser()
    under = (TANK_XY[0], TANK_XY[1], CUP_REST_Z)
    _, info = env.reset(seed=4, options={"state": {"hand": hand_at(under, closed=True), "cup": cup_at(under)}})
    assert info["interactions"] == interaction_rules(env.true_state)
    assert info["interactions"]["hand/cup"] and info["interactions"]["tank/cup"]
    seen = {name: set() for name in info["interactions"]}
    route = ([command(under, closed=True)] * 2 + [command((0.55, 0.15, 0.5), closed=True)] * 10
             + [command((0.55, 0.15, 0.5), theta=1.6, closed=True)] * 6 + [command((0.55, 0.15, 0.5))] * 2
             + [command((0.65, 0.02, 0.3))] * 6 + [command((0.65, 0.02, 0.176))] * 5
             + [command((0.65, 0.28, 0.3))] * 6 + [command((0.65, 0.28, 0.176))] * 5)
    for cmd in route:
        before = env.true_state
        _, _, _, _, info = env.step(cmd)
        assert info["interactions"] == interaction_rules(before)
        for name, active in info["interactions"].items():
            seen[name].add(active)
    assert all(values == {True, False} for values in seen.values()), seen


def switches(steps: list, edge: str) -> tuple[list[int], list[int]]:
    """Where a demonstration's `edge` turns on and off: the indices k of the first state its rule holds
    in (on), or no longer holds in (off). Label k+1 is the rule on state k (labels drive the next step)."""
    v = [s.interactions[edge] for s in steps]
    return ([k for k in range(len(v) - 1) if not v[k] and v[k + 1]],
            [k for k in range(len(v) - 1) if v[k] and not v[k + 1]])


def surround(points: list, centre: tuple[float, float]) -> bool:
    """Whether the points lie all round `centre` (xy): no half-plane through it holds them all."""
    angles = sorted(math.atan2(p[1] - centre[1], p[0] - centre[0]) for p in points)
    gaps = [b - a for a, b in zip(angles, angles[1:])] + [2 * math.pi - angles[-1] + angles[0]] if angles else []
    return bool(gaps) and max(gaps) < math.pi


def hand_xyz(obs: Obs) -> np.ndarray:
    return np.array([obs["hand"][v] for v in "xyz"])


def cup_xyz(obs: Obs) -> np.ndarray:
    return to_robot([obs["cup"][v] for v in "xyz"])


@pytest.mark.parametrize("kind", ["carry_cup", "pour_into_tank", "place_under_spout", "hold_power_button",
                                  "press_dispense", "return_cup"])
def test_demonstrators_complete_and_show_their_interaction(kind: str) -> None:
    env = WaterDispenser()
    demo = {d.kind: d for d in WaterDispenser.demonstrations}[kind]
    assert demo.source == "robot" and demo.log_command and demo.objects is None
    assert demo.steps <= 150
    spout_exits = []
    for i in range(4):
        steps = list(demo.run(env, np.random.default_rng([7, i]), demo.steps))
        assert steps[-1].command is None
        assert sum(s.command is not None for s in steps) < demo.steps, "the demonstration ran out of steps"
        assert [s.time_s for s in steps] == [float(k) for k in range(len(steps))]

        def ever(edge: str) -> bool:
            return any(s.interactions[edge] for s in steps)

        def cycles(edge: str) -> int:
            """How many times the edge turned on and off again."""
            on, off = switches(steps, edge)
            return min(len(on), len(off))

        first, last = steps[0].obs, steps[-1].obs
        cup_start = to_robot([first["cup"][v] for v in "xyz"])
        cup_end = env.true_state.cup
        assert not last["hand"]["closed"]
        if kind == "carry_cup":
            assert ever("hand/cup") and math.dist(cup_start[:2], cup_end[:2]) > 0.05
            assert cup_end[2] == pytest.approx(CUP_REST_Z, abs=0.01)
            assert cycles("hand/cup") >= 2  # the grip is retaken on the way
        elif kind == "pour_into_tank":
            assert ever("hand/cup") and ever("cup/tank")
            assert any(s.obs["tank"]["dwater"] > 0 for s in steps)
            assert last["cup"]["water"] == 0.0 and last["tank"]["water"] > first["tank"]["water"]
            # poured in goes, moved aside between them, leaving above the tank a different way each time
            assert cycles("cup/tank") >= 4
            pouring = [k for k, s in enumerate(steps) if s.obs["cup"]["dwater"] < 0]
            assert sum(b > a + 1 for a, b in zip(pouring, pouring[1:])) >= 2
            exits = [cup_xyz(steps[k].obs) for k in switches(steps, "cup/tank")[1]]
            assert all(math.dist(p[:2], TANK_XY) > ABOVE_TANK_RADIUS + 0.01 for p in exits)  # clearly out
            assert surround(exits, TANK_XY)
            # and it waits beside the tank at pouring height without being above it (a near miss)
            assert any(not s.interactions["cup/tank"] and cup_xyz(s.obs)[2] > ABOVE_TANK_MIN_Z
                       and math.dist(cup_xyz(s.obs)[:2], TANK_XY) < 0.12 for s in steps)
        elif kind == "place_under_spout":
            assert ever("hand/cup") and steps[-1].interactions["tank/cup"] and not steps[0].interactions["tank/cup"]
            on, off = switches(steps, "tank/cup")
            assert len(on) >= 3 and len(off) == len(on) - 1  # set under the spout, then nudged into place
            spout_exits += [cup_xyz(steps[k].obs) for k in off]
        elif kind == "hold_power_button":
            assert ever("hand/power_button") and ever("power_button/tank")
            assert any(s.obs["tank"]["temp"] > first["tank"]["temp"] for s in steps)
            assert last["tank"]["temp"] >= first["tank"]["temp"] + 9 / 80
            check_button_work(steps, "power_button", POWER_XY)
        elif kind == "press_dispense":
            assert ever("hand/dispense_button") and ever("dispense_button/tank") and ever("tank/cup")
            assert last["tank"]["water"] == 0.0 and last["cup"]["water"] > first["cup"]["water"]
            assert steps[-1].interactions["tank/cup"]
            on, off = switches(steps, "tank/cup")
            assert on or off  # the cup is set under the spout, or nudged in place there
            check_button_work(steps, "dispense_button", DISPENSE_XY)
        elif kind == "return_cup":
            assert ever("hand/cup") and steps[0].interactions["tank/cup"] and not steps[-1].interactions["tank/cup"]
            assert cup_end == pytest.approx(np.array(CUP_START), abs=0.015)
            on, off = switches(steps, "tank/cup")
            assert len(off) >= 2 and len(on) == len(off) - 1  # nudged out and back, then taken out
            spout_exits += [cup_xyz(steps[k].obs) for k in off]
    if spout_exits:
        # the cup leaves the spout region both lifted off the tray and slid out along it, clearly out
        lifted = [p for p in spout_exits if p[2] > SPOUT_MAX_Z + 0.005]
        slid = [p for p in spout_exits if p[2] < SPOUT_MAX_Z and math.dist(p[:2], TANK_XY) > SPOUT_RADIUS + 0.005]
        assert lifted and slid and len(lifted) + len(slid) == len(spout_exits)


def check_button_work(steps: list, button: str, button_xy: tuple[float, float]) -> None:
    """A button demonstration presses it in 3..4 goes, comes onto it and leaves it several times and in
    varied ways (straight up, and sideways all round it), and passes beside it at pressing height."""
    edge = f"hand/{button}"
    on, off = switches(steps, edge)
    assert len(on) >= 5 and len(off) >= 5
    presses_on, presses_off = switches(steps, f"{button}/tank")
    assert 3 <= len(presses_on) <= 4 and len(presses_off) == len(presses_on)
    exits = [hand_xyz(steps[k].obs) for k in off]
    up = [p for p in exits if p[2] > BUTTON_HAND_Z[1] + 0.005]
    sideways = [p for p in exits if math.dist(p[:2], button_xy) > BUTTON_RADIUS + 0.01]
    assert up and len(up) + len(sideways) == len(exits)
    assert surround(sideways, button_xy)
    assert any(not s.interactions[edge] and BUTTON_HAND_Z[0] <= s.obs["hand"]["z"] <= BUTTON_HAND_Z[1]
               and BUTTON_RADIUS + 0.008 < math.dist(hand_xyz(s.obs)[:2], button_xy) < 0.05 for s in steps)


def test_sample_recording_turns_every_edge_on_and_off_often() -> None:
    """`ichain record water_dispenser --episodes 2 --seed 1` (the sample logs): every labelled edge turns
    on and off at least 6 times over the 12 logs, for its classifiers to learn from, in under 1200 steps."""
    env = WaterDispenser()
    edges = load_pipeline("water_dispenser").labelled_edges
    on = dict.fromkeys(edges, 0)
    off = dict.fromkeys(edges, 0)
    total = 0
    for k, demo in enumerate(WaterDispenser.demonstrations):
        for i in range(2):
            steps = list(demo.run(env, np.random.default_rng([1, k, i]), demo.steps))  # as `record` seeds them
            total += len(steps)
            for edge in edges:
                up, down = switches(steps, edge)
                on[edge] += len(up)
                off[edge] += len(down)
    assert min(on.values()) >= 6 and min(off.values()) >= 6, (on, off)
    assert total < 1200
