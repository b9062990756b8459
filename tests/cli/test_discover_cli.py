"""`ichain discover` (issue #21): the interaction graph from unlabelled logs, written as a spec that loads."""

from __future__ import annotations

import json
import shutil

import pytest
import yaml
from typer.testing import CliRunner

from ichain_cli.cli import app
from ichain_cli.logs.labels import LabelFile, load_labels, save_labels, sidecar_path
from ichain_cli.resources import data_dir
from ichain_cli.spec import load_pipeline

runner = CliRunner()

CAR_CHAIN = [("hand", "joystick", True), ("joystick", "car", True)]
JSON_KEYS = {"pipeline", "edges", "rejected", "out", "labels"}
EDGE_KEYS = {"from", "to", "always_active", "score", "conditional", "variables", "steps", "support",
             "active_share", "reason"}


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def _edges(p):
    return [(e.from_, e.to, e.always_active) for e in p.interactions]


def _one_error_line(result) -> str:
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


@pytest.fixture
def car_logs(tmp_path):
    """A copy of the car game's sample logs: nothing is written into the repository."""
    return shutil.copytree(data_dir("sample_logs") / "car_game", tmp_path / "logs")


def test_out_is_the_spec_with_the_car_games_chain_and_the_same_files(car_logs, tmp_path):
    out = tmp_path / "specs" / "discovered.yaml"
    result = run("discover", "car_game", car_logs, "--out", out)
    assert result.exit_code == 0, result.output
    # the table shows every candidate pair with its evidence
    for name in ("hand", "joystick", "car", "always active", "points inward"):
        assert name in result.stdout
    assert f"wrote {out}: 2 edges (2 always active, 0 switching)" in result.stderr
    original, found = load_pipeline("car_game"), load_pipeline(out)
    assert found.name == "car_game"
    assert _edges(found) == CAR_CHAIN
    assert all(e.description.startswith("discovered: ") for e in found.interactions)
    assert [found.resolve(s) for s in found.sample_logs] == [original.resolve(s) for s in original.sample_logs]
    assert {t: found.resolve(x.track) for t, x in found.tasks.items() if x.track} == \
        {t: original.resolve(x.track) for t, x in original.tasks.items() if x.track}
    assert not list(out.parent.glob(".*.tmp"))         # written atomically: no temp file left


