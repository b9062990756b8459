"""Estimators: regressors and classifiers chosen per edge, hyper-parameters by cross-validation (paper Sect. 3.1).

The default is the paper's polynomial regression (degree chosen by cross-validation); the pipeline
may choose k-nearest neighbours, gradient boosting, a Gaussian process, a neural network (mlp) or a
decision tree per model. Classifiers are class-weighted, since activations are rare events.
"""

from __future__ import annotations

import functools
import multiprocessing
import os
import re
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Any

import numpy as np
from joblib import Parallel, delayed, parallel_config
from scipy import linalg as scipy_linalg
from scipy.linalg import LinAlgWarning
from sklearn.base import BaseEstimator, clone
from sklearn.compose import ColumnTransformer, TransformedTargetRegressor
from sklearn.dummy import DummyClassifier
from sklearn.ensemble import (
    HistGradientBoostingClassifier,
    HistGradientBoostingRegressor,
)
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessClassifier, GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel
from sklearn.linear_model import LogisticRegression, Ridge
from sklearn.metrics import mean_squared_error
from sklearn.model_selection import (
    KFold,
    ParameterGrid,
    StratifiedKFold,
)
from sklearn.multioutput import MultiOutputRegressor
from sklearn.neighbors import KNeighborsClassifier, KNeighborsRegressor
from sklearn.neural_network import MLPRegressor
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import PolynomialFeatures, StandardScaler
from sklearn.tree import DecisionTreeClassifier, DecisionTreeRegressor
from threadpoolctl import threadpool_limits

from ichain_cli.errors import (
    EXIT_FAILED,
    IchainError,
    SpecError,
    did_you_mean,
    first_of,
)
from ichain_cli.spec import CLASSIFIERS as CLASSIFIER_NAMES
from ichain_cli.spec import ESTIMATORS as ESTIMATOR_NAMES
from ichain_cli.spec import Pipeline as SpecPipeline
from ichain_cli.spec import Variable

SEED = 0
INPUTS = ("all", "action")   # what a forward model sees: s_j(t) and the action, or the action only
MIN_SAMPLES = 8


def _degrees(n_features: int, n_samples: int) -> list[int]:
    top = 5 if n_features <= 4 else 3 if n_features <= 8 else 2
    # keep the feature count below the sample count so the fit stays determined
    return [d for d in range(1, top + 1)
            if d == 1 or _n_poly(n_features, d) < max(n_samples * 0.8, 2)]


def _n_poly(n: int, d: int) -> int:
    from math import comb
    return comb(n + d, d)


Builder = Callable[[dict[str, Any], int, int], tuple[BaseEstimator, dict[str, Any]]]
REGRESSORS: dict[str, Builder] = {}    # name -> (params, n_features, n_samples) -> (estimator, its grid)
CLASSIFIERS: dict[str, Builder] = {}


def _registered(table: dict[str, Builder], name: str) -> Callable[[Builder], Builder]:
    def register(build: Builder) -> Builder:
        table[name] = build
        return build
    return register


@_registered(REGRESSORS, "polynomial")
def _polynomial(params: dict[str, Any], n_features: int, n_samples: int) -> tuple[BaseEstimator, dict[str, Any]]:
    grid = {"regressor__poly__degree": params.pop("degree", None) or _degrees(n_features, n_samples),
            "regressor__ridge__alpha": params.pop("alpha", None) or [1e-6, 1e-3, 1e-1]}
    params = _split(params, "regressor__ridge__", grid)
    return Pipeline([("scale", StandardScaler()), ("poly", PolynomialFeatures(include_bias=False)),
                     ("ridge", Ridge(**params))]), grid


@_registered(REGRESSORS, "knn")
def _knn(params: dict[str, Any], n_features: int, n_samples: int) -> tuple[BaseEstimator, dict[str, Any]]:
    grid = {"regressor__knn__n_neighbors": params.pop("n_neighbors", None) or [3, 5, 10]}
    params = _split(params, "regressor__knn__", grid)
    return Pipeline([("scale", StandardScaler()), ("knn", KNeighborsRegressor(weights="distance", **params))]), grid


@_registered(REGRESSORS, "gradient_boosting")
def _boosting(params: dict[str, Any], n_features: int, n_samples: int) -> tuple[BaseEstimator, dict[str, Any]]:
    grid = {"regressor__estimator__max_iter": params.pop("max_iter", None) or [200]}
    params = _split(params, "regressor__estimator__", grid)
    return MultiOutputRegressor(HistGradientBoostingRegressor(random_state=SEED, **params)), grid


@_registered(REGRESSORS, "gaussian_process")
def _gaussian_process(params: dict[str, Any], n_features: int, n_samples: int
                      ) -> tuple[BaseEstimator, dict[str, Any]]:
    grid: dict[str, Any] = {}
    params = _split(params, "regressor__gp__", grid)
    kernel = ConstantKernel() * RBF(length_scale=np.ones(n_features)) + WhiteKernel()
    return Pipeline([("scale", StandardScaler()),
                     ("gp", GaussianProcessRegressor(kernel=kernel, random_state=SEED, **params))]), grid


