"""Discovering the interaction graph (learn/discover.py) on hand-built demonstrations with a known answer."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pandas as pd
import pytest

from ichain_cli.learn.discover import Settings, discover
from ichain_cli.logs.frames import Episode
from ichain_cli.spec import Pipeline, pipeline_from_dict

PERIOD = 1_000_000_000
Step = Callable[[dict[str, np.ndarray], dict[str, np.ndarray]], dict[str, np.ndarray]]


def _pipeline(dims: dict[str, int]) -> Pipeline:
    var = {"type": "float", "range": [-2, 2]}
    return pipeline_from_dict({"name": "toy", "rate_hz": 1, "robot": "hand",
                               "objects": {o: {"variables": {f"v{k}": var for k in range(d)}} for o, d in dims.items()},
                               "command": {"v0": var, "v1": var}})


def _episodes(dims: dict[str, int], step: Step, n: int = 10, steps: int = 60, seed: int = 0) -> list[Episode]:
    """Demonstrations of a babbling hand: `step(now, next)` gives the other objects' next states from the
    objects' states now and the hand's next one (in the order of `dims`), before noise."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        now = {o: rng.uniform(-0.8, 0.8, d) for o, d in dims.items()}
        rows = []
        target = now["hand"]
        for t in range(steps + 1):
            if t % 4 == 0:
                target = np.clip(now["hand"] + rng.normal(0, 0.6, 2), -1, 1)
            rows.append({**{f"{o}.v{k}": float(v[k]) for o, v in now.items() for k in range(len(v))},
                         "command.v0": float(target[0]), "command.v1": float(target[1])})
            nxt = {"hand": now["hand"] + 0.5 * (target - now["hand"])}
            nxt.update(step(now, nxt))
            now = {o: np.clip(v + rng.normal(0, 0.01, len(v)), -1.9, 1.9) for o, v in nxt.items()}
        frame = pd.DataFrame(rows, index=pd.Index(np.arange(steps + 1, dtype=np.int64) * PERIOD, name="time_ns"))
        out.append(Episode(None, "toy", "test", {}, frame, tuple(dims), (), True, PERIOD))
    return out


def _found(dims: dict[str, int], step: Step, **kw) -> tuple[dict[str, bool], dict[str, str]]:
    d = discover(_pipeline(dims), _episodes(dims, step, **kw), Settings(trees=20))
    return {e.name: bool(e.always_active) for e in d.edges}, {e.name: e.reason for e in d.rejected}


def test_a_chain_is_found_link_by_link_and_the_hand_does_not_drive_the_car_directly():
    # a stick that reads where the hand is (saturating), a car driven by the stick's reading
    dims = {"hand": 2, "stick": 2, "car": 2}

    def step(now, nxt):
        stick = np.tanh(1.5 * nxt["hand"])
        return {"stick": stick, "car": now["car"] * 0.9 + 0.2 * stick[::-1]}

    edges, rejected = _found(dims, step)
    assert edges == {"hand/stick": True, "stick/car": True}
    assert "explained by stick" in rejected["hand/car"]
    assert rejected["car/stick"]        # the car follows the stick; it does not drive it


def test_two_objects_the_hand_drives_are_not_each_others_cause():
    # a fork: both follow the hand, so each predicts the other (a spurious correlation) — but neither is a
    # function the other can stand in for the hand with: a is the hand's first axis squared
    dims = {"hand": 2, "a": 1, "b": 1}

    def step(now, nxt):
        return {"a": np.array([nxt["hand"][0] ** 2]), "b": now["b"] * 0.9 + 0.2 * nxt["hand"][[0]]}

    edges, rejected = _found(dims, step)
    assert edges == {"hand/a": True, "hand/b": True}
    assert rejected["a/b"] and rejected["b/a"]


def test_an_edge_that_acts_only_where_the_hand_holds_the_cup_switches():
    # the hand carries the cup while it is within 0.3 of it (a grasp); elsewhere the hand moves alone
    dims = {"hand": 2, "cup": 2}

    def step(now, nxt):
        held = np.linalg.norm(now["hand"] - now["cup"]) < 0.3
        return {"cup": now["cup"] + (nxt["hand"] - now["hand"]) if held else now["cup"]}

    d = discover(_pipeline(dims), _episodes(dims, step, n=12), Settings(trees=20))
    (edge,) = d.edges
    assert edge.name == "hand/cup" and edge.always_active is False
    assert 0 < edge.active_share < 0.75 and edge.support > 0


def test_objects_that_never_move_together_are_not_joined_and_nothing_is_asked_of_logs_without_them():
    dims = {"hand": 2, "a": 1, "b": 1}

    def step(now, nxt):
        return {"a": np.array([np.sin(2 * nxt["hand"][0])]), "b": now["b"] * 0.95}   # b: passive drift only

    edges, rejected = _found(dims, step)
    assert edges == {"hand/a": True}
    assert "explains at most" in rejected["hand/b"]


