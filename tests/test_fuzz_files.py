"""Mutated pipeline specs, store manifests and plan files: each loads, or raises ichain's own error, nothing else.

Each example takes a valid file, replaces one value anywhere in its tree (or drops a key, or adds one) with
something a careless user or an attacker might write — NaN, a 400-digit integer, a string, a list, a record —
or flips bytes of its text, and loads it through the public loader (a manifest re-sealed with its checksum,
so validation gets past the seal and then every model is loaded)."""

from __future__ import annotations

import copy
import json
import math
import shutil
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ichain_cli.errors import IchainError
from ichain_cli.plan.planfile import load_plan
from ichain_cli.resources import builtin_pipelines
from ichain_cli.spec import load_pipeline
from ichain_cli.store.store import MANIFEST, manifest_checksum, open_store

VALUES = st.one_of(st.none(), st.booleans(), st.integers(-10**400, 10**400), st.integers(-3, 3),
                   st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([math.nan, math.inf, 1e308, -0.0]),
                   st.text(max_size=8), st.sampled_from(["../../etc/passwd", "/dev/zero", "models/../x.skops", ""]),
                   st.lists(st.integers(-5, 5), max_size=3), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))
SETTINGS = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _paths(node: Any, here: tuple = ()) -> list[tuple]:
    """Every place in a JSON-like tree: dict keys and list indices, the root excluded."""
    out = []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, value in items:
        out.append(here + (key,))
        out.extend(_paths(value, here + (key,)))
    return out


def _mutate(tree: Any, data: st.DataObject) -> Any:
    tree = copy.deepcopy(tree)
    for _ in range(data.draw(st.integers(1, 3))):
        places = _paths(tree)
        if not places:
            break
        *parent, last = data.draw(st.sampled_from(places))
        node = tree
        for key in parent:
            node = node[key]
        action = data.draw(st.sampled_from(["replace", "replace", "drop", "add"]))
        if action == "drop" and isinstance(node, dict):
            del node[last]
        elif action == "add" and isinstance(node, dict):
            node[data.draw(st.text(min_size=1, max_size=6))] = data.draw(VALUES)
        else:
            node[last] = data.draw(VALUES)
    return tree


def _flip(text: bytes, data: st.DataObject) -> bytes:
    blob = bytearray(text)
    for _ in range(data.draw(st.integers(1, 6))):
        blob[data.draw(st.integers(0, len(blob) - 1))] = data.draw(st.integers(0, 255))
    return bytes(blob)


def _only_ichain_errors(load) -> None:
    try:
        load()
    except IchainError:
        pass


@pytest.mark.parametrize("name", ["car_game", "water_dispenser"])
@SETTINGS
@given(data=st.data())
def test_mutated_pipeline_specs(tmp_path_factory, name, data):
    source = builtin_pipelines()[name]
    tree = yaml.safe_load(source.read_text())
    folder = tmp_path_factory.mktemp("spec")
    for track in (source.parent / "tracks").glob("*.csv"):   # the relative track paths stay valid
        (folder / "tracks").mkdir(exist_ok=True)
        shutil.copy(track, folder / "tracks" / track.name)
    path = folder / f"{name}.yaml"
    if data.draw(st.booleans()):
        path.write_text(yaml.safe_dump(_mutate(tree, data), allow_unicode=True))
    else:
        path.write_bytes(_flip(source.read_bytes(), data))
    _only_ichain_errors(lambda: load_pipeline(path))


@pytest.fixture(scope="module")
def plan_text(learned_car_store, tmp_path_factory) -> bytes:
    from typer.testing import CliRunner

    from ichain_cli.cli import app

    plan = tmp_path_factory.mktemp("plan") / "p.json"
    made = CliRunner().invoke(app, ["plan", "car_game", "--task", "circle", "--store", str(learned_car_store),
                                    "--out", str(plan)])
    assert made.exit_code == 0, made.output
    return plan.read_bytes()


@pytest.mark.slow   # needs a learned store
@SETTINGS
@given(data=st.data())
def test_mutated_plan_files(tmp_path_factory, plan_text, data):
    plan = tmp_path_factory.mktemp("plan") / "p.json"
    if data.draw(st.booleans()):
        plan.write_text(json.dumps(_mutate(json.loads(plan_text), data)))
    else:
        plan.write_bytes(_flip(plan_text, data))
    _only_ichain_errors(lambda: load_plan(plan))


@pytest.fixture(scope="module")
def store_copy(learned_car_store, tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzzstore") / "store"
    shutil.copytree(learned_car_store, root)
    return root, (root / MANIFEST).read_bytes()


@pytest.mark.slow   # needs a learned store
@SETTINGS
@given(data=st.data())
def test_mutated_and_resealed_store_manifests(store_copy, data):
    root, original = store_copy
    payload = _mutate(json.loads(original), data)
    if isinstance(payload, dict):
        payload["checksum"] = manifest_checksum(payload)
    (root / MANIFEST).write_text(json.dumps(payload))
    try:
        _only_ichain_errors(lambda: open_store(root, "car_game").verify())
    finally:
        (root / MANIFEST).write_bytes(original)