@_registered(REGRESSORS, "mlp")
def _mlp(params: dict[str, Any], n_features: int, n_samples: int) -> tuple[BaseEstimator, dict[str, Any]]:
    # a ReLU network is piecewise linear: it bends at a dead zone or a saturation where a polynomial
    # smooths over it and boosted trees leave steps; L-BFGS suits a few thousand samples
    grid: dict[str, Any] = {}
    width, layers = params.pop("width", 64), params.pop("layers", 2)
    if isinstance(width, list) or isinstance(layers, list):
        grid["regressor__mlp__hidden_layer_sizes"] = [(w,) * n for w in _listed(width) for n in _listed(layers)]
        shape = {}
    else:
        shape = {"hidden_layer_sizes": (width,) * layers}
    params = _split({"alpha": 1e-2, "max_iter": 500, **shape, **params}, "regressor__mlp__", grid)
    return Pipeline([("scale", StandardScaler()),
                     ("mlp", MLPRegressor(solver="lbfgs", random_state=SEED, **params))]), grid


@_registered(REGRESSORS, "decision_tree")
def _tree(params: dict[str, Any], n_features: int, n_samples: int) -> tuple[BaseEstimator, dict[str, Any]]:
    grid = {"regressor__max_depth": params.pop("max_depth", None) or [4, 8, 16]}
    params = _split(params, "regressor__", grid)
    return DecisionTreeRegressor(random_state=SEED, **params), grid


@_registered(CLASSIFIERS, "logistic")
def _logistic_classifier(params: dict[str, Any], n_features: int, n_samples: int
                         ) -> tuple[BaseEstimator, dict[str, Any]]:
    grid = {"poly__degree": params.pop("degree", None) or [d for d in _degrees(n_features, n_samples) if d <= 3],
            "logistic__C": params.pop("C", None) or [1.0, 100.0]}
    params = _split(params, "logistic__", grid)
    return Pipeline([("scale", StandardScaler()), ("poly", PolynomialFeatures(include_bias=False)),
                     ("post", StandardScaler()),
                     ("logistic", LogisticRegression(class_weight="balanced", max_iter=5000, **params))]), grid


@_registered(CLASSIFIERS, "knn")
def _knn_classifier(params: dict[str, Any], n_features: int, n_samples: int) -> tuple[BaseEstimator, dict[str, Any]]:
    grid = {"knn__n_neighbors": params.pop("n_neighbors", None) or [1, 3, 5]}
    params = _split(params, "knn__", grid)
    return Pipeline([("scale", StandardScaler()), ("knn", KNeighborsClassifier(weights="distance", **params))]), grid


@_registered(CLASSIFIERS, "gradient_boosting")
def _boosting_classifier(params: dict[str, Any], n_features: int, n_samples: int
                         ) -> tuple[BaseEstimator, dict[str, Any]]:
    grid = {"max_iter": params.pop("max_iter", None) or [200]}
    params = _split(params, "", grid)
    return HistGradientBoostingClassifier(class_weight="balanced", random_state=SEED, **params), grid


@_registered(CLASSIFIERS, "gaussian_process")
def _gaussian_process_classifier(params: dict[str, Any], n_features: int, n_samples: int
                                 ) -> tuple[BaseEstimator, dict[str, Any]]:
    grid: dict[str, Any] = {}
    params = _split(params, "gp__", grid)
    return Pipeline([("scale", StandardScaler()),
                     ("gp", GaussianProcessClassifier(random_state=SEED, **params))]), grid


@_registered(CLASSIFIERS, "decision_tree")
def _tree_classifier(params: dict[str, Any], n_features: int, n_samples: int
                     ) -> tuple[BaseEstimator, dict[str, Any]]:
    grid = {"max_depth": params.pop("max_depth", None) or [2, 4, 8]}
    params = _split(params, "", grid)
    return DecisionTreeClassifier(class_weight="balanced", random_state=SEED, **params), grid


# The pipeline spec validates estimator names without importing scikit-learn: its lists must name exactly
# the builders registered here, in the same order (the order the spec's schema and errors show them in).
if tuple(REGRESSORS) != ESTIMATOR_NAMES or tuple(CLASSIFIERS) != CLASSIFIER_NAMES:
    raise ImportError(f"spec.ESTIMATORS {ESTIMATOR_NAMES} / spec.CLASSIFIERS {CLASSIFIER_NAMES} do not match the "
                      f"registered builders {tuple(REGRESSORS)} / {tuple(CLASSIFIERS)}")


