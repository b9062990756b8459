"""Learning on a Dask cluster: the same store as one process; a worker killed mid-run survived; one that dies
every time reported in one line, the store unchanged."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from conftest import FIXTURES
from ichain_cli.cli import app
from ichain_cli.errors import UsageError
from ichain_cli.learn import distributed as dist
from ichain_cli.learn.segment import segment
from ichain_cli.logs.reader import expand_log_paths, read_episode

pytest.importorskip("distributed")

SAMPLES = Path(__file__).resolve().parents[2] / "sample_logs" / "car_game"
runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def store_files(root: Path) -> dict[str, bytes]:
    return {str(f.relative_to(root)): f.read_bytes() for f in sorted(root.rglob("*")) if f.is_file()
            and "cache" not in f.parts and not f.name.startswith(".")}


@pytest.mark.parametrize("text, expected", [("local", ("local", None)), ("local:3", ("local", 3)),
                                            ("tcp://10.0.0.5:8786", ("tcp://10.0.0.5:8786", None))])
def test_cluster_addresses(text, expected):
    assert dist.parse_cluster(text) == expected


@pytest.mark.parametrize("text", ["local:0", "local:x", "10.0.0.5:8786", "dask"])
def test_what_is_not_a_cluster_is_named(text):
    with pytest.raises(UsageError, match="--cluster"):
        dist.parse_cluster(text)


def test_per_log_segments_merged_are_the_segments_of_all_logs(car):
    paths = expand_log_paths([SAMPLES])[::3]
    whole = segment(car, [read_episode(p, car) for p in paths])
    parts = sorted((dist.segment_log(car, str(p), False) for p in paths), key=lambda part: part[0])
    merged = dist.merge_segments(car, [part[1] for part in parts])
    assert merged.episodes == whole.episodes == len(paths)
    for name, data in whole.edges.items():
        assert merged.edges[name].digest() == data.digest()
    assert {o: ts.digest() for o, ts in merged.passive.items()} == {o: ts.digest() for o, ts in whole.passive.items()}
    assert [len(x) for x in merged.edges["hand/joystick"].forward.X] == [len(x) for x in whole.edges["hand/joystick"].forward.X]


def test_an_unreachable_scheduler_is_one_line(tmp_path, monkeypatch):
    monkeypatch.setattr(dist, "CONNECT_TIMEOUT_S", 1)
    done = run("learn", "car_game", "--store", tmp_path / "s", "--cluster", "tcp://127.0.0.1:9")
    assert done.exit_code == 2 and "cannot reach a dask scheduler at tcp://127.0.0.1:9" in done.stderr
    assert not (tmp_path / "s" / "manifest.json").exists()


def test_learning_on_a_local_cluster_gives_the_same_store(tmp_path, learned_car_store):
    done = run("learn", "car_game", "--store", tmp_path / "s", "--cluster", "local:2", "--json")
    assert done.exit_code == 0, done.output
    assert json.loads(done.stdout)["edges"][0]["status"] == "fitted"
    ours, theirs = store_files(tmp_path / "s"), store_files(learned_car_store)
    assert ours.keys() == theirs.keys() and ours == theirs      # the manifest and every model file, byte for byte


@pytest.fixture()
def cluster(request):
    from distributed import LocalCluster
    import dask
    with dask.config.set({"distributed.scheduler.allowed-failures": getattr(request, "param", 3)}), \
            LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        yield c


def two_logs(tmp_path: Path) -> Path:
    """A self-play and a driving log of 20 steps: a store that fits in a second."""
    from ichain_cli.record import record_demonstrations
    from ichain_cli.sim.car_game import CarGame
    from ichain_cli.spec import load_pipeline

    record_demonstrations(CarGame(), load_pipeline("car_game"), tmp_path / "logs", episodes=1, seed=0, steps=20)
    return tmp_path / "logs"


def killer_plugin(monkeypatch, marker: Path, always: bool = False):
    """The plugin, shipped to the workers by value (their processes do not have the fixtures on their path)."""
    import cloudpickle
    monkeypatch.syspath_prepend(str(FIXTURES))
    import killer
    cloudpickle.register_pickle_by_value(killer)
    return killer.KillOnRead(str(marker), always=always)


@pytest.mark.slow
def test_a_worker_killed_mid_run_is_replaced_and_the_store_is_the_same(tmp_path, cluster, monkeypatch):
    from distributed import Client

    logs = two_logs(tmp_path)
    assert run("learn", "car_game", logs, "--store", tmp_path / "alone").exit_code == 0
    with Client(cluster) as client:
        client.register_plugin(killer_plugin(monkeypatch, tmp_path / "killed"))
        done = run("learn", "car_game", logs, "--store", tmp_path / "s", "--cluster", cluster.scheduler_address)
    assert (tmp_path / "killed").exists()                        # a worker did die, mid-run
    assert done.exit_code == 0, done.output
    assert store_files(tmp_path / "s") == store_files(tmp_path / "alone")


@pytest.mark.slow
@pytest.mark.parametrize("cluster", [0], indirect=True)
def test_a_task_that_kills_every_worker_is_one_line_and_the_store_is_unchanged(tmp_path, cluster, monkeypatch):
    from distributed import Client

    logs = two_logs(tmp_path)
    assert run("learn", "car_game", logs, "--store", tmp_path / "s").exit_code == 0
    before = store_files(tmp_path / "s")
    with Client(cluster) as client:
        client.register_plugin(killer_plugin(monkeypatch, tmp_path / "killed", always=True))
        done = run("learn", "car_game", logs, "--store", tmp_path / "s", "--refit", "--cluster",
                   cluster.scheduler_address)
    assert done.exit_code == 1, done.output
    line = done.stderr.strip().splitlines()[-1]
    assert line.startswith("error: --cluster: a worker died") and "reading" in line and "nothing was written" in line
    assert "Traceback" not in done.output
    assert store_files(tmp_path / "s") == before
