"""The numpy evaluation of fitted models (learn/fast.py) gives what scikit-learn gives, and declines what it does not read."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.compose import ColumnTransformer, TransformedTargetRegressor
from sklearn.ensemble import HistGradientBoostingClassifier, HistGradientBoostingRegressor
from sklearn.linear_model import LogisticRegression, Ridge
from sklearn.multioutput import MultiOutputRegressor
from sklearn.neighbors import KNeighborsRegressor
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import PolynomialFeatures, StandardScaler

from ichain_cli.learn.fast import compile_model

RNG = np.random.default_rng(7)
X = RNG.normal(size=(200, 4)) * [1.0, 10.0, 0.01, 3.0] + [0.0, 5.0, 0.0, -2.0]
X[:, 2] = 0.5   # a column that never varies, as episode-constant inputs do
Y = np.column_stack([X[:, 0] * X[:, 1] + X[:, 3] ** 2, np.sin(X[:, 0]) + 0.1 * X[:, 3]])
LABEL = X[:, 0] + 0.2 * X[:, 1] > 1.0
PROBE = RNG.normal(size=(50, 4)) * [2.0, 20.0, 0.02, 6.0]


def polynomial(degree: int) -> Pipeline:
    return Pipeline([("scale", StandardScaler()), ("poly", PolynomialFeatures(degree=degree, include_bias=False)),
                     ("ridge", Ridge(alpha=1e-3))])


def varying(model: Pipeline) -> Pipeline:
    return Pipeline([("inputs", ColumnTransformer([("varying", "passthrough", [0, 1, 3])])), ("model", model)])


@pytest.mark.parametrize("degree", [1, 2, 3])
@pytest.mark.parametrize("outputs", [1, 2])
def test_regressors_predict_as_scikit_learn(degree, outputs):
    y = Y[:, 0] if outputs == 1 else Y
    for regressor in (polynomial(degree), varying(polynomial(degree))):
        model = TransformedTargetRegressor(regressor=regressor, transformer=StandardScaler()).fit(X, y)
        fast = compile_model(model)
        assert fast is not None
        got, want = fast.predict(PROBE), model.predict(PROBE)
        assert got.shape == want.shape and fast.batched
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_classifiers_decide_and_weigh_as_scikit_learn():
    logistic = Pipeline([("scale", StandardScaler()), ("poly", PolynomialFeatures(degree=2, include_bias=False)),
                         ("post", StandardScaler()), ("logistic", LogisticRegression(class_weight="balanced", C=10.0))])
    for model in (logistic, varying(logistic)):
        model.fit(X, LABEL)
        fast = compile_model(model)
        assert fast is not None and fast.proba is not None
        np.testing.assert_array_equal(fast.predict(PROBE), model.predict(PROBE))
        np.testing.assert_allclose(fast.proba(PROBE), model.predict_proba(PROBE)[:, 1], rtol=1e-9, atol=1e-12)


def test_what_it_does_not_read_is_left_to_scikit_learn():
    near = Pipeline([("scale", StandardScaler()), ("knn", KNeighborsRegressor())]).fit(X, Y)
    assert compile_model(near) is None
    three = LogisticRegression().fit(X, np.digitize(X[:, 0], [-0.5, 0.5]))   # three classes
    assert compile_model(three) is None
    assert compile_model(near) is None   # cached as such


def test_boosted_trees_predict_as_scikit_learn():
    boosted = TransformedTargetRegressor(regressor=MultiOutputRegressor(HistGradientBoostingRegressor(max_iter=60)),
                                         transformer=StandardScaler()).fit(X, Y)
    fast = compile_model(boosted)
    assert fast is not None
    probe = np.vstack([PROBE, X[:20]])
    probe[0, 1] = np.nan   # a missing value goes where the tree sends missing ones
    np.testing.assert_allclose(fast.predict(probe), boosted.predict(probe), rtol=1e-9, atol=1e-9)
    # a numeric inverse's batches of 2048 candidates go to scikit-learn's Cython instead (6 s against 41 s for
    # a learn-time check through a forest of 400 trees)
    assert not fast.batched
    classifier = HistGradientBoostingClassifier(max_iter=40, class_weight="balanced").fit(X, LABEL)
    fast = compile_model(classifier)
    assert fast is not None and fast.proba is not None
    np.testing.assert_array_equal(fast.predict(probe), classifier.predict(probe))
    np.testing.assert_allclose(fast.proba(probe), classifier.predict_proba(probe)[:, 1], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("activation", ["relu", "tanh", "logistic"])
@pytest.mark.parametrize("outputs", [1, 2])
def test_networks_predict_as_scikit_learn_to_the_bit(activation, outputs):
    from sklearn.neural_network import MLPRegressor
    y = Y[:, 0] if outputs == 1 else Y
    network = Pipeline([("scale", StandardScaler()), ("mlp", MLPRegressor(hidden_layer_sizes=(16, 8), activation=activation,
                                                                          solver="lbfgs", max_iter=200, random_state=0))])
    model = TransformedTargetRegressor(regressor=varying(network), transformer=StandardScaler()).fit(X, y)
    fast = compile_model(model)
    assert fast is not None
    got, want = fast.predict(PROBE), model.predict(PROBE)
    assert got.shape == want.shape and fast.batched
    np.testing.assert_array_equal(got, want)    # a numeric inverse's choices follow these to the last bit