def regressor(name: str, params: dict[str, Any], n_features: int, n_samples: int, own: int = 0
              ) -> tuple[BaseEstimator, dict[str, list[Any]]]:
    """An unfitted regressor (targets standardised) and its cross-validation grid.

    `inputs` (a forward model's parameter: "all", "action" or both as a list, for cross-validation to
    choose) says whether the model sees its level's own state s_j(t) (the first `own` columns) or only the
    action: a joystick's reading is a function of where the hand holds it, whatever it read before, and a
    model that must learn to ignore s_j(t) from a few hundred samples learns it less well.
    """
    params = dict(params)
    inputs = params.pop("inputs", "all")
    for choice in inputs if isinstance(inputs, list) else [inputs]:
        if choice not in INPUTS:
            raise ValueError(f"inputs must be one of {', '.join(INPUTS)} (or a list of them), got {choice!r}")
        if choice == "action" and not 0 < own < n_features:
            raise ValueError("inputs: action is for forward models, whose first inputs are the level's own state")
    if name not in REGRESSORS:
        raise ValueError(f"unknown estimator {name!r}")
    model, grid = REGRESSORS[name](params, n_features, n_samples)
    if inputs != "all":
        columns = {"all": list(range(n_features)), "action": list(range(own, n_features))}
        choices = inputs if isinstance(inputs, list) else [inputs]
        grid = {k.replace("regressor__", "regressor__model__", 1): v for k, v in grid.items()}
        grid["regressor__inputs__transformers"] = [[(c, "passthrough", columns[c])] for c in choices]
        model = Pipeline([("inputs", ColumnTransformer([(choices[0], "passthrough", columns[choices[0]])])),
                          ("model", model)])
    return TransformedTargetRegressor(regressor=model, transformer=StandardScaler()), _as_lists(grid)


def classifier(name: str, params: dict[str, Any], n_features: int, n_samples: int
               ) -> tuple[BaseEstimator, dict[str, list[Any]]]:
    """An unfitted, class-balanced classifier and its cross-validation grid."""
    if name not in CLASSIFIERS:
        raise ValueError(f"unknown classifier {name!r}")
    model, grid = CLASSIFIERS[name](dict(params), n_features, n_samples)
    return model, _as_lists(grid)


def _split(params: dict[str, Any], prefix: str, grid: dict[str, Any]) -> dict[str, Any]:
    """Parameters given as lists join the cross-validation grid; the rest are fixed."""
    for key in [k for k, v in params.items() if isinstance(v, list)]:
        grid[prefix + key] = params.pop(key)
    return params


def _listed(value: Any) -> list[Any]:
    return value if isinstance(value, list) else [value]


def _as_lists(grid: dict[str, Any]) -> dict[str, list[Any]]:
    return {k: v if isinstance(v, list) else [v] for k, v in grid.items()}


def postprocess(Y: np.ndarray, types: list[Variable]) -> np.ndarray:
    """Predictions in their variables' own type and range: clipped, integers rounded, booleans 0/1."""
    Y = np.array(Y, dtype=np.float64, copy=True).reshape(len(Y), len(types))
    for k, var in enumerate(types):
        if var.type == "bool":
            Y[:, k] = Y[:, k] > 0.5
        else:
            if var.range is not None:
                Y[:, k] = np.clip(Y[:, k], *var.range)
            if var.type == "int":
                Y[:, k] = np.rint(Y[:, k])
    return Y


@dataclass
class FittedRegressor:
    model: BaseEstimator
    params: dict[str, Any]
    oof: np.ndarray             # out-of-fold predictions (post-processed), for honest metrics and noise
    covariance: np.ndarray      # residual covariance of the out-of-fold predictions: the noise model


@dataclass
class FittedClassifier:
    model: BaseEstimator
    params: dict[str, Any]
    oof: np.ndarray | None      # out-of-fold predictions; None where too few samples of a class


