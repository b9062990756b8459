"""--method collapsed on the learned car game: removal of the joystick level, cached level tensors,
partial collapse (Algorithm 2), and the plan reaching its goal region in the simulator (issue #7)."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from ichain_cli.cli import app
from ichain_cli.errors import PlanError, SpecError
from ichain_cli.learn.fit import predict
from ichain_cli.logs.reader import iter_episodes
from ichain_cli.plan.collapsed import (
    LevelTable,
    TensorCache,
    grids_for,
    level_tables,
    parse_bins,
    solve,
)
from ichain_cli.plan.discretize import Grid
from ichain_cli.plan.follow import build_levels, chain_to
from ichain_cli.spec import load_pipeline, pipeline_from_dict
from ichain_cli.store.store import open_store

pytestmark = pytest.mark.slow   # learns stores and runs tasks end to end

runner = CliRunner()


def _run(*args: str) -> dict:
    result = runner.invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


@pytest.fixture(scope="module")
def corner_plan(learned_car_store, tmp_path_factory):
    out = tmp_path_factory.mktemp("plans") / "corner.json"
    made = _run("plan", "car_game", "--task", "reach_corner", "--store", str(learned_car_store),
                "--method", "collapsed", "--out", str(out), "--cache", str(out.parent / "cache"))
    return out, made


def test_the_collapsed_plan_drops_the_joystick_and_reaches_the_corner(corner_plan, learned_car_store):
    """Done-when line 3: on the coarse grid of task reach_corner, the joystick level is removed and
    reported, and the optimal policy drives the car into the top-right corner."""
    out, made = corner_plan
    assert [r["object"] for r in made["removed"]] == ["joystick"]
    assert made["removed"][0]["dependence"] < 0.01 and made["dependence"]["car"] > 0.9
    assert made["collapse_top"] == 2 and made["follow"] == []
    assert made["joint_states"] == 100 * 300 and made["actions"] == 25     # hand 10x10 x car 20x15; 5x5 commands
    assert made["policy"]["shape"] == [100, 300] and (out.parent / made["policy"]["file"]).is_file()
    for seed in (0, 1):
        run = _run("execute", "car_game", "--plan", str(out), "--store", str(learned_car_store), "--seed", str(seed))
        car = run["final"]["car"]
        assert run["success"] and 640 <= car["x"] <= 800 and 0 <= car["y"] <= 120
        assert 8 <= run["steps"] <= 12      # 240 px across at 30 px a step at best: 8 steps


def test_a_collapsed_plan_runs_in_the_same_loop_recorded_and_traced(corner_plan, learned_car_store, tmp_path):
    """Issue #17: the policy runs in execute.run like every method — --record writes a learnable log of
    the run, --rerun a trace, and the JSON carries the loop's fields."""
    out, _ = corner_plan
    run = _run("execute", "car_game", "--plan", str(out), "--store", str(learned_car_store),
               "--record", str(tmp_path / "run.mcap"), "--rerun", f"save:{tmp_path / 'run.rrd'}")
    assert run["success"] and run["failure"] is None and run["rerun"] == str(tmp_path / "run.rrd")
    assert run["compute_ms_p99"] >= run["compute_ms_p50"] > 0
    episode = next(iter_episodes([tmp_path / "run.mcap"], load_pipeline("car_game")))
    assert episode.n_transitions == run["steps"] and episode.has_command
    end = episode.frame.iloc[-1]
    assert 640 <= end["car.x"] <= 800 and 0 <= end["car.y"] <= 120          # the log ends where the run did
    assert (tmp_path / "run.rrd").stat().st_size > 10_000


def test_plan_reports_the_removal_and_the_sweeps(learned_car_store, tmp_path):
    store = shutil.copytree(learned_car_store, tmp_path / "store")
    args = ["plan", "car_game", "--task", "reach_corner", "--store", str(store), "--method", "collapsed",
            "--out", str(tmp_path / "p.json")]
    first = runner.invoke(app, args)
    assert first.exit_code == 0, first.output
    assert "removed level joystick" in first.stdout
    assert float(re.search(r"dependence ([0-9.]+) <= 0.05", first.stdout).group(1)) < 0.01
    assert "sweep 1: residual" in first.stderr
    assert "0 from the cache, 3 computed" in first.stdout
    second = runner.invoke(app, args)
    assert "3 from the cache, 0 computed" in second.stdout
    assert len(list((store / "cache" / "levels").glob("*.npy"))) == 3
    open_store(store).verify()                         # the cache beside the models leaves the store intact


