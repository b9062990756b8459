"""Fitting: estimators learn known functions, typed outputs, numeric inversion, classifiers under imbalance."""

from __future__ import annotations

import numpy as np
import pytest

from ichain_cli.learn.estimators import choose_regressor, fit_classifier, fit_regressor, postprocess
from ichain_cli.learn.fit import execution_noise, numeric_inverse, robust_numeric_inverse
from ichain_cli.learn.segment import TrainingSet
from ichain_cli.spec import Variable

F = Variable(type="float", range=(-10.0, 10.0))


def test_polynomial_degree_is_chosen_by_cross_validation():
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(200, 2))
    Y = (X[:, :1] ** 3 - X[:, 1:]) + rng.normal(0, 0.01, size=(200, 1))
    fitted = fit_regressor("polynomial", {}, X, Y, [Variable(type="float", range=(-20.0, 20.0))])
    assert fitted.params["degree"] >= 3
    assert np.sqrt(np.mean((fitted.oof - Y) ** 2)) < 0.02
    assert fitted.covariance[0, 0] == pytest.approx(1e-4, rel=0.5)


def test_cross_validation_chooses_between_estimators_by_their_held_out_error():
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(200, 1))
    smooth = X**3 + rng.normal(0, 0.01, size=(200, 1))
    step = (np.abs(X) > 0.5).astype(float) + rng.normal(0, 0.01, size=(200, 1))
    wide = [Variable(type="float", range=(-20.0, 20.0))]
    name, fitted, scores = choose_regressor(["polynomial", "knn"], {"knn": {"n_neighbors": [3, 5]}}, X, smooth, wide)
    assert name == "polynomial" and set(scores) == {"polynomial", "knn"} and scores["polynomial"] < scores["knn"]
    assert "n_neighbors" not in fitted.params          # knn's own parameters stay knn's
    name, fitted, _ = choose_regressor(["polynomial", "knn"], {"knn": {"n_neighbors": [3, 5]}}, X, step, wide)
    assert name == "knn" and fitted.params["n_neighbors"] in (3, 5)
    assert choose_regressor("polynomial", {}, X, smooth, wide)[2].keys() == {"polynomial"}


def test_a_forward_model_may_see_the_action_only():
    """s_j(t+1) depends on the action alone (a joystick held by a hand); the first two columns, s_j(t), are
    noise to it. Nearest neighbours suffer from inputs that do not matter, so cross-validation drops them."""
    rng = np.random.default_rng(1)
    own, action = rng.uniform(-1, 1, size=(300, 2)), rng.uniform(-1, 1, size=(300, 2))
    Y = np.tanh(2 * action) + rng.normal(0, 0.01, size=(300, 2))
    X = np.hstack([own, action])
    types = [Variable(type="float", range=(-1.0, 1.0))] * 2
    chosen = fit_regressor("knn", {"inputs": ["all", "action"]}, X, Y, types, own=2)
    assert chosen.params["inputs"] == "action"
    both = fit_regressor("knn", {}, X, Y, types, own=2)
    assert np.mean((chosen.oof - Y) ** 2) < 0.5 * np.mean((both.oof - Y) ** 2)
    assert np.allclose(chosen.model.predict(X[:5]), chosen.model.predict(np.hstack([-own[:5], action[:5]])))
    with pytest.raises(ValueError, match="inputs must be one of all, action"):
        fit_regressor("knn", {"inputs": "hand"}, X, Y, types, own=2)
    with pytest.raises(ValueError, match="for forward models"):
        fit_regressor("knn", {"inputs": "action"}, X, Y, types)


def test_outputs_keep_their_types_and_ranges():
    raw = np.array([[11.3, 2.6, 0.7], [-0.4, 7.2, 0.2]])
    types = [F, Variable(type="int", range=(0, 6)), Variable(type="bool")]
    out = postprocess(raw, types)
    np.testing.assert_array_equal(out, [[10.0, 3.0, 1.0], [-0.4, 6.0, 0.0]])