@pytest.mark.slow
def test_the_car_game_sample_logs_give_the_car_games_chain():
    from ichain_cli.learn.discover import every_pair
    from ichain_cli.logs.reader import expand_log_paths, iter_episodes
    from ichain_cli.spec import load_pipeline

    p = load_pipeline("car_game")
    episodes = list(iter_episodes(expand_log_paths([p.resolve(s) for s in p.sample_logs]), every_pair(p)))
    d = discover(p, episodes)
    assert {e.name: e.always_active for e in d.edges} == {"hand/joystick": True, "joystick/car": True}
    json = d.as_json()
    assert json["pipeline"] == "car_game" and {e["from"] for e in json["edges"]} == {"hand", "joystick"}
    assert all({"from", "to", "always_active", "score"} <= set(e) for e in json["edges"] + json["rejected"])


def _pruned(parents: dict[str, list[str]], explains: dict[str, dict[str, list[int]]],
            errors: dict[frozenset[str], list[float]]) -> tuple[dict[str, list[str]], dict[str, dict[str, list[int]]],
                                                                dict[tuple[str, str], str]]:
    """`_prune` on one target, "cup", whose held-out errors per parent set are `errors` (a table, not a fit)."""
    from ichain_cli.learn import discover as d
    objects = {o for ps in parents.values() for o in ps} | set(parents)
    n = 30
    t = d._Target("cup", np.zeros((n, 2)), np.zeros((n, 2)), np.zeros(n, dtype=int), np.zeros((1, 1)),
                  {o: np.zeros((n, 1)) for o in objects if o != "cup"}, {}, np.ones(2, dtype=bool))
    evidence = {(i, j): d.Evidence(i, j, 0.5, [], n) for j, ps in parents.items() for i in ps}
    d._prune({"cup": t}, parents, explains, evidence,
             lambda target, ps, rows_of: (np.array(errors[frozenset(ps)]), np.zeros((n, 2))), Settings())
    return parents, explains, {k: e.reason for k, e in evidence.items() if e.reason}


def _table(**rows: list[float]) -> dict[frozenset[str], list[float]]:
    return {frozenset(k.split("_")) - {"none"}: v for k, v in rows.items()}


def test_a_parent_that_drives_the_target_through_another_of_its_parents_goes_where_that_one_explains_as_well():
    # the button fills the cup through the tank; with the tank, the button adds 0.04 to the temperature (1)
    errors = _table(none=[0.9, 0.9], hand=[0.5, 0.9], tank=[0.8, 0.40], button=[0.9, 0.38], hand_tank=[0.3, 0.45],
                    hand_button=[0.5, 0.40], button_tank=[0.8, 0.36], button_hand_tank=[0.3, 0.37])
    parents, explains, reasons = _pruned({"cup": ["button", "hand", "tank"], "tank": ["button"], "button": ["hand"]},
                                         {"cup": {"hand": [0], "tank": [1], "button": [1]}}, errors)
    assert parents["cup"] == ["hand", "tank"] and explains["cup"] == {"hand": [0], "tank": [1]}
    assert "button reaches cup through them" in reasons["button", "cup"]


def test_a_parent_that_reaches_no_other_parent_stays_even_where_the_others_explain_as_well():
    # the door stops the heat, but the data say as much through the button: nothing carries the door's effect
    errors = _table(none=[0.9, 0.9], hand=[0.5, 0.9], door=[0.9, 0.40], button=[0.9, 0.38], door_hand=[0.5, 0.40],
                    button_hand=[0.5, 0.38], button_door=[0.9, 0.37], button_door_hand=[0.5, 0.37])
    parents, _, reasons = _pruned({"cup": ["button", "door", "hand"], "door": ["hand"], "button": ["hand"]},
                                  {"cup": {"hand": [0], "door": [1], "button": [1]}}, errors)
    assert parents["cup"] == ["button", "door", "hand"] and not reasons


def test_a_mediated_parent_that_explains_more_than_the_others_stays():
    errors = _table(none=[0.9, 0.9], hand=[0.5, 0.9], tank=[0.8, 0.60], button=[0.9, 0.38], hand_tank=[0.3, 0.6],
                    hand_button=[0.5, 0.40], button_tank=[0.8, 0.36], button_hand_tank=[0.3, 0.37])
    parents, _, _ = _pruned({"cup": ["button", "hand", "tank"], "tank": ["button"], "button": ["hand"]},
                            {"cup": {"hand": [0], "tank": [1], "button": [1]}}, errors)
    assert parents["cup"] == ["button", "hand", "tank"]      # without it the best is 0.6 against 0.36
