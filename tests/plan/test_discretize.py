"""Level tensors from learned models on grids, and the removal condition, with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import FIXTURES
from ichain_cli.plan.discretize import Grid, level_tensor, removable
from ichain_cli.spec import load_pipeline


@pytest.fixture(scope="module")
def slider():
    return load_pipeline(FIXTURES / "slider.yaml")


def test_grids_cut_ranges_and_find_cells(slider, water):
    hand = Grid.from_spec(slider, "hand", {"x": 4})
    np.testing.assert_allclose(hand.centres()[:, 0], [-0.75, -0.25, 0.25, 0.75])
    assert hand.cell(np.array([0.3])) == 2 and hand.cell(np.array([9.0])) == 3  # clipped
    button = Grid.from_spec(water, "power_button", {"depression": 20})
    assert button.shape == (7,)  # one cell per integer value 0..6


def test_a_learned_linear_level_moves_its_mass_where_the_model_says(slider):
    hand = Grid.from_spec(slider, "hand", {"x": 5})
    block = Grid.from_spec(slider, "block", {"x": 40})   # 0.1 wide cells
    T = level_tensor(lambda X: X[:, :1] + 0.5 * X[:, 1:2], hand, block, np.array([0.02]))
    np.testing.assert_allclose(T.sum(axis=2), 1.0)
    centres = block.centres()[:, 0]
    expected = (T * centres[None, None, :]).sum(axis=2)
    want = centres[None, :] + 0.5 * hand.centres()[:, :1]
    inside = (np.abs(want) < 1.9)                        # away from the clipped ends
    np.testing.assert_allclose(expected[inside], want[inside], atol=0.02)
    assert not removable(T)                              # the block's next state depends on where it is


def test_a_level_that_ignores_its_own_state_is_removable(slider):
    """Like the car game's joystick: its next reading depends on the hand's next position only."""
    hand = Grid.from_spec(slider, "hand", {"x": 5})
    block = Grid.from_spec(slider, "block", {"x": 20})
    T = level_tensor(lambda X: 1.5 * X[:, 1:2], hand, block, np.array([0.1]))
    assert removable(T)
    assert not removable(T, R=np.random.default_rng(0).normal(size=T.shape))  # a reward that does depend on it