def test_relative_paths_are_rewritten_for_the_new_folder(car_logs, tmp_path):
    """A spec of one's own, beside its tracks, with sample_logs relative to it: from NEW.yaml's folder the
    paths point to the same files."""
    spec_dir = tmp_path / "mine"
    shutil.copytree(data_dir("pipelines") / "tracks", spec_dir / "tracks")
    data = yaml.safe_load((data_dir("pipelines") / "car_game.yaml").read_text())
    data["sample_logs"] = ["../logs"]
    (spec_dir / "car.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    out = tmp_path / "a" / "b" / "d.yaml"
    result = run("discover", spec_dir / "car.yaml", "--out", out)   # LOGS default to the sample logs
    assert result.exit_code == 0, result.output
    written = yaml.safe_load(out.read_text())
    assert written["sample_logs"] == ["../../logs"]
    assert written["tasks"]["circle"]["track"] == "../../mine/tracks/circle.csv"
    assert written["tasks"]["reach_corner"] == data["tasks"]["reach_corner"]   # the rest as it was
    found = load_pipeline(out)
    assert _edges(found) == CAR_CHAIN
    assert found.resolve(found.sample_logs[0]) == car_logs.resolve()
    assert found.resolve(found.tasks["square"].track) == (spec_dir / "tracks" / "square.csv").resolve()


def test_json_is_one_object_with_the_documented_keys(car_logs, tmp_path):
    out = tmp_path / "d.yaml"
    result = run("discover", "car_game", car_logs, "--out", out, "--json")
    assert result.exit_code == 0, result.output
    got = json.loads(result.stdout)
    assert set(got) == JSON_KEYS
    assert got["pipeline"] == "car_game" and got["out"] == str(out) and got["labels"] == []
    assert [(e["from"], e["to"], e["always_active"]) for e in got["edges"]] == CAR_CHAIN
    for e in got["edges"] + got["rejected"]:
        assert set(e) == EDGE_KEYS
    kept = got["edges"][0]
    assert kept["variables"] == ["lr", "fb"] and kept["steps"] > 0 and kept["support"] > 0 and kept["score"] > 0.5
    assert all(e["reason"] for e in got["rejected"])
    assert _edges(load_pipeline(out)) == CAR_CHAIN


def test_labels_in_the_logs_are_not_used_and_do_not_stop_the_reading(car_logs, tmp_path):
    """Sidecars naming edges the pipeline has not, or labelling its chain edges: `read_episode` with car_game
    refuses them; discovery reads past them and finds the same graph, and says learn would refuse them."""
    log = min(car_logs.glob("self_play-*.mcap"))
    save_labels(log, LabelFile(edges={"hand/joystick": [(0.0, 1.0)], "joystick/hand": [(1.0, 2.0)]}))
    before = sidecar_path(log).read_text()
    out = tmp_path / "d.yaml"
    result = run("discover", "car_game", car_logs, "--out", out)
    assert result.exit_code == 0, result.output
    assert _edges(load_pipeline(out)) == CAR_CHAIN
    assert "warning: 1 of the logs label edges" in result.stderr and "hand/joystick, joystick/hand" in result.stderr
    assert sidecar_path(log).read_text() == before           # without --labels no sidecar is touched


@pytest.mark.parametrize("args, says", [
    (["car_gam"], "car_gam: no such pipeline file or built-in pipeline (hint: did you mean 'car_game'?"),
    (["car_game", "{tmp}/no_such_folder"], "no_such_folder: no such file or folder"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, says):
    out = tmp_path / "d.yaml"
    line = _one_error_line(run("discover", *[a.format(tmp=tmp_path) for a in args], "--out", out))
    assert says in line
    assert not out.exists()


def test_an_unreadable_log_is_one_line_and_exit_2(car_logs, tmp_path):
    (car_logs / "broken.mcap").write_bytes(b"not an mcap file at all")
    line = _one_error_line(run("discover", "car_game", car_logs, "--out", tmp_path / "d.yaml"))
    assert "broken.mcap" in line


def test_out_may_not_be_the_spec_it_reads(car_logs, tmp_path):
    spec = tmp_path / "car.yaml"
    shutil.copy(data_dir("pipelines") / "car_game.yaml", spec)
    shutil.copytree(data_dir("pipelines") / "tracks", tmp_path / "tracks")
    before = spec.read_text()
    line = _one_error_line(run("discover", spec, car_logs, "--out", tmp_path / "." / "car.yaml"))
    assert "--out" in line and "the pipeline's own spec" in line
    assert spec.read_text() == before


def test_help_teaches():
    result = run("discover", "--help")
    assert result.exit_code == 0
    text = " ".join(result.stdout.split())       # the help is wrapped to the terminal
    assert "Example: ichain discover water_dispenser sample_logs/water_dispenser --labels --out d.yaml" in text
    assert "ichain learn d.yaml" in text and "--labels" in text and "--out" in text


@pytest.mark.slow
def test_labels_writes_a_sidecar_per_log_naming_the_discovered_switching_edges(tmp_path):
    """The water dispenser: every discovered edge switches. Each log's sidecar names every switching edge it
    covers (so the sidecar, not the log's label topics, speaks for them); an existing sidecar keeps the
    edges the discovery does not name."""
    logs = shutil.copytree(data_dir("sample_logs") / "water_dispenser", tmp_path / "logs")
    first = min(logs.glob("*.mcap"))
    save_labels(first, LabelFile(edges={"hand/cup": [(0.0, 0.5)], "tank/power_button": [(1.0, 2.0)]}))
    out = tmp_path / "d.yaml"
    result = run("discover", "water_dispenser", logs, "--labels", "--out", out, "--json")
    assert result.exit_code == 0, result.output
    got = json.loads(result.stdout)
    switching = sorted(f"{e['from']}/{e['to']}" for e in got["edges"] if not e["always_active"])
    assert "hand/cup" in switching and "tank/power_button" not in switching
    found = load_pipeline(out)
    assert sorted(found.labelled_edges) == switching
    assert sorted(got["labels"]) == sorted(str(sidecar_path(log)) for log in logs.glob("*.mcap"))
    for log in logs.glob("*.mcap"):
        labels = load_labels(log)
        assert labels is not None and labels.time == "relative"
        named = sorted(e for e in labels.edges if e in switching)
        assert named == switching             # every log of the water dispenser logs all five objects
        for intervals in labels.edges.values():
            assert all(0 <= a < b for a, b in intervals)
    kept = load_labels(first)
    assert kept.edges["tank/power_button"] == [(1.0, 2.0)]          # not named by the discovery: kept
    assert kept.edges["hand/cup"] != [(0.0, 0.5)]                      # named: replaced by the proposal
    assert any(load_labels(log).edges["hand/cup"] for log in logs.glob("carry_cup-*.mcap"))