@contextmanager
def _quiet() -> Iterator[None]:
    """Cross-validation tries poor hyper-parameters on purpose; their convergence warnings are noise. So
    are ill-conditioning warnings: a variable some demonstrations never change makes polynomial columns
    collinear, which the ridge penalty is there to handle."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        warnings.simplefilter("ignore", LinAlgWarning)
        yield


def _cross_validate(model: BaseEstimator, grid: dict[str, list[Any]], X: np.ndarray, y: np.ndarray, folds: Any,
                    score: Callable[[np.ndarray, np.ndarray], float], slow: bool = False
                    ) -> tuple[dict[str, Any], np.ndarray]:
    """(the grid's best parameters, the out-of-fold predictions made with them): GridSearchCV's choice —
    the best mean of `score` over the folds, the first of equals, a candidate that cannot be fitted passed
    over — from the same fits that give the predictions, where GridSearchCV then cross_val_predict fit
    the chosen candidate's folds twice."""
    return _start_cross_validation(model, grid, X, y, folds, slow)(score)


def _start_cross_validation(model: BaseEstimator, grid: dict[str, list[Any]], X: np.ndarray, y: np.ndarray,
                            folds: Any, slow: bool = False
                            ) -> Callable[[Callable[[np.ndarray, np.ndarray], float]], tuple[dict[str, Any], np.ndarray]]:
    """`_cross_validate` begun: every (candidate, fold) fit is one task — for a `slow` family inside
    `folds_as_tasks` (a Dask cluster's joblib backend), all of them at once; inside `local_workers`, sent to
    the worker processes now, so that other work (another family's folds) runs beside them; else in this
    process. The returned function waits for the fits and makes the choice by its `score`."""
    splits = list(folds.split(X, y))
    candidates = list(ParameterGrid(grid))
    pool = local_pool()
    if _is_plain_polynomial(model, grid):
        predictions = _polynomial_fold_predictions(model, candidates, X, y, splits)
        gather: Callable[[], list[Any]] = lambda: predictions  # noqa: E731
    elif pool is not None:
        futures = [pool.submit(_fold_prediction, clone(model).set_params(**candidate), X, y, train, test)
                   for candidate in candidates for train, test in splits]
        gather = lambda: [f.result() for f in futures]  # noqa: E731
    else:
        def gather() -> list[Any]:
            backend = _FOLD_BACKEND.get() if slow else None
            with parallel_config(backend=backend or "sequential", n_jobs=-1 if backend else 1):
                return Parallel()(delayed(_fold_prediction)(clone(model).set_params(**candidate), X, y, train, test)
                                  for candidate in candidates for train, test in splits)

    def choose(score: Callable[[np.ndarray, np.ndarray], float]) -> tuple[dict[str, Any], np.ndarray]:
        predictions = gather()
        best: tuple[float, dict[str, Any], np.ndarray] | None = None
        for c, candidate in enumerate(candidates):
            parts = predictions[c * len(splits):(c + 1) * len(splits)]
            failed = next((p for p in parts if isinstance(p, ValueError)), None)
            if failed is not None:
                if len(candidates) == 1:
                    raise failed
                continue            # GridSearchCV's error_score=nan: a candidate that cannot be fitted is passed over
            oof = np.empty((len(X), *parts[0].shape[1:]), dtype=parts[0].dtype)
            for (_, test), part in zip(splits, parts):
                oof[test] = part
            mean = float(np.mean([score(y[test], oof[test]) for _, test in splits]))
            if best is None or mean > best[0]:
                best = (mean, candidate, oof)
        if best is None:
            raise ValueError("no candidate of the cross-validation grid could be fitted")
        return best[1], best[2]

    return choose


def _fold_prediction(model: BaseEstimator, X: np.ndarray, y: np.ndarray, train: np.ndarray, test: np.ndarray
                     ) -> np.ndarray | ValueError:
    """One fold of cross_val_predict: fitted on `train`, predicting `test`; a candidate that cannot be fitted
    gives its ValueError (passed over, as GridSearchCV's error_score=nan does)."""
    with _quiet():
        try:
            return model.fit(X[train], y[train]).predict(X[test])
        except ValueError as err:
            return err


_POLY_GRID = frozenset({"regressor__poly__degree", "regressor__ridge__alpha"})


def _is_plain_polynomial(model: BaseEstimator, grid: dict[str, list[Any]]) -> bool:
    """Whether `model` is the polynomial family exactly as `_polynomial` builds it with no parameter of the
    spec's beyond degree and alpha (target scaling, input scaling, polynomial features, ridge), so that its
    cross-validation can be solved in closed form by `_polynomial_fold_predictions`."""
    if not (isinstance(model, TransformedTargetRegressor) and set(grid) <= _POLY_GRID
            and isinstance(model.transformer, StandardScaler) and isinstance(model.regressor, Pipeline)
            and [name for name, _ in model.regressor.steps] == ["scale", "poly", "ridge"]):
        return False
    scale, poly, ridge = (step for _, step in model.regressor.steps)
    same = [(model.transformer, StandardScaler(), ()), (scale, StandardScaler(), ()),
            (poly, PolynomialFeatures(include_bias=False), ("degree",)), (ridge, Ridge(), ("alpha",))]
    return all(type(got) is type(default)
               and {k: v for k, v in got.get_params().items() if k not in free} ==
               {k: v for k, v in default.get_params().items() if k not in free}
               for got, default, free in same)


def _polynomial_fold_predictions(model: BaseEstimator, candidates: list[dict[str, Any]], X: np.ndarray,
                                 y: np.ndarray, splits: list[tuple[np.ndarray, np.ndarray]]
                                 ) -> list[np.ndarray | ValueError]:
    """`_fold_prediction` for every (candidate, fold) of a plain polynomial (`_is_plain_polynomial`), in that
    order, without a scikit-learn fit each: per fold the features are scaled and expanded once at the highest
    degree (PolynomialFeatures orders its columns by degree, so a lower degree's are the leading ones), and
    each (degree, alpha) is Ridge's own cholesky solve of the centred normal equations. Its validation of
    every fit was 5 ms of the 5.3 ms a fit took. Where Ridge would not take that path (more features than
    samples, a matrix the solve rejects), that candidate's fold is fitted by scikit-learn."""
    poly = model.regressor.named_steps["poly"]
    degree_of = [int(c.get("regressor__poly__degree", poly.degree)) for c in candidates]
    alpha_of = [float(c.get("regressor__ridge__alpha", model.regressor.named_steps["ridge"].alpha))
                for c in candidates]
    top = max(degree_of)
    width = {d: _n_poly(X.shape[1], d) - 1 for d in set(degree_of)}
    results: dict[tuple[int, int], np.ndarray | ValueError] = {}
    y2 = y.reshape(len(y), -1)
    for f, (train, test) in enumerate(splits):
        x_scaler, y_scaler = StandardScaler().fit(X[train]), StandardScaler().fit(y2[train])
        expand = PolynomialFeatures(degree=top, include_bias=False).fit(x_scaler.transform(X[train]))
        features_train = expand.transform(x_scaler.transform(X[train]))
        features_test = expand.transform(x_scaler.transform(X[test]))
        target = y_scaler.transform(y2[train])
        for d in sorted(set(degree_of)):
            A, B = features_train[:, :width[d]], features_test[:, :width[d]]
            offset, target_offset = A.mean(axis=0), target.mean(axis=0)
            centred = A - offset
            gram, moment = centred.T @ centred, centred.T @ (target - target_offset)
            for c in (c for c in range(len(candidates)) if degree_of[c] == d):
                if width[d] > len(train):
                    results[c, f] = _fold_prediction(clone(model).set_params(**candidates[c]), X, y, train, test)
                    continue
                system = gram.copy()
                system.flat[:: width[d] + 1] += alpha_of[c]
                try:
                    coef = scipy_linalg.solve(system, moment, assume_a="pos", overwrite_a=True)
                except scipy_linalg.LinAlgError:
                    results[c, f] = _fold_prediction(clone(model).set_params(**candidates[c]), X, y, train, test)
                    continue
                scaled = B @ coef + (target_offset - offset @ coef)
                results[c, f] = y_scaler.inverse_transform(scaled).reshape(len(test), *y.shape[1:])
    return [results[c, f] for c in range(len(candidates)) for f in range(len(splits))]


SLOW_FAMILIES = frozenset({"gradient_boosting", "mlp", "gaussian_process"})   # fits of 0.1 s and more: a task each


def slow_family(estimator: str | list[str]) -> bool:
    """Whether an estimator choice (one family, or a list for cross-validation to choose from) holds a slow one."""
    return bool(set(_listed(estimator)) & SLOW_FAMILIES)
_FOLD_BACKEND: ContextVar[str | None] = ContextVar("fold_backend", default=None)


@contextmanager
def folds_as_tasks(backend: str) -> Iterator[None]:
    """Within it, the cross-validation fits of the slow families are handed to the joblib `backend` all at
    once: "dask" on a cluster (`learn.distributed`), each a task on the workers. Only those: the final fits
    and the quick families stay in this process (their 2 ms fits cost more to send), so the models are those
    of one process."""
    token = _FOLD_BACKEND.set(backend)
    try:
        yield
    finally:
        _FOLD_BACKEND.reset(token)


def usable_cores() -> int:
    """The cores this process may run on (its affinity, where the platform tells it)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


class WorkerError(IchainError):
    """A worker process of `local_workers` that died (killed, or out of memory) before its fits were done."""

    exit_code = EXIT_FAILED


class Workers:
    """The worker processes of `local_workers` and what runs on them: `submit` hands a call over at once (the
    folds of a slow family, which this process then waits for); `fill` hands calls over from a thread of its
    own whenever fewer calls than workers are running, so that they take up the time the workers would
    otherwise idle (while this process makes a final fit, or between two models' folds) and never hold up the
    folds by more than the calls already running."""

    def __init__(self, pool: Executor, width: int) -> None:
        self.pool, self.width = pool, width
        self._running = 0
        self._change = threading.Condition()

    def submit(self, call: Callable[..., Any], *args: Any) -> Future[Any]:
        with self._change:
            self._running += 1
        try:
            future = self.pool.submit(call, *args)
        except BaseException:
            self._finished(None)
            raise
        future.add_done_callback(self._finished)
        return future

    def _finished(self, _: Future[Any] | None) -> None:
        with self._change:
            self._running -= 1
            self._change.notify_all()

    def fill(self, calls: list[tuple[Callable[..., Any], tuple[Any, ...]]]) -> Filling:
        filling = Filling([Future() for _ in calls], self._change)
        threading.Thread(target=self._feed, args=(calls, filling), daemon=True, name="ichain-fill").start()
        return filling

    def _feed(self, calls: list[tuple[Callable[..., Any], tuple[Any, ...]]], filling: Filling) -> None:
        for outcome, (call, args) in zip(filling.outcomes, calls):
            with self._change:
                self._change.wait_for(lambda: filling.stopped or self._running < self.width)
                if filling.stopped:
                    outcome.cancel()
                    continue
            try:
                inner = self.submit(call, *args)
            except BaseException as err:    # a broken or closed pool: the waiter sees why
                outcome.set_exception(err)
                continue
            inner.add_done_callback(functools.partial(_settle, outcome))


@dataclass
class Filling:
    """The calls of one `Workers.fill`: call k's outcome at `outcomes[k]`; `stop` hands no more of them over."""

    outcomes: list[Future[Any]]
    _change: threading.Condition
    stopped: bool = False

    def stop(self) -> None:
        with self._change:
            self.stopped = True
            self._change.notify_all()


def _settle(outcome: Future[Any], inner: Future[Any]) -> None:
    err = inner.exception()
    if err is not None:
        outcome.set_exception(err)
    else:
        outcome.set_result(inner.result())


_LOCAL_POOL: ContextVar[Workers | None] = ContextVar("local_pool", default=None)


def local_pool() -> Workers | None:
    """The worker processes of the enclosing `local_workers`, if any (none on a Dask cluster, `folds_as_tasks`)."""
    return _LOCAL_POOL.get() if _FOLD_BACKEND.get() is None else None


def _in_worker() -> None:
    # a forked worker inherits the pool's handle: its own fits run in it, never sent on
    _LOCAL_POOL.set(None)
    # one thread per worker, the workers being the parallelism. Not inherited where the pool forked from another
    # thread than the one that set the limit (OpenMP's thread count is per thread): HistGradientBoosting then
    # ran two threads in each worker and the car game's folds took 10 s instead of 0.5
    threadpool_limits(1)
    # a worker outlives a killed `ichain learn` (kill -9: no shutdown): each holds the other's end of the task
    # queue open, so neither sees it close; it leaves once its parent has gone
    parent = os.getppid()

    def leave_with_parent() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=leave_with_parent, daemon=True, name="ichain-orphan-watch").start()


@contextmanager
def local_workers(n: int) -> Iterator[None]:
    """Within it, `local_pool()` is a `Workers` of `n` processes forked from this one (`ichain learn --jobs`):
    `fit.learn` fits its units there, and the cross-validation fits of every family not solved in closed form
    (all but the plain polynomial) go there, many at once (a logistic grid's 30 fits of 10 ms each gain too,
    where a Dask task's cost would not pay). Forked, so they start with this process's imports (a fresh
    interpreter spends seconds importing scikit-learn, more than the fits it would take over). Every fit is
    the one this process would make, so the store is the same. With n < 2, or where processes cannot be
    forked, everything stays in this process. A worker that dies is a `WorkerError`."""
    if n < 2 or "fork" not in multiprocessing.get_all_start_methods():
        yield
        return
    with ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("fork"),
                             initializer=_in_worker) as pool:
        token = _LOCAL_POOL.set(Workers(pool, n))
        try:
            yield
        except BrokenProcessPool as err:   # from a result, or from a submit once the pool is broken
            raise WorkerError("a worker process died before its cross-validation fits were done (killed, or out "
                              "of memory); nothing was written to the store", where="--jobs",
                              hint="run it again, or with --jobs 1 to fit in one process") from err
        finally:
            _LOCAL_POOL.reset(token)


