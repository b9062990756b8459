"""The command line: help everywhere, --json on stdout, one-line errors with exit 2, --debug tracebacks."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from conftest import FIXTURES, foreign_log
from ichain_cli.cli import app

runner = CliRunner()
COMMANDS = [["record"], ["logs", "info"], ["logs", "validate"], ["sim", "list"], ["sim", "check"],
            ["pipeline", "list"], ["pipeline", "check"], ["learn"], ["evaluate"], ["store", "show"], ["plan"],
            ["execute"], ["demo"], ["label"], ["discover"], ["experiment", "sample-efficiency"], ["experiment", "transfer"],
            ["experiment", "report"]]


def run(*args: str):
    return runner.invoke(app, [str(a) for a in args])


@pytest.mark.parametrize("command", [[]] + COMMANDS, ids=lambda c: " ".join(c) or "ichain")
def test_help_explains_each_command(command):
    result = run(*command, "--help")
    assert result.exit_code == 0
    assert "Usage: " in result.stdout
    assert "not implemented" not in result.stdout.lower()
    if command not in (["sim", "list"], ["pipeline", "list"], []):
        assert "Example: ichain" in result.stdout


def test_record_then_info_and_validate_json(tmp_path):
    result = run("record", "car_game", "--episodes", "1", "--steps", "12", "--out", tmp_path, "--json")
    assert result.exit_code == 0, result.stderr
    made = json.loads(result.stdout)
    assert [l["kind"] for l in made["logs"]] == ["self_play", "human_drive"]

    info = json.loads(run("logs", "info", tmp_path, "--json").stdout)
    assert info["ok"] and len(info["logs"]) == 2
    human = next(l for l in info["logs"] if l["source"] == "human")
    assert human["objects"] == ["car", "joystick"] and not human["has_command"]
    assert human["duration_s"] == pytest.approx(4.0)
    assert {t["topic"]: t["messages"] for t in human["topics"]} == {"/ichain/state/car": 13,
                                                                   "/ichain/state/joystick": 13}
    assert all(t["rate_hz"] == pytest.approx(3.0) for t in human["topics"])

    valid = run("logs", "validate", "car_game", tmp_path, "--json")
    assert valid.exit_code == 0
    report = json.loads(valid.stdout)
    assert report["ok"] and [l["transitions"] for l in report["logs"]] == [12, 12]


def test_info_reports_label_coverage(tmp_path):
    sec = 10**9
    msgs = [("/ichain/state/tank", k * sec, {"water": 0.5, "temp": 0.0, "dwater": 0.0}) for k in range(11)]
    msgs += [("/ichain/interaction/power_button/tank", 2 * sec, {"active": True}),
             ("/ichain/interaction/power_button/tank", 7 * sec, {"active": False})]
    foreign_log(tmp_path / "l.mcap", msgs, pipeline="water_dispenser", source="robot")
    info = json.loads(run("logs", "info", tmp_path / "l.mcap", "--json").stdout)["logs"][0]
    assert info["labels"] == {"power_button/tank": {"source": "topic", "messages": 2, "active_fraction": 0.5}}
    human = run("logs", "info", tmp_path / "l.mcap")
    assert "power_button/tank" in human.stdout and "50.0 %" in human.stdout


def test_validate_lists_problems_and_exits_2(tmp_path):
    foreign_log(tmp_path / "bad.mcap", [("/ichain/state/joystick", 0, {"lr": 2.0, "fb": "x"}),
                                        ("/ichain/state/carr", 0, {"x": 1.0, "y": 2.0})])
    (tmp_path / "junk.mcap").write_text("not a log")
    result = run("logs", "validate", "car_game", tmp_path, "--json")
    assert result.exit_code == 2
    report = json.loads(result.stdout)
    bad, junk = report["logs"]
    whats = [q["what"] for q in bad["problems"]]
    assert any("unknown object 'carr' (did you mean 'car'?)" in w for w in whats)
    assert any("fb = 'x' is not a number" in w for w in whats)
    assert any("lr = 2.0 is outside its range" in w for w in whats)
    assert "not an MCAP file" in junk["problems"][0]["what"]
    human = run("logs", "validate", "car_game", tmp_path)
    assert human.exit_code == 2 and "FAIL" in human.stderr and "0 of 2 logs valid" in human.stderr


@pytest.mark.parametrize("args, message", [
    (["logs", "info", "nowhere.mcap"], "error: nowhere.mcap: no such file or folder"),
    (["logs", "validate", "car_gme", "x.mcap"], "error: car_gme: no such pipeline file or built-in pipeline "
                                                "(hint: did you mean 'car_game'?"),
    (["record", "car_gam", "--out", "o"], "error: car_gam: unknown simulator (hint: did you mean 'car_game'?"),
    (["record", "car_game", "--out", "o", "--kind", "selfplay"],
     "error: --kind: no demonstration kind 'selfplay' (did you mean 'self_play'?)"),
])
def test_bad_input_is_one_line_and_exit_2(args, message):
    result = run(*args)
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(message), result.stderr
    assert "Traceback" not in result.stderr + result.stdout


def test_bad_log_is_one_line(tmp_path):
    (tmp_path / "e.mcap").write_bytes(b"")
    result = run("logs", "info", tmp_path / "e.mcap")
    assert result.exit_code == 2
    assert result.stderr.strip() == f"error: {tmp_path / 'e.mcap'}: empty file, not an MCAP log"


def test_debug_shows_the_traceback():
    result = run("--debug", "logs", "info", "nowhere.mcap")
    assert result.exit_code == 2 and "Traceback" in result.stderr


def _run_and_list_modules(argv: list[str], watched: str) -> list[str]:
    """`ichain ARGV` in a process of its own, as a user runs it: its output lines, then the modules it had
    imported among those `watched` (a Python expression true of a module's name `m`)."""
    import subprocess
    import sys

    probe = (f"import sys; sys.argv = ['ichain', *{argv!r}]; from ichain_cli.cli import main\n"
             "try:\n    main()\nexcept SystemExit:\n    pass\n"
             f"print(sorted(m for m in sys.modules if {watched}))")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip().splitlines()


def test_a_command_imports_only_its_own_modules():
    """`ichain learn` starts without the simulators, planners, executor or Rerun; --version with no command."""
    lines = _run_and_list_modules(["learn", "--help"], "m.split('.')[0] in ('gymnasium', 'rerun') or m in "
                                  "('ichain_cli.execute', 'ichain_cli.plan.follow', 'ichain_cli.cli.demo', 'ichain_cli.sim')")
    assert "--store" in "\n".join(lines) and lines[-1] == "[]"
    from ichain_cli import __version__
    assert _run_and_list_modules(["--version"], "m.startswith(('ichain_cli.learn', 'sklearn', 'ichain_cli.cli.')) "
                                 "and m != 'ichain_cli.cli.common'") == [f"ichain {__version__}", "[]"]


def test_a_mistyped_command_is_told_the_closest_one():
    result = run("lern", "car_game")
    assert result.exit_code == 2 and "Did you mean 'learn'?" in result.stderr


def test_pipeline_check(tmp_path):
    result = run("pipeline", "check", "water_dispenser")
    assert result.exit_code == 0 and "edge tank/cup" in result.stdout
    bad = tmp_path / "car.yaml"
    bad.write_text((FIXTURES / "slider.yaml").read_text().replace("to: block", "to: blok"))
    result = run("pipeline", "check", bad)
    assert result.exit_code == 2
    assert result.stderr.strip() == "error: car.yaml: interactions[0].to: unknown object 'blok' (did you mean 'block'?)"


def test_sim_check_and_record_a_user_simulator(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(FIXTURES))
    spec = str(FIXTURES / "slider.yaml")
    assert run("sim", "check", "usersim:Slider", "--pipeline", spec).exit_code == 0
    result = run("sim", "check", "usersim:NoisyUnseeded", "--pipeline", spec)
    assert result.exit_code == 2 and "not equivalent for the same seed" in result.stderr
    result = run("record", "usersim:Slider", "--pipeline", spec, "-n", "2", "--out", tmp_path, "--json")
    assert result.exit_code == 0 and len(json.loads(result.stdout)["logs"]) == 2
    listing = json.loads(run("sim", "list", "--json").stdout)["simulators"]
    assert {s["id"] for s in listing} == {"ichain/CarGame-v0", "ichain/WaterDispenser-v0", "ichain/Microwave-v0"}


def test_record_refuses_to_overwrite_logs_unless_told(tmp_path):
    """Issue #23: a second record into the same folder replaced self_play-000.mcap silently."""
    first = run("record", "car_game", "-n", "1", "--steps", "5", "--seed", "1", "--out", tmp_path)
    assert first.exit_code == 0 and "wrote 2 logs (2 in" in first.stderr
    before = (tmp_path / "self_play-000.mcap").read_bytes()
    again = run("record", "car_game", "-n", "1", "--steps", "5", "--seed", "3", "--out", tmp_path)
    assert again.exit_code == 2 and "Traceback" not in again.stderr
    assert f"{tmp_path / 'self_play-000.mcap'} already exists and 1 more" in again.stderr
    assert "--overwrite" in again.stderr
    assert (tmp_path / "self_play-000.mcap").read_bytes() == before        # nothing recorded, nothing replaced
    forced = run("record", "car_game", "-n", "1", "--steps", "5", "--seed", "3", "--out", tmp_path, "--overwrite")
    assert forced.exit_code == 0 and (tmp_path / "self_play-000.mcap").read_bytes() != before


def test_json_errors_are_one_object_on_stdout(tmp_path):
    """Issue #23 item 7: under --json a failing command prints {"error": {...}, "exit_code": N} on stdout
    (the one line stays on stderr), and a spec with several problems lists every one of them."""
    spec = tmp_path / "bad.yaml"
    spec.write_text((FIXTURES.parent.parent / "pipelines" / "car_game.yaml").read_text()
                    .replace("rate_hz:", "rate_hzz:", 1).replace("robot: hand", "robot: hnd", 1)
                    .replace("description:", "descriptoin:", 1))
    result = run("pipeline", "check", spec, "--json")
    assert result.exit_code == 2 and result.stderr.startswith("error: bad.yaml: ")
    assert "more problem" in result.stderr
    got = json.loads(result.stdout)
    assert got["exit_code"] == 2 and got["error"]["file"] == "bad.yaml"
    problems = got["error"]["problems"]
    assert len(problems) >= 3 and problems[0]["where"] == got["error"]["where"]
    assert any("rate_hzz" in p["what"] for p in problems)
    missing = json.loads(run("logs", "info", tmp_path / "none.mcap", "--json").stdout)
    assert missing["exit_code"] == 2 and missing["error"]["message"]


def test_json_errors_of_the_option_parser_too(tmp_path):
    """An option typer itself refuses (a negative seed) never reaches the command: `main` still prints the
    error object under --json."""
    import subprocess
    import sys
    done = subprocess.run([sys.executable, "-m", "ichain_cli", "record", "car_game", "--seed", "-5", "--out",
                           str(tmp_path), "--json"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    got = json.loads(done.stdout)
    assert got["exit_code"] == 2 and got["error"]["where"] == "--seed" and "--seed" in got["error"]["message"]
