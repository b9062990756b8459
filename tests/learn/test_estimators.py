"""Estimators (learn/estimators.py): each registered beside its builder, and the spec's choices are exactly those."""

from __future__ import annotations

import time

import numpy as np
import pytest

from ichain_cli import spec
from ichain_cli.learn import estimators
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


def _spec_with(estimator: dict):
    from ichain_cli.spec import pipeline_from_dict
    return pipeline_from_dict({
        "name": "p", "rate_hz": 1, "robot": "hand", "command": {"x": {"type": "float", "range": [0, 1]}},
        "objects": {"hand": {"variables": {"x": {"type": "float", "range": [0, 1]}}},
                    "block": {"variables": {"x": {"type": "float", "range": [0, 1]}}}},
        "interactions": [{"from": "hand", "to": "block", "estimator": estimator}]})


@pytest.mark.parametrize("estimator, problem", [
    ({"params": {"forward": {"alpah": 0.1}}},
     ("interactions[0].estimator.params.forward", "polynomial has no parameter 'alpah' (did you mean 'alpha'?)")),
    ({"params": {"foward": {"alpha": 0.1}}},
     ("interactions[0].estimator.params.foward", "no model is called 'foward' (did you mean 'forward'?)")),
    ({"forward": ["polynomial", "knn"], "params": {"forward": {"knn": {"n_neighbours": 3}}}},
     ("interactions[0].estimator.params.forward", "knn has no parameter 'n_neighbours' (did you mean 'n_neighbors'?)")),
    ({"activation": "knn", "params": {"activation": {"n_neighbors": [1, 3], "leaf": 3}}},
     ("interactions[0].estimator.params.activation", "knn has no parameter 'leaf' (did you mean 'leaf_size'?)")),
])
def test_estimator_parameters_no_estimator_takes_are_named(estimator, problem):
    from ichain_cli.learn.estimators import estimator_param_problems
    assert estimator_param_problems(_spec_with(estimator)) == [problem]


def test_estimator_parameters_that_fit_pass():
    from ichain_cli.learn.estimators import estimator_param_problems
    good = {"forward": ["polynomial", "gradient_boosting"],
            "params": {"forward": {"polynomial": {"degree": [1, 2], "alpha": 0.1}, "gradient_boosting": {"max_iter": 50}},
                       "inverse": {"inputs": "all"}, "activation": {"C": [1.0, 10.0]}}}
    assert estimator_param_problems(_spec_with(good)) == []
    from ichain_cli.spec import load_pipeline
    assert all(estimator_param_problems(load_pipeline(n)) == [] for n in ("car_game", "water_dispenser", "microwave"))


def _grid_predictions(model, grid, X, y, splits):
    from sklearn.base import clone
    from sklearn.model_selection import ParameterGrid

    from ichain_cli.learn.estimators import _fold_prediction
    return [_fold_prediction(clone(model).set_params(**c), X, y, train, test)
            for c in ParameterGrid(grid) for train, test in splits]


@pytest.mark.parametrize("case", ["three outputs", "a constant input", "a constant output", "one output, 1-D",
                                  "few samples", "more features than samples"])
def test_the_polynomial_grid_in_closed_form_is_what_scikit_learn_fits(case):
    from sklearn.model_selection import KFold, ParameterGrid

    from ichain_cli.learn.estimators import _is_plain_polynomial, _polynomial_fold_predictions
    rng = np.random.default_rng(3)
    n = 14 if case in ("few samples", "more features than samples") else 120
    X = rng.normal(size=(n, 3)) * [1.0, 50.0, 0.01]
    y = np.column_stack([np.sin(X[:, 0]), X[:, 1] ** 2 / 100, X[:, 2] * X[:, 0]]) + rng.normal(size=(n, 3)) * 0.05
    if case == "a constant input":
        X[:, 1] = 7.0
    if case == "a constant output":
        y[:, 2] = -1.0
    if case == "one output, 1-D":
        y = y[:, 0]
    # a spec's degree 3 on 11 training rows: 19 columns, which Ridge solves in its kernel form
    params = {"degree": [1, 3]} if case == "more features than samples" else {}
    model, grid = regressor("polynomial", params, X.shape[1], n)
    assert _is_plain_polynomial(model, grid)
    splits = list(KFold(5, shuffle=True, random_state=0).split(X))
    closed = _polynomial_fold_predictions(model, list(ParameterGrid(grid)), X, y, splits)
    fitted = _grid_predictions(model, grid, X, y, splits)
    assert len(closed) == len(fitted) == len(ParameterGrid(grid)) * 5
    for a, b in zip(closed, fitted):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("params", [{"fit_intercept": False}, {"inputs": ["all", "action"]}, {"solver": "svd"}])
