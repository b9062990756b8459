"""`ichain label` and `logs info` on labels: nothing a log already holds is lost, and every label is shown."""

from __future__ import annotations

import json
import shutil

import pytest
from typer.testing import CliRunner

from ichain_cli.cli import app
from ichain_cli.logs.labels import load_labels
from ichain_cli.resources import data_dir

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture
def log(tmp_path):
    """A sample log whose hand/cup label topic is active in a few intervals."""
    path = tmp_path / "carry.mcap"
    shutil.copy(data_dir("sample_logs") / "water_dispenser" / "carry_cup-000.mcap", path)
    return path


def _shown(path):
    got = json.loads(run("label", path, "--json").stdout)["logs"][0]
    return got["edges"], got["origin"]


def test_a_new_interval_is_added_to_the_label_topics_not_put_in_their_place(log):
    """Issue #23 item 4: labelling an edge that has label topics replaced them all with the one interval."""
    edges, origin = _shown(log)
    topic = edges["hand/cup"]
    assert origin["hand/cup"] == "topic" and topic
    added = run("label", log, "--edge", "hand/cup", "--on", "0.2", "--off", "0.5")
    assert added.exit_code == 0, added.output
    assert f"added to the {len(topic)} intervals of its label topic" in added.stderr
    edges, origin = _shown(log)
    assert origin["hand/cup"] == "sidecar"
    assert sorted(map(tuple, edges["hand/cup"])) == sorted({*map(tuple, topic), (0.2, 0.5)})
    # a second interval goes on top of the sidecar's, the topic's are not copied twice
    assert run("label", log, "--edge", "hand/cup", "--on", "0.6", "--off", "0.7").exit_code == 0
    assert len(load_labels(log).edges["hand/cup"]) == len(topic) + 2
    # --replace starts afresh
    assert run("label", log, "--edge", "hand/cup", "--on", "1", "--off", "2", "--replace").exit_code == 0
    assert load_labels(log).edges["hand/cup"] == [(1.0, 2.0)]


def test_times_past_the_logs_end_are_refused(log):
    info = json.loads(run("logs", "info", log, "--json").stdout)["logs"][0]
    length = info["duration_s"]
    result = run("label", log, "--edge", "hand/cup", "--on", length + 100, "--off", length + 500)
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert f"the log is {length:g} s long" in result.stderr
    assert load_labels(log) is None                                     # nothing written
    assert run("label", log, "--edge", "hand/cup", "--on", 0, "--off", length).exit_code == 0   # up to its end is fine


def test_logs_info_shows_sidecar_labels_with_their_source(log):
    before = json.loads(run("logs", "info", log, "--json").stdout)["logs"][0]["labels"]
    assert before["hand/cup"]["source"] == "topic" and before["hand/cup"]["messages"] > 0
    length = json.loads(run("logs", "info", log, "--json").stdout)["logs"][0]["duration_s"]
    assert run("label", log, "--edge", "hand/cup", "--on", "0", "--off", length / 2, "--replace").exit_code == 0
    after = json.loads(run("logs", "info", log, "--json").stdout)["logs"][0]["labels"]
    assert after["hand/cup"] == {"source": "sidecar", "intervals": 1, "active_fraction": pytest.approx(0.5, abs=1e-4)}
    text = run("logs", "info", log).stdout
    assert "1 intervals, sidecar" in text


def test_the_bundled_ros2_bags_show_their_sidecar_labels():
    bags = data_dir("sample_logs") / "water_dispenser_ros2"
    got = json.loads(run("logs", "info", bags, "--json").stdout)
    assert got["ok"]
    for entry in got["logs"]:
        assert entry["labels"] and {lab["source"] for lab in entry["labels"].values()} == {"sidecar"}


@pytest.mark.slow
def test_a_store_learned_from_accepted_suggestions_makes_hot_water(tmp_path):
    """The suggestions' use: labels proposed from the states alone (and accepted: the sidecars win over the
    logs' own label topics) teach a store that plans the goal task. Proposals that switched hand/cup off
    mid-pour had a cup pouring by its passive dynamics: `no plan: nothing learned can lower cup.dwater`."""
    logs = tmp_path / "logs"
    shutil.copytree(data_dir("sample_logs") / "water_dispenser", logs)
    for sidecar in logs.glob("*.labels.yaml"):
        sidecar.unlink()
    accepted = run("label", logs, "--suggest", "--accept", "-p", "water_dispenser", "--json")
    assert accepted.exit_code == 0, accepted.output
    assert all(load_labels(path) is not None for path in logs.glob("*.mcap"))
    learned = run("learn", "water_dispenser", logs, "--store", tmp_path / "store")
    assert learned.exit_code == 0, learned.output
    done = run("execute", "water_dispenser", "--task", "hot_water", "--store", tmp_path / "store", "--seed", 0,
               "--rerun", "none", "--json")
    assert done.exit_code == 0, done.output
    assert json.loads(done.stdout)["success"] is True
