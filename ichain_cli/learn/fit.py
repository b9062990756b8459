"""Fitting every model of a pipeline from its segments, reusing what is unchanged (paper Sect. 3.1, 4.1, 5.1)."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from sklearn.compose import ColumnTransformer
from sklearn.pipeline import Pipeline as SkPipeline

from ichain_cli.errors import SpecError, StoreError
from ichain_cli.learn.fast import compile_model
from ichain_cli.learn.estimators import (
    MIN_SAMPLES,
    balanced_accuracy,
    choose_regressor,
    fit_classifier,
    local_pool,
    postprocess,
    regression_metrics,
    slow_family,
)
from ichain_cli.learn.segment import COMMAND, Segments, TrainingSet, robot_edge
from ichain_cli.logs.schemas import command_schema, schema_fingerprint, state_schema
from ichain_cli.spec import EstimatorChoice, Pipeline, Variable
from ichain_cli.store.manifest import (
    ArrayFile,
    EdgeEntry,
    Manifest,
    ModelEntry,
    OutputType,
)
from ichain_cli.store.store import blob_path, dump_array, dump_model, library_versions

REGRESSION_ROLES = ("forward", "inverse")
CLASSIFIER_ROLES = ("activation", "deactivation")
MAX_SUPPORT = 500


@dataclass
class LearnResult:
    manifest: Manifest
    blobs: dict[str, bytes] = field(default_factory=dict)  # sha256 -> skops bytes of newly fitted models
    fitted: list[str] = field(default_factory=list)
    reused: list[str] = field(default_factory=list)


def _sha(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def fingerprint(p: Pipeline, obj: str) -> str:
    return schema_fingerprint(command_schema(p) if obj == COMMAND else state_schema(p, obj))


def _types(ts: TrainingSet) -> list[OutputType]:
    return [OutputType(type=v.type, range=v.range) for v in ts.output_types]


def predict(model: Any, entry: ModelEntry, X: np.ndarray, *, action_noise: np.ndarray | None = None) -> np.ndarray:
    """A stored model's predictions in its outputs' own types; classifiers give booleans.

    A numeric inverse (`method == "numeric"`) inverts its forward model sample by sample; given
    `action_noise` (the covariance of how far the action lands from where it is sent) it minimises
    the expected error under that noise (`robust_numeric_inverse`). Other models ignore it.
    """
    X = np.asarray(X, dtype=np.float64)
    fast = compile_model(model)
    if entry.role in CLASSIFIER_ROLES:
        return np.asarray(fast.predict(X) if fast is not None else model.predict(X), dtype=bool)
    types = [Variable(type=t.type, range=t.range) for t in entry.output_types]
    if entry.method == "numeric":
        if action_noise is not None:
            return robust_numeric_inverse(model, X, types, action_noise)
        return numeric_inverse(model, X, types)
    return postprocess(fast.predict(X) if fast is not None else model.predict(X), types)


def predict_proba(model: Any, entry: ModelEntry, X: np.ndarray) -> np.ndarray:
    """A stored classifier's probability that its label is True, per row, as a rate of the data it was
    fitted on: the classifiers are fitted class-balanced (switches are rare), which multiplies the odds
    of a switch by negatives/positives, so the odds are scaled back by positives/negatives."""
    X = np.asarray(X, dtype=np.float64)
    classes = [bool(c) for c in getattr(model, "classes_", [])]
    if True not in classes:
        return np.zeros(len(X))
    fast = compile_model(model)
    if fast is not None and fast.proba is not None and len(classes) == 2:
        p = fast.proba(X) if classes.index(True) == 1 else 1.0 - fast.proba(X)
    else:
        p = np.asarray(model.predict_proba(X), dtype=float)[:, classes.index(True)]
    final = model
    while hasattr(final, "steps"):
        final = final.steps[-1][1]
    pos, neg = entry.metrics.get("positives"), entry.metrics.get("negatives")
    if getattr(final, "class_weight", None) == "balanced" and pos and neg and len(classes) == 2:
        odds = p / np.maximum(1.0 - p, 1e-12) * (float(pos) / float(neg))
        p = odds / (1.0 + odds)
    return p


def _action_range(action_types: list[Variable]) -> tuple[np.ndarray, np.ndarray]:
    return (np.array([v.range[0] if v.range else 0.0 for v in action_types]),
            np.array([v.range[1] if v.range else 1.0 for v in action_types]))


def _predictor(model: Any) -> Callable[[np.ndarray], np.ndarray]:
    """The model's predict for a numeric inverse's batches of candidates, hundreds of them a row: in numpy where
    `fast` reads the model and is as quick on batches (a network, a polynomial), else scikit-learn's."""
    fast = compile_model(model)
    return fast.predict if fast is not None and fast.batched else model.predict


