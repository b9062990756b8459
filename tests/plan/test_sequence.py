"""Task sequencing on interaction graphs: goals, the needs read off learned effects, and hot_water end to end."""

from __future__ import annotations

import random

import gymnasium as gym
import numpy as np
import pytest

from ichain_cli.execute import run_goal_task
from ichain_cli.learn.fit import learn
from ichain_cli.learn.segment import segment
from ichain_cli.logs.reader import expand_log_paths, iter_episodes, read_episode
from ichain_cli.plan.goals import Goal, NoPlanError, goal_from_condition, task_goals
from ichain_cli.plan.sequence import Sequencer
from ichain_cli.record import record_demonstrations
from ichain_cli.sim.microwave import DOOR_SHUT_RAD, Microwave
from ichain_cli.sim.registry import make_simulator
from ichain_cli.sim.water_dispenser import WaterDispenser
from ichain_cli.spec import load_pipeline, parse_condition
from ichain_cli.store.store import Store, save_store

pytestmark = pytest.mark.slow   # learns stores and runs tasks end to end


def learn_store(p, logs, root) -> Store:
    result = learn(p, segment(p, iter_episodes(logs, p)))
    return save_store(root, result.manifest, result.blobs)


def start(p, seed=0):
    env = make_simulator("water_dispenser")
    obs, info = env.reset(seed=seed, options={"state": p.tasks["hot_water"].reset_state(seed)})
    return env, obs, info


def test_goals_from_conditions_and_their_order(water):
    g = goal_from_condition(parse_condition("cup.temp >= 0.9"), water)
    assert g.holds({"cup": {"temp": 0.9}}) and not g.holds({"cup": {"temp": 0.89}}) and g.text() == "cup.temp >= 0.9"
    closed = goal_from_condition(parse_condition("hand.closed == false"), water)
    assert closed.holds({"hand": {"closed": False}}) and not closed.holds({"hand": {"closed": True}})
    _, obs, _ = start(water)
    goals = task_goals(water, water.tasks["hot_water"], obs)
    # conditions on objects first, then where things must end, then the robot's own state
    assert [g.text() for g in goals] == ["cup.temp >= 0.9", "cup.water >= 0.9", "cup back where it started (x, y, z)",
                                         "hand.closed == false"]
    back = goals[2]
    assert back.returns and back.values == tuple(obs["cup"][v] for v in "xyz") and back.tol == (0.01,) * 3


def test_the_reset_draws_what_the_task_randomises(water):
    task = water.tasks["hot_water"]
    a, b = task.reset_state(1), task.reset_state(2)
    assert a == task.reset_state(1) and a != b
    for state in (a, b):
        assert -0.08 <= state["cup"]["x"] <= 0.04 and 0.9 <= state["cup"]["water"] <= 1.0
        assert state["tank"] == {"water": 0.0, "temp": 0.0}


