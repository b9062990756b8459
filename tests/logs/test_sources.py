"""Foreign logs through `sources:`: each decoder, each derivation, header stamps, mixed rates, lags, errors."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.writer import Writer

from conftest import SEC
from ichain_cli.errors import LogError, SpecError
from ichain_cli.learn.segment import segment
from ichain_cli.logs.labels import LabelFile, load_labels, save_labels, with_interval
from ichain_cli.logs.reader import read_episode, read_raw
from ichain_cli.logs.sources import MissingField, get_field, parse_field, quaternion_angle, topic_reports
from ichain_cli.spec import pipeline_from_dict

T0 = 1_700_000_000 * SEC
RATE = 2  # control rate of the test pipeline: grid every 0.5 s


def arm_spec(**overrides: Any) -> dict[str, Any]:
    """A small graph domain mapped onto foreign topics: a hand (pose, gripper joint) and a cup (array)."""
    spec = {
        "name": "arm", "rate_hz": RATE, "robot": "hand",
        "objects": {
            "hand": {"variables": {"x": {"range": [-1, 1]}, "yaw": {"range": [-4, 4]}, "closed": {"type": "bool"}}},
            "cup": {"variables": {"x": {"range": [-1, 1]}, "water": {"range": [0, 1]},
                                  "dwater": {"range": [-1, 1]}, "level": {"type": "int", "range": [0, 6]}}},
        },
        "command": {"x": {"range": [-1, 1]}},
        "interactions": [{"from": "hand", "to": "cup"}],
        "sources": {
            "hand": {"x": {"topic": "/hand/pose", "field": "pose.position.x"},
                     "yaw": {"topic": "/hand/pose", "field": "pose.orientation", "derive": "yaw"},
                     "closed": {"topic": "/hand/joints", "field": "position[name=finger]", "threshold": 0.02}},
            "cup": {"x": {"topic": "/cup/state", "field": "data[0]", "scale": 0.01, "offset": 0.1},
                    "water": {"topic": "/cup/state", "field": "data[1]"},
                    "dwater": {"topic": "/cup/state", "field": "data[1]", "derive": "difference"},
                    "level": {"topic": "/cup/state", "field": "data[2]", "scale": 1000}},
            "command": {"x": {"topic": "/hand/target", "field": "data[0]"}},
        },
    }
    spec.update(overrides)
    return spec


def truth(k: int) -> dict[str, float | bool | int]:
    """The world in control period k (held until the next): what every fixture publishes."""
    return {"hand.x": 0.1 * k - 0.4, "hand.yaw": 0.3 * k - 1.0, "hand.closed": k % 4 >= 2,
            "cup.x": 0.05 * k, "cup.water": 1.0 - 0.1 * k, "cup.level": k % 7, "command.x": 0.1 * k - 0.3}


def quat_yaw(yaw: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}


def json_messages(k: int, w: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {
        "/hand/pose": {"header": {"stamp": {"sec": 0, "nanosec": 0}},
                       "pose": {"position": {"x": w["hand.x"], "y": 0.0, "z": 0.0}, "orientation": quat_yaw(w["hand.yaw"])}},
        "/hand/joints": {"name": ["wrist", "finger"], "position": [0.3, 0.04 if w["hand.closed"] else 0.0]},
        "/cup/state": {"data": [(w["cup.x"] - 0.1) / 0.01, w["cup.water"], w["cup.level"] / 1000]},
        "/hand/target": {"data": [w["command.x"]]},
    }


RATES = {"/hand/pose": 10, "/hand/joints": 30, "/cup/state": 7, "/hand/target": 5}


def publish_times(rate: float, periods: int, rng: np.random.Generator, jitter_ns: int) -> list[tuple[int, int]]:
    """(period k, log time) of messages at `rate` over `periods` control periods, each carrying period k's
    world, stamped with jitter that never crosses into the next period."""
    out = []
    period = SEC // RATE
    for k in range(periods):
        n = max(1, round(rate / RATE))
        for i in range(n):
            t = T0 + k * period + round(i * period / n)
            out.append((k, t + int(rng.integers(0, jitter_ns + 1))))
    return out


def write_json_log(path: Path, periods: int = 12, *, jitter_ns: int = 2_000_000, skip: set[str] = frozenset(),
                   silent: dict[str, range] | None = None, latency_ns: dict[str, int] | None = None,
                   tamper: Callable[[str, int, dict[str, Any]], None] | None = None) -> Path:
    """A JSON log as a non-ichain recorder writes it: own topic names, own rates, jitter, no ichain metadata.
    `tamper(topic, k, message)` may change any message before it is written."""
    rng = np.random.default_rng(3)
    rows = []
    for topic, rate in RATES.items():
        if topic in skip:
            continue
        for k, t in publish_times(rate, periods, rng, jitter_ns):
            if silent and k in silent.get(topic, ()):
                continue
            msg = json_messages(k, truth(k))[topic]
            if "header" in msg:
                msg["header"]["stamp"] = {"sec": t // SEC, "nanosec": t % SEC}
            if tamper is not None:
                tamper(topic, k, msg)
            rows.append((topic, t + (latency_ns or {}).get(topic, 0), msg))
    rows.sort(key=lambda r: r[1])
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="someone-elses-logger 2.0")
        channels: dict[str, int] = {}
        for topic, t, msg in rows:
            if topic not in channels:
                sid = w.register_schema(topic.strip("/").replace("/", "."), "jsonschema", b'{"type": "object"}')
                channels[topic] = w.register_channel(topic, "json", sid)
            w.add_message(channels[topic], log_time=t, publish_time=t, data=json.dumps(msg).encode())
        w.finish()
    return path


def expected(column: str, periods: int) -> np.ndarray:
    return np.array([truth(k)[column] for k in range(periods)])


@pytest.fixture
def arm():
    return pipeline_from_dict(arm_spec())


# -- decoders ------------------------------------------------------------------------------

def test_json_log_at_mixed_rates_lands_on_the_grid(tmp_path, arm):
    ep = read_episode(write_json_log(tmp_path / "a.mcap"), arm)
    assert ep.objects == ("hand", "cup") and ep.has_command and ep.edges == ("hand/cup",)
    assert len(ep.frame) == 12 and ep.gaps == ()
    np.testing.assert_allclose(ep.frame["hand.x"], expected("hand.x", 12))
    np.testing.assert_allclose(ep.frame["hand.yaw"], expected("hand.yaw", 12), atol=1e-12)
    np.testing.assert_allclose(ep.frame["cup.x"], expected("cup.x", 12), atol=1e-12)
    np.testing.assert_allclose(ep.frame["command.x"], expected("command.x", 12))
    assert list(ep.frame["hand.closed"]) == list(expected("hand.closed", 12))
    assert ep.frame["cup.level"].dtype == np.int64 and list(ep.frame["cup.level"]) == list(expected("cup.level", 12))
    water = expected("cup.water", 12)
    np.testing.assert_allclose(ep.frame["cup.dwater"], np.diff(water, prepend=water[0]), atol=1e-12)
    assert not ep.frame["hand/cup"].any()   # no labels anywhere: inactive


HEADER = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec"""
ROS_DEFS = {
    "geometry_msgs/msg/PoseStamped": """std_msgs/Header header
geometry_msgs/Pose pose
""" + HEADER + """
================================================================================
MSG: geometry_msgs/Pose
Point position
Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x 0
float64 y 0
float64 z 0
float64 w 1""",
    "sensor_msgs/msg/JointState": """std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
""" + HEADER,
    "std_msgs/msg/Float64MultiArray": """MultiArrayLayout layout
float64[] data
================================================================================
MSG: std_msgs/MultiArrayLayout
MultiArrayDimension[] dim
uint32 data_offset
================================================================================
MSG: std_msgs/MultiArrayDimension
string label
uint32 size
uint32 stride""",
}
ROS_TYPES = {"/hand/pose": "geometry_msgs/msg/PoseStamped", "/hand/joints": "sensor_msgs/msg/JointState",
             "/cup/state": "std_msgs/msg/Float64MultiArray", "/hand/target": "std_msgs/msg/Float64MultiArray"}