def _neg_mse(y: np.ndarray, pred: np.ndarray) -> float:
    return -float(mean_squared_error(y, pred))


def fit_regressor(name: str, params: dict[str, Any], X: np.ndarray, Y: np.ndarray,
                  types: list[Variable], own: int = 0) -> FittedRegressor:
    """Fit with hyper-parameters by K-fold cross-validation; noise from out-of-fold residuals. `own`: how
    many leading columns of X are the level's own state (a forward model's s_j(t))."""
    return _start_regressor(name, params, X, Y, types, own)().fit()


@dataclass
class _Validated:
    """A family's cross-validation done: its best parameters and their out-of-fold predictions; `fit` makes
    the final fit on all the data (only the chosen family's is made)."""

    model: BaseEstimator
    best: dict[str, Any]
    oof: np.ndarray
    X: np.ndarray
    Y: np.ndarray

    def fit(self) -> FittedRegressor:
        with _quiet():
            self.model.set_params(**self.best)
            self.model.fit(self.X, self.Y)
        residual = self.Y - self.oof
        cov = (np.atleast_2d(np.cov(residual, rowvar=False)) if len(self.X) > 1
               else np.zeros((self.Y.shape[1], self.Y.shape[1])))
        chosen = {k.split("__")[-1]: v for k, v in self.best.items()}
        if "transformers" in chosen:
            chosen["inputs"] = chosen.pop("transformers")[0][0]
        return FittedRegressor(self.model, chosen, self.oof, cov)