def test_what_each_learned_effect_needs_is_read_off_the_data(water, water_store):
    """The physics of Sect. 5.2 as the demonstrations show it: dispensing makes the cup hot only from a hot
    tank that is dispensing (its flow driven, its heat lasting); heating was only seen with water in the
    tank; pouring is the cup's water flowing out, driven by the hand's tilt."""
    _, obs, _ = start(water)
    seq = Sequencer(water, water_store.manifest, water_store.model, water_store.support, [])

    def find(edge, var, direction):
        return next((e for e in seq.models.effects(edge.split("/")[1], var, direction) if e.name == edge), None)

    def needs(edge, var, direction):
        eff = find(edge, var, direction)
        assert eff is not None, (edge, var)
        return ({(g.obj, g.vars[0], g.op): (g.values[0], lasts) for g, lasts in seq.models.predecessor_goals(eff, obs)},
                {(g.obj, g.vars[0], g.op): g.values[0] for g in seq.models.successor_goals(eff, obs, (var,))})

    pred, succ = needs("tank/cup", "temp", +1.0)
    assert pred[("tank", "temp", ">=")][1] and pred[("tank", "temp", ">=")][0] >= 0.9   # lasting: heat stays
    assert not pred[("tank", "dwater", "<=")][1] and pred[("tank", "dwater", "<=")][0] < 0  # driven: the flow
    assert succ[("cup", "water", "<=")] < 0.1  # the effect was seen into an empty cup
    _, succ = needs("power_button/tank", "temp", +1.0)
    assert succ[("tank", "water", ">=")] > 0.8
    pred, _ = needs("cup/tank", "water", +1.0)
    assert list(pred) == [("cup", "dwater", "<=")] and not pred[("cup", "dwater", "<=")][1]
    pred, _ = needs("hand/cup", "dwater", -1.0)
    # tilted past 0.8 rad, holding it (the hand is open at the start)
    assert set(pred) == {("hand", "theta", ">="), ("hand", "closed", "near")} and pred[("hand", "theta", ">=")][0] > 0.8
    assert find("dispense_button/tank", "temp", +1.0) is None  # dispensing never heats
    assert seq.models.movable("cup") == ["x", "y", "z", "theta", "dwater"]  # not water: that only pours out


def test_the_outline_assembles_the_unordered_skills(water, water_store):
    _, obs, info = start(water)
    seq = Sequencer(water, water_store.manifest, water_store.model, water_store.support,
                    task_goals(water, water.tasks["hot_water"], obs))
    steps = [leaf.why for leaf in seq.outline(obs, info["interactions"])]
    order = [next(k for k, why in enumerate(steps) if s in why) for s in ("switch on hand/cup", "switch on cup/tank", "lower cup.dwater by hand/cup",
                                      "switch on power_button/tank", "switch on tank/cup",
                                      "switch on dispense_button/tank")]
    assert order == sorted(order)  # grasp, over the tank, pour, heat, under the spout, dispense


@pytest.mark.parametrize("seed", range(20))
def test_hot_water_from_ten_unordered_demonstrations(water, water_store, seed):
    """Issue #6's bar, judged from the recorded run: temp >= 0.9, at least 90 % of the water, the cup back
    within 2 cm of its start, hand open, in at most 1000 steps — from random cup positions and amounts."""
    env, _, _ = start(water, seed)
    result = run_goal_task(env, water, "hot_water", water_store.manifest, water_store.model, water_store.support,
                           seed=seed)
    first, last = result.steps[0].obs, result.steps[-1].obs
    assert result.metrics["success"] and len(result.steps) - 1 <= 1000
    assert last["cup"]["temp"] >= 0.9 and last["cup"]["water"] >= 0.9 * first["cup"]["water"]
    assert np.linalg.norm([last["cup"][v] - first["cup"][v] for v in "xyz"]) <= 0.02
    assert not last["hand"]["closed"]
    used = {step for ph in result.metrics["phases"] for step in ph["why"]}
    assert "switch on power_button/tank" in used and "switch on dispense_button/tank" in used


