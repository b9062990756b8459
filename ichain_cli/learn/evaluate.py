"""Scoring stored models on held-out episodes: the same metrics as learning, on data they never saw."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from ichain_cli.learn.estimators import balanced_accuracy, regression_metrics
from ichain_cli.learn.fit import CLASSIFIER_ROLES, effect_rmse, predict
from ichain_cli.learn.segment import Segments, TrainingSet
from ichain_cli.store.manifest import Manifest, ModelEntry


def _score(load: Callable[[ModelEntry], Any], entry: ModelEntry, ts: TrainingSet,
           forward: ModelEntry | None = None) -> dict[str, Any]:
    if ts.n == 0:
        return {"n_samples": 0}
    if ts.inputs != entry.inputs or ts.outputs != entry.outputs:
        return {"n_samples": ts.n, "error": "held-out columns differ from the stored model's"}
    X, Y = ts.x, ts.y
    pred = predict(load(entry), entry, X)
    if entry.role in CLASSIFIER_ROLES:
        return {"n_samples": ts.n, "balanced_accuracy": balanced_accuracy(Y, pred),
                "positives": int(Y.sum()), "negatives": int(len(Y) - Y.sum())}
    out: dict[str, Any] = {"n_samples": ts.n, **regression_metrics(Y, pred, ts.outputs)}
    if entry.role == "inverse" and forward is not None:
        out["effect_rmse"] = effect_rmse(load(forward), forward, X, pred)
    return out


def evaluate(manifest: Manifest, seg: Segments, load: Callable[[ModelEntry], Any],
             progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Per edge and role, the stored model's metrics on the held-out segments `seg`; `progress(label)` after
    each model scored (an inverse's effect error runs its forward model on every sample: minutes on many logs)."""
    def scored(label: str, result: dict[str, Any]) -> dict[str, Any]:
        if progress is not None:
            progress(label)
        return result
    edges = []
    for name, entry in manifest.edges.items():
        data = seg.edges.get(name)
        row: dict[str, Any] = {"from": entry.from_, "to": entry.to, "n_samples": data.forward.n if data else 0}
        for role, model in entry.models.items():
            ts = getattr(data, role, None) if data else None
            row[role] = scored(f"{name} {role}", _score(load, model, ts, entry.models.get("forward"))
                               if ts is not None else {"n_samples": 0})
        edges.append(row)
    passive = {obj: scored(f"passive {obj}", _score(load, model, seg.passive[obj]))
               for obj, model in manifest.passive.items() if obj in seg.passive}
    return {"edges": edges, "passive": passive}


def models_to_score(manifest: Manifest, seg: Segments) -> int:
    """How many models `evaluate` scores (its progress's total)."""
    return sum(len(e.models) for e in manifest.edges.values()) + sum(o in seg.passive for o in manifest.passive)
