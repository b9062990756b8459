"""Algorithm 1 on a hand-built linear chain with known answers, step limits, tracks and a short real run."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import FIXTURES
from sklearn.linear_model import LinearRegression
from typer.testing import CliRunner

from ichain_cli.cli import app
from ichain_cli.errors import PlanError, TrackError
from ichain_cli.execute import load_track
from ichain_cli.plan.follow import (
    ChainController,
    Level,
    PathTracker,
    build_levels,
    chain_to,
    state_plan,
    tracking_error,
)
from ichain_cli.plan.planfile import load_plan
from ichain_cli.spec import load_pipeline
from ichain_cli.store.manifest import EdgeEntry, Manifest, ModelEntry, OutputType

runner = CliRunner()


@pytest.fixture(scope="module")
def learned_store(tmp_path_factory):
    """A store learned once from the car-game sample logs; tests copy it before changing it."""
    store = tmp_path_factory.mktemp("car") / "store"
    assert runner.invoke(app, ["learn", "car_game", "--store", str(store)]).exit_code == 0
    return store


@pytest.fixture
def car_store(learned_store, tmp_path):
    import shutil
    return Path(shutil.copytree(learned_store, tmp_path / "store"))


@pytest.fixture(scope="module")
def slider():
    return load_pipeline(FIXTURES / "slider.yaml")


def _exact(X: np.ndarray, Y: np.ndarray, name: str, role: str, inputs, outputs, limits=None):
    model = LinearRegression().fit(X, Y)
    entry = ModelEntry(role=role, file=name, sha256="-", estimator="linear", inputs=inputs, outputs=outputs,
                       output_types=[OutputType(type="float", range=(-100.0, 100.0))], n_samples=len(X),
                       data_hash="-", config_hash="-", step_limits=limits)
    return model, entry


def linear_chain(slider, block_limit=0.1, hand_limit=2.0):
    """block(t+1) = block(t) + 0.1 hand(t+1); the robot reaches any target within hand_limit."""
    rng = np.random.default_rng(0)
    b, h = rng.uniform(-1, 1, (50, 1)), rng.uniform(-1, 1, (50, 1))
    models, edges = {}, {}
    for name, role, X, Y, ins, outs, lim in (
        ("bf", "forward", np.hstack([b, h]), b + 0.1 * h, ["block.x[t]", "hand.x[t+1]"], ["block.x[t+1]"],
         {"block.x": block_limit}),
        ("bi", "inverse", np.hstack([b, b + 0.1 * h]), h, ["block.x[t]", "block.x[t+1]"], ["hand.x[t+1]"], None),
        ("hf", "forward", np.hstack([b, h]), h, ["hand.x[t]", "command.x[t]"], ["hand.x[t+1]"], {"hand.x": hand_limit}),
    ):
        model, entry = _exact(X, Y, name, role, ins, outs, lim)
        models[name] = model
        edge = "hand/block" if name.startswith("b") else "command/hand"
        edges.setdefault(edge, EdgeEntry(**{"from": edge.split("/")[0]}, to=edge.split("/")[1],
                                         schema_fingerprints={})).models[role] = entry
    manifest = Manifest(pipeline="slider", versions={}, edges=edges)
    levels = build_levels(slider, manifest, chain_to(slider, "block"))
    return ChainController(slider, levels, lambda e: models[e.file], margin=1.0)


def obs(hand: float, block: float):
    return {"hand": {"x": hand}, "block": {"x": block}}


def test_one_step_inverts_level_by_level(slider):
    ctrl = linear_chain(slider)
    command, planned = ctrl.command(obs(0.0, 0.0), np.array([0.05]))
    # block to 0.05 needs hand 0.5 at t+1, which the robot reaches in one step: the command is 0.5
    assert planned["block"] == pytest.approx([0.05])
    assert command["x"] == pytest.approx(0.5)


def test_impossible_jumps_become_multi_step_approaches(slider):
    ctrl = linear_chain(slider, block_limit=0.1, hand_limit=0.3)
    command, planned = ctrl.command(obs(0.0, 0.0), np.array([1.0]))
    assert planned["block"] == pytest.approx([0.1])     # the block moves at most 0.1 per step
    assert planned["hand"] == pytest.approx([0.3])      # the hand would need 1.0, it reaches 0.3
    assert command["x"] == pytest.approx(0.3)
    # following the plan with the true dynamics approaches the goal step by step
    hand, block = 0.0, 0.0
    for _ in range(40):
        command, _ = ctrl.command(obs(hand, block), np.array([1.0]))
        hand = command["x"]
        block += 0.1 * hand
    assert block == pytest.approx(1.0, abs=1e-6)


def test_state_plan_keeps_direction_under_limits():
    level = Level("car", ["x", "y"], "joystick/car", None, None, np.array([10.0, 5.0]),  # type: ignore[arg-type]
                  np.array([0.0, 0.0]), np.array([800.0, 600.0]))
    nxt = state_plan(level, np.array([100.0, 100.0]), np.array([140.0, 120.0]))
    assert nxt == pytest.approx([110.0, 105.0])         # scaled by 1/4: x hits its limit, y keeps the heading
    assert state_plan(level, np.array([795.0, 0.0]), np.array([900.0, 0.0])) == pytest.approx([800.0, 0.0])


def test_path_tracker_stops_at_corners_and_the_end():
    tracker = PathTracker(np.array([[0.0, 0.0], [50.0, 0.0], [50.0, 50.0]]), reach=30.0)
    goal, done = tracker.target(np.array([0.0, 0.0]))
    assert goal == pytest.approx([30.0, 0.0]) and not done
    goal, _ = tracker.target(np.array([30.0, 0.0]))
    assert goal == pytest.approx([50.0, 0.0])            # not past the corner
    goal, _ = tracker.target(np.array([50.0, 0.0]))
    assert goal == pytest.approx([50.0, 30.0])
    tracker.target(np.array([50.0, 30.0]))
    _, done = tracker.target(np.array([50.0, 50.0]))
    assert done and tracker.progress == pytest.approx(100.0)


def test_tracking_error_is_the_distance_to_the_path():
    path = np.array([[x, 0.0] for x in np.linspace(0, 10, 101)])
    mean, worst = tracking_error(np.array([[1.0, 1.0], [5.0, -3.0]]), path)
    assert (mean, worst) == pytest.approx((2.0, 3.0))


def test_a_store_missing_an_edge_is_refused(slider):
    with pytest.raises(PlanError, match="no forward model for edge command/hand \\(not in the store\\)"):
        build_levels(slider, Manifest(pipeline="slider", versions={}), ["hand", "block"])


@pytest.mark.parametrize("text, message", [
    ("", "not a CSV track"),
    ("x,y\n", "a track needs two waypoints at least, this one has 0"),
    ("x,y\n400,300\n", "a track needs two waypoints at least, this one has 1"),
    ("a,b\n1,2\n", "header is a,b, expected x,y"),
    ("x,y\n1,2\n3,oops\n", "line 3: waypoint is not two numbers"),
    ("x,y\n400,300\n900,300\n", "line 3: waypoint x = 900 is outside car.x's range [0, 800]"),
    ("x,y\n" + "".join(f"{50 if i % 2 else 750},{i % 500}\n" for i in range(2000)),   # a 20 KB zig-zag
     "the path is 1,399,780 long in car's x, y units (at most 100,000)"),
])
def test_bad_tracks_fail_clearly(tmp_path, text, message):
    path = tmp_path / "t.csv"
    path.write_text(text)
    with pytest.raises(TrackError, match=re.escape(message)):
        load_track(path, load_pipeline("car_game"), "car")


def test_a_path_too_long_to_plan_is_refused_before_anything_is_planned(tmp_path):
    """A 20 KB zig-zag of 2,000 waypoints is 1.4 million px of path: its speed profile took 5.7 GB and 3 min 41 s
    before the first of 5 steps. Refused with the length and the limit; 100,000 px is still planned."""
    path = tmp_path / "zz.csv"
    path.write_text("x,y\n" + "".join(f"{50 if i % 2 else 750},{i % 500}\n" for i in range(2000)))
    with pytest.raises(TrackError) as err:
        load_track(path, load_pipeline("car_game"), "car")
    assert "is 1,399,780 long" in str(err.value) and "(at most 100,000)" in str(err.value) and "split it" in str(err.value)
    fits = tmp_path / "long.csv"
    fits.write_text("x,y\n" + "".join(f"{50 if i % 2 else 750},{3 * i}\n" for i in range(140)))
    assert len(load_track(fits, load_pipeline("car_game"), "car")) == 140


def test_tracking_error_in_blocks_is_the_whole_computation():
    rng = np.random.default_rng(0)
    path = rng.uniform(0, 800, size=(1 << 20, 2))          # 4 positions per block
    executed = rng.uniform(0, 800, size=(10, 2))
    d = np.array([np.linalg.norm(path - e, axis=1).min() for e in executed])
    assert tracking_error(executed, path) == pytest.approx((d.mean(), d.max()))


def test_a_folder_given_as_a_track_is_one_line(tmp_path):
    with pytest.raises(TrackError, match="cannot read track"):
        load_track(tmp_path, load_pipeline("car_game"), "car")


def _plan(tmp_path, text: str | bytes):
    path = tmp_path / "p.json"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


GOOD_PLAN = {"format": "ichain-plan/1", "pipeline": "car_game", "method": "follow", "waypoints": [[400, 300], [500, 300]],
             "chain": ["hand", "joystick", "car"], "margin": 0.9, "store": "s",
             "levels": [{"object": "car", "edge": "joystick/car", "step_limits": {"x": 30.0}, "forward_sha256": "0"}]}


@pytest.mark.parametrize("change, message", [
    ({"waypoints": [[400, 300]]}, "follow.waypoints: not an ichain-plan/1 plan: List should have at least 2 items"),
    ({"waypoints": []}, "follow.waypoints: not an ichain-plan/1 plan: List should have at least 2 items"),
    ({"waypoints": [[400, 300], [float("nan"), 300]]}, "follow.waypoints.1.0: not an ichain-plan/1 plan: Input should be a finite number"),
    ({"waypoints": [[400, 300], [float("inf"), 300]]}, "follow.waypoints.1.0: not an ichain-plan/1 plan: Input should be a finite number"),
    ({"levels": [{**GOOD_PLAN["levels"][0], "step_limits": {"x": float("nan")}}]},
     "follow.levels.0.step_limits.x: not an ichain-plan/1 plan: Input should be a finite number"),
])
def test_plan_files_with_no_path_or_numbers_that_are_not_are_refused(tmp_path, change, message):
    path = _plan(tmp_path, json.dumps({**GOOD_PLAN, **change}))   # json writes NaN and Infinity, and reads them
    with pytest.raises(PlanError, match=re.escape(message)):
        load_plan(path)


def test_plan_files_not_utf8_or_nested_without_end_are_refused(tmp_path):
    with pytest.raises(PlanError, match="plan is not UTF-8 text"):
        load_plan(_plan(tmp_path, b'{"format": "' + bytes([0xFF, 0xFE]) + b'"}'))
    with pytest.raises(PlanError, match="nested too deeply"):
        load_plan(_plan(tmp_path, "[" * 100_000 + "]" * 100_000))


def test_a_plan_waypoint_outside_the_range_is_refused_on_execute(tmp_path, car_store):
    made = runner.invoke(app, ["plan", "car_game", "--task", "circle", "--store", str(car_store),
                               "--out", str(tmp_path / "p.json")])
    assert made.exit_code == 0, made.output
    plan = json.loads((tmp_path / "p.json").read_text())
    plan["waypoints"][3] = [10**6, 300]
    (tmp_path / "p.json").write_text(json.dumps(plan))
    result = runner.invoke(app, ["execute", "car_game", "--plan", str(tmp_path / "p.json"), "--store", str(car_store)])
    assert result.exit_code == 2 and "waypoints[3]: waypoint x = 1e+06 is outside car.x's range" in result.stderr


def test_an_interrupted_run_is_recorded_up_to_the_interruption(tmp_path, monkeypatch, car_store):
    """Ctrl-C (or SIGTERM, turned into it) during execute --record: the steps so far are a valid log and
    trace, exit 130, one line saying where it stopped."""
    from ichain_cli.logs.reader import read_episode

    monkeypatch.syspath_prepend(str(FIXTURES))
    record = tmp_path / "run.mcap"
    result = runner.invoke(app, ["execute", "car_game", "--task", "circle", "--store", str(car_store),
                                 "--sim", "faultsim:InterruptedCar", "--record", str(record)])
    assert result.exit_code == 130, result.output
    assert "error: interrupted at step 6: the 5 steps before it are kept" in result.stderr
    assert "Traceback" not in result.output
    assert read_episode(record, load_pipeline("car_game")).n_transitions == 5
    assert record.with_suffix(".rrd").is_file()


def test_sigterm_during_a_run_stops_it_like_ctrl_c():
    import os
    import signal

    from ichain_cli.cli.runs import sigterm_interrupts
    with pytest.raises(KeyboardInterrupt), sigterm_interrupts():
        os.kill(os.getpid(), signal.SIGTERM)
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL   # put back afterwards


def test_short_end_to_end_run_is_recorded_and_learnable(tmp_path, car_store):
    store = car_store
    track = tmp_path / "line.csv"
    track.write_text("x,y\n400,300\n520,300\n520,240\n")
    run = tmp_path / "run.mcap"
    result = runner.invoke(app, ["execute", "car_game", "--track", str(track), "--store", str(store),
                                 "--record", str(run), "--json"])
    assert result.exit_code == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["success"] and report["coverage"] == pytest.approx(1.0, abs=0.01)
    assert report["mean_error_px"] < 1.5 and 8 <= report["steps"] <= 20
    info = json.loads(runner.invoke(app, ["logs", "info", str(run), "--json"]).stdout)["logs"][0]
    assert info["objects"] == ["car", "hand", "joystick"] and info["has_command"] and info["source"] == "sim"
    bad = runner.invoke(app, ["execute", "car_game", "--task", "hot_water", "--store", str(store)])
    assert bad.exit_code == 2 and "no task 'hot_water'" in bad.stderr


def test_plan_then_execute_and_refuse_changed_models(tmp_path, car_store):
    store, plan = car_store, tmp_path / "plan.json"
    made = runner.invoke(app, ["plan", "car_game", "--task", "square", "--store", str(store), "--out", str(plan),
                               "--json"])
    assert made.exit_code == 0, made.stderr
    content = json.loads(plan.read_text())
    assert content["format"] == "ichain-plan/1" and content["chain"] == ["hand", "joystick", "car"]
    assert content["levels"][2]["step_limits"]["x"] > 10 and len(content["waypoints"]) == 101
    run = runner.invoke(app, ["execute", "car_game", "--plan", str(plan), "--store", str(store), "--json"])
    assert run.exit_code == 0 and json.loads(run.stdout)["coverage"] == pytest.approx(1.0, abs=0.01)
    # relearn joystick->car on other data: the plan no longer matches its models
    other = tmp_path / "other"
    runner.invoke(app, ["record", "car_game", "-n", "2", "--kind", "human_drive", "--seed", "3", "--out", str(other)])
    for f in FIXTURES.parents[1].joinpath("sample_logs", "car_game").glob("self_play-*.mcap"):
        (other / f.name).write_bytes(f.read_bytes())
    assert runner.invoke(app, ["learn", "car_game", str(other), "--store", str(store)]).exit_code == 0
    refused = runner.invoke(app, ["execute", "car_game", "--plan", str(plan), "--store", str(store)])
    assert refused.exit_code == 2
    assert "the models of edge joystick/car changed since the plan was made" in refused.stderr


@pytest.mark.slow
def test_bad_goals_are_one_line_exit_2_and_user_simulators_run_like_built_ins(tmp_path, monkeypatch, car_store):
    monkeypatch.syspath_prepend(str(FIXTURES))
    store = car_store
    off = tmp_path / "off.csv"
    off.write_text("x,y\n400,300\n400,-20\n")
    result = runner.invoke(app, ["execute", "car_game", "--track", str(off), "--store", str(store)])
    assert result.exit_code == 2
    assert result.stderr.strip() == (f"error: {off}: line 3: waypoint y = -20 is outside car.y's range [0, 600]")
    empty = runner.invoke(app, ["learn", "car_game", str(FIXTURES.parents[1] / "sample_logs" / "car_game" /
                                                           "self_play-000.mcap"), "--store", str(tmp_path / "half")])
    assert empty.exit_code == 0
    missing = runner.invoke(app, ["execute", "car_game", "--task", "circle", "--store", str(tmp_path / "half")])
    assert missing.exit_code == 2 and "no forward model for edge joystick/car" in missing.stderr
    track = tmp_path / "line.csv"
    track.write_text("x,y\n400,300\n460,300\n")
    user = runner.invoke(app, ["execute", "car_game", "--track", str(track), "--store", str(store),
                               "--sim", "othercar:OtherCarGame", "--json"])
    assert user.exit_code == 0, user.stderr
    assert json.loads(user.stdout)["success"]


@pytest.mark.slow
def test_demo_runs_every_bundled_track(tmp_path):
    import rerun as rr

    from ichain_cli.trace.inspect import describe_rrd
    rr.set_strict_mode(True)  # bad trace data raises instead of warning
    try:
        result = runner.invoke(app, ["demo", "--out", str(tmp_path), "--json"])
    finally:
        rr.set_strict_mode(False)
    assert result.exit_code == 0, result.stderr
    report = json.loads(result.stdout)
    assert [r["task"] for r in report["runs"]] == ["circle", "square", "figure_eight"]
    assert report["paper_errors_px"] == [0.79, 1.248, 1.866]
    for r in report["runs"]:
        assert r["success"] and r["coverage"] > 0.99 and r["mean_error_px"] <= 0.79
        assert (tmp_path / "runs" / f"{r['task']}.mcap").is_file()
        assert (tmp_path / "plans" / f"{r['task']}.json").is_file()
        (rec,) = describe_rrd(r["rerun"])["recordings"]  # a trace per run, read back with rerun's reader
        assert rec["timelines"] == ["sim_time", "step"] and rec["properties"]["pipeline"] == "car_game"
        ents = rec["entities"]
        for entity in ("/world/car", "/world/hand", "/state/car/x", "/state/joystick/lr", "/interaction/joystick/car"):
            assert ents[entity] == r["steps"] + 1, entity
        assert ents["/command/x"] == ents["/plan/next/car"] == ents["/plan/next/hand"] == r["steps"]
        assert ents["/plan/path"] == 0 and ents["/events"] == 2  # static path; start and finish


def test_the_hand_joystick_inverse_gets_the_learned_hand_noise(car, learned_store):
    from ichain_cli.store.store import open_store
    st = open_store(learned_store)
    levels = build_levels(car, st.manifest, chain_to(car, "car"))
    controller = ChainController(car, levels, st.model)
    noise = controller.action_noise(1)                    # hand -> joystick: `inverse_noise: expected`
    assert noise is not None and noise.shape == (2, 2)
    # learned from self-play where the hand reached its target: far below the forward model's residuals
    assert 0.0 < np.sqrt(noise[0, 0]) < 0.1 < np.sqrt(levels[0].forward.noise_covariance[0][0])
    assert controller.action_noise(2) is None             # joystick -> car has a learned inverse


def test_the_learned_joystick_level_meets_the_removal_condition_and_the_car_level_does_not(car, learned_store):
    """Sect. 3.2.1: the stick's next reading depends on the hand's next position, not on its own
    reading — the level can be dropped from the collapsed MDP; the car's next position depends on
    where it is."""
    from ichain_cli.learn.fit import predict
    from ichain_cli.plan.discretize import Grid, dependence, level_tensor, removable
    from ichain_cli.store.store import open_store
    st = open_store(learned_store)
    tensors = {}
    for edge, bins in (("hand/joystick", ({"x": 10, "y": 10}, {"lr": 10, "fb": 10})),
                       ("joystick/car", ({"lr": 10, "fb": 10}, {"x": 16, "y": 12}))):
        src, dst = edge.split("/")
        entry = st.manifest.edges[edge].models["forward"]
        tensors[edge] = level_tensor(lambda X, e=entry: predict(st.model(e), e, X), Grid.from_spec(car, src, bins[0]),
                                     Grid.from_spec(car, dst, bins[1]), np.sqrt(np.diag(entry.noise_covariance)))
    assert removable(tensors["hand/joystick"]) and dependence(tensors["hand/joystick"]) < 0.02
    assert not removable(tensors["joystick/car"]) and dependence(tensors["joystick/car"]) > 0.9


@pytest.mark.parametrize("sim, message", [("faultsim:RaisingCar", "RuntimeError: motor driver lost"),
                                          ("faultsim:NanCar", "observation['car']['x'] = nan is not finite"),
                                          ("faultsim:HangingCar", "did not answer within 0.5 s")])
def test_a_simulator_failing_midway_stops_the_run_and_keeps_it(tmp_path, monkeypatch, car_store, sim, message):
    """Issue #8: a simulator that raises, answers NaN or hangs past --step-timeout: execute stops, the
    recorded run and the trace so far are kept (and readable), exit 2 naming the step."""
    from ichain_cli.logs.reader import read_episode

    monkeypatch.syspath_prepend(str(FIXTURES))
    record = tmp_path / "run.mcap"
    result = runner.invoke(app, ["execute", "car_game", "--task", "circle", "--store", str(car_store), "--sim", sim,
                                 "--record", str(record), "--step-timeout", "0.5"])
    assert result.exit_code == 2, result.output
    errors = [ln for ln in result.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith("error: step 6: ") and message in errors[0], result.stderr
    assert "Traceback" not in result.output
    episode = read_episode(record, load_pipeline("car_game"))
    assert episode.n_transitions == 5  # the five steps that happened, the sixth never took effect
    assert record.with_suffix(".rrd").is_file()


@pytest.mark.parametrize("edit, message", [
    (lambda c: c.update(chain=["hand", "joystick"]), "the plan's chain hand -> joystick (levels hand -> joystick -> car) "
                                                     "is not the store's hand -> joystick -> car"),
    (lambda c: c["levels"].reverse(), "(levels car -> joystick -> hand) is not the store's"),
    (lambda c: c["levels"][1].update(edge="car/joystick"), "level joystick is driven by car/joystick in the plan, "
                                                           "by hand/joystick in the store"),
    (lambda c: c["levels"][2]["step_limits"].update(x=99.0), "levels[2].step_limits: step limits {'x': 99.0"),
    (lambda c: c.update(margin=5), "follow.margin: not an ichain-plan/1 plan: Input should be less than or equal to 1"),
    (lambda c: c.update(margin=0), "follow.margin: not an ichain-plan/1 plan: Input should be greater than 0"),
])
def test_a_plan_whose_chain_edges_limits_or_margin_are_not_the_stores_is_refused(tmp_path, learned_car_store, edit,
                                                                                   message):
    """Execution rebuilds the levels from the store: a plan saying otherwise is refused, not silently ignored."""
    plan = tmp_path / "plan.json"
    assert runner.invoke(app, ["plan", "car_game", "--task", "square", "--store", str(learned_car_store),
                               "--out", str(plan)]).exit_code == 0
    content = json.loads(plan.read_text())
    edit(content)
    plan.write_text(json.dumps(content))
    refused = runner.invoke(app, ["execute", "car_game", "--plan", str(plan), "--store", str(learned_car_store)])
    assert refused.exit_code == 2 and "Traceback" not in refused.output
    assert message in refused.stderr and refused.stderr.count("\n") == 1 and "plan.json" in refused.stderr
