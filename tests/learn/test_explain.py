"""Explaining stored models: fits, sweeps along each input and accept regions, on models with known answers."""

from __future__ import annotations

import numpy as np
from sklearn.linear_model import LinearRegression, LogisticRegression

from ichain_cli.learn.explain import GRID, SWEEP_POINTS, explain_model
from ichain_cli.learn.segment import TrainingSet
from ichain_cli.spec import Variable
from ichain_cli.store.manifest import ModelEntry, OutputType

FLOAT = Variable(type="float", range=(-10.0, 10.0))


def _entry(ts: TrainingSet, role: str, **kw) -> ModelEntry:
    return ModelEntry(role=role, file="-", sha256="-", estimator="linear", inputs=ts.inputs, outputs=ts.outputs,
                      output_types=[OutputType(type=v.type, range=v.range) for v in ts.output_types],
                      n_samples=ts.n, data_hash=ts.digest(), config_hash="-", **kw)


def test_a_linear_inverse_sweeps_as_its_known_lines():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, size=(200, 2))
    Y = (2 * X[:, 1] - X[:, 0])[:, None]          # hand[t+1] = 2 block[t+1] - block[t]
    ts = TrainingSet(["block.x[t]", "block.x[t+1]"], ["hand.x[t+1]"], [FLOAT])
    ts.add(X, Y)
    view = explain_model("hand/block", "inverse", _entry(ts, "inverse"), LinearRegression().fit(X, Y), ts)
    assert view.same_data and view.n_data == 200
    assert np.abs(view.fit.residual).max() < 1e-9
    along_now, along_next = view.sweeps
    assert along_now.input == "block.x[t]" and len(along_now.values) == SWEEP_POINTS
    base = np.median(X, axis=0)
    np.testing.assert_allclose(along_now.outputs[:, 0], 2 * base[1] - along_now.values, atol=1e-9)
    np.testing.assert_allclose(along_next.outputs[:, 0], 2 * along_next.values - base[0], atol=1e-9)
    other = TrainingSet(ts.inputs, ts.outputs, [FLOAT])
    other.add(X[:50], Y[:50])
    assert not explain_model("hand/block", "inverse", view.entry, LinearRegression().fit(X, Y), other).same_data


def test_the_accept_region_is_drawn_over_the_input_that_decides():
    rng = np.random.default_rng(1)
    X = rng.uniform(-1, 1, size=(400, 3))
    label = X[:, 2] > 0.3                          # only the third input decides
    ts = TrainingSet(["hand.x[t]", "hand.y[t]", "cup.z[t]"], ["active[t+1]"], [Variable(type="bool")])
    ts.add(X, label[:, None].astype(float))
    clf = LogisticRegression(C=100).fit(X, label)
    view = explain_model("hand/cup", "activation", _entry(ts, "activation"), clf, ts)
    a = view.accept
    assert a.axes[0] == "cup.z[t]"
    assert a.grid.shape == (GRID * GRID, 2) and a.samples.shape == (400, 2)
    assert (a.predicted == label).mean() > 0.97
    z = a.grid[:, 0]
    assert a.grid_predicted[z > 0.45].all() and not a.grid_predicted[z < 0.15].any()


def test_a_model_whose_data_is_gone_is_listed_without_plots():
    ts = TrainingSet(["a[t]"], ["a[t+1]"], [FLOAT])
    ts.add(np.zeros((5, 1)), np.zeros((5, 1)))
    view = explain_model("passive/a", "passive", _entry(ts, "passive"), None, None)
    assert view.fit is None and view.sweeps == [] and view.n_data == 0