def test_numeric_inverse_recovers_the_action_of_a_forward_model():
    rng = np.random.default_rng(1)
    s = rng.uniform(-5, 5, size=(300, 1))
    a = rng.uniform(-1, 1, size=(300, 1))
    nxt = s + np.tanh(2 * a)          # a monotone, non-linear effect of the action
    fwd = fit_regressor("polynomial", {}, np.hstack([s, a]), nxt, [Variable(type="float", range=(-7.0, 7.0))])
    want_a = np.array([[0.3], [-0.6]])
    start = np.array([[1.0], [-2.0]])
    goal = start + np.tanh(2 * want_a)
    got = numeric_inverse(fwd.model, np.hstack([start, goal]), [Variable(type="float", range=(-1.0, 1.0))])
    np.testing.assert_allclose(got, want_a, atol=0.05)


class _Stick:
    """A hand-built forward model (s(t), a) -> s(t+1) = f(a): flat (a dead zone) for a < 1, then steep."""

    def predict(self, X: np.ndarray) -> np.ndarray:
        a = X[:, 1:2]
        return np.where(a < 1.0, 0.0, 10.0 * (a - 1.0))


ACTION = [Variable(type="float", range=(-5.0, 5.0))]


def test_robust_inverse_stays_in_the_flat_region_when_the_steep_one_is_too_risky():
    # want 0.5: a = 1.05 does it exactly, but with the action landing within +-0.2 of where it is sent
    # the steep side's expected error (about 10^2 * 0.2^2 = 4) is far above doing nothing (0.5^2)
    X = np.array([[0.0, 0.5]])
    assert numeric_inverse(_Stick(), X, ACTION)[0, 0] == pytest.approx(1.05, abs=0.01)
    robust = robust_numeric_inverse(_Stick(), X, ACTION, np.array([[0.2 ** 2]]))[0, 0]
    assert robust < 1.0 - 2 * 0.2                       # well inside the flat region, away from its edge


def test_robust_inverse_keeps_off_the_kink_of_a_many_to_one_flat_region():
    # any a < 1 gives exactly 0 (the nominal search takes one of them at random); under noise the
    # robust one keeps two noise scales from the kink, and in the steep region it matches the nominal one
    X = np.array([[0.0, 0.0], [0.0, 20.0]])
    robust = robust_numeric_inverse(_Stick(), X, ACTION, np.array([[0.2 ** 2]]))[:, 0]
    assert robust[0] < 1.0 - 2 * 0.2
    assert robust[1] == pytest.approx(3.0, abs=0.02)


def test_robust_inverse_without_noise_is_the_exact_inverse():
    X = np.array([[0.0, 5.0]])
    got = robust_numeric_inverse(_Stick(), X, ACTION, np.zeros((1, 1)))
    np.testing.assert_allclose(got, [[1.5]], atol=0.01)


def test_execution_noise_is_learned_where_the_robot_reaches_its_command():
    rng = np.random.default_rng(3)
    here = rng.uniform(-5, 5, size=(400, 1))
    command = rng.uniform(-5, 5, size=(400, 1))
    move = np.clip(command - here, -2.0, 2.0)           # a step limit: far commands are not reached
    nxt = here + move + rng.normal(0.0, 0.05, size=(400, 1))
    ts = TrainingSet(inputs=["hand.x[t]", "command.x[t]"], outputs=["hand.x[t+1]"], output_types=[F])
    ts.add(np.hstack([here, command]), nxt)
    cov = execution_noise(ts, {"hand.x": 2.0})
    assert cov is not None and np.sqrt(cov[0][0]) == pytest.approx(0.05, rel=0.25)
    other = TrainingSet(inputs=["hand.x[t]", "cup.x[t]"], outputs=["hand.x[t+1]"], output_types=[F])
    other.add(np.hstack([here, command]), nxt)
    assert execution_noise(other, {"hand.x": 2.0}) is None   # no command paired with the output


