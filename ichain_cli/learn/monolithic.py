"""The monolithic baselines of `ichain experiment`: the whole chain learned end to end, as a model unaware of the
intermediate objects must learn it (paper Sect. 1 and 3.1), and behaviour cloning as LeRobot and robomimic users
train it.

Both learn one map from what is observed and where the chain's last object should go next to the robot's
command, from end-to-end demonstrations (every object of the chain and the command logged in the same log):

- `MonolithicInverse`: (top(t), top(t+1), the objects between at t, robot(t)) -> command(t), fitted with
  ichain's own estimator families, the family and its hyper-parameters chosen by cross-validation
  (`learn.estimators.choose_regressor`): the paper's inverse models, for the chain as one edge.
- `BehaviourCloning`: (every object's state at t, top(t+1) - top(t)) -> command(t), a standardised
  multi-layer perceptron of fixed size with early stopping (scikit-learn's MLPRegressor): a goal-conditioned
  policy, the goal the next waypoint, as behaviour-cloning users fit one on state/action pairs.

Both follow scikit-learn's conventions (parameters in `__init__`, fitted attributes end in `_`, `fit` returns
self); `EndToEnd` cuts end-to-end episodes into their training rows.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.neural_network import MLPRegressor
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from ichain_cli.errors import UsageError
from ichain_cli.learn.estimators import SEED, _quiet, choose_regressor, postprocess
from ichain_cli.learn.segment import COMMAND, content_digest
from ichain_cli.logs.frames import Episode
from ichain_cli.spec import Pipeline, Variable

MONOLITHIC_ESTIMATORS = ("polynomial", "gradient_boosting", "mlp")   # ichain's own families, as the edges get


@dataclass(frozen=True)
class EndToEnd:
    """The end-to-end rows of a chain's episodes: per transition t -> t+1 of an episode that logs every
    object of `chain` (robot first, top last) and the command, each object's state at t and t+1 and the
    command at t. Episodes are taken in the order of their contents' digest, as `segment` takes them."""

    chain: tuple[str, ...]
    states: list[np.ndarray]        # per object of the chain: (n, its variables) at t
    next_states: list[np.ndarray]   # the same at t+1
    command: np.ndarray             # (n, command variables) at t

    @classmethod
    def of(cls, p: Pipeline, chain: list[str], episodes: Iterable[Episode]) -> EndToEnd:
        now: list[list[np.ndarray]] = [[] for _ in chain]
        nxt: list[list[np.ndarray]] = [[] for _ in chain]
        commands: list[np.ndarray] = []
        for ep in sorted(episodes, key=content_digest):
            if not ep.has_command or not set(chain) <= set(ep.objects) or ep.n_transitions <= 0:
                continue
            for k, obj in enumerate(chain):
                block = ep.frame[[f"{obj}.{v}" for v in p.objects[obj].variables]].to_numpy(dtype=np.float64)
                now[k].append(block[:-1])
                nxt[k].append(block[1:])
            commands.append(ep.frame[[f"{COMMAND}.{v}" for v in p.command]].to_numpy(dtype=np.float64)[:-1])
        if not commands:
            raise UsageError(f"no end-to-end episode: none of the logs holds {', '.join(chain)} and the command "
                             "together", hint=f"record some with: ichain record {p.name} --kind end_to_end ...")
        return cls(tuple(chain), [np.vstack(b) for b in now], [np.vstack(b) for b in nxt], np.vstack(commands))

    @property
    def n(self) -> int:
        return len(self.command)

    def inverse_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """(X, Y) of the monolithic inverse: top(t), top(t+1), the objects below the top at t (nearest first)."""
        return monolithic_features(self.states, self.next_states[-1]), self.command

    def cloning_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """(X, Y) of behaviour cloning: every object's state at t, then the top's displacement to t+1."""
        return cloning_features(self.states, self.next_states[-1]), self.command


