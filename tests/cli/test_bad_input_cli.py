"""The README's table of bad inputs, through the command line: one line, exit 2, no traceback — and with
--debug the traceback (issue #8)."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import SEC, foreign_log
from mcap.reader import make_reader
from typer.testing import CliRunner

from ichain_cli.cli import app

runner = CliRunner()
P = SEC // 3


def _stick(n: int = 5) -> list:
    return [("/ichain/state/joystick", k * P, {"lr": 0.0, "fb": 0.0}) for k in range(n)]


def _log(tmp: Path, name: str) -> Path:
    """One broken log of each row of the table."""
    path = tmp / f"{name}.mcap"
    good = [*_stick(400), *[("/ichain/state/car", k * P, {"x": 400.0, "y": 300.0}) for k in range(400)]]
    if name == "empty":
        path.write_bytes(b"")
    elif name == "not_mcap":
        path.write_text("hello, this is not a log\n" * 20)
    elif name in ("truncated", "damaged_chunk"):
        good_path = foreign_log(tmp / "good.mcap", good, chunk_size=2048)
        data = bytearray(good_path.read_bytes())
        if name == "truncated":
            data = data[: len(data) // 2]
        else:
            with open(good_path, "rb") as f:
                chunks = make_reader(f).get_summary().chunk_indexes
            hit = chunks[len(chunks) // 2]
            middle = hit.chunk_start_offset + hit.chunk_length // 2
            for i in range(middle, middle + 20):
                data[i] ^= 0xFF
        path.write_bytes(bytes(data))
    elif name == "wrong_schema":
        foreign_log(path, _stick(), schema_names={"/ichain/state/joystick": "Joystick"})
    elif name == "no_metadata":
        foreign_log(path, _stick(), metadata={})
    elif name == "missing_field":
        foreign_log(path, [("/ichain/state/joystick", 0, {"lr": 0.0})])
    elif name == "nan":
        foreign_log(path, [("/ichain/state/joystick", 0, {"lr": float("nan"), "fb": 0.0})])
    elif name == "times":
        foreign_log(path, [("/ichain/state/joystick", t, {"lr": 0.0, "fb": 0.0}) for t in (0, P, P, 3 * P)])
    elif name == "unknown_object":
        foreign_log(path, _stick() + [("/ichain/state/carr", 0, {"x": 1.0, "y": 1.0})])
    elif name == "always_active_label":
        foreign_log(path, _stick() + [("/ichain/interaction/hand/joystick", 0, {"active": True})])
    elif name == "other_pipeline":
        foreign_log(path, _stick(), pipeline="water_dispenser")
    return path


ROWS = {"empty": "empty file", "not_mcap": "not an MCAP file", "truncated": "no valid footer",
        "damaged_chunk": "damaged chunk", "wrong_schema": "expected 'ichain.state.joystick'",
        "no_metadata": "metadata format", "missing_field": "missing field", "nan": "is not finite",
        "times": "does not increase", "unknown_object": "did you mean 'car'", "always_active_label": "always-active",
        "other_pipeline": "not 'car_game'"}


@pytest.mark.parametrize("name", sorted(ROWS))
def test_each_bad_log_is_one_line_exit_2_and_debug_shows_the_traceback(tmp_path, name):
    path = _log(tmp_path, name)
    result = runner.invoke(app, ["learn", "car_game", str(path), "--store", str(tmp_path / "s")])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and str(path) in lines[0] and ROWS[name] in lines[0]
    assert "Traceback" not in result.output
    debug = runner.invoke(app, ["--debug", "learn", "car_game", str(path), "--store", str(tmp_path / "s")])
    assert debug.exit_code != 0 and "Traceback" in debug.stderr + str(debug.exc_info)
    assert not (tmp_path / "s" / "manifest.json").exists()  # nothing half-learned was saved


@pytest.mark.parametrize("name", sorted(ROWS))
def test_each_bad_log_in_the_other_commands_that_read_logs(tmp_path, name):
    path = _log(tmp_path, name)
    for args in (["logs", "validate", "car_game", str(path)], ["logs", "info", str(path)],
                 ["inspect", str(path), "--pipeline", "car_game", "--save", str(tmp_path / "x.rrd")]):
        result = runner.invoke(app, args)
        assert "Traceback" not in result.output, args
        assert result.exception is None or isinstance(result.exception, SystemExit), (args, result.exception)
        if args[1] == "validate" or name not in ("wrong_schema", "no_metadata", "missing_field", "nan", "times",
                                                  "unknown_object", "always_active_label", "other_pipeline"):
            assert result.exit_code == 2, (args, result.output)  # info reads any MCAP; validate knows the pipeline


@pytest.mark.parametrize("args", [
    ["record", "car_game", "--seed", "-5", "--out", "OUT"],
    ["sim", "check", "car_game", "--seed", "-1"],
    ["plan", "water_dispenser", "--task", "hot_water", "--seed", "-1", "--store", "OUT"],
    ["execute", "car_game", "--task", "circle", "--store", "OUT", "--seed", "-1"],
    ["demo", "--seed", "-1", "--out", "OUT"],
])
def test_a_negative_seed_is_refused_before_any_work(tmp_path, args):
    """Issue #23 item 3: numpy refuses negative seeds deep inside (a traceback, or after learning); the
    option says so at once, exit 2, and nothing is written."""
    result = runner.invoke(app, [str(tmp_path / "out") if a == "OUT" else a for a in args])
    assert result.exit_code == 2, result.output
    assert "--seed" in result.output and "greater than or equal to 0" in result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "out").exists()


def test_an_estimator_parameter_nothing_takes_is_refused_by_check_and_by_learn(tmp_path):
    spec = tmp_path / "p.yaml"
    spec.write_text("""name: p