def _start_regressor(name: str, params: dict[str, Any], X: np.ndarray, Y: np.ndarray, types: list[Variable],
                     own: int = 0) -> Callable[[], _Validated]:
    """`fit_regressor` begun: the cross-validation started (inside `local_workers`, a slow family's folds sent
    to the workers), so that several families' folds run at once; what it returns waits for them. The final
    fit is made in this process, the one that serialises the model, never in a fold's worker: a model that
    came back from another process holds other objects' identities (strings shared or not), so its skops
    file, and the store, would differ in bytes."""
    model, grid = regressor(name, params, X.shape[1], len(X), own)
    folds = KFold(n_splits=min(5, len(X)), shuffle=True, random_state=SEED)
    choose = _start_cross_validation(model, grid, X, Y, folds, slow=name in SLOW_FAMILIES)

    def validated() -> _Validated:
        with _quiet():
            best, raw = choose(_neg_mse)
        return _Validated(model, best, postprocess(raw, types), X, Y)

    return validated


def choose_regressor(names: str | list[str], params: dict[str, Any], X: np.ndarray, Y: np.ndarray,
                     types: list[Variable], own: int = 0) -> tuple[str, FittedRegressor, dict[str, float]]:
    """(the estimator, fitted, and every candidate's cross-validated error) for one estimator or the best of a
    list. `params` holds the keys all candidates share and, under a candidate's name, its own. The error
    compared is the out-of-fold mean squared error, each output scaled by its variance; only the chosen
    family is fitted on all the data. Inside `local_workers` every slow family's folds go to the workers at
    once."""
    names = [names] if isinstance(names, str) else list(names)
    shared = {k: v for k, v in params.items() if k not in names}
    scale = np.maximum(np.var(Y, axis=0), 1e-12)
    started = [_start_regressor(name, {**shared, **params.get(name, {})}, X, Y, types, own) for name in names]
    best: tuple[str, _Validated] | None = None
    scores: dict[str, float] = {}
    for name, validated in zip(names, started):
        done = validated()
        scores[name] = float(np.mean(np.mean((Y - done.oof) ** 2, axis=0) / scale))
        if best is None or scores[name] < scores[best[0]]:
            best = (name, done)
    assert best is not None
    return best[0], best[1].fit(), scores