class Mishaps(gym.Wrapper):
    """Failures injected into the dispenser: the cup slips from the hand once on its way up to the tank,
    and the dispense button is let go once, early, two steps into dispensing."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.slipped = self.released = False
        self.dispensing = 0

    def reset(self, **kwargs):
        self.slipped = self.released = False
        self.dispensing = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        state = self.env.unwrapped.true_state
        action = dict(action)
        if not self.slipped and state.hand_closed and state.cup[2] > 0.3 and state.cup_water > 0.5:
            action["closed"], self.slipped = False, True           # the cup slips and falls
        if state.dispense > 3:
            self.dispensing += 1
            if self.dispensing == 3 and not self.released:
                action["z"], self.released = state.hand[2] + 0.05, True  # the button is let go early
        return self.env.step(action)


def test_failures_are_noticed_and_put_right(water, water_store):
    """The regression re-derived each step puts a slipped cup and a button let go early right, on the
    interaction status estimated from what is observed (the grasps and presses counted below are the
    estimate's: what the robot itself saw happen)."""
    env = Mishaps(make_simulator("water_dispenser"))
    result = run_goal_task(env, water, "hot_water", water_store.manifest, water_store.model, water_store.support,
                           seed=3)
    assert env.slipped and env.released
    assert result.metrics["success"], result.metrics["goals"]
    grasps = sum(1 for a, b in zip(result.steps, result.steps[1:])
                 if b.interactions["hand/cup"] and not a.interactions["hand/cup"])
    presses = sum(1 for a, b in zip(result.steps, result.steps[1:])
                  if b.interactions["dispense_button/tank"] and not a.interactions["dispense_button/tank"])
    # the cup taken again after the slip (without mishaps seed 3 takes two grasps: for the pour, where the
    # cup let go above the tank drops under the spout, and to bring it back); the button pressed again
    assert grasps >= 3 and presses >= 2


def test_dispensing_at_work_goes_on_from_a_tank_unlike_any_demonstrated(water, water_store):
    """Every demonstration dispensed from a tank at temperature 1.0. Hot water running into the cup from
    a tank at 0.9 goes on: the drive holds, and the state the demonstrations dispensed in is not asked of
    an effect at work (asked, the robot left the button to heat a tank it cannot refill)."""
    path = expand_log_paths([water.resolve(water.sample_logs[0])])
    frame = read_episode(next(f for f in path if f.name == "press_dispense-001.mcap"), water).frame
    t = int(np.flatnonzero(frame["dispense_button/tank"].to_numpy(bool) & (frame["tank.water"] < 0.5))[0])

    def state(k: int) -> dict[str, dict[str, float]]:
        obs = {o: {v: float(frame[f"{o}.{v}"].iloc[k]) for v in water.objects[o].variables} for o in water.objects}
        obs["tank"]["temp"] = obs["cup"]["temp"] = 0.9
        return obs

    seq = Sequencer(water, water_store.manifest, water_store.model, water_store.support,
                    [goal_from_condition(parse_condition("cup.water >= 0.9"), water)])
    seq.monitor.previous = state(t - 1)
    obs = state(t)
    assert obs["cup"]["water"] > seq.monitor.previous["cup"]["water"] and obs["cup"]["water"] < 0.9
    leaf = seq.decide(obs, {e: bool(frame[e].iloc[t]) for e in water.labelled_edges})
    assert leaf.why[-2:] == ["lower tank.dwater by dispense_button/tank", "wait"], leaf.why
    hand = np.array([obs["hand"][v] for v in water.objects["hand"].variables])
    assert np.allclose(leaf.target, hand), (leaf.target, hand)   # held where it is, on the button


def test_leaving_out_a_skill_the_task_needs_is_no_plan(water, tmp_path):
    logs = [f for f in expand_log_paths([water.resolve(water.sample_logs[0])]) if "press_dispense" not in f.name]
    st = learn_store(water, logs, tmp_path / "store")
    _, obs, info = start(water)
    seq = Sequencer(water, st.manifest, st.model, st.support, task_goals(water, water.tasks["hot_water"], obs))
    with pytest.raises(NoPlanError, match="no plan: nothing learned can raise cup.temp") as err:
        seq.outline(obs, info["interactions"])
    assert err.value.exit_code == 1


def test_the_order_of_the_demonstrations_does_not_matter(water, water_store, tmp_path):
    logs = list(expand_log_paths([water.resolve(water.sample_logs[0])]))
    random.Random(4).shuffle(logs)
    shuffled = learn_store(water, logs, tmp_path / "shuffled")
    _, obs, info = start(water)
    outlines = []
    for st in (water_store, shuffled):
        seq = Sequencer(water, st.manifest, st.model, st.support, task_goals(water, water.tasks["hot_water"], obs))
        outlines.append([(leaf.why, leaf.target.round(9).tolist()) for leaf in seq.outline(obs, info["interactions"])])
    assert outlines[0] == outlines[1] and len(outlines[0]) > 5


def test_a_goal_that_cannot_be_stated_as_a_bound_is_refused(water):
    with pytest.raises(Exception, match="cannot be planned for"):
        goal_from_condition(parse_condition("cup.temp != 0.5"), water)
    assert Goal("cup", ("x", "y"), "near", (0.0, 0.0), (0.01, 0.01)).holds({"cup": {"x": 0.005, "y": -0.01}})


def test_plan_then_execute_a_goal_task_and_no_plan_is_exit_1(water, water_store, tmp_path):
    from typer.testing import CliRunner

    from ichain_cli.cli import app

    runner = CliRunner()
    plan = tmp_path / "hot.json"
    made = runner.invoke(app, ["plan", "water_dispenser", "--task", "hot_water", "--store", str(water_store.root),
                               "--out", str(plan), "--json"])
    assert made.exit_code == 0, made.output
    import json

    steps = json.loads(plan.read_text())["steps"]
    assert steps[0]["do"] == "switch on hand/cup" and steps[-1]["do"] == "wait"
    assert any("switch on dispense_button/tank" in s["why"] for s in steps)
    ran = runner.invoke(app, ["execute", "water_dispenser", "--plan", str(plan), "--store", str(water_store.root),
                              "--seed", "5", "--record", str(tmp_path / "run.mcap"), "--json"])
    assert ran.exit_code == 0, ran.output
    out = json.loads(ran.stdout)
    assert out["success"] and out["steps"] <= 1000 and (tmp_path / "run.mcap").is_file()
    logs = [f for f in expand_log_paths([water.resolve(water.sample_logs[0])]) if "press_dispense" not in f.name]
    st = learn_store(water, logs, tmp_path / "partial")
    none = runner.invoke(app, ["plan", "water_dispenser", "--task", "hot_water", "--store", str(st.root),
                               "--out", str(tmp_path / "none.json")])
    assert none.exit_code == 1 and "no plan: nothing learned can raise cup.temp" in none.output
    assert "Traceback" not in none.output and not (tmp_path / "none.json").exists()


@pytest.mark.parametrize("seed", range(5))
def test_the_same_planner_heats_food_in_the_microwave(microwave_store, seed):
    """Issue #6's third domain, from its own unordered demonstrations: the food heats only with the door
    shut, the oven running and the knob turned at once (a joint model, Eq. 4), then must come back out."""
    p = load_pipeline("microwave")
    result = run_goal_task(make_simulator("microwave"), p, "heat_food", microwave_store.manifest,
                           microwave_store.model, microwave_store.support, seed=seed)
    assert result.metrics["success"], (result.failure, result.metrics["goals"])
    assert result.metrics["steps"] <= 1000
    last = result.steps[-1].obs
    assert last["food"]["temp"] >= 0.8 and last["door"]["angle"] <= 0.05 and not last["button"]["running"]
    used = {step for ph in result.metrics["phases"] for step in ph["why"]}
    assert "raise food.temp by door+button+knob/food" in used
    assert {"switch on door/food", "switch on button/food", "switch on knob/food"} <= used


def test_the_planner_names_no_domain():
    """Nothing domain-specific outside pipelines/ and the simulators: no object of any built-in pipeline is
    named in the planner's code (docstrings and comments aside)."""
    import ast
    from pathlib import Path

    import ichain_cli.plan as plan_pkg
    from ichain_cli.resources import builtin_pipelines

    names = {o for spec in builtin_pipelines() for o in load_pipeline(spec).objects}
    for source in ("goals.py", "effects.py", "switching.py", "monitor.py", "sequence.py", "skills.py", "status.py"):
        path = Path(plan_pkg.__file__).parent / source
        tree = ast.parse(path.read_text())
        docstrings = {id(n.body[0].value) for n in ast.walk(tree)
                      if isinstance(n, (ast.Module, ast.FunctionDef, ast.ClassDef)) and n.body
                      and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
        words = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)
                 and id(n) not in docstrings} | {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
        assert not {w for w in words for o in names if o in w.split("/") or o == w}, source


def test_a_need_read_along_a_relation_the_data_always_kept_is_not_asked(water, tmp_path):
    """A dispenser of the family (bench/graph_family.py, seed 1, member 12) whose demonstrations all carried
    a full cup to an empty tank: its pouring model may read the tank's next level off the cup's water
    (one minus it) as well as off what poured. The pour needs the cup tilted (dwater), not emptier first
    — asked for an emptier cup, the planner poured the water out on its way to the tank."""
    params = {"heat_rate": 0.0195, "dispense_rate": 0.0824, "pour_rate": 0.159, "tank_xy": (0.5586, 0.1878),
              "power_xy": (0.6415, 0.0574), "dispense_xy": (0.6033, 0.2884), "camera_yaw": 0.212,
              "camera_origin": (0.4789, 0.0399, -0.0837)}
    record_demonstrations(WaterDispenser(**params), water, tmp_path / "logs", episodes=2, seed=3607448012)
    result = learn(water, segment(water, iter_episodes([tmp_path / "logs"], water)))
    st = save_store(tmp_path / "store", result.manifest, result.blobs)
    seq = Sequencer(water, st.manifest, st.model, st.support, [])
    pour = seq.models.effect("cup/tank", ("cup/tank",), ("cup",), seq.models.model("cup/tank", "forward"), "water", 1.0)
    assert pour is not None
    env = WaterDispenser(**params)
    obs, _ = env.reset(seed=0, options={"state": water.tasks["hot_water"].reset_state(0)})
    needs = [g for g, _ in seq.models.predecessor_goals(pour, obs)]
    assert [g.vars for g in needs] == [("dwater",)] and needs[0].op == "<=", [g.text() for g in needs]


def test_an_oven_nobody_tuned_for_heats_food_from_observations_alone(tmp_path):
    """An oven of the family (bench/graph_family.py, seed 0, member 0): hinge, button and knob 1.6-2.3 cm
    elsewhere, a trigger one pixel deeper, heating 1/534 per level, the camera 2.9 cm off; demonstrated
    twice per kind on it, heat_food run on the interaction status estimated from what is observed, judged
    from the oven's true state. Failed before in every seed: the door was shut on food held 10 cm short of
    the cavity (a decision tree's box reaches past the demonstrations), and the hand, kept on the button
    while the food heated, pushed it again and switched the oven off."""
    params = {"heat_per_level": 0.0018715, "hinge_xy": (0.53794, 0.25187), "button_yz": (-0.020058, 0.187823),
              "knob_xyz": (0.52, -0.05016, 0.088185), "trigger_depression": 4, "knob_rad_per_level": 0.27718,
              "camera_offset": (-0.025556, -0.012588, 0.000835)}
    p = load_pipeline("microwave")
    record_demonstrations(Microwave(**params), p, tmp_path / "logs", episodes=2, seed=2926792190)
    result = learn(p, segment(p, iter_episodes([tmp_path / "logs"], p)))
    st = save_store(tmp_path / "store", result.manifest, result.blobs)
    for seed in range(3):
        env, begin = Microwave(**params), Microwave(**params)
        run = run_goal_task(env, p, "heat_food", st.manifest, st.model, st.support, seed=seed)
        begin.reset(seed=seed, options={"state": p.tasks["heat_food"].reset_state(seed)})
        start, end = begin.true_state, env.unwrapped.true_state
        assert run.metrics["success"] and run.metrics["steps"] <= 1000, (seed, run.failure)
        assert end.temp >= 0.8 and end.door <= DOOR_SHUT_RAD and not end.running and not end.hand_closed, seed
        assert float(np.max(np.abs(end.food - start.food))) <= 0.03, seed