def monolithic_features(states: list[np.ndarray], top_next: np.ndarray) -> np.ndarray:
    """Rows (top(t), top(t+1), the objects below it at t from the top down): the monolithic inverse's inputs."""
    return np.hstack([states[-1], top_next, *states[-2::-1]])


def cloning_features(states: list[np.ndarray], top_next: np.ndarray) -> np.ndarray:
    """Rows (every object's state at t, robot first; top(t+1) - top(t)): behaviour cloning's inputs."""
    return np.hstack([*states, top_next - states[-1]])


def command_types(p: Pipeline) -> list[Variable]:
    return list(p.command.values())


def _types(types: list[Variable] | None, Y: np.ndarray) -> list[Variable]:
    """The outputs' types: those given, or unbounded floats."""
    return list(types) if types else [Variable(type="float")] * Y.shape[1]


class MonolithicInverse(RegressorMixin, BaseEstimator):
    """The whole chain's inverse as one regression, the best of `estimators` by cross-validated error (each
    with its own cross-validated hyper-parameters); outputs kept within `types`' ranges.

    Fitted: `estimator_` (the family chosen), `model_`, `params_` (its hyper-parameters), `scores_` (every
    family's out-of-fold error, scaled by the outputs' variance), `n_samples_`, `types_`."""

    def __init__(self, estimators: tuple[str, ...] = MONOLITHIC_ESTIMATORS, types: list[Variable] | None = None) -> None:
        self.estimators = estimators
        self.types = types

    def fit(self, X: np.ndarray, Y: np.ndarray) -> MonolithicInverse:
        X, Y = np.asarray(X, dtype=np.float64), np.asarray(Y, dtype=np.float64)
        self.types_ = _types(self.types, Y)
        self.estimator_, fitted, self.scores_ = choose_regressor(list(self.estimators), {}, X, Y, self.types_)
        self.model_, self.params_, self.n_samples_ = fitted.model, fitted.params, len(X)
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        return postprocess(self.model_.predict(np.asarray(X, dtype=np.float64)), self.types_)


class BehaviourCloning(RegressorMixin, BaseEstimator):
    """A behaviour-cloning policy: inputs standardised, a ReLU perceptron of `hidden` layers (Adam, early
    stopping on a tenth of the data held out), outputs standardised too and kept within `types`' ranges.

    Fitted: `model_`, `n_samples_`, `y_mean_`, `y_scale_`, `types_`."""

    def __init__(self, hidden: tuple[int, ...] = (64, 64), max_iter: int = 2000, types: list[Variable] | None = None,
                 random_state: int = SEED) -> None:
        self.hidden = hidden
        self.max_iter = max_iter
        self.types = types
        self.random_state = random_state

    def fit(self, X: np.ndarray, Y: np.ndarray) -> BehaviourCloning:
        X, Y = np.asarray(X, dtype=np.float64), np.asarray(Y, dtype=np.float64)
        self.types_ = _types(self.types, Y)
        self.y_mean_, self.y_scale_ = Y.mean(axis=0), np.maximum(Y.std(axis=0), 1e-12)
        early = len(X) >= 50    # a tenth held out needs rows to hold out
        self.model_ = make_pipeline(StandardScaler(), MLPRegressor(
            hidden_layer_sizes=tuple(self.hidden), max_iter=self.max_iter, early_stopping=early,
            n_iter_no_change=20, random_state=self.random_state))
        with _quiet():
            self.model_.fit(X, (Y - self.y_mean_) / self.y_scale_)
        self.n_samples_ = len(X)
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        out = self.model_.predict(np.asarray(X, dtype=np.float64)).reshape(len(X), -1)
        return postprocess(out * self.y_scale_ + self.y_mean_, self.types_)


__all__ = ["BehaviourCloning", "EndToEnd", "MONOLITHIC_ESTIMATORS", "MonolithicInverse", "cloning_features",
           "command_types", "monolithic_features"]
