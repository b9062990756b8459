"""`ichain inspect` and `--rerun` end to end: logs, stores and .rrd files, and what happens without a display."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from conftest import FIXTURES
from ichain_cli.cli import app
from ichain_cli.trace.inspect import describe_rrd

runner = CliRunner()
WATER = Path(__file__).parents[2] / "sample_logs" / "water_dispenser"


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture
def no_display(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)


def test_a_log_and_a_folder_of_logs(tmp_path):
    one = run("inspect", WATER / "carry_cup-000.mcap", "--save", tmp_path / "x.rrd", "--json")
    assert one.exit_code == 0, one.stderr
    assert json.loads(one.stdout)["recordings"][0]["kind"] == "log"
    (r,) = describe_rrd(tmp_path / "x.rrd")["recordings"]
    assert r["timelines"] == ["sim_time", "step"] and r["properties"]["pipeline"] == "water_dispenser"
    n = r["entities"]["/state/hand/x"]
    assert n > 10
    for entity in ("/world/hand", "/world/cup", "/command/x", "/interaction/hand/cup", "/state/cup/water"):
        assert r["entities"][entity] == n, entity
    assert r["entities"]["/events"] >= 2  # the cup is grasped and released
    many = run("inspect", WATER, "--save", tmp_path / "all.rrd")
    assert many.exit_code == 0, many.stderr
    assert len(describe_rrd(tmp_path / "all.rrd")["recordings"]) == len(list(WATER.glob("*.mcap")))
    shown = run("inspect", tmp_path / "x.rrd", "--json")
    assert shown.exit_code == 0 and json.loads(shown.stdout)["files"][0]["recordings"][0]["entities"]["/world/cup"] == n


@pytest.mark.slow
def test_a_store_shows_fits_sweeps_and_accept_regions(tmp_path):
    store = tmp_path / "store"
    logs = [WATER / "carry_cup-000.mcap", WATER / "carry_cup-001.mcap"]
    assert run("learn", "water_dispenser", *logs, "--store", store, "--json").exit_code == 0
    result = run("inspect", store, "--save", tmp_path / "store.rrd", "--json")
    assert result.exit_code == 0, result.stderr
    (r,) = describe_rrd(tmp_path / "store.rrd")["recordings"]
    assert r["properties"]["kind"] == "store" and r["timelines"] == ["sample", "sweep"]
    ents = r["entities"]
    assert ents["/model/hand/cup/forward/fit/cup.x.next/data"] > 10
    assert ents["/model/hand/cup/forward/residual/cup.x.next"] == ents["/model/hand/cup/forward/fit/cup.x.next/data"]
    assert ents["/model/hand/cup/inverse/along/cup.x.next/hand.x.next"] == 41
    assert "/model/hand/cup/activation/accept/region" in ents and "/model/hand/cup/activation/accept/samples" in ents


def test_without_a_display_spawning_fails_at_once_with_a_hint(tmp_path, no_display):
    result = run("inspect", WATER / "carry_cup-000.mcap")
    assert result.exit_code == 2
    assert result.stderr.startswith("error: inspect: no display") and "--save" in result.stderr
    assert run("inspect", WATER / "carry_cup-000.mcap", "--spawn").exit_code == 2
    spawn = run("execute", "car_game", "--task", "circle", "--store", tmp_path / "nowhere", "--rerun", "spawn")
    assert spawn.exit_code == 2 and "no display" in spawn.stderr
    saved = tmp_path / "x.rrd"
    assert run("inspect", WATER / "carry_cup-000.mcap", "--save", saved).exit_code == 0
    printed = run("inspect", saved)  # no display: say what it holds
    assert printed.exit_code == 0 and "/world/cup" in printed.stdout and "timelines: sim_time, step" in printed.stdout


def test_bad_inspect_input_is_one_line(tmp_path):
    bad = run("execute", "car_game", "--task", "circle", "--store", tmp_path, "--rerun", "sav:x.rrd")
    assert bad.exit_code == 2 and bad.stderr.count("\n") == 1 and "did you mean 'save'" in bad.stderr
    missing = run("inspect", tmp_path / "nothing.mcap", "--save", tmp_path / "x.rrd")
    assert missing.exit_code == 2 and "no such file" in missing.stderr
    garbage = tmp_path / "junk.rrd"
    garbage.write_bytes(b"\x00" * 64)
    assert run("inspect", garbage, "--json").exit_code == 2
    mixed = run("inspect", garbage, WATER / "carry_cup-000.mcap", "--save", tmp_path / "y.rrd")
    assert mixed.exit_code == 2 and "on their own" in mixed.stderr
    both = run("inspect", WATER, "--save", tmp_path / "z.rrd", "--serve")
    assert both.exit_code == 2


def test_a_user_pipelines_log_needs_and_takes_pipeline(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(FIXTURES))
    spec = FIXTURES / "slider.yaml"
    assert run("record", "usersim:Slider", "--pipeline", spec, "-n", "1", "--steps", "20", "--out", tmp_path,
               "--json").exit_code == 0
    log = next(tmp_path.glob("*.mcap"))
    result = run("inspect", log, "--pipeline", spec, "--save", tmp_path / "s.rrd")
    assert result.exit_code == 0, result.stderr
    (r,) = describe_rrd(tmp_path / "s.rrd")["recordings"]
    assert r["entities"]["/state/block/x"] == 21
