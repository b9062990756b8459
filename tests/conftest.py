"""Shared fixtures: the built-in specs, and a writer of ichain-log/1 files that bypasses ichain's own writer."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pytest
import sklearn.ensemble  # noqa: F401  (loads the OpenMP runtime first, so that the limit below reaches it)
from mcap.writer import CompressionType, Writer
from threadpoolctl import threadpool_limits

from ichain_cli.spec import Pipeline, load_pipeline

# The tests run in two processes (`pytest -n 2`, the README's command): each holds BLAS and OpenMP to one
# thread, as the CLI does, so that the two share the cores instead of spinning against each other.
threadpool_limits(1)

FIXTURES = Path(__file__).parent / "fixtures"
SEC = 1_000_000_000


@pytest.fixture(scope="session")
def car() -> Pipeline:
    return load_pipeline("car_game")


@pytest.fixture(scope="session")
def water() -> Pipeline:
    return load_pipeline("water_dispenser")


def foreign_log(path: Path, messages: Iterable[tuple[str, int, dict[str, Any]]], *, pipeline: str = "car_game",
                source: str = "human", metadata: dict[str, str] | None = None, chunk_size: int = 1024,
                schema_names: dict[str, str] | None = None,
                compression: CompressionType = CompressionType.ZSTD) -> Path:
    """An MCAP log written with the mcap library alone, in the order given, as another program would.

    `messages` are (topic, log_time_ns, json_object). Schema names follow docs/log-format.md unless
    `schema_names` overrides them; the schema text is a minimal JSON Schema of the writer's own.
    """
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=compression)
        w.start(profile="", library="a-foreign-recorder 0.1")
        w.add_metadata("ichain.episode", metadata if metadata is not None
                       else {"format": "ichain-log/1", "pipeline": pipeline, "source": source})
        channels: dict[str, int] = {}
        for topic, t, msg in messages:
            if topic not in channels:
                if schema_names and topic in schema_names:
                    name = schema_names[topic]
                elif topic.startswith("/ichain/state/"):
                    name = "ichain.state." + topic.rsplit("/", 1)[1]
                elif topic == "/ichain/command":
                    name = "ichain.command"
                else:
                    name = "ichain.interaction"
                sid = w.register_schema(name, "jsonschema", json.dumps({"type": "object"}).encode())
                channels[topic] = w.register_channel(topic, "json", sid)
            w.add_message(channels[topic], log_time=t, publish_time=t, data=json.dumps(msg).encode())
        w.finish()
    return path


@pytest.fixture(scope="session")
def learned_car_store(tmp_path_factory) -> Path:
    """A store learned once per session from the car-game sample logs (`ichain learn car_game`); copy it
    before changing it."""
    from typer.testing import CliRunner

    from ichain_cli.cli import app
    store = tmp_path_factory.mktemp("car_learned") / "store"
    result = CliRunner().invoke(app, ["learn", "car_game", "--store", str(store)])
    assert result.exit_code == 0, result.output
    return store


def _sample_store(name: str, root: Path):
    from ichain_cli.learn.fit import learn
    from ichain_cli.learn.segment import segment
    from ichain_cli.logs.reader import iter_episodes
    from ichain_cli.store.store import save_store
    p = load_pipeline(name)
    result = learn(p, segment(p, iter_episodes([p.resolve(p.sample_logs[0])], p)))
    return save_store(root, result.manifest, result.blobs)


@pytest.fixture(scope="session")
def water_store(tmp_path_factory):
    """A store learned once per session from the water dispenser's sample logs; copy it before changing it."""
    return _sample_store("water_dispenser", tmp_path_factory.mktemp("water") / "store")


@pytest.fixture(scope="session")
def microwave_store(tmp_path_factory):
    """A store learned once per session from the microwave's sample logs; copy it before changing it."""
    return _sample_store("microwave", tmp_path_factory.mktemp("microwave") / "store")


# Fixtures that learn a model store: a test that uses one is end to end, and slow (`pytest -m "not slow"`
# leaves it out; CI runs everything).
STORE_FIXTURES = {"learned_car_store", "learned_store", "car_store", "slider_store", "water_store", "microwave_store",
                  "corner_plan"}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if STORE_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)