def fit_classifier(name: str, params: dict[str, Any], X: np.ndarray, y: np.ndarray) -> FittedClassifier:
    """Fit a class-balanced classifier; with a single class seen, a constant one (and say so)."""
    y = y.astype(bool).ravel()
    counts = np.bincount(y.astype(int), minlength=2)
    if counts.min() == 0:
        model = DummyClassifier(strategy="constant", constant=bool(y[0])).fit(X, y)
        return FittedClassifier(model, {"constant": bool(y[0])}, None)
    model, grid = classifier(name, params, X.shape[1], len(X))
    oof = None
    best = {k: v[0] for k, v in grid.items()}
    with _quiet():
        if counts.min() >= 2:
            folds = StratifiedKFold(n_splits=int(min(5, counts.min())), shuffle=True, random_state=SEED)
            best, raw = _cross_validate(model, grid, X, y, folds, _balanced_accuracy, slow=name in SLOW_FAMILIES)
            model.set_params(**best)
            oof = raw.astype(bool)
        else:
            model.set_params(**best)
        model.fit(X, y)
    return FittedClassifier(model, {k.split("__")[-1]: v for k, v in best.items()}, oof)


def _balanced_accuracy(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """scikit-learn's balanced_accuracy_score of boolean labels, the same float (the mean of the recalls of the
    classes y_true holds), without its validation (0.8 ms a call, 30 calls a classifier's grid)."""
    t, p = np.asarray(y_true, dtype=bool).ravel(), np.asarray(y_pred, dtype=bool).ravel()
    recalls = [np.count_nonzero(p[t == c] == c) / n for c in (False, True) if (n := np.count_nonzero(t == c))]
    return float(np.mean(recalls))


def balanced_accuracy(y_true: np.ndarray, y_pred: np.ndarray) -> float | None:
    y_true, y_pred = np.asarray(y_true, dtype=bool).ravel(), np.asarray(y_pred, dtype=bool).ravel()
    if len(y_true) == 0:
        return None
    if y_true.all() or not y_true.any():
        return float(np.mean(y_true == y_pred))
    return _balanced_accuracy(y_true, y_pred)


def regression_metrics(Y: np.ndarray, pred: np.ndarray, names: list[str]) -> dict[str, Any]:
    """RMSE per output in its own units, and R² per output (None for a constant output)."""
    err = Y - pred
    rmse = np.sqrt(np.mean(err**2, axis=0))
    var = np.var(Y, axis=0)
    r2 = [float(1 - np.mean(err[:, k] ** 2) / var[k]) if var[k] > 1e-12 else None for k in range(Y.shape[1])]
    return {"rmse": {n: float(v) for n, v in zip(names, rmse)}, "r2": dict(zip(names, r2))}


PARAM_ROLES = ("forward", "inverse", "activation", "deactivation", "passive", "joint")


def estimator_param_problems(p: SpecPipeline) -> list[tuple[str, str]]:
    """(key path, problem) for every `estimator: params:` entry no estimator would take: a role that is not a
    model's, or a parameter the chosen estimator (each of a list of them) has no use for — found by building
    the estimator with the parameters and setting its cross-validation grid, nothing fitted, so a typo is
    named at `pipeline check` rather than deep inside `learn`."""
    problems: list[tuple[str, str]] = []
    for i, edge in enumerate(p.interactions):
        choice = edge.estimator
        for role, params in choice.params.items():
            where = f"interactions[{i}].estimator.params.{role}"
            if role not in PARAM_ROLES:
                problems.append((where, f"no model is called '{role}' ({did_you_mean(role, PARAM_ROLES)})"))
                continue
            chosen = {"forward": choice.forward, "inverse": choice.inverse, "activation": choice.activation,
                      "deactivation": choice.deactivation, "passive": choice.forward, "joint": choice.forward}[role]
            names = [chosen] if isinstance(chosen, str) else list(chosen)
            shared = {k: v for k, v in params.items() if k not in names}
            for name in names:
                own = params.get(name, {})
                try:
                    if not isinstance(own, dict):
                        raise ValueError(f"params under an estimator's name are a mapping, got {own!r}")
                    given = {**shared, **own}
                    if role in ("activation", "deactivation"):
                        model, grid = classifier(name, given, 3, 100)
                    else:
                        model, grid = regressor(name, given, 3, 100, own=1)
                    model.set_params(**{k: v[0] for k, v in grid.items() if v})
                except (TypeError, ValueError) as err:
                    problems.append((where, _param_problem(name, role, err)))
    return problems


def _param_problem(name: str, role: str, err: Exception) -> str:
    """The estimator's complaint, naming the parameter and the closest it has where it is one it lacks."""
    found = re.search(r"(?:unexpected keyword argument|Invalid parameter) '(\w+)'", str(err))
    if found:
        bad = found.group(1).rsplit("__", 1)[-1]
        build = classifier(name, {}, 3, 100) if role in ("activation", "deactivation") else regressor(name, {}, 3, 100)
        known = sorted({k.rsplit("__", 1)[-1] for k in build[0].get_params(deep=True)} | {"inputs"})
        return f"{name} has no parameter '{bad}' ({did_you_mean(bad, known)})"
    text = str(err).splitlines()[0] if str(err) else type(err).__name__
    return f"{name} cannot take these parameters: " + (text if len(text) <= 300 else text[:300] + "...")


def check_estimator_params(p: SpecPipeline) -> None:
    """Raise SpecError for the first of `estimator_param_problems` (saying how many more there are)."""
    problems = estimator_param_problems(p)
    if problems:
        raise first_of(SpecError, problems, file=p.source.name if p.source else p.name)


def final_estimator(model: Any) -> Any:
    """The estimator at the bottom of ichain's wrappers (target scaling, pipelines, one model per output)."""
    while True:
        inner = (getattr(model, "regressor_", None) or getattr(model, "regressor", None)
                 if isinstance(model, TransformedTargetRegressor) else
                 model.steps[-1][1] if isinstance(model, Pipeline) else
                 model.estimator if isinstance(model, MultiOutputRegressor) else None)
        if inner is None:
            return model
        model = inner


def fitted_problem(model: Any, estimator: str, classifier_role: bool, inputs: int, outputs: int) -> str | None:
    """What is wrong with a loaded model for a store entry saying `estimator` (a family name, or "numeric" for
    an inverse by its forward model), the role's kind and its numbers of inputs and outputs — or None. A model
    skops trusts by default (a DummyRegressor, a KMeans) planted in place of ichain's would load, and fail
    only mid-run; probed here with one row of zeros."""
    from sklearn.base import is_classifier, is_regressor

    kind = "classifier" if classifier_role else "regressor"
    if not (is_classifier(model) if classifier_role else is_regressor(model)):
        return f"holds a {type(model).__name__}, not a {kind}"
    final = final_estimator(model)
    if classifier_role and isinstance(final, DummyClassifier):
        pass                                           # a constant classifier: an edge seen in one state only
    elif estimator != "numeric":
        try:
            built = (classifier if classifier_role else regressor)(estimator, {}, max(inputs, 1), 100)[0]
        except ValueError:
            return f"names estimator {estimator!r}, which ichain does not build"
        want = type(final_estimator(built))
        if type(final) is not want:
            return f"holds a {type(final).__name__} where estimator {estimator!r} makes a {want.__name__}"
    if getattr(model, "n_features_in_", None) != inputs:
        return f"takes {getattr(model, 'n_features_in_', '?')} inputs, its entry names {inputs}"
    try:
        with _quiet():
            probe = np.asarray(model.predict_proba(np.zeros((1, inputs))) if classifier_role
                               else model.predict(np.zeros((1, inputs))))
    except Exception as err:  # noqa: BLE001 -- any failure of a planted model is the file's fault
        return f"cannot predict ({type(err).__name__}: {err})"
    if classifier_role:
        classes = np.asarray(getattr(model, "classes_", [])).tolist()
        if not set(classes) <= {0, 1}:             # False == 0, True == 1
            return f"predicts the classes {classes[:4]}, not true and false"
    elif probe.size != outputs:
        return f"predicts {probe.size} values, its entry names {outputs}"
    return None
