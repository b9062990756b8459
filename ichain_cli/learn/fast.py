"""Fitted scikit-learn models of the kinds ichain fits, evaluated with plain numpy: a control step's row at a time.

A planner and the interaction filter ask each model about one state at a time, dozens of times a
control step; scikit-learn validates its input on every call (types, dataframes, feature names,
fitted checks), which costs far more than the arithmetic of a scaler, polynomial features and a
linear map. `compile_model` reads the fitted attributes of the estimators ichain's `learn.estimators`
builds — Pipeline, ColumnTransformer passthrough, StandardScaler, PolynomialFeatures, Ridge,
LogisticRegression (binary), histogram gradient boosting (squared-error regression, binary
classification, numeric features) per output, a regression network (MLPRegressor) and
TransformedTargetRegressor — into one function of the input array. Any other estimator (nearest
neighbours, a Gaussian process) gives None and is called through
scikit-learn as before; the results are the same to rounding (tests/learn/test_fast.py).
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import expit
from sklearn.compose import ColumnTransformer, TransformedTargetRegressor
from sklearn.ensemble import HistGradientBoostingClassifier, HistGradientBoostingRegressor
from sklearn.linear_model import LogisticRegression, Ridge
from sklearn.multioutput import MultiOutputRegressor
from sklearn.neural_network import MLPRegressor
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import FunctionTransformer, PolynomialFeatures, StandardScaler

Transform = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Compiled:
    """`predict(X)` as the model's own; for a binary classifier also `proba(X)`, P(classes_[1]) per row.
    `batched`: as quick as scikit-learn on thousands of rows too — not so where boosted trees are involved
    (numpy walks every tree level by level for every row; scikit-learn's Cython follows each row's path)."""

    predict: Transform
    proba: Transform | None = None
    batched: bool = True


_CACHE: weakref.WeakKeyDictionary[Any, Compiled | None] = weakref.WeakKeyDictionary()


def compile_model(model: Any) -> Compiled | None:
    """The model as numpy functions, or None where it holds an estimator this module does not read.
    Cached per model object (a store loads each model once)."""
    try:
        return _CACHE[model]
    except (KeyError, TypeError):
        pass
    found = _compile(model)
    try:
        _CACHE[model] = found
    except TypeError:   # not weakly referenceable: compiled again next time
        pass
    return found


def _compile(model: Any) -> Compiled | None:
    if isinstance(model, TransformedTargetRegressor):
        inner = _compile(model.regressor_)
        scaler = model.transformer_
        if inner is None or not isinstance(scaler, StandardScaler):
            return None
        back = _scaler(scaler, inverse=True)
        one_dimensional = getattr(model, "_training_dim", 2) == 1

        def predict(X: np.ndarray) -> np.ndarray:
            y = inner.predict(X)
            y = back(y.reshape(len(X), -1))
            return y[:, 0] if one_dimensional else y

        return Compiled(predict, batched=inner.batched)
    if isinstance(model, Pipeline):
        before = _chain([_transform(step) for _, step in model.steps[:-1]])
        final = _compile(model.steps[-1][1])
        if before is None or final is None:
            return None
        return Compiled(lambda X: final.predict(before(X)),
                        (lambda X: final.proba(before(X))) if final.proba is not None else None, final.batched)
    if isinstance(model, Ridge):
        coef, intercept = np.asarray(model.coef_, dtype=float), np.asarray(model.intercept_, dtype=float)
        return Compiled(lambda X: X @ coef.T + intercept)
    if isinstance(model, LogisticRegression) and len(model.classes_) == 2:
        coef, intercept = np.asarray(model.coef_, dtype=float)[0], float(np.asarray(model.intercept_).ravel()[0])
        classes = model.classes_

        def proba(X: np.ndarray) -> np.ndarray:
            return 0.5 * (1.0 + np.tanh(0.5 * (X @ coef + intercept)))   # the logistic, without overflow

        return Compiled(lambda X: classes[(X @ coef + intercept > 0).astype(int)], proba)
    if isinstance(model, MLPRegressor) and model.activation in _ACTIVATIONS:
        return Compiled(_network(model))
    if isinstance(model, MultiOutputRegressor):
        parts = [_compile(m) for m in model.estimators_]
        if any(part is None for part in parts):
            return None
        return Compiled(lambda X: np.column_stack([part.predict(X) for part in parts]),  # type: ignore[union-attr]
                        batched=all(part.batched for part in parts))  # type: ignore[union-attr]
    if isinstance(model, HistGradientBoostingRegressor) and type(model._loss).__name__ == "HalfSquaredError":
        raw = _boosted(model)
        return Compiled(raw, batched=False) if raw is not None else None
    if isinstance(model, HistGradientBoostingClassifier) and type(model._loss).__name__ == "HalfBinomialLoss":
        raw = _boosted(model)
        if raw is None:
            return None
        classes = model.classes_
        return Compiled(lambda X: classes[(raw(X) > 0).astype(int)], lambda X: 0.5 * (1.0 + np.tanh(0.5 * raw(X))),
                        batched=False)
    return None


def _relu(X: np.ndarray) -> None:
    np.maximum(X, 0, out=X)


def _tanh(X: np.ndarray) -> None:
    np.tanh(X, out=X)


def _logistic(X: np.ndarray) -> None:
    expit(X, out=X)


_ACTIVATIONS: dict[str, Callable[[np.ndarray], None]] = {"relu": _relu, "tanh": _tanh, "logistic": _logistic,
                                                         "identity": lambda X: None}


def _network(model: MLPRegressor) -> Transform:
    """A fitted network's forward pass, the operations of scikit-learn's own in their order (the same
    numbers to the bit): per layer X @ W + b in place, the hidden activation between layers, an identity
    output; one output comes back flat."""
    coefs = [np.asarray(c) for c in model.coefs_]
    intercepts = [np.asarray(b) for b in model.intercepts_]
    hidden, out = _ACTIVATIONS[model.activation], _ACTIVATIONS[model.out_activation_]

    def forward(X: np.ndarray) -> np.ndarray:
        a = X
        for i, (w, b) in enumerate(zip(coefs, intercepts)):
            a = a @ w
            a += b
            if i != len(coefs) - 1:
                hidden(a)
        out(a)
        return a.ravel() if a.shape[1] == 1 else a

    return forward


def _boosted(model: Any) -> Transform | None:
    """A fitted histogram gradient boosting model's raw prediction (the baseline plus every tree's leaf),
    all trees walked at once: one array step per level. None for categorical features or several trees
    per iteration (multi-class)."""
    if model.n_trees_per_iteration_ != 1 or model.is_categorical_ is not None or \
            getattr(model, "_preprocessor", None) is not None:
        return None
    trees = [predictors[0].nodes for predictors in model._predictors]
    if not trees:
        base = float(np.asarray(model._baseline_prediction).ravel()[0])
        return lambda X: np.full(len(X), base)
    offsets = np.cumsum([0] + [len(t) for t in trees[:-1]])
    nodes = np.concatenate(trees)
    shift = np.repeat(offsets, [len(t) for t in trees])
    feature, threshold = nodes["feature_idx"].astype(np.intp), nodes["num_threshold"]
    left, right = nodes["left"].astype(np.intp) + shift, nodes["right"].astype(np.intp) + shift
    leaf, missing_left, value = nodes["is_leaf"].astype(bool), nodes["missing_go_to_left"].astype(bool), nodes["value"]
    depth = int(nodes["depth"].max()) + 1
    base = float(np.asarray(model._baseline_prediction).ravel()[0])

    def raw(X: np.ndarray) -> np.ndarray:
        at = np.repeat(offsets[None, :], len(X), axis=0)      # (rows, trees): each tree's root
        rows = np.arange(len(X))[:, None]
        for _ in range(depth):
            x = X[rows, feature[at]]
            go_left = np.where(np.isnan(x), missing_left[at], x <= threshold[at])
            at = np.where(leaf[at], at, np.where(go_left, left[at], right[at]))
        return base + value[at].sum(axis=1)

    return raw


def _transform(step: Any) -> Transform | None:
    if isinstance(step, StandardScaler):
        return _scaler(step)
    if isinstance(step, PolynomialFeatures):
        # each feature a product of at most `degree` inputs: their indices, padded with a column of ones
        powers = np.asarray(step.powers_, dtype=int)
        n_in = powers.shape[1]
        factors = [np.repeat(np.arange(n_in), row) for row in powers]
        width = max((len(f) for f in factors), default=0)
        index = np.array([np.concatenate([f, np.full(width - len(f), n_in)]) for f in factors], dtype=np.intp)

        def poly(X: np.ndarray) -> np.ndarray:
            ones = np.hstack([X, np.ones((len(X), 1))])
            return np.prod(ones[:, index], axis=2) if width else np.ones((len(X), len(index)))

        return poly
    if isinstance(step, ColumnTransformer):
        # ichain's own use: one passthrough of the inputs that varied, the rest dropped
        parts = [(name, how, cols) for name, how, cols in step.transformers_ if name != "remainder"]
        remainder = [how for name, how, _ in step.transformers_ if name == "remainder"]
        if len(parts) != 1 or not _identity(parts[0][1]) or any(how != "drop" for how in remainder):
            return None
        columns = np.asarray(parts[0][2], dtype=int)
        return lambda X: X[:, columns]
    if isinstance(step, Pipeline):
        return _chain([_transform(s) for _, s in step.steps])
    return None


def _chain(transforms: list[Transform | None]) -> Transform | None:
    """The transforms applied in turn; None if any is None (a step this module does not read)."""
    if any(t is None for t in transforms):
        return None

    def chained(X: np.ndarray) -> np.ndarray:
        for t in transforms:
            X = t(X)
        return X

    return chained


def _identity(how: Any) -> bool:
    """A ColumnTransformer's passthrough: the word before fitting, an identity FunctionTransformer after."""
    return (isinstance(how, str) and how == "passthrough") or (isinstance(how, FunctionTransformer) and how.func is None)


def _scaler(scaler: StandardScaler, inverse: bool = False) -> Transform:
    mean = np.asarray(scaler.mean_, dtype=float) if scaler.with_mean and scaler.mean_ is not None else 0.0
    scale = np.asarray(scaler.scale_, dtype=float) if scaler.with_std and scaler.scale_ is not None else 1.0
    if inverse:
        return lambda y: y * scale + mean
    return lambda X: (X - mean) / scale