rate_hz: 1
robot: hand
objects:
  hand: {variables: {x: {type: float, range: [0, 1]}}}
  block: {variables: {x: {type: float, range: [0, 1]}}}
command: {x: {type: float, range: [0, 1]}}
interactions:
  - {from: hand, to: block, always_active: true, estimator: {params: {forward: {alpah: 0.1}}}}
""")
    expected = "p.yaml: interactions[0].estimator.params.forward: polynomial has no parameter 'alpah' (did you mean 'alpha'?)"
    check = runner.invoke(app, ["pipeline", "check", str(spec)])
    assert check.exit_code == 2 and expected in check.stderr and "Traceback" not in check.output
    learn = runner.invoke(app, ["learn", str(spec), str(tmp_path), "--store", str(tmp_path / "store")])
    assert learn.exit_code == 2 and expected in learn.stderr and not (tmp_path / "store").exists()


def test_a_failed_learn_into_a_new_store_leaves_no_folder_and_an_old_store_as_it_was(tmp_path):
    bad = foreign_log(tmp_path / "bad.mcap", [("/ichain/state/joystick", 0, {"lr": "left", "fb": 0.0})])
    new = tmp_path / "new"
    result = runner.invoke(app, ["learn", "car_game", str(bad), "--store", str(new)])
    assert result.exit_code == 2 and not new.exists()
    old = tmp_path / "old"
    old.mkdir()
    (old / "notes.txt").write_text("mine")
    result = runner.invoke(app, ["learn", "car_game", str(bad), "--store", str(old)])
    assert result.exit_code == 2 and (old / "notes.txt").read_text() == "mine"


@pytest.mark.parametrize("args, expected", [
    (["plan", "car_game", "--task", "circle", "--store", "nowhere", "--out", "{folder}"], "--out: {folder} is a folder"),
    (["plan", "car_game", "--task", "circle", "--store", "nowhere", "--out", "/proc/p.json"], "--out: cannot write /proc/p.json"),
    (["execute", "car_game", "--task", "circle", "--store", "nowhere", "--record", "{folder}"], "--record: {folder} is a folder"),
    (["execute", "car_game", "--task", "circle", "--store", "nowhere", "--record", "/proc/run.mcap"],
     "--record: cannot write /proc/run.mcap"),
])
def test_outputs_that_cannot_be_written_are_refused_before_any_work(tmp_path, args, expected):
    folder = tmp_path / "taken.json"
    folder.mkdir()
    result = runner.invoke(app, [a.format(folder=folder) for a in args])
    assert result.exit_code == 2 and expected.format(folder=folder) in result.stderr and "Traceback" not in result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken.json"] and not any(folder.iterdir())