def numeric_inverse(forward: Any, X: np.ndarray, action_types: list[Variable], *, candidates: int = 2048,
                    rounds: int = 4, seed: int = 0) -> np.ndarray:
    """Invert a forward model (s_j(t), a) -> s_j(t+1): for each (s_j(t), s_j(t+1)) the action a, within
    its variables' ranges, whose predicted next state is nearest (paper Sect. 3.1: "numerically inverting").

    Derivative-free, so it works for piecewise-constant models (trees) too: a search over random
    actions, then `rounds` of sampling around the best with a shrinking radius, one batched
    prediction per round.
    """
    rng = np.random.default_rng(seed)
    forward_predict = _predictor(forward)
    lows, highs = _action_range(action_types)
    half = X.shape[1] // 2
    out = np.zeros((len(X), len(action_types)))
    for k, row in enumerate(X):
        s_t, s_goal = row[:half], row[half:]
        scale = np.maximum(np.abs(s_goal - s_t).mean(), 1e-9)
        cands = rng.uniform(lows, highs, size=(candidates, len(action_types)))
        radius = (highs - lows) / 8
        best = cands[0]
        for r in range(rounds + 1):
            if r:
                cands = np.clip(best + rng.normal(0.0, 1.0, size=(candidates // 8, len(action_types))) * radius,
                                lows, highs)
                cands[0] = best
                radius = radius / 4
            preds = forward_predict(np.hstack([np.repeat(s_t[None, :], len(cands), 0), cands]))
            best = cands[int(np.argmin(np.sum(((preds - s_goal) / scale) ** 2, axis=1)))]
        out[k] = best
    return postprocess(out, action_types)


def robust_numeric_inverse(forward: Any, X: np.ndarray, action_types: list[Variable], action_noise: np.ndarray, *,
                           candidates: int = 2048, shortlist: int = 64, rounds: int = 4, noise_samples: int = 32,
                           seed: int = 0) -> np.ndarray:
    """Invert a forward model (s_j(t), a) -> s_j(t+1) under execution noise: for each (s_j(t), s_j(t+1))
    the action a minimising the EXPECTED squared error E_eps |f(s_j(t), a + eps) - s_j(t+1)|^2, with
    eps ~ N(0, action_noise), the learned noise of the level below (paper Sect. 3.1's numerical
    inversion; Sect. 3.2.2's Algorithm 1 sends the action down a chain whose levels land only
    approximately where they are sent).

    Why: a many-to-one map (a joystick's dead zone and saturation) has many exact inverses, and the
    nominal search picks any of them, often one on a kink's edge where a small execution error
    changes the effect a lot; and where a small effect is wanted right next to a steep region, the
    best nominal action may be worse in expectation than doing nothing. The expectation prefers
    actions whose neighbourhood has the wanted effect.

    Search: `candidates` random actions scored nominally (cheap), the best `shortlist` rescored in
    expectation, then `rounds` of local search around the best: half Gaussian steps of shrinking
    radius, half moves of one variable anywhere in its range (so a separated basin, e.g. the other
    side of a dead zone, is reachable from a flat region the Gaussian steps cannot leave). The noise
    draws are fixed per call and antithetic (eps, -eps), so candidates are compared on the same draws.
    """
    rng = np.random.default_rng(seed)
    forward_predict = _predictor(forward)
    d = len(action_types)
    lows, highs = _action_range(action_types)
    cov = np.asarray(action_noise, dtype=np.float64).reshape(d, d)
    # eigen-decomposition rather than Cholesky: a learned covariance may be singular (a variable never moved)
    w, v = np.linalg.eigh((cov + cov.T) / 2)
    root = v * np.sqrt(np.clip(w, 0.0, None))
    z = rng.standard_normal((max(1, noise_samples // 2), d))
    eps = np.vstack([z, -z]) @ root.T
    half = X.shape[1] // 2
    out = np.zeros((len(X), d))
    for k, row in enumerate(X):
        s_t, s_goal = row[:half], row[half:]
        scale = np.maximum(np.abs(s_goal - s_t).mean(), 1e-9)

        def nominal(cands: np.ndarray) -> np.ndarray:
            preds = forward_predict(np.hstack([np.repeat(s_t[None, :], len(cands), 0), cands]))
            return np.sum(((preds - s_goal) / scale) ** 2, axis=1)

        def expected(cands: np.ndarray) -> np.ndarray:
            # the executed action stays within its range (the variable's own bounds), so clip the draws too
            noisy = np.clip((cands[:, None, :] + eps[None, :, :]).reshape(-1, d), lows, highs)
            return nominal(noisy).reshape(len(cands), len(eps)).mean(axis=1)

        cands = rng.uniform(lows, highs, size=(candidates, d))
        cands = cands[np.argsort(nominal(cands))[:shortlist]]
        best = cands[int(np.argmin(expected(cands)))]
        radius = (highs - lows) / 8
        for _ in range(rounds):
            cands = np.clip(best + rng.normal(0.0, 1.0, size=(shortlist, d)) * radius, lows, highs)
            line = cands[shortlist // 2:]
            axis = rng.integers(d, size=len(line))
            line[:] = best
            line[np.arange(len(line)), axis] = rng.uniform(lows[axis], highs[axis])
            cands[0] = best
            radius = radius / 4
            best = cands[int(np.argmin(expected(cands)))]
        out[k] = best
    return postprocess(out, action_types)


def execution_noise(ts: TrainingSet, limits: dict[str, float]) -> list[list[float]] | None:
    """The robot's execution noise, learned from its own level command -> robot: the covariance of
    s_robot(t+1) - command(t) over the steps whose command lay within half the learned one-step limit
    of every variable from s_robot(t), where a position-controlled robot reaches its target and what
    remains is noise (Algorithm 1 sends the robot its planned next state as its command).

    The forward model's residual covariance is no substitute: it is dominated by the model's misfit of
    the step limit's kink (on the car game's self-play about 10 times the execution noise). None when
    the inputs do not pair each output with a command variable, or fewer than 10 steps qualify.
    """
    cols = {name: i for i, name in enumerate(ts.inputs)}
    own, cmd = [], []
    for name in ts.outputs:
        base = name.rsplit("[", 1)[0]               # "hand.x"
        var = base.split(".", 1)[1]
        if f"{base}[t]" not in cols or f"{COMMAND}.{var}[t]" not in cols:
            return None
        own.append(cols[f"{base}[t]"])
        cmd.append(cols[f"{COMMAND}.{var}[t]"])
    X, Y = ts.x, ts.y
    lim = np.array([limits[name.rsplit("[", 1)[0]] for name in ts.outputs])
    reached = np.all(np.abs(X[:, cmd] - X[:, own]) <= 0.5 * lim, axis=1)
    if reached.sum() < 10:
        return None
    residual = Y[reached] - X[reached][:, cmd]
    return np.atleast_2d(np.cov(residual, rowvar=False)).tolist()


def _config(choice: EstimatorChoice, role: str, fingerprints: dict[str, str]) -> tuple[str, dict[str, Any], str]:
    estimator = {"forward": choice.forward, "inverse": choice.inverse, "activation": choice.activation,
                 "deactivation": choice.deactivation, "passive": choice.forward, "joint": choice.forward}[role]
    params = dict(choice.params.get(role, {}))
    method = choice.inverse_method if role == "inverse" else "learned"
    versions = library_versions()
    key = _sha({"role": role, "estimator": estimator, "params": params, "method": method, "schemas": fingerprints,
                "sklearn": versions["scikit-learn"], "numpy": versions["numpy"]})
    return estimator, params, key


class _Fitter:
    def __init__(self, p: Pipeline, previous: Manifest | None, refit: bool, exists: Callable[[ModelEntry], bool],
                 progress: Callable[[str], None] | None) -> None:
        self.p, self.previous, self.refit, self.progress, self.exists = p, previous, refit, progress, exists
        self.result = LearnResult(Manifest(pipeline=p.name, versions=library_versions()))

    def _previous(self, table: str, key: str, role: str) -> ModelEntry | None:
        if self.previous is None or self.refit:
            return None
        if table == "edges":
            edge = self.previous.edges.get(key)
            return edge.models.get(role) if edge else None
        return getattr(self.previous, table).get(key)

    def reusable(self, table: str, key: str, role: str, ts: TrainingSet, choice: EstimatorChoice,
                 fingerprints: dict[str, str], forward: ModelEntry | None = None) -> ModelEntry | None:
        """The stored entry that can stand for this model unrefitted: same training data, same estimator
        choice (for a numeric inverse, the same forward model `forward`), its file still in the store."""
        if ts.n < MIN_SAMPLES:
            return None
        config_hash = self._hashes(role, choice, fingerprints, forward)[2]
        old = self._previous(table, key, role)
        if old and old.data_hash == ts.digest() and old.config_hash == config_hash and self.exists(old):
            return old
        return None

    @staticmethod
    def _hashes(role: str, choice: EstimatorChoice, fingerprints: dict[str, str], forward: ModelEntry | None
                ) -> tuple[str | list[str], dict[str, Any], str, bool]:
        estimator, params, config_hash = _config(choice, role, fingerprints)
        numeric = role == "inverse" and choice.inverse_method == "numeric" and forward is not None
        if numeric:
            # a numeric inverse is its forward model: it changes whenever that model does
            config_hash = _sha([config_hash, forward.sha256])  # type: ignore[union-attr]
        return estimator, params, config_hash, numeric

    def model(self, table: str, key: str, role: str, ts: TrainingSet, choice: EstimatorChoice,
              fingerprints: dict[str, str], forward: tuple[Any, ModelEntry] | None = None
              ) -> tuple[ModelEntry | None, Any, str | None]:
        """(entry, fitted model or None when reused, reason it is missing)."""
        label = f"{key} {role}"
        if self.progress:
            self.progress(label)
        if ts.n < MIN_SAMPLES:
            return None, None, f"{ts.n} samples, need at least {MIN_SAMPLES}"
        old = self.reusable(table, key, role, ts, choice, fingerprints, forward[1] if forward else None)
        if old is not None:
            self.result.reused.append(label)
            return old, None, None
        estimator, params, config_hash, numeric = self._hashes(role, choice, fingerprints,
                                                               forward[1] if forward else None)
        try:
            return self._fit(label, role, ts, numeric, estimator, params, ts.digest(), config_hash, forward)
        except (ValueError, TypeError) as err:
            if not params:
                raise
            # a parameter from the spec that the estimator rejects: the user's to fix, not a crash
            edge = next((i for i, e in enumerate(self.p.interactions) if e.name == key), None)
            where = f"interactions[{edge}].estimator" if edge is not None else None
            raise SpecError(f"{estimator} for {label} cannot be fitted with params {params}: "
                            f"{type(err).__name__}: {err}".split("\n")[0],
                            file=self.p.source.name if self.p.source else self.p.name, where=where) from err

    def run(self, unit: _Unit) -> dict[str, tuple[ModelEntry | None, str | None]]:
        """Fit (or reuse) a unit's models in turn: per role, (entry, why it is missing)."""
        out: dict[str, tuple[ModelEntry | None, str | None]] = {}
        forward = unit.forward
        for role, ts in unit.roles:
            entry, model, why = self.model(unit.table, unit.key, role, ts, unit.choice, unit.fingerprints,
                                           forward=forward if role == "inverse" else None)
            if role == "forward" and entry is not None:
                # reused: the model itself only where `learn` read it back for an inverse to be refitted
                forward = (model if model is not None else unit.forward[0] if unit.forward else None, entry)
            out[role] = (entry, why)
        return out

    def _fit(self, label: str, role: str, ts: TrainingSet, numeric: bool, estimator: str | list[str],
             params: dict[str, Any], data_hash: str, config_hash: str, forward: tuple[Any, ModelEntry] | None
             ) -> tuple[ModelEntry | None, Any, str | None]:
        X, Y = ts.x, ts.y
        common = dict(role=role, inputs=ts.inputs, outputs=ts.outputs, output_types=_types(ts), n_samples=ts.n,
                      data_hash=data_hash, config_hash=config_hash)
        # An inverse model or a classifier leaves out the inputs that are constant through every episode
        # (TrainingSet.varying). A forward model keeps them (its outputs carry its own state on); they are
        # listed, for whoever evaluates it where they differ (plan.status).
        varying = ts.varying()
        keep = varying.copy() if role in ("inverse", *CLASSIFIER_ROLES) else np.ones(len(ts.inputs), dtype=bool)
        if not keep.any():
            keep[:] = True
        columns = [int(c) for c in np.flatnonzero(keep)]
        Xk = X[:, columns]
        if role in CLASSIFIER_ROLES:
            fitted = fit_classifier(estimator, params, Xk, Y)
            metrics = {"balanced_accuracy": balanced_accuracy(Y, fitted.oof) if fitted.oof is not None else None,
                       "positives": int(Y.sum()), "negatives": int(len(Y) - Y.sum())}
            if "constant" in fitted.params:
                metrics["note"] = "only one class seen: a constant classifier"
            model, entry_params, noise = fitted.model, fitted.params, None
        elif numeric:
            fwd_model, fwd_entry = forward  # type: ignore[misc]
            sample = np.random.default_rng(0).permutation(len(X))[:100]
            types = list(ts.output_types)
            pred = numeric_inverse(fwd_model, X[sample], types)
            metrics = regression_metrics(Y[sample], pred, ts.outputs)
            metrics["effect_rmse"] = effect_rmse(fwd_model, fwd_entry, X[sample], pred)
            entry = ModelEntry(file=fwd_entry.file, sha256=fwd_entry.sha256, estimator="numeric", method="numeric",
                               metrics=metrics, **common)
            self.result.fitted.append(label)
            return entry, fwd_model, None
        else:
            estimator, fitted, scores = choose_regressor(estimator, params, Xk, Y, list(ts.output_types),
                                                         own=Y.shape[1] if role == "forward" else 0)
            metrics = regression_metrics(Y, fitted.oof, ts.outputs)
            if len(scores) > 1:
                metrics["estimators"] = scores
            if role == "inverse" and forward is not None:
                metrics["effect_rmse"] = effect_rmse(*forward, X, fitted.oof)
            model, entry_params, noise = fitted.model, fitted.params, fitted.covariance.tolist()
        if not keep.all():
            model = SkPipeline([("inputs", ColumnTransformer([("varying", "passthrough", columns)]).fit(X)),
                              ("model", model)])
            metrics["ignored_inputs"] = [name for name, k in zip(ts.inputs, keep) if not k]
        if not varying.all() and len(X):
            metrics["episode_constant_inputs"] = [name for name, v in zip(ts.inputs, varying) if not v]
        limits, step_norm = None, None
        if role in ("forward", "passive", "joint"):
            # the first inputs are s_j(t), in the order of the outputs s_j(t+1)
            step = np.abs(Y - X[:, : Y.shape[1]])
            per_var = np.percentile(step, 99, axis=0)
            limits = {name.rsplit("[", 1)[0]: float(v) for name, v in zip(ts.outputs, per_var)}
            moving = per_var > 0
            if moving.any():
                step_norm = float(np.percentile(np.linalg.norm(step[:, moving] / per_var[moving], axis=1), 99))
        try:
            blob = dump_model(model)
        except StoreError as err:
            raise StoreError(f"{label}: {err.what}", hint="choose other estimator params for it") from err
        digest = hashlib.sha256(blob).hexdigest()
        self.result.blobs[blob_path(digest, "model")] = blob
        self.result.fitted.append(label)
        execution = None
        if role == "forward" and limits and any(name.startswith(f"{COMMAND}.") for name in ts.inputs):
            execution = execution_noise(ts, limits)
        entry = ModelEntry(file=blob_path(digest, "model"), sha256=digest, estimator=estimator, params=entry_params,
                           noise_covariance=noise, execution_noise_covariance=execution, metrics=metrics,
                           step_limits=limits, step_norm=step_norm, support=self._support(role, X, Y), **common)
        return entry, model, None

    def _support(self, role: str, X: np.ndarray, Y: np.ndarray) -> ArrayFile | None:
        """Where the model is known, up to MAX_SUPPORT training inputs: for a classifier, those at which
        its edge did switch (on for activation, off for deactivation); for a forward (or joint) model, its inputs.
        Planning trusts a model near these, not far from all data (polynomials extrapolate wildly)."""
        if role in CLASSIFIER_ROLES:
            rows = X[Y[:, 0] > 0.5]  # both classifiers say True when the switch happens (`on`/`off` at t+1)
        elif role in ("forward", "joint"):
            rows = X
        else:
            return None
        if not len(rows):
            return None
        rows = rows[np.sort(np.random.default_rng(0).permutation(len(rows))[:MAX_SUPPORT])]
        blob = dump_array(rows)
        digest = hashlib.sha256(blob).hexdigest()
        self.result.blobs[blob_path(digest, "array")] = blob
        return ArrayFile(file=blob_path(digest, "array"), sha256=digest, rows=len(rows))


def effect_rmse(forward: Any, forward_entry: ModelEntry, X_inverse: np.ndarray, actions: np.ndarray
                 ) -> dict[str, float]:
    """How close the inverse's actions bring the successor to the wanted next state, through the forward
    model, in the successor's units: the error that matters for control (Algorithm 1)."""
    half = X_inverse.shape[1] // 2
    s_t, s_goal = X_inverse[:, :half], X_inverse[:, half:]
    reached = predict(forward, forward_entry, np.hstack([s_t, actions]))
    rmse = np.sqrt(np.mean((reached - s_goal) ** 2, axis=0))
    return {name: float(v) for name, v in zip(forward_entry.outputs, rmse)}


@dataclass
class _Unit:
    """Models fitted one after another in one process: an edge's forward model then its inverse (checked and
    scored through that forward model), or one classifier, passive or joint model alone."""

    table: str
    key: str
    roles: list[tuple[str, TrainingSet]]
    choice: EstimatorChoice
    fingerprints: dict[str, str]
    forward: tuple[Any, ModelEntry] | None = None    # the forward model, reused from the store, for the inverse

    def in_folds(self) -> bool:
        """Whether a model of it may be of a slow family, whose cross-validation folds are tasks of their own."""
        return any(slow_family(_config(self.choice, role, self.fingerprints)[0]) for role, _ in self.roles)


def _fit_unit(p: Pipeline, previous: Manifest | None, refit: bool, present: frozenset[str], unit: _Unit
              ) -> tuple[dict[str, tuple[ModelEntry | None, str | None]], LearnResult]:
    """A unit fitted in a worker process of `local_workers`: what `_Fitter.run` gives, and the files it made.
    Fitted and serialised there, from the same data and code, its files are those this process would write."""
    fitter = _Fitter(p, previous, refit, lambda e: e.file in present, None)
    return fitter.run(unit), fitter.result


def _units(p: Pipeline, seg: Segments) -> list[_Unit]:
    units: list[_Unit] = []
    for name, data in seg.edges.items():
        choice = p.edges[name].estimator if name in p.edges else EstimatorChoice()
        fps = {data.source: fingerprint(p, data.source), data.target: fingerprint(p, data.target)}
        units.append(_Unit("edges", name, [(r, ts) for r, ts in (("forward", data.forward), ("inverse", data.inverse))
                                           if ts is not None], choice, fps))
        units += [_Unit("edges", name, [(r, ts)], choice, fps)
                  for r, ts in (("activation", data.activation), ("deactivation", data.deactivation)) if ts is not None]
    units += [_Unit("passive", obj, [("passive", ts)], EstimatorChoice(), {obj: fingerprint(p, obj)})
              for obj, ts in seg.passive.items()]
    for key, ts in seg.joint.items():
        parents, target = key.split("/")
        units.append(_Unit("joint", key, [("joint", ts)], EstimatorChoice(),
                           {o: fingerprint(p, o) for o in parents.split("+") + [target]}))
    return units


def learn(p: Pipeline, seg: Segments, *, previous: Manifest | None = None, refit: bool = False,
          exists: Callable[[ModelEntry], bool] = lambda e: False, load: Callable[[ModelEntry], Any] | None = None,
          logs: list[str] | None = None, progress: Callable[[str], None] | None = None) -> LearnResult:
    """Fit (or reuse) every model: per edge forward, inverse, activation, deactivation; passive; joint.

    A model is reused when its training data, estimator choice, object schemas and library versions
    are unchanged and its file is still in the store (`exists`; `load` reads a reused model back):
    swap one game and only the edges that touch it are refit — the paper's transfer.

    Inside `estimators.local_workers` the units (`_Unit`) are fitted in the worker processes side by side,
    but those of a slow family, whose folds are the workers' tasks instead: the same store either way.
    """
    exists = exists if load else (lambda e: False)
    f = _Fitter(p, previous, refit, exists, progress)
    units = _units(p, seg)
    for unit in units:
        # an inverse refitted beside a reused forward model is fitted through that model, read from the store
        roles = dict(unit.roles)
        if load is not None and "forward" in roles and "inverse" in roles:
            old = f.reusable(unit.table, unit.key, "forward", roles["forward"], unit.choice, unit.fingerprints)
            if old is not None and f.reusable(unit.table, unit.key, "inverse", roles["inverse"], unit.choice,
                                              unit.fingerprints, old) is None:
                unit.forward = (load(old), old)
    pool = local_pool()
    pooled: list[int] = []
    filling = None
    if pool is not None:
        old_entries = [] if previous is None or refit else [
            *(m for e in previous.edges.values() for m in e.models.values()),
            *previous.passive.values(), *previous.joint.values()]
        present = frozenset(e.file for e in old_entries if exists(e))
        pooled = [i for i, unit in enumerate(units) if not unit.in_folds()]
        filling = pool.fill([(_fit_unit, (p, previous, refit, present, units[i])) for i in pooled])
    done: dict[int, tuple[dict[str, tuple[ModelEntry | None, str | None]], LearnResult]] = {}
    try:
        for i, unit in enumerate(units):
            if i not in pooled:
                own = _Fitter(p, previous, refit, exists, progress)
                done[i] = own.run(unit), own.result
        for i, outcome in zip(pooled, filling.outcomes if filling else []):
            done[i] = outcome.result()
            for role, _ in units[i].roles:
                if progress:
                    progress(f"{units[i].key} {role}")
    finally:
        if filling is not None:
            filling.stop()

    manifest = f.result.manifest
    manifest.logs = list(logs or [])
    for i, unit in enumerate(units):
        entries, part = done[i]
        f.result.blobs.update(part.blobs)
        f.result.fitted += part.fitted
        f.result.reused += part.reused
        if unit.table == "edges":
            if unit.key not in manifest.edges:
                data = seg.edges[unit.key]
                manifest.edges[unit.key] = EdgeEntry(**{"from": data.source}, to=data.target,
                                                     schema_fingerprints=unit.fingerprints)
            edge = manifest.edges[unit.key]
            for role, (entry, why) in entries.items():
                if entry is None:
                    edge.missing[role] = why or "not fitted"
                else:
                    edge.models[role] = entry
        else:
            entry, _ = entries[unit.roles[0][0]]
            if entry is not None:
                getattr(manifest, unit.table)[unit.key] = entry
    for name, edge in manifest.edges.items():
        edge.reused = bool(edge.models) and all(f"{name} {r}" in f.result.reused for r in edge.models)
    return f.result


__all__ = ["LearnResult", "effect_rmse", "execution_noise", "learn", "numeric_inverse", "predict",
           "robust_numeric_inverse", "robot_edge"]
