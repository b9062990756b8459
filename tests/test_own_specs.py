"""A user's own copies of pipelines and simulators (issue #23 item 9): found where a user would put them."""

from __future__ import annotations

import json
import shutil

from typer.testing import CliRunner

from conftest import FIXTURES
from ichain_cli.cli import app
from ichain_cli.cli.sim import simulator_for
from ichain_cli.resources import builtin_pipelines, data_dir
from ichain_cli.spec import load_pipeline

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_a_renamed_copy_of_a_builtin_finds_its_tracks_and_reads_its_logs(tmp_path):
    """car_game.yaml copied elsewhere and renamed: its relative track paths and sample logs resolve to
    ichain's own, and logs recorded for car_game are read with it (the same domain under another name)."""
    text = builtin_pipelines()["car_game"].read_text().replace("name: car_game", "name: my_car", 1)
    spec = tmp_path / "my_car.yaml"
    spec.write_text(text)
    p = load_pipeline(spec)
    assert p.name == "my_car" and p.resolve(p.tasks["circle"].track).is_file()
    assert p.resolve(p.sample_logs[0]) == (data_dir("sample_logs") / "car_game").resolve()
    checked = run("logs", "validate", spec, data_dir("sample_logs") / "car_game", "--json")
    assert checked.exit_code == 0, checked.output
    assert json.loads(checked.stdout)["ok"]
    # a spec of another domain still refuses them, naming both
    other = tmp_path / "other.yaml"
    other.write_text(text.replace("name: my_car", "name: other", 1).replace("fb: {type: float, range: [-1, 1]",
                                                                           "fb: {type: float, range: [-2, 2]", 1))
    assert "range: [-2, 2]" in other.read_text()
    refused = run("logs", "validate", other, data_dir("sample_logs") / "car_game" / "human_drive-000.mcap", "--json")
    assert refused.exit_code == 2
    assert "log is for pipeline 'car_game', not 'other'" in refused.stdout


def test_a_simulator_named_by_the_spec_is_looked_for_beside_it(tmp_path):
    """`simulator: rover_sim:Slider` in a spec, rover_sim.py next to it, not on sys.path."""
    shutil.copy(FIXTURES / "usersim.py", tmp_path / "rover_sim.py")
    spec = tmp_path / "slider.yaml"
    spec.write_text((FIXTURES / "slider.yaml").read_text() + "simulator: rover_sim:Slider\n")
    env = simulator_for(load_pipeline(spec))
    assert type(env).__name__ == "Slider" and type(env).__module__ == "rover_sim"


def test_an_old_gym_simulator_is_told_about_the_gymnasium_api(monkeypatch):
    monkeypatch.syspath_prepend(str(FIXTURES))
    result = run("sim", "check", "usersim:OldGym", "--pipeline", FIXTURES / "slider.yaml")
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "step returned 4 values (old gym's observation, reward, done, info)" in result.stderr
    assert "terminated, truncated" in result.stderr