def write_ros2_bag(path: Path, periods: int = 12) -> Path:
    """The same world as a ROS 2 bag, written by mcap_ros2's writer (CDR, ros2msg schemas)."""
    mcap_ros2_writer = pytest.importorskip("mcap_ros2.writer")
    rng = np.random.default_rng(3)
    rows = []
    for topic, rate in RATES.items():
        for k, t in publish_times(rate, periods, rng, 2_000_000):
            msg = json_messages(k, truth(k))[topic]
            stamp = {"stamp": {"sec": t // SEC, "nanosec": t % SEC}, "frame_id": "base"}
            if topic == "/hand/pose":
                msg["header"] = stamp
            elif topic == "/hand/joints":
                msg.update(header=stamp, velocity=[], effort=[])
            else:
                msg["layout"] = {"dim": [], "data_offset": 0}
            rows.append((topic, t, msg))
    rows.sort(key=lambda r: r[1])
    with open(path, "wb") as f:
        w = mcap_ros2_writer.Writer(f)
        schemas = {name: w.register_msgdef(name, text) for name, text in ROS_DEFS.items()}
        for topic, t, msg in rows:
            w.write_message(topic, schemas[ROS_TYPES[topic]], msg, log_time=t, publish_time=t)
        w.finish()
    return path


def test_ros2_bag_decodes_to_the_same_episode_as_json(tmp_path, arm):
    from_json = read_episode(write_json_log(tmp_path / "a.mcap"), arm)
    from_ros = read_episode(write_ros2_bag(tmp_path / "b.mcap"), arm)
    assert from_ros.objects == from_json.objects and from_ros.has_command
    for column in from_json.frame.columns:
        np.testing.assert_allclose(from_ros.frame[column].to_numpy(dtype=float),
                                   from_json.frame[column].to_numpy(dtype=float), atol=1e-12, err_msg=column)


def write_protobuf_log(path: Path, periods: int = 12) -> Path:
    """The hand's pose as Foxglove PoseInFrame protobuf messages, written by mcap_protobuf's writer."""
    writer_mod = pytest.importorskip("mcap_protobuf.writer")
    pose_in_frame = pytest.importorskip("foxglove_schemas_protobuf.PoseInFrame_pb2")
    rng = np.random.default_rng(3)
    with open(path, "wb") as f:
        w = writer_mod.Writer(f)
        for k, t in publish_times(RATES["/hand/pose"], periods, rng, 2_000_000):
            world = truth(k)
            msg = pose_in_frame.PoseInFrame(frame_id="base")
            msg.timestamp.seconds, msg.timestamp.nanos = t // SEC, t % SEC
            msg.pose.position.x = world["hand.x"]
            q = quat_yaw(world["hand.yaw"])
            msg.pose.orientation.x, msg.pose.orientation.y = q["x"], q["y"]
            msg.pose.orientation.z, msg.pose.orientation.w = q["z"], q["w"]
            w.write_message("/hand/pose", msg, log_time=t, publish_time=t)
        w.finish()
    return path


def test_protobuf_log_covers_the_objects_it_maps(tmp_path):
    spec = arm_spec()
    spec["sources"]["hand"]["closed"] = {"topic": "/hand/pose", "field": "pose.position.x", "threshold": 0.0}
    spec["sources"]["hand"]["x"]["stamp"] = "header"   # protobuf's `timestamp`
    p = pipeline_from_dict(spec)
    ep = read_episode(write_protobuf_log(tmp_path / "p.mcap"), p)
    assert ep.objects == ("hand",) and not ep.has_command
    np.testing.assert_allclose(ep.frame["hand.x"], expected("hand.x", 12))
    np.testing.assert_allclose(ep.frame["hand.yaw"], expected("hand.yaw", 12), atol=1e-12)
    assert list(ep.frame["hand.closed"]) == list(expected("hand.x", 12) > 0)


def test_a_missing_decoder_names_the_extra_to_install(tmp_path, arm, monkeypatch):
    import importlib

    real = importlib.import_module

    def without_ros2(name: str, *args: Any) -> Any:
        if name.startswith("mcap_ros2"):
            raise ImportError(f"No module named {name!r}")
        return real(name, *args)

    bag = write_ros2_bag(tmp_path / "b.mcap")
    monkeypatch.setattr(importlib, "import_module", without_ros2)
    with pytest.raises(LogError, match=r"ROS 2 CDR; decoding it needs the 'ros2' extra.*pip install 'ichain\[ros2\]'"):
        read_episode(bag, arm)


def test_an_unknown_encoding_is_refused_by_name(tmp_path, arm):
    path = tmp_path / "f.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "flatbuffer", b"")
        ch = w.register_channel("/hand/pose", "flatbuffer", sid)
        w.add_message(ch, log_time=T0, publish_time=T0, data=b"\0")
        w.finish()
    with pytest.raises(LogError, match="no decoder for message encoding 'flatbuffer'"):
        read_episode(path, arm)


# -- field paths and derivations -----------------------------------------------------------

def test_field_paths_select_by_index_by_name_and_by_record():
    joint_state = {"name": ["wrist", "finger"], "position": [0.3, 0.04]}
    assert get_field(joint_state, parse_field("position[name=finger]")) == 0.04
    assert get_field(joint_state, parse_field("position[0]")) == 0.3
    records = {"joints": [{"name": "a", "q": 1.0}, {"name": "b", "q": 2.0}]}
    assert get_field(records, parse_field("joints[name=b].q")) == 2.0
    assert get_field({"m": [[1, 2], [3, 4]]}, parse_field("m[1][0]")) == 3
    with pytest.raises(MissingField, match="did you mean 'finger'"):
        get_field(joint_state, parse_field("position[name=fingr]"))
    with pytest.raises(MissingField, match=r"out of range \(2 elements\)"):
        get_field(joint_state, parse_field("position[5]"))
    with pytest.raises(MissingField) as err:
        get_field({"pose": {"position": {}}}, parse_field("pose.positon.x"))
    assert err.value.available == ["pose"] or "position" in err.value.available


@pytest.mark.parametrize("roll,pitch,yaw", [(0.3, -0.2, 1.1), (1.9, 0.0, 0.0), (0.0, 0.0, -3.0), (-0.5, 0.7, 2.5)])
def test_quaternion_angles_invert_a_zyx_rotation(roll, pitch, yaw):
    cr, sr, cp, sp, cy, sy = (f(a / 2) for a in (roll, pitch, yaw) for f in (math.cos, math.sin))
    q = {"w": cr * cp * cy + sr * sp * sy, "x": sr * cp * cy - cr * sp * sy,
         "y": cr * sp * cy + sr * cp * sy, "z": cr * cp * sy - sr * sp * cy}
    assert quaternion_angle(q, "roll") == pytest.approx(roll)
    assert quaternion_angle(q, "pitch") == pytest.approx(pitch)
    assert quaternion_angle(q, "yaw") == pytest.approx(yaw)
    assert quaternion_angle([q["x"], q["y"], q["z"], q["w"]], "yaw") == pytest.approx(yaw)


def test_a_field_the_log_lacks_names_topic_field_and_the_mapping(tmp_path):
    spec = arm_spec()
    spec["sources"]["hand"]["x"]["field"] = "pose.positon.x"
    with pytest.raises(LogError) as err:
        read_episode(write_json_log(tmp_path / "a.mcap"), pipeline_from_dict(spec))
    text = str(err.value)
    assert "a.mcap: /hand/pose at" in text and "field 'pose.positon.x'" in text and "no field 'positon'" in text
    assert "did you mean 'position'" in text and "sources.hand.x" in text


def test_an_object_with_only_some_of_its_topics_is_an_error_naming_the_missing_one(tmp_path, arm):
    with pytest.raises(LogError, match=r"hand.closed: topic /hand/joints has no messages"):
        read_episode(write_json_log(tmp_path / "a.mcap", skip={"/hand/joints"}), arm)
    partial = read_episode(write_json_log(tmp_path / "b.mcap", skip={"/cup/state"}), arm)
    assert partial.objects == ("hand",) and partial.edges == ()


def test_a_log_with_none_of_the_mapped_topics_says_what_it_has(tmp_path, arm):
    path = tmp_path / "chatter.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        ch = w.register_channel("/chatter", "json", w.register_schema("s", "jsonschema", b"{}"))
        w.add_message(ch, log_time=T0, publish_time=T0, data=b'{"data": "hello"}')
        w.finish()
    with pytest.raises(LogError, match="no object of the pipeline is covered.*this log has /chatter"):
        read_episode(path, arm)


@pytest.mark.parametrize("change,message", [
    ({"threshold": 0.5}, "only bool variables take a threshold"),
    ({"field": "pose..x"}, "cannot parse field path"),
    ({"field": "pose.position[x"}, "cannot parse field path"),
    ({"derive": "curl"}, "Input should be"),
    ({"stamp": "header.stamp[0"}, "cannot parse field path"),
])
def test_bad_sources_are_spec_errors_with_a_key_path(change, message):
    spec = arm_spec()
    spec["sources"]["hand"]["x"].update(change)
    with pytest.raises(SpecError, match=message) as err:
        pipeline_from_dict(spec)
    assert "sources.hand.x" in str(err.value)


def test_every_variable_of_a_mapped_object_needs_a_source():
    spec = arm_spec()
    del spec["sources"]["cup"]["level"]
    with pytest.raises(SpecError, match="sources.cup: variable.s. level of 'cup' have no source"):
        pipeline_from_dict(spec)
    spec = arm_spec()
    spec["sources"]["cupp"] = spec["sources"].pop("cup")
    with pytest.raises(SpecError, match="unknown object 'cupp' .did you mean 'cup'"):
        pipeline_from_dict(spec)


# -- time alignment ------------------------------------------------------------------------

def test_header_stamps_undo_a_topics_latency(tmp_path):
    late = write_json_log(tmp_path / "late.mcap", latency_ns={"/hand/pose": 300_000_000})
    p_log = pipeline_from_dict(arm_spec())
    spec = arm_spec()
    for var in ("x", "yaw"):
        spec["sources"]["hand"][var]["stamp"] = "header"
    p_header = pipeline_from_dict(spec)
    by_log, by_header = read_episode(late, p_log), read_episode(late, p_header)
    np.testing.assert_allclose(by_header.frame["hand.x"], expected("hand.x", 12))
    # by log time the pose arrives 0.3 s late: the grid starts a row later, and each row shows the period before
    assert len(by_log.frame) == 11
    np.testing.assert_allclose(by_log.frame["hand.x"], expected("hand.x", 11))
    reports = {r.topic: r for r in topic_reports(read_raw(late, decode=p_header.source_topics), p_header, by_header)}
    assert reports["/hand/pose"].latency_s == pytest.approx(0.3, abs=0.003)
    assert reports["/hand/joints"].latency_s is None and reports["/hand/joints"].rate_hz == pytest.approx(30, rel=0.1)


def test_linear_resampling_interpolates_float_variables_only(tmp_path):
    path = write_json_log(tmp_path / "a.mcap", jitter_ns=0)
    spec = arm_spec(resample={"method": "linear"})
    ep = read_episode(path, pipeline_from_dict(spec))
    # the pose at 10 Hz holds each period's value from its first message: at the grid times themselves
    # interpolation and hold agree; the int and bool columns are held
    np.testing.assert_allclose(ep.frame["hand.x"], expected("hand.x", 12), atol=1e-9)
    assert list(ep.frame["cup.level"]) == list(expected("cup.level", 12))


def test_a_silent_topic_is_a_gap_and_its_rows_are_not_learned_from(tmp_path, arm):
    path = write_json_log(tmp_path / "a.mcap", periods=16, silent={"/cup/state": range(5, 10)})
    ep = read_episode(path, arm)
    assert len(ep.frame) == 16
    gap = next(g for g in ep.gaps if g.topic == "/cup/state")
    assert gap.objects == ("cup",) and gap.seconds > 2.5
    held = ep.frame["cup.water"].to_numpy()[5:10]
    np.testing.assert_allclose(held, truth(4)["cup.water"])   # held through the silence...
    # ...but no transition into, out of or within the silence is learned from
    assert segment(arm, [ep]).passive["cup"].n == 15 - 6
    report = {r.topic: r for r in topic_reports(read_raw(path, decode=arm.source_topics), arm, ep)}
    assert report["/cup/state"].stale_rows == 5 and report["/hand/pose"].stale_rows == 0


def test_a_topic_that_stops_early_ends_the_common_span_and_is_reported(tmp_path, arm):
    path = write_json_log(tmp_path / "a.mcap", periods=16, silent={"/cup/state": range(6, 16)})
    ep = read_episode(path, arm)
    assert len(ep.frame) == 6   # as for ichain-log/1: the grid covers the span every state topic covers
    report = {r.topic: r for r in topic_reports(read_raw(path, decode=arm.source_topics), arm, ep)}
    assert report["/cup/state"].ends_early_s == pytest.approx(5.0, abs=0.2)
    assert report["/hand/pose"].ends_early_s < 0.5


# -- sidecar labels ------------------------------------------------------------------------

def test_sidecar_labels_drive_the_label_column(tmp_path, arm):
    path = write_json_log(tmp_path / "a.mcap")
    save_labels(path, LabelFile(edges={"hand/cup": [(1.0, 2.5), (4.0, 4.6)]}))
    ep = read_episode(path, arm)
    times = ep.times_s
    want = ((times >= 1.0) & (times < 2.5)) | ((times >= 4.0) & (times < 4.6))
    assert list(ep.frame["hand/cup"]) == list(want) and want.sum() == 5


def test_sidecar_on_an_unknown_edge_names_the_file(tmp_path, arm):
    path = write_json_log(tmp_path / "a.mcap")
    (tmp_path / "a.labels.yaml").write_text("edges:\n  hand/cupp: [[1, 2]]\n")
    with pytest.raises(LogError, match=r"a.labels.yaml: edges.hand/cupp: label for unknown edge 'hand/cupp' "
                                       r"\(did you mean 'hand/cup'"):
        read_episode(path, arm)


def test_sidecar_round_trip_merges_and_keeps_absolute_times(tmp_path):
    log = tmp_path / "run.mcap"
    labels = with_interval(None, "hand/cup", 2.0, 3.0)
    labels = with_interval(labels, "hand/cup", 0.5, 1.0)
    labels = with_interval(labels, "hand/cup", 2.5, 4.0)   # overlaps [2, 3): joined
    assert save_labels(log, labels) == tmp_path / "run.labels.yaml"
    assert load_labels(log).edges == {"hand/cup": [(0.5, 1.0), (2.0, 4.0)]}
    absolute = LabelFile(time="absolute", edges={"hand/cup": [(1.7e9 + 0.25, 1.7e9 + 0.75)]})
    save_labels(log, absolute)
    back = load_labels(log)
    assert back.time == "absolute" and back.edges["hand/cup"][0][0] == pytest.approx(1.7e9 + 0.25, abs=1e-6)
    times, active = back.events_ns("hand/cup", log_start_ns=123)
    assert list(times) == [1_700_000_000_250_000_000, 1_700_000_000_750_000_000] and list(active) == [True, False]
    assert load_labels(tmp_path / "other.mcap") is None


def test_absolute_sidecar_times_label_the_same_rows_as_relative_ones(tmp_path, arm):
    path = write_json_log(tmp_path / "a.mcap")
    save_labels(path, LabelFile(edges={"hand/cup": [(1.0, 2.5)]}))
    relative = read_episode(path, arm).frame["hand/cup"].to_numpy()
    start = read_raw(path).span_ns()[0] / 1e9
    save_labels(path, LabelFile(time="absolute", edges={"hand/cup": [(start + 1.0, start + 2.5)]}))
    assert list(read_episode(path, arm).frame["hand/cup"]) == list(relative) and relative.sum() == 3


@pytest.mark.parametrize("text,message", [
    ("edges:\n  hand/cup: [[2, 1]]\n", "does not end after it starts"),
    ("edges:\n  handcup: [[1, 2]]\n", "is not '<from>/<to>'"),
    ("format: ichain-labels/2\n", "format"),
    ("edges: {hand/cup: [[1, 2]]}\ncolour: red\n", "colour"),
    ("edges: [unclosed\n", "YAML syntax error"),
])
def test_a_malformed_sidecar_is_one_error_naming_it(tmp_path, arm, text, message):
    path = write_json_log(tmp_path / "a.mcap")
    (tmp_path / "a.labels.yaml").write_text(text)
    with pytest.raises(LogError) as err:
        read_episode(path, arm)
    assert "a.labels.yaml" in str(err.value) and (message in str(err.value) or message in (err.value.where or ""))


def test_a_sidecar_replaces_a_native_logs_label_topic(tmp_path, water):
    import shutil
    from ichain_cli.resources import data_dir
    log = tmp_path / "carry.mcap"
    shutil.copy(data_dir("sample_logs") / "water_dispenser" / "carry_cup-000.mcap", log)
    before = read_episode(log, water).frame
    assert before["hand/cup"].any()
    save_labels(log, LabelFile(edges={"hand/cup": []}))
    after = read_episode(log, water).frame
    assert not after["hand/cup"].any()
    for edge in water.labelled_edges:   # the other edges keep their label topics
        if edge != "hand/cup":
            assert list(after[edge]) == list(before[edge])


@pytest.mark.parametrize("writer", ["write_foxglove_json", "write_foxglove_protobuf"])
def test_foxglove_pose_in_frame_logs_map_with_their_timestamps(tmp_path, writer):
    pytest.importorskip("mcap_protobuf")
    from fixtures import ros2_real
    path = getattr(ros2_real, writer)(tmp_path / "cup.mcap", rate_hz=10, duration_s=4, position=(0.1, -0.2, 0.15),
                                      velocity=(0.05, 0.0, 0.0))
    spec = {"name": "cam", "rate_hz": 2, "robot": "cup",
            "objects": {"cup": {"variables": {"x": {"range": [-1, 1]}, "yaw": {"range": [-4, 4]}}}},
            "command": {"x": {"range": [-1, 1]}},
            "sources": {"cup": {"x": {"topic": "/cup/pose", "field": "pose.position.x", "stamp": "header"},
                                "yaw": {"topic": "/cup/pose", "field": "pose.orientation", "derive": "yaw",
                                        "stamp": "timestamp"}}}}
    ep = read_episode(path, pipeline_from_dict(spec))
    np.testing.assert_allclose(ep.frame["cup.x"], 0.1 + 0.05 * ep.times_s, atol=1e-12)
    np.testing.assert_allclose(ep.frame["cup.yaw"], 0.0, atol=1e-12)
    assert len(ep.frame) == 8


def test_objects_left_out_of_sources_keep_their_ichain_topics(tmp_path):
    spec = arm_spec()
    del spec["sources"]["cup"]
    p = pipeline_from_dict(spec)
    path = write_json_log(tmp_path / "a.mcap", skip={"/cup/state"})
    mixed = tmp_path / "mixed.mcap"
    from mcap.reader import make_reader
    with open(path, "rb") as f, open(mixed, "wb") as out:
        w = Writer(out)
        w.start()
        channels: dict[str, int] = {}
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.topic not in channels:
                channels[channel.topic] = w.register_channel(channel.topic, "json", w.register_schema(
                    schema.name, "jsonschema", schema.data))
            w.add_message(channels[channel.topic], log_time=message.log_time, publish_time=message.log_time,
                          data=message.data)
        cup = w.register_channel("/ichain/state/cup", "json", w.register_schema("ichain.state.cup", "jsonschema", b"{}"))
        for k in range(12):
            t = T0 + k * SEC // RATE
            w.add_message(cup, log_time=t, publish_time=t, data=json.dumps(
                {"x": 0.05 * k, "water": 1.0, "dwater": 0.0, "level": 3}).encode())
        w.finish()
    ep = read_episode(mixed, p)
    assert ep.objects == ("hand", "cup")
    np.testing.assert_allclose(ep.frame["cup.x"], expected("cup.x", 12))
    np.testing.assert_allclose(ep.frame["hand.x"], expected("hand.x", 12))


# -- values no robot sends: one line each, naming the field, the topic and the time -----------------

def _set(path: str, value: Any) -> Callable[[str, int, dict[str, Any]], None]:
    """A tamper that sets TOPIC:a.b.c (list indices as numbers) in period 3's messages."""
    topic, fields = path.split(":")
    *parents, last = [int(f) if f.isdigit() else f for f in fields.split(".")]

    def tamper(t: str, k: int, msg: dict[str, Any]) -> None:
        if t == topic and k == 3:
            node = msg
            for f in parents:
                node = node[f]
            node[last] = value
    return tamper


HEADER_X = {"hand": {"x": {"topic": "/hand/pose", "field": "pose.position.x", "stamp": "header"}}}


@pytest.mark.parametrize("where, value, sources, message", [
    ("/cup/state:data.1", math.nan, None, "field 'data[1]' of cup.state: is nan, not a finite number"),
    ("/cup/state:data.1", math.inf, None, "field 'data[1]' of cup.state: is inf, not a finite number"),
    ("/cup/state:data.0", 10**400, None, "field 'data[0]' of cup.state: is an integer too large for a float"),
    ("/cup/state:data.2", 1e306, None, "field 'data[2]': 1e+306 * scale 1000 + offset 0 is not a finite number"),
    ("/cup/state:data", {"0": 1.0}, None, "'data' is not a list"),
    ("/hand/joints:name", 5, None, "'name' is not a list of names beside 'position'"),
    ("/hand/pose:pose.orientation", {"x": "a", "y": 0, "z": 0, "w": 1}, None, "not a quaternion: is str, not a number"),
    ("/hand/pose:pose.orientation", ["a", 0, 0, 1], None, "is str, not a number"),
    ("/hand/pose:header.stamp.sec", "soon", HEADER_X, "stamp 'header' of hand.pose: 'sec' is 'soon', not a whole number"),
    ("/hand/pose:header.stamp.sec", 10**30, HEADER_X, "beyond any time an MCAP log holds"),
    ("/hand/pose:header.stamp", "yesterday", HEADER_X, "is not a time (expected sec and nanosec, or seconds)"),
    ("/hand/pose:header.stamp", math.nan, HEADER_X, "stamp 'header' of hand.pose: is nan, not a finite number"),
    ("/hand/pose:header.stamp", 1e300, HEADER_X, "is 1e+300 s, beyond any time an MCAP log holds"),
])
def test_a_mapped_value_that_is_not_a_finite_number_or_a_time_is_one_error(tmp_path, where, value, sources, message):
    spec = arm_spec()
    for owner, variables in (sources or {}).items():
        spec["sources"][owner].update(variables)
    log = write_json_log(tmp_path / "bad.mcap", tamper=_set(where, value))
    with pytest.raises(LogError) as err:
        read_episode(log, pipeline_from_dict(spec))
    text = str(err.value)
    assert message in text and "bad.mcap: " + where.split(":")[0] + " at " in text and "\n" not in text
    assert len(text) < 400


@pytest.mark.parametrize("key", ["scale", "offset"])
def test_a_source_scale_or_offset_that_is_not_finite_is_a_spec_error(key):
    spec = arm_spec()
    spec["sources"]["cup"]["x"][key] = math.nan
    with pytest.raises(SpecError, match=f"sources.cup.x.{key}"):
        pipeline_from_dict(spec)


def test_logs_validate_reports_a_nan_from_a_mapped_source_and_exits_2(tmp_path):
    import yaml
    from typer.testing import CliRunner

    from ichain_cli.cli import app

    (tmp_path / "arm.yaml").write_text(yaml.safe_dump(arm_spec()))
    log = write_json_log(tmp_path / "bad.mcap", tamper=_set("/cup/state:data.1", math.nan))
    result = CliRunner().invoke(app, ["logs", "validate", str(tmp_path / "arm.yaml"), str(log)])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "is nan, not a finite number" in result.output


class _Joints:
    """A decoded message of a typed schema (fields as __slots__, as mcap_ros2's classes have them)."""
    __slots__ = ("name", "position")

    def __init__(self, name: list[str], position: list[float]) -> None:
        self.name, self.position = name, position


@pytest.mark.parametrize("make", [lambda n, p: {"name": n, "position": p}, _Joints], ids=["json", "typed"])
def test_the_fast_getters_give_what_get_field_gives_or_hand_the_message_back(make):
    """`_extract` reads a topic's messages with getters made from its first (issue #20: the mapping at the
    speed of the decoder); a message they do not serve — the names reordered, a list cut short — raises
    for the checked path instead of giving another element."""
    from ichain_cli.logs.sources import _plain_getter
    steps = parse_field("position[name=wrist]")
    first = make(["elbow", "wrist"], [0.1, 0.2])
    get = _plain_getter(steps, first)
    assert get is not None and get(first) == get_field(first, steps) == 0.2
    assert get(make(["elbow", "wrist"], [0.3, 0.4])) == 0.4
    reordered = make(["wrist", "elbow"], [0.5, 0.6])
    with pytest.raises(LookupError):
        get(reordered)
    assert get_field(reordered, steps) == 0.5                   # the checked path's answer for it
    indexed = _plain_getter(parse_field("position[1]"), first)
    assert indexed(first) == 0.2
    with pytest.raises(LookupError):
        indexed(make(["elbow"], [0.7]))
    assert _plain_getter(parse_field("nothing"), first) is None   # does not resolve: every message checked
