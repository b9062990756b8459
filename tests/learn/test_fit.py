"""Fitting: estimators learn known functions, typed outputs, numeric inversion, classifiers under imbalance."""

from __future__ import annotations

import numpy as np
import pytest

from ichain_cli.learn.estimators import fit_classifier, fit_regressor, postprocess
from ichain_cli.learn.fit import numeric_inverse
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
