"""Messages that taught the wrong thing, and progress that was silent (issue #23 items 2 and 8)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
from typer.testing import CliRunner

from conftest import foreign_log
from ichain_cli.cli import app
from ichain_cli.errors import shown

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def ichain(*args: object, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    """The command as a user runs it, its stderr a pipe (not a terminal)."""
    return subprocess.run([sys.executable, "-m", "ichain_cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def test_a_goal_task_given_to_trajectory_following_names_the_collapsed_method(learned_car_store):
    result = run("plan", "car_game", "--task", "reach_corner", "--store", learned_car_store, "--out", "x.json")
    assert result.exit_code == 2
    assert "is a goal task, not a track" in result.stderr and "--method collapsed" in result.stderr


def test_execute_without_a_job_names_all_three_ways(learned_car_store):
    result = run("execute", "car_game", "--store", learned_car_store)
    assert result.exit_code == 2 and "give exactly one of --track CSV, --task NAME or --plan FILE" in result.stderr


def test_flags_show_no_bool_type_and_debug_works_after_the_command():
    help_text = run("plan", "--help").stdout
    assert "--json" in help_text and "<bool>" not in help_text
    late = ichain("pipeline", "check", "no_such_pipeline", "--debug")
    assert late.returncode == 2 and "Traceback" in late.stderr and "error: no_such_pipeline" in late.stderr
    plain = ichain("pipeline", "check", "no_such_pipeline")
    assert plain.returncode == 2 and "Traceback" not in plain.stderr


def test_numpy_values_are_shown_plain():
    assert [shown(np.int64(300)), shown(np.float64("nan")), shown(np.array([1.5, 2.0]))] == ["300", "nan", "[1.5, 2.0]"]


def test_validate_shows_problem_times_from_the_logs_start(tmp_path):
    sec = 10**9
    start = 1_767_225_600 * sec
    foreign_log(tmp_path / "l.mcap", [("/ichain/state/car", start + k * sec // 3, {"x": 1.0, "y": 2.0})
                                      for k in range(3)] + [("/ichain/state/car", start + sec, {"x": 1.0})])
    result = run("logs", "validate", "car_game", tmp_path / "l.mcap")
    assert result.exit_code == 2
    assert "/ichain/state/car at 1.000 s: missing field(s) ['y']" in result.stderr
    assert str(start + sec) not in result.stderr
    raw = json.loads(run("logs", "validate", "car_game", tmp_path / "l.mcap", "--json").stdout)
    assert any(str(start + sec) in (p["where"] or "") for p in raw["logs"][0]["problems"])   # --json keeps log time


def test_the_outline_switches_an_edge_on_once_while_it_stays_on(water_store, tmp_path):
    """hot_water's outline said "switch on hand/cup" before every use of the cup, held or not."""
    made = run("plan", "water_dispenser", "--task", "hot_water", "--store", water_store.root, "--out",
               tmp_path / "p.json", "--json")
    assert made.exit_code == 0, made.output
    steps = [s["do"] for s in json.loads(made.stdout)["steps"]]
    for k, do in enumerate(steps):
        if do == "switch on hand/cup":     # the hand switched on something else since, or this is the first
            earlier = [s for s in steps[:k] if s.startswith("switch on hand/")]
            assert not earlier or earlier[-1] != "switch on hand/cup", steps


def test_piped_progress_is_one_line_per_stage_and_a_run_reports_as_it_goes(learned_car_store, tmp_path, monkeypatch):
    """A pipe gets no blank lines from live bars: a line per stage as it ends; a long run a line every
    PIPED_EVERY_S seconds (0 here: a line a step)."""
    from ichain_cli.cli import common, runs
    monkeypatch.setattr(common.StageLines, "MIN_S", 0.0)         # every stage, however quick
    recorded = run("record", "car_game", "-n", "1", "--steps", "5", "--out", tmp_path / "logs")
    assert recorded.exit_code == 0, recorded.output
    lines = recorded.stderr.splitlines()
    assert "" not in lines and any(line.startswith("recording car_game: 2 of 2 in ") for line in lines)
    monkeypatch.setattr(runs.StepProgress, "PIPED_EVERY_S", 0.0)
    done = run("execute", "car_game", "--task", "circle", "--store", learned_car_store)
    assert done.exit_code == 0, done.output
    steps = [line for line in done.stderr.splitlines() if line.startswith("execute circle.csv seed 0: step ")]
    assert len(steps) >= 20 and "ms/step" in steps[-1] and "from the nearest waypoint" in steps[-1]
    quiet = run("execute", "car_game", "--task", "circle", "--store", learned_car_store, "--json")
    assert "step 1 of" not in quiet.stderr


def test_the_cli_holds_every_thread_pool_to_one_thread():
    """Issue #23 item 1: BLAS and OpenMP pools spin on a busy machine (learn took 45 s instead of 12 with
    another process on the cores); every command runs with them at one thread. bench/bench_threads.py
    measures it under load."""
    probe = ("from threadpoolctl import threadpool_info\n"
             "import numpy, sklearn.ensemble\n"          # load the BLAS and OpenMP libraries first
             "from ichain_cli.cli import app\n"
             "app(['pipeline', 'list', '--json'], standalone_mode=False)\n"
             "import sys; print('pools', [p['num_threads'] for p in threadpool_info()], file=sys.stderr)\n")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60,
                          env={**os.environ, "OMP_NUM_THREADS": "2", "OPENBLAS_NUM_THREADS": "2"})
    assert done.returncode == 0, done.stderr
    pools = json.loads(done.stderr.split("pools", 1)[1].strip())
    assert pools and set(pools) == {1}, pools
