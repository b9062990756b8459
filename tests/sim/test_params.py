"""Simulators built with other physical constants (issue #16): checked arguments, the rules at the new places,
and scripted demonstrators that follow the instance they record on."""

from __future__ import annotations

import numpy as np
import pytest

from ichain_cli.sim import microwave as mw
from ichain_cli.sim import microwave_demos as mw_demos
from ichain_cli.sim import water_dispenser as wd


@pytest.mark.parametrize(("make", "name", "close"), [(wd.WaterDispenser, "heat_rat", "heat_rate"),
                                                     (mw.Microwave, "heat_per_levl", "heat_per_level")])
def test_an_unknown_constant_names_the_closest(make, name, close):
    with pytest.raises(ValueError, match=f"did you mean '{close}'"):
        make(**{name: 0.1})


@pytest.mark.parametrize("bad", [{"heat_per_level": 0.0}, {"trigger_depression": 6}, {"knob_rad_per_level": 0.5},
                                 {"button_yz": (0.1,)}, {"camera_offset": (0.0, float("nan"), 0.0)}])
def test_an_impossible_oven_is_refused_naming_the_constant(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        mw.Microwave(**bad)


def test_the_oven_acts_where_its_parts_are():
    q = mw.MicrowaveParams(button_yz=(-0.06, 0.23), knob_xyz=(0.52, -0.02, 0.12), hinge_xy=(0.53, 0.26))
    assert mw.hand_on_button(np.array([0.54, -0.06, 0.23]), q) and not mw.hand_on_button(np.array([0.54, -0.04, 0.20]), q)
    assert mw.hand_grips_knob(np.array(q.knob_xyz), 0.0, True, 0, q)
    assert not mw.hand_grips_knob(np.array(mw.KNOB_XYZ), 0.0, True, 0, q)
    assert np.allclose(mw.handle_xyz(0.0, q), [0.53, 0.26 - mw.DOOR_RADIUS, mw.HANDLE_Z])
    assert mw.door_angle_at(mw.handle_xyz(0.7, q), q) == pytest.approx(0.7)


def test_the_food_camera_offset_is_in_every_observation_and_reset():
    env = mw.Microwave(noise_scale=0.0, camera_offset=(0.01, -0.02, 0.005))
    obs, _ = env.reset(seed=0, options={"state": {"food": {"x": 0.40, "y": -0.20}}})
    assert np.allclose(env.true_state.food[:2], [0.39, -0.18])
    assert np.allclose([obs["food"][v] for v in "xyz"], env.true_state.food + [0.01, -0.02, 0.005])


def _episode(env, kind: str, seed: int = 0) -> list:
    demo = next(d for d in env.demonstrations if d.kind == kind)
    return list(demo.run(env, np.random.default_rng(seed), demo.steps))


def test_the_demonstrators_press_a_moved_button_on_an_oven_that_heats_at_its_own_rate():
    env = mw.Microwave(button_yz=(-0.065, 0.225), trigger_depression=2, heat_per_level=1 / 150,
                       camera_offset=(0.02, 0.0, -0.01))
    steps = _episode(env, "press_start")
    running = [bool(s.obs["button"]["running"]) for s in steps]
    assert sum(a != b for a, b in zip(running, running[1:])) >= 4     # started and stopped, twice or more
    temps = np.array([s.obs["food"]["temp"] for s in steps])
    rises = np.diff(temps)[np.diff(temps) > 0]
    # its own rate at the demonstration's level (less only where the food reaches 1)
    assert len(rises) >= 5 and rises.max() == pytest.approx(mw_demos.HEAT_LEVEL / 150)
    assert np.all((np.isclose(rises, mw_demos.HEAT_LEVEL / 150)) | (temps[1:][np.diff(temps) > 0] == 1.0))


def test_the_demonstrators_turn_a_moved_knob_with_its_own_detents():
    env = mw.Microwave(knob_xyz=(0.52, -0.015, 0.125), knob_rad_per_level=0.26)
    levels = {int(s.obs["knob"]["level"]) for s in _episode(env, "turn_knob")}
    assert len(levels) >= 3 and 0 in levels


def test_the_dispenser_demonstrators_heat_at_a_moved_power_button():
    env = wd.WaterDispenser(power_xy=(0.62, 0.06), heat_rate=1 / 50)
    temps = np.array([s.obs["tank"]["temp"] for s in _episode(env, "hold_power_button")])
    rises = np.diff(temps)[np.diff(temps) > 1e-9]
    assert len(rises) >= 5 and np.allclose(rises[rises < 1 / 50 + 1e-9], 1 / 50, atol=1e-9)
