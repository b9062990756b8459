"""The sequencer's run-time monitoring (plan/monitor.py): where things must end, and grasps closed on arrival."""

from __future__ import annotations

import numpy as np

from ichain_cli.plan.effects import EffectModels
from ichain_cli.plan.goals import Goal, Leaf
from ichain_cli.plan.monitor import Monitor
from ichain_cli.spec import load_pipeline


def monitor() -> Monitor:
    p = load_pipeline("water_dispenser")
    return Monitor(EffectModels(p, None, None, None))   # neither needs the store


def at(x: float) -> dict:
    return {"cup": {"x": x, "y": 0.0, "z": 0.0}}


def test_where_an_object_must_end_is_reached_within_half_the_tolerance_and_kept_to_the_whole():
    m = monitor()
    back = Goal("cup", ("x", "y", "z"), "near", (0.0, 0.0, 0.0), (0.03,) * 3, returns=True)
    assert m.holds(back, at(0.0))            # where it starts
    assert not m.holds(back, at(0.05))       # carried off
    assert not m.holds(back, at(0.025))      # inside the tolerance on the way back: not there yet
    assert m.holds(back, at(0.014))          # within half of it
    assert m.holds(back, at(0.025))          # and then held within the whole
    assert not m.holds(back, at(0.031)) and not m.holds(back, at(0.025))   # left it: half again
    plain = Goal("cup", ("x",), "near", (0.0,), (0.03,))
    assert m.holds(plain, at(0.025))         # a goal the task states is its own tolerance


def test_a_grasp_closes_on_arrival_and_letting_go_is_at_once():
    m = monitor()
    now = {"hand": {"x": 0.3, "y": 0.0, "z": 0.2, "theta": 0.0, "closed": 0.0}}
    target = np.array([0.6, 0.0, 0.05, 0.0, 1.0])
    far = m.arriving(Leaf(("hand",), target, ["grasp"], edge="hand/cup", want=True), now)
    assert far.target.tolist() == [0.6, 0.0, 0.05, 0.0, 0.0]     # on its way, the gripper as it is
    now["hand"].update(x=0.599, z=0.051)
    near = m.arriving(Leaf(("hand",), target, ["grasp"], edge="hand/cup", want=True), now)
    assert near.target.tolist() == target.tolist()               # there: it closes
    release = Leaf(("hand",), np.array([0.6, 0.0, 0.3, 0.0, 0.0]), ["let go"], edge="hand/cup", want=False)
    now["hand"].update(closed=1.0)
    assert m.arriving(release, now).target.tolist() == release.target.tolist()


def test_a_wait_the_passive_model_promised_for_the_next_step_is_trusted_a_few_steps_in_a_row():
    m = monitor()
    out = Goal("button", ("depression",), "<=", (1.5,))
    trusted = []
    for _ in range(m.settings.passive_steps + 2):
        m.begin_step()
        trusted.append(m.expects(out))
    assert trusted == [True] * m.settings.passive_steps + [False, False]   # then it is driven instead
    assert out.key in m.unkept and "driven instead" in m.events[-1]
    other = Goal("button", ("running",), ">=", (0.5,))
    m.begin_step()
    assert m.expects(other)                   # another goal has its own count


def test_a_wait_broken_off_starts_its_count_again():
    m = monitor()
    out = Goal("button", ("depression",), "<=", (1.5,))
    for _ in range(m.settings.passive_steps):
        m.begin_step()
        assert m.expects(out)
    m.begin_step()                            # a step doing something else
    for _ in range(m.settings.passive_steps):
        m.begin_step()
        assert m.expects(out)