def test_classifier_copes_with_rare_positives():
    rng = np.random.default_rng(2)
    X = rng.uniform(-1, 1, size=(600, 2))
    y = np.hypot(X[:, 0] - 0.5, X[:, 1] - 0.5) < 0.15    # a small region: about 1 sample in 40
    fitted = fit_classifier("logistic", {}, X, y)
    from ichain_cli.learn.estimators import balanced_accuracy
    assert y.mean() < 0.06
    assert balanced_accuracy(y, fitted.oof) > 0.9
    assert fitted.params["degree"] >= 2                  # a disc needs quadratic features


def test_a_single_class_gives_a_constant_classifier():
    X = np.zeros((10, 2))
    fitted = fit_classifier("logistic", {}, X, np.zeros(10, dtype=bool))
    assert fitted.params == {"constant": False} and not fitted.model.predict(X).any()


@pytest.fixture(scope="module")
def dispenser_segments():
    from ichain_cli.learn.segment import segment
    from ichain_cli.logs.reader import iter_episodes
    from ichain_cli.spec import load_pipeline
    p = load_pipeline("water_dispenser")
    # a press of each button (their edges choose between a polynomial and boosted trees: folds as tasks) and a
    # carried cup (polynomials and classifiers only: whole units in the workers)
    logs = [p.resolve(p.sample_logs[0]) / f"{kind}-000.mcap" for kind in ("carry_cup", "hold_power_button",
                                                                          "press_dispense")]
    return p, segment(p, iter_episodes(logs, p))


def test_learning_in_worker_processes_writes_the_store_of_one_process(dispenser_segments):
    """`learn` inside `local_workers` (ichain learn --jobs): units fitted and serialised in the workers, slow
    families' folds sent there one by one; every file and entry as one process makes them, byte for byte."""
    from ichain_cli.learn.estimators import local_workers
    from ichain_cli.learn.fit import _units, learn
    p, seg = dispenser_segments
    units = _units(p, seg)
    assert {u.key for u in units if u.in_folds()} == {"hand/power_button", "hand/dispense_button"}
    assert len(units) > len([u for u in units if u.in_folds()]) > 0
    alone = learn(p, seg)
    with local_workers(2):
        pooled = learn(p, seg)
    assert pooled.blobs == alone.blobs
    assert pooled.manifest.model_dump() == alone.manifest.model_dump()
    assert pooled.fitted == alone.fitted and len(pooled.fitted) > 25


def test_a_unit_refitted_in_a_worker_reuses_the_rest_and_its_errors_arrive_whole(dispenser_segments):
    from ichain_cli.errors import SpecError
    from ichain_cli.learn.estimators import local_workers
    from ichain_cli.learn.fit import learn
    from ichain_cli.spec import pipeline_from_dict
    from ichain_cli.store.store import load_model
    p, seg = dispenser_segments
    first = learn(p, seg)
    blobs = dict(first.blobs)

    def changed(inverse: dict) -> object:
        data = p.model_dump(by_alias=True)
        edge = next(e for e in data["interactions"] if (e["from"], e["to"]) == ("hand", "cup"))
        edge["estimator"] = {**(edge.get("estimator") or {}), **inverse}
        return pipeline_from_dict(data, source=p.source)

    with local_workers(2):
        second = learn(changed({"inverse": "knn"}), seg, previous=first.manifest, exists=lambda e: True,
                       load=lambda e: load_model(blobs[e.file], e.file))
        assert second.fitted == ["hand/cup inverse"]
        assert second.manifest.edges["hand/cup"].models["inverse"].estimator == "knn"
        with pytest.raises(SpecError) as caught:
            learn(changed({"inverse": "knn", "params": {"inverse": {"weights": "sometimes"}}}), seg)
    assert caught.value.file == "water_dispenser.yaml" and caught.value.where.startswith("interactions[")
    assert "knn for hand/cup inverse cannot be fitted with params {'weights': 'sometimes'}" in str(caught.value)