def test_a_polynomial_the_spec_changed_beyond_degree_and_alpha_is_fitted_by_scikit_learn(params):
    from ichain_cli.learn.estimators import _is_plain_polynomial
    model, grid = regressor("polynomial", params, 3, 100, own=1)
    assert not _is_plain_polynomial(model, grid)
    model, grid = regressor("polynomial", {"degree": [1, 2], "alpha": 0.5}, 3, 100)
    assert _is_plain_polynomial(model, grid)


def test_folds_in_forked_workers_give_the_fits_of_one_process():
    """`local_workers` (ichain learn --jobs): the slow families' and the classifiers' folds in two forked
    processes, every family chosen and fitted as in this process, to the bit."""
    rng = np.random.default_rng(3)
    X = rng.uniform(-1, 1, (120, 2))
    Y = np.column_stack([np.clip(3 * X[:, 0], -1, 1), np.abs(X[:, 1])]) + rng.normal(0, 0.01, (120, 2))
    types = [spec.Variable(type="float", range=(-2.0, 2.0))] * 2
    families = ["gradient_boosting", "mlp", "polynomial"]
    params = {"gradient_boosting": {"min_samples_leaf": [20, 5], "max_iter": [30]}, "mlp": {"width": 8}}
    labels = X[:, 0] + 0.3 * X[:, 1] > 0.2
    alone = estimators.choose_regressor(families, params, X, Y, types)
    alone_classifier = estimators.fit_classifier("logistic", {}, X, labels)
    with estimators.local_workers(2):
        assert estimators._LOCAL_POOL.get() is not None
        pooled = estimators.choose_regressor(families, params, X, Y, types)
        pooled_classifier = estimators.fit_classifier("logistic", {}, X, labels)
    assert estimators._LOCAL_POOL.get() is None
    assert pooled[0] == alone[0] and pooled[2] == alone[2]          # the same choice from the same errors
    assert pooled[1].params == alone[1].params
    np.testing.assert_array_equal(pooled[1].oof, alone[1].oof)
    np.testing.assert_array_equal(pooled[1].model.predict(X), alone[1].model.predict(X))
    np.testing.assert_array_equal(pooled_classifier.oof, alone_classifier.oof)
    assert pooled_classifier.params == alone_classifier.params


def test_one_worker_is_this_process():
    with estimators.local_workers(1):
        assert estimators._LOCAL_POOL.get() is None


def test_a_dead_worker_is_a_worker_error_at_a_result_and_at_a_submit(monkeypatch):
    from concurrent.futures.process import BrokenProcessPool

    from conftest import FIXTURES
    monkeypatch.syspath_prepend(str(FIXTURES))
    import dying_fit
    X = np.random.default_rng(0).uniform(-1, 1, (40, 2))
    with pytest.raises(estimators.WorkerError, match="a worker process died"):
        with estimators.local_workers(2):
            with pytest.raises(BrokenProcessPool):
                estimators._LOCAL_POOL.get().submit(dying_fit.die).result()
            estimators.fit_classifier("logistic", {}, X, X[:, 0] > 0)    # its folds sent to the broken pool


def test_balanced_accuracy_is_scikit_learns_to_the_bit():
    """The classifiers' cross-validation chooses by it: the first of equal scores wins, so equal must stay equal."""
    from sklearn.metrics import balanced_accuracy_score
    rng = np.random.default_rng(5)
    for _ in range(300):
        n = int(rng.integers(2, 200))
        truth, guess = rng.random(n) < rng.random(), rng.random(n) < rng.random()
        if truth.any() and not truth.all():
            assert estimators._balanced_accuracy(truth, guess) == balanced_accuracy_score(truth, guess)
    assert estimators.balanced_accuracy(np.array([True, True]), np.array([True, False])) == 0.5


def _started_after_nap(nap: float) -> float:
    start = time.monotonic()
    time.sleep(nap)
    return start


def test_filled_calls_leave_the_workers_to_submitted_folds():
    """`Workers.fill` hands calls over only while fewer than the workers are busy: a fold submitted meanwhile
    starts before every call but those already running (FIFO would have put it after all six)."""
    with estimators.local_workers(2):
        workers = estimators.local_pool()
        filling = workers.fill([(_started_after_nap, (0.5,))] * 6)
        time.sleep(0.1)
        fold = workers.submit(_started_after_nap, 0.0)
        starts = [outcome.result() for outcome in filling.outcomes]
        assert sorted(starts).index(starts[0]) == 0
        assert sum(start < fold.result() for start in starts) == 2
        busy = [workers.submit(_started_after_nap, 0.3) for _ in range(2)]
        later = workers.fill([(_started_after_nap, (0.0,))] * 3)
        later.stop()   # while both workers are busy: none of it was handed over
        [f.result() for f in busy]
        assert all(outcome.cancelled() for outcome in later.outcomes)
        assert [o.result() > 0 for o in workers.fill([(_started_after_nap, (0.0,))] * 2).outcomes] == [True, True]
