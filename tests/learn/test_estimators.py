"""Estimators (learn/estimators.py): each registered beside its builder, and the spec's choices are exactly those."""

from __future__ import annotations

import numpy as np
import pytest

from ichain_cli import spec
from ichain_cli.learn.estimators import CLASSIFIERS, REGRESSORS, classifier, regressor


def test_the_specs_choices_are_the_registered_builders():
    assert tuple(REGRESSORS) == spec.ESTIMATORS and tuple(CLASSIFIERS) == spec.CLASSIFIERS


@pytest.mark.parametrize("name", list(REGRESSORS))
def test_every_regressor_fits_a_line(name):
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, size=(60, 2))
    Y = np.c_[2 * X[:, 0] - X[:, 1], X[:, 1]]
    model, grid = regressor(name, {}, 2, len(X))
    assert all(isinstance(v, list) for v in grid.values())      # a grid for cross-validation to search
    model.fit(X, Y)
    assert np.sqrt(np.mean((model.predict(X) - Y) ** 2)) < 0.3


@pytest.mark.parametrize("name", list(CLASSIFIERS))
def test_every_classifier_separates_two_halves(name):
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, size=(80, 2))
    y = X[:, 0] > 0.2
    model, _ = classifier(name, {}, 2, len(X))
    model.fit(X, y)
    assert (model.predict(X) == y).mean() > 0.85


def test_an_unknown_name_is_refused():
    with pytest.raises(ValueError, match="unknown estimator"):
        regressor("ridge", {}, 2, 10)
    with pytest.raises(ValueError, match="unknown classifier"):
        classifier("svm", {}, 2, 10)