def test_collapse_top_1_solves_the_car_and_follows_its_joystick_policy(learned_car_store, tmp_path):
    """Algorithm 2: the car's policy gives a joystick reading, which the chain controller realises."""
    out = tmp_path / "top1.json"
    made = _run("plan", "car_game", "--task", "reach_corner", "--store", str(learned_car_store),
                "--method", "collapsed", "--collapse-top", "1", "--out", str(out), "--cache", str(tmp_path / "cache"))
    assert made["follow"] == ["hand", "joystick"] and made["policy"]["shape"] == [300]
    assert made["actions"] == 100                      # the joystick's 10 x 10 cells
    run = _run("execute", "car_game", "--plan", str(out), "--store", str(learned_car_store))
    assert run["success"] and run["steps"] <= 20


def test_a_changed_level_recomputes_alone(car, learned_car_store, tmp_path):
    st = open_store(learned_car_store)
    levels = build_levels(car, st.manifest, chain_to(car, "car"))
    commands, grids = grids_for(car, [lv.obj for lv in levels], dict(car.tasks["reach_corner"].bins))
    calls: list[str] = []

    def forward(level):   # records each level once, however many chunks its tensor is built in
        def f(X, e=level.forward):
            if not calls or calls[-1] != level.obj:
                calls.append(level.obj)
            return predict(st.model(e), e, X)
        return f

    cache = TensorCache(tmp_path / "cache")
    first = level_tables(levels, commands, grids, forward, cache)
    assert [t.cached for t in first] == [False] * 3 and calls == ["hand", "joystick", "car"]
    calls.clear()
    again = level_tables(levels, commands, grids, forward, cache)
    assert [t.cached for t in again] == [True] * 3 and calls == []
    assert all(np.array_equal(a.T, b.T) for a, b in zip(first, again))
    # a new model for joystick -> car (another game): only the car level recomputes
    new = levels[2].forward.model_copy(update={"sha256": "0" * 64})
    levels[2] = type(levels[2])(**{**levels[2].__dict__, "forward": new})
    changed = level_tables(levels, commands, grids, forward, cache)
    assert [t.cached for t in changed] == [True, True, False] and calls == ["car"]
    assert len(list((tmp_path / "cache").glob("*.npy"))) == 4
    # a finer grid of one level changes that level and the one it drives, no other
    calls.clear()
    finer = grids_for(car, [lv.obj for lv in levels], {**car.tasks["reach_corner"].bins, "car.x": 40})
    level_tables(levels, *finer, forward, cache)
    assert calls == ["car"]
    # a damaged file is recomputed, not trusted
    victim = tmp_path / "cache" / f"{first[0].key}.npy"
    victim.write_bytes(b"not an array")
    calls.clear()
    assert level_tables(levels, commands, grids, forward, cache)[0].cached is False
    assert calls == ["hand"] and np.load(victim, allow_pickle=False).shape == first[0].T.shape


def _rows(rng, *shape):
    t = rng.random(shape) ** 2 + 1e-3
    return t / t.sum(axis=-1, keepdims=True)


def test_removing_a_state_independent_level_keeps_the_optimal_values(car):
    """Sect. 3.2.1: with the joystick's transition independent of its own state (and no reward on it),
    V(hand, joystick, car) of the full chain equals V(hand, car) of the reduced one for every joystick cell."""
    rng = np.random.default_rng(0)
    commands = Grid(("x", "y"), (np.linspace(-5, 5, 3),) * 2)
    hand = Grid(("x", "y"), (np.linspace(-5, 5, 3),) * 2)
    stick = Grid(("lr", "fb"), (np.linspace(-1, 1, 3),) * 2)
    screen = Grid(("x", "y"), (np.linspace(0, 800, 6), np.linspace(0, 600, 6)))   # the corner is one cell
    joy = np.repeat(_rows(rng, 4, 1, 4), 4, axis=1)            # each row the same whatever the stick was
    tables = [LevelTable("hand", hand, commands, _rows(rng, 4, 4, 4), "a", False, 0.5),
              LevelTable("joystick", stick, hand, joy, "b", False, 0.0),
              LevelTable("car", screen, stick, _rows(rng, 4, 25, 25), "c", False, 0.9)]
    full = solve(car, "reach_corner", tables, remove=False, tol=1e-10)
    reduced = solve(car, "reach_corner", tables, tol=1e-10)
    assert full.removed == [] and [o for o, _ in reduced.removed] == ["joystick"]
    assert full.values.shape == (4, 4, 25) and reduced.values.shape == (4, 25)
    for j in range(4):
        np.testing.assert_allclose(full.values[:, j, :], reduced.values, atol=1e-8)
    # a step cost of 1 outside the corner, gamma 0.9: between -1 / (1 - 0.9) and 0, never at either end here
    assert -10.0 < reduced.values.min() and reduced.values.max() < 0.0


