"""What a stored model does, as arrays to look at: fits against training data, sweeps along inputs, accept regions."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ichain_cli.learn.fit import CLASSIFIER_ROLES, predict
from ichain_cli.learn.segment import Segments, TrainingSet
from ichain_cli.store.manifest import Manifest, ModelEntry

MAX_SAMPLES = 1500          # per model: enough to see a fit, few enough to predict quickly
MAX_NUMERIC_SAMPLES = 100   # a numeric inverse searches per sample (learn.fit.numeric_inverse)
SWEEP_POINTS = 41
NUMERIC_SWEEP_POINTS = 15
GRID = 30


@dataclass
class Fit:
    """A regressor on its training samples: per output, the data, the prediction and the residual."""

    outputs: list[str]
    actual: np.ndarray        # (n, outputs)
    predicted: np.ndarray     # (n, outputs)

    @property
    def residual(self) -> np.ndarray:
        return self.predicted - self.actual


@dataclass
class Sweep:
    """The model along one input, the others held at their training median."""

    input: str
    values: np.ndarray        # (points,)
    outputs: np.ndarray       # (points, outputs)


@dataclass
class AcceptRegion:
    """A classifier over its training samples, projected on the two inputs that separate the classes best."""

    axes: tuple[str, str]
    samples: np.ndarray       # (n, 2)
    label: np.ndarray         # (n,) bool, the ground truth
    predicted: np.ndarray     # (n,) bool
    grid: np.ndarray          # (GRID * GRID, 2), the other inputs at the median of the samples
    grid_predicted: np.ndarray


@dataclass
class ModelView:
    """One stored model, explained: path parts (edge or object, role), and what could be computed."""

    key: str                  # "hand/joystick", "passive/car" or "joint/..."
    role: str
    entry: ModelEntry
    n_data: int = 0
    same_data: bool = False   # the samples hash to the data the model was fitted on
    fit: Fit | None = None
    sweeps: list[Sweep] = field(default_factory=list)
    accept: AcceptRegion | None = None


def iter_models(manifest: Manifest, seg: Segments | None) -> Iterator[tuple[str, str, ModelEntry, TrainingSet | None]]:
    """(key, role, entry, its training set in `seg` if there) for every stored model."""
    for name, edge in manifest.edges.items():
        data = seg.edges.get(name) if seg else None
        for role, entry in edge.models.items():
            yield name, role, entry, getattr(data, role, None) if data else None
    for obj, entry in manifest.passive.items():
        yield f"passive/{obj}", "passive", entry, seg.passive.get(obj) if seg else None
    for key, entry in manifest.joint.items():
        yield f"joint/{key}", "joint", entry, seg.joint.get(key) if seg else None


def _subsample(n: int, limit: int) -> np.ndarray:
    return np.sort(np.random.default_rng(0).permutation(n)[:limit]) if n > limit else np.arange(n)


def explain_model(key: str, role: str, entry: ModelEntry, model: Any, ts: TrainingSet | None) -> ModelView:
    view = ModelView(key, role, entry)
    usable = ts is not None and ts.n > 0 and ts.inputs == entry.inputs and ts.outputs == entry.outputs
    if not usable:
        return view
    assert ts is not None
    view.n_data, view.same_data = ts.n, ts.digest() == entry.data_hash
    X, Y = ts.x, ts.y
    pick = _subsample(len(X), MAX_NUMERIC_SAMPLES if entry.method == "numeric" else MAX_SAMPLES)
    X, Y = X[pick], Y[pick]
    if role in CLASSIFIER_ROLES:
        view.accept = _accept_region(entry, model, X, Y[:, 0].astype(bool))
        return view
    view.fit = Fit(list(entry.outputs), Y, predict(model, entry, X))
    base = np.median(X, axis=0)
    points = SWEEP_POINTS if entry.method != "numeric" else NUMERIC_SWEEP_POINTS
    for k, name in enumerate(entry.inputs):
        values = np.linspace(X[:, k].min(), X[:, k].max(), points)
        grid = np.repeat(base[None, :], points, axis=0)
        grid[:, k] = values
        view.sweeps.append(Sweep(name, values, predict(model, entry, grid)))
    return view


def _accept_region(entry: ModelEntry, model: Any, X: np.ndarray, label: np.ndarray) -> AcceptRegion:
    predicted = predict(model, entry, X)
    if label.all() or not label.any():
        order = np.argsort(-X.std(axis=0))  # one class: show the widest spread
    else:
        spread = X.std(axis=0) + 1e-12
        order = np.argsort(-np.abs(X[label].mean(axis=0) - X[~label].mean(axis=0)) / spread)
    a, b = (int(order[0]), int(order[1] if len(order) > 1 else order[0]))
    ga = np.linspace(X[:, a].min(), X[:, a].max(), GRID)
    gb = np.linspace(X[:, b].min(), X[:, b].max(), GRID)
    mesh = np.array(np.meshgrid(ga, gb)).reshape(2, -1).T
    grid = np.repeat(np.median(X, axis=0)[None, :], len(mesh), axis=0)
    grid[:, a], grid[:, b] = mesh[:, 0], mesh[:, 1]
    return AcceptRegion((entry.inputs[a], entry.inputs[b]), X[:, [a, b]], label, predicted, mesh,
                        predict(model, entry, grid))


def explain_store(manifest: Manifest, load: Callable[[ModelEntry], Any], seg: Segments | None,
                  progress: Callable[[str], None] | None = None) -> list[ModelView]:
    """Every stored model explained on the training data in `seg` (re-segmented from the store's logs)."""
    views = []
    for key, role, entry, ts in iter_models(manifest, seg):
        if progress:
            progress(f"{key} {role}")
        views.append(explain_model(key, role, entry, load(entry), ts))
    return views
