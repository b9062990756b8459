"""The monolithic baselines on a known linear chain, where the inverse of the whole chain is exact."""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest

from ichain_cli.errors import UsageError
from ichain_cli.execute import TrackPolicy, reset, run
from ichain_cli.learn.monolithic import (
    BehaviourCloning,
    EndToEnd,
    MonolithicInverse,
    cloning_features,
    command_types,
    monolithic_features,
)
from ichain_cli.logs.reader import iter_episodes
from ichain_cli.plan.monolithic import PolicyController, learned_reach
from ichain_cli.record import record_demonstrations
from ichain_cli.sim.base import InteractionEnv
from ichain_cli.spec import load_pipeline

pytestmark = pytest.mark.slow     # each fits the baselines' cross-validated families and runs the closed loop

PLANE = Path(__file__).resolve().parents[1] / "fixtures" / "plane.yaml"
PX_PER_CM = 4.0     # the puck moves 20 px per unit of stick, the stick is 0.2 of the hand


class LinearPlane(InteractionEnv):
    """The plane chain, exactly linear: the hand lands on its target, stick = 0.2 hand, puck += 20 stick."""

    pipeline: ClassVar[str] = str(PLANE)

    def _reset_state(self, overrides: dict[str, dict[str, Any]]) -> None:
        self.hand, self.puck = np.zeros(2), np.array([400.0, 300.0])

    def _step(self, command: dict[str, Any]) -> None:
        self.hand = np.array([command["x"], command["y"]])
        self.puck = self.puck + PX_PER_CM * self.hand

    def _observe(self) -> dict[str, dict[str, Any]]:
        stick = 0.2 * self.hand
        return {"hand": {"x": float(self.hand[0]), "y": float(self.hand[1])},
                "stick": {"lr": float(stick[0]), "fb": float(stick[1])},
                "puck": {"x": float(self.puck[0]), "y": float(self.puck[1])}}

    def _interactions(self) -> dict[str, bool]:
        return {"hand/stick": True, "stick/puck": True}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """End-to-end logs of the linear plane: random commands (babbling: it has no demonstrators), all logged."""
    p = load_pipeline(PLANE)
    out = tmp_path_factory.mktemp("plane-logs")
    record_demonstrations(LinearPlane(), p, out, episodes=4, seed=0, steps=40)
    return p, EndToEnd.of(p, ["hand", "stick", "puck"], iter_episodes([out], p))


def test_end_to_end_rows_are_each_objects_state_and_the_command(data):
    p, d = data
    assert d.n == 160 and d.chain == ("hand", "stick", "puck")
    X, Y = d.inverse_rows()
    assert X.shape == (160, 8) and Y.shape == (160, 2)
    # (puck(t), puck(t+1), stick(t), hand(t)); the command moved the puck by 4 px per cm
    np.testing.assert_allclose(X[:, 2:4] - X[:, 0:2], PX_PER_CM * Y, atol=1e-9)
    Xc, _ = d.cloning_rows()
    np.testing.assert_allclose(Xc[:, 6:8], PX_PER_CM * Y, atol=1e-9)   # the wanted displacement is the last input


def test_the_monolithic_inverse_is_exact_on_a_linear_chain(data):
    p, d = data
    X, Y = d.inverse_rows()
    model = MonolithicInverse(types=command_types(p)).fit(X[:120], Y[:120])
    assert model.estimator_ in ("polynomial", "gradient_boosting", "mlp") and model.n_samples_ == 120
    assert set(model.scores_) == {"polynomial", "gradient_boosting", "mlp"}
    assert model.estimator_ == "polynomial"          # the linear family wins on a linear chain
    assert np.max(np.abs(model.predict(X[120:]) - Y[120:])) < 1e-3   # held-out rows, cm


def test_a_monolithic_inverse_follows_a_track_through_the_closed_loop(data):
    p, d = data
    model = MonolithicInverse(estimators=("polynomial",), types=command_types(p)).fit(*d.inverse_rows())
    reach = learned_reach(d.next_states[-1] - d.states[-1])
    assert 0.5 * 20 < reach < 20                     # 0.9 of the 99th percentile of |step| (at most 20 px)
    square = np.array([[400, 300], [520, 300], [520, 180], [400, 180], [400, 300]], dtype=float)
    controller = PolicyController(p, ["hand", "stick", "puck"],
                                  lambda s, w: model.predict(monolithic_features(s, w)), square, reach)
    env = LinearPlane()
    obs, info = reset(env, p, 0)
    result = run(env, p, TrackPolicy(controller), obs, info, max_steps=200)
    m = result.metrics
    assert m["success"] and m["coverage"] == pytest.approx(1.0, abs=1e-3)
    assert m["mean_error_px"] < 1e-3 and m["max_error_px"] < 1e-2
    assert m["steps"] <= int(np.ceil(480 / reach)) + 8  # heads `reach` along the path each step, slowing at corners


def test_behaviour_cloning_follows_the_same_track_closely(data):
    p, d = data
    policy = BehaviourCloning(types=command_types(p)).fit(*d.cloning_rows())
    assert policy.n_samples_ == 160
    square = np.array([[400, 300], [520, 300], [520, 180], [400, 180], [400, 300]], dtype=float)
    controller = PolicyController(p, ["hand", "stick", "puck"], lambda s, w: policy.predict(cloning_features(s, w)),
                                  square, learned_reach(d.next_states[-1] - d.states[-1]))
    env = LinearPlane()
    obs, info = reset(env, p, 0)
    m = run(env, p, TrackPolicy(controller), obs, info, max_steps=200).metrics
    assert m["success"] and m["mean_error_px"] < 2.0     # a network approximates the linear map, not exactly


def test_no_end_to_end_episode_is_a_usage_error_that_says_how_to_record_one(tmp_path):
    p = load_pipeline("car_game")
    sample = Path(__file__).resolve().parents[2] / "sample_logs" / "car_game"
    with pytest.raises(UsageError, match="no end-to-end episode") as err:
        EndToEnd.of(p, ["hand", "joystick", "car"], iter_episodes([sample], p))   # self-play has no car, driving no hand
    assert "--kind end_to_end" in (err.value.hint or "")