def test_bad_requests_say_what_is_wrong(car, learned_car_store, tmp_path, corner_plan):
    result = runner.invoke(app, ["plan", "car_game", "--task", "square", "--store", str(learned_car_store),
                                 "--method", "collapsed", "--out", str(tmp_path / "p.json")])
    assert result.exit_code == 2 and "has no goal region" in result.stderr and "reach_corner" in result.stderr
    result = runner.invoke(app, ["plan", "car_game", "--task", "reach_corner", "--store", str(learned_car_store),
                                 "--method", "collapsed", "--collapse-top", "3", "--out", str(tmp_path / "p.json"),
                                 "--cache", str(tmp_path / "cache")])
    assert result.exit_code == 2 and "2 levels after removal" in result.stderr
    with pytest.raises(SpecError, match="unknown variable 'car.z'"):
        parse_bins(car, ["car.x=4,car.z=3"])
    with pytest.raises(SpecError, match="expected object.variable=N"):
        parse_bins(car, ["car.x=four"])
    # a policy that no longer matches its plan is refused
    out, made = corner_plan
    copy = tmp_path / out.name
    shutil.copy(out, copy)
    data = bytearray((out.parent / made["policy"]["file"]).read_bytes())
    data[-4] ^= 0x01                                   # the last cell's action, one off
    (tmp_path / made["policy"]["file"]).write_bytes(bytes(data))
    result = runner.invoke(app, ["execute", "car_game", "--plan", str(copy), "--store", str(learned_car_store)])
    assert result.exit_code == 2 and "sha256 mismatch" in result.stderr


def test_goal_regions_are_checked_in_the_spec(car):
    data = car.model_dump(by_alias=True, exclude_none=True)
    data["tasks"] = {"t": {"region": {"car": {"z": [0, 1]}}}}
    with pytest.raises(SpecError, match="tasks.t.region.car.z: object 'car' has no variable 'z'"):
        pipeline_from_dict(data)
    data["tasks"] = {"t": {"region": {"car": {"x": [5, 1]}}}}
    with pytest.raises(SpecError, match="low 5 must be below high 1"):
        pipeline_from_dict(data)
    data["tasks"] = {"t": {"region": {"car": {"x": [0, 1]}}, "bins": {"command.q": 3}}}
    with pytest.raises(SpecError, match="the command has no variable 'q'"):
        pipeline_from_dict(data)


def test_a_region_smaller_than_a_cell_is_refused(car):
    screen = Grid(("x", "y"), (np.linspace(0, 800, 3), np.linspace(0, 600, 3)))    # 400 x 300 px cells
    table = LevelTable("car", screen, screen, np.full((4, 4, 4), 0.25), "k", False, 1.0)
    with pytest.raises(PlanError, match="no cell of car's grid lies wholly inside"):
        solve(car, "reach_corner", [table])


@pytest.mark.parametrize("bins, message", [
    ("car.x=20000", "--bins: the grids make 3,000,000,000 joint states"),
    ("car.x=100000000", "--bins: car.x=100,000,000: a level tensor over that many cells would hold at least "
                        "74,505,806 GiB (at most 4 GiB: 23,170 cells per variable)"),   # before its 763 MiB of edges
])
def test_grids_too_large_for_memory_are_refused_before_anything_is_allocated(learned_car_store, tmp_path, bins,
                                                                             message):
    result = runner.invoke(app, ["plan", "car_game", "--task", "reach_corner", "--store", str(learned_car_store),
                                 "--method", "collapsed", "--bins", bins, "--out", str(tmp_path / "p.json"),
                                 "--cache", str(tmp_path / "cache")])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert message in result.stderr and "at most 4 GiB" in result.stderr
    assert not (tmp_path / "cache").exists()
