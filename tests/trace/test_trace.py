"""The Rerun sink: --rerun targets, the execution layout read back from the file, logs sent as columns."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SEC, foreign_log
from rrdcheck import read_series, strict_rerun

from ichain_cli.errors import LogError, UsageError
from ichain_cli.logs.frames import Step
from ichain_cli.logs.reader import read_episode
from ichain_cli.trace.inspect import describe_rrd, log_episode, merge_rrds
from ichain_cli.trace.layout import blueprint, frames, spatial_objects
from ichain_cli.trace.sink import ExecutionTrace, Recording, log_path
from ichain_cli.trace.target import RerunTarget, check_display, parse_target

strict = pytest.fixture(autouse=True)(strict_rerun)


def test_targets_parse_and_bad_ones_teach():
    assert parse_target("none") == RerunTarget("none")
    assert parse_target("save:out/run.rrd") == RerunTarget("save", "out/run.rrd")
    assert parse_target("connect:rerun+http://127.0.0.1:9876/proxy") == \
        RerunTarget("connect", "rerun+http://127.0.0.1:9876/proxy")
    with pytest.raises(UsageError, match="did you mean 'save'"):
        parse_target("sav:x.rrd")
    with pytest.raises(UsageError, match="save needs a path"):
        parse_target("save:")
    with pytest.raises(UsageError, match="spawn takes no argument"):
        parse_target("spawn:now")


def test_spawn_without_a_display_fails_at_once(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(UsageError, match="no display.*--save"):
        check_display("--spawn")
    with pytest.raises(UsageError, match="no display"):
        Recording(RerunTarget("spawn"), name="x", properties={}, default_blueprint=None)


def test_frames_keep_robot_and_camera_apart(car, water):
    assert {f: [s.obj for s in objs] for f, objs in frames(car).items()} == {"robot": ["hand"], "screen": ["car"]}
    assert {f: [s.obj for s in objs] for f, objs in frames(water).items()} == \
        {"robot": ["hand", "power_button", "dispense_button", "tank"], "camera": ["cup"]}
    assert [len(s.axes) for s in spatial_objects(water)] == [3, 3, 3, 3, 3]
    assert next(s for s in spatial_objects(water) if s.obj == "tank").place == (0.55, 0.15, 0.40)
    assert blueprint(car, "car") is not None


def _steps() -> list[Step]:
    """Four steps of a car game with known values: the car moves 10 px right per step."""
    return [Step(t / 3, {"hand": {"x": 0.5 * t, "y": 0.0}, "joystick": {"lr": 0.1 * t, "fb": 0.0},
                         "car": {"x": 400.0 + 10 * t, "y": 300.0}},
                 {"hand/joystick": True, "joystick/car": True}, {"x": 0.5 * (t + 1), "y": 0.0} if t < 3 else None)
            for t in range(4)]


def test_execution_trace_reads_back_with_the_layout(car, tmp_path):
    out = tmp_path / "runs" / "run.rrd"
    with Recording(RerunTarget("save", str(out)), name="test run", properties={"pipeline": "car_game", "seed": 3},
                   default_blueprint=blueprint(car, "car")) as rec:
        assert not out.exists()  # written beside, renamed on close
        log_path(rec.rec, np.array([[400.0, 300.0], [430.0, 300.0]]))
        trace = ExecutionTrace(rec, car, {"hand": ["x", "y"], "joystick": ["lr", "fb"], "car": ["x", "y"]})
        for k, step in enumerate(_steps()):
            planned = None if step.command is None else {"car": np.array([410.0 + 10 * k, 300.0]),
                                                         "joystick": np.array([0.2, 0.0]),
                                                         "hand": np.array([1.0, 0.0])}
            trace.on_step(k, step, planned)
        trace.finish({"success": False, "steps": 3, "mean_error_px": 0.5, "max_error_px": 1.0, "coverage": 0.5})
    assert out.is_file() and not list(out.parent.glob(".*partial"))
    d = describe_rrd(out)
    (r,) = d["recordings"]
    assert r["timelines"] == ["sim_time", "step"]  # never rerun's own log_time
    assert r["name"] == "test run" and r["properties"]["seed"] == "3" and r["properties"]["version"]
    ents = r["entities"]
    for obj, var in [("hand", "x"), ("hand", "y"), ("joystick", "lr"), ("joystick", "fb"), ("car", "x")]:
        assert ents[f"/state/{obj}/{var}"] == 4
    assert ents["/world/car"] == 4 and ents["/world/hand"] == 4 and "/world/joystick" not in ents
    assert ents["/command/x"] == 3 and ents["/plan/next/car"] == 3 and ents["/plan/next/joystick"] == 3
    assert ents["/interaction/hand/joystick"] == 4 and ents["/plan/path"] == 0  # static
    # always-active edges never switch: the only event is the outcome, at the last step
    assert read_series(out, "TextLog:text")["/events"] == \
        [(3, "not finished after 3 steps: mean error 0.500 px (max 1.00), coverage 50.0 %")]
    assert read_series(out, "TextLog:level")["/events"] == [(3, "WARN")]
    scalars = read_series(out, "Scalars:scalars")
    assert [v for _, v in scalars["/state/car/x"]] == [400.0, 410.0, 420.0, 430.0]
    assert [v for _, v in scalars["/command/x"]] == [0.5, 1.0, 1.5]
    positions = read_series(out, "Points2D:positions")
    assert [k for k, _ in positions["/world/car"]] == [0, 1, 2, 3]
    assert positions["/plan/next/car"][2][1] == pytest.approx([430.0, 300.0])


def _labelled_log(path, n=12):
    """A water-dispenser log from another writer: hand and cup; hand/cup active for rows 4..7."""
    msgs = []
    for k in range(n):
        t = k * SEC
        msgs.append(("/ichain/state/hand", t, {"x": 0.5, "y": 0.0, "z": 0.1 + 0.01 * k, "theta": 0.0,
                                               "closed": 4 <= k < 8}))
        msgs.append(("/ichain/state/cup", t, {"x": 0.1, "y": 0.0, "z": 0.05, "theta": 0.0, "water": 1.0,
                                              "temp": 0.0, "dwater": 0.0}))
        if k in (4, 8):
            msgs.append(("/ichain/interaction/hand/cup", t, {"active": k == 4}))
    return foreign_log(path, msgs, pipeline="water_dispenser", source="human")


def test_a_foreign_log_is_sent_in_columns_in_the_execution_layout(water, tmp_path):
    log = _labelled_log(tmp_path / "carry.mcap")
    out = tmp_path / "carry.rrd"
    with Recording(RerunTarget("save", str(out)), name="log", properties={}, default_blueprint=blueprint(water)) as rec:
        rows = log_episode(rec.rec, water, read_episode(log, water))
    assert rows == 12
    (r,) = describe_rrd(out)["recordings"]
    assert r["entities"]["/state/hand/z"] == 12 and r["entities"]["/world/cup"] == 12
    assert "/state/tank/water" not in r["entities"]  # the log does not cover the tank
    assert r["entities"]["/world/tank"] == 0  # but the spec places it: static
    active = [v for _, v in read_series(out, "Scalars:scalars")["/interaction/hand/cup"]]
    assert active == [0.0] * 4 + [1.0] * 4 + [0.0] * 4
    assert read_series(out, "TextLog:text")["/events"] == [(4, "hand/cup activated"), (8, "hand/cup deactivated")]
    z = read_series(out, "Points3D:positions")["/world/hand"]
    assert z[3][1] == pytest.approx([0.5, 0.0, 0.13])


def test_several_recordings_merge_into_one_file_and_garbage_is_one_error(water, tmp_path):
    parts = []
    for k in range(2):
        parts.append(tmp_path / f"{k}.rrd")
        with Recording(RerunTarget("save", str(parts[-1])), name=f"log {k}", properties={},
                       default_blueprint=blueprint(water)) as rec:
            log_episode(rec.rec, water, read_episode(_labelled_log(tmp_path / f"{k}.mcap", 6 + k), water))
    merge_rrds(parts, tmp_path / "both.rrd")
    d = describe_rrd(tmp_path / "both.rrd")
    assert sorted(r["name"] for r in d["recordings"]) == ["log 0", "log 1"]
    assert sorted(r["entities"]["/state/cup/x"] for r in d["recordings"]) == [6, 7]
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(b"not a recording")
    with pytest.raises(LogError, match="not a readable Rerun recording"):
        describe_rrd(bad)
