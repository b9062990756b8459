"""The replicas in tests/fixtures/ros2_real.py decode with the libraries their originals are read with (not ichain)."""

from __future__ import annotations

import json

import pytest
import yaml
from mcap.reader import make_reader


pytest.importorskip("mcap_ros2")

from fixtures import ros2_real  # noqa: E402  (after the skip: it imports mcap_ros2)

LIBRARY, SEC, START_NS, full_text = ros2_real.LIBRARY, ros2_real.SEC, ros2_real.START_NS, ros2_real.full_text
write_talker_bag, write_foxglove_protobuf, write_foxglove_json = (
    ros2_real.write_talker_bag, ros2_real.write_foxglove_protobuf, ros2_real.write_foxglove_json)


def read_ros2_messages(path: str, topics: list[str]):
    """mcap_ros2's reading, without its deprecated reader module: (topic, log_time_ns, decoded message)."""
    from mcap_ros2.decoder import DecoderFactory
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        yield from reader.iter_decoded_messages(topics=topics)


def test_talker_bag_decodes_with_mcap_ros2(tmp_path):

    bag = write_talker_bag(tmp_path / "talker_0.mcap", rate_hz=2.0, duration_s=2.0, calls=[(2, 3), (40, 2)])
    got: dict[str, list] = {}
    for m in read_ros2_messages(str(bag), topics=["/chatter", "/rosout", "/parameter_events", "/events/write_split"]):
        got.setdefault(m.channel.topic, []).append((m.message.log_time, m.decoded_message))
    assert [msg.data for _, msg in got["/chatter"]] == [f"Hello World: {n}" for n in (1, 2, 3, 4)]
    times = [t for t, _ in got["/chatter"]]
    assert [round((b - a) / SEC, 3) for a, b in zip(times, times[1:])] == [0.5, 0.5, 0.5]
    assert [msg.msg for _, msg in got["/rosout"]][0] == "Publishing: 'Hello World: 1'"
    assert all(msg.level == 20 and msg.name == "talker" for _, msg in got["/rosout"])
    (_, event), = got["/parameter_events"]
    assert event.node == "/talker" and event.new_parameters[0].name == "use_sim_time"
    assert event.new_parameters[0].value.bool_value is False
    # mcap_ros2 0.6 refuses service-event types (its rosidl parser rejects '_' in AddTwoInts_Event) ...
    with pytest.raises(Exception, match="invalid message name"):
        list(read_ros2_messages(str(bag), topics=["/add_two_ints/_service_event"]))
    # ... but the CDR is right: decoded under a name without '_', the events come back
    from mcap_ros2._dynamic import generate_dynamic
    text = full_text("example_interfaces/srv/AddTwoInts_Event")
    for name in ("AddTwoInts_Event", "AddTwoInts_Request", "AddTwoInts_Response"):
        text = text.replace(name, name.replace("_", ""))
    decode = generate_dynamic("example_interfaces/srv/AddTwoIntsEvent", text)["example_interfaces/srv/AddTwoIntsEvent"]
    with open(bag, "rb") as f:
        events = [decode(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/add_two_ints/_service_event"])]
    assert [e.info.event_type for e in events] == [1, 2, 1, 2]
    assert [(e.request[0].a, e.request[0].b) for e in events[::2]] == [(2, 3), (40, 2)]
    assert [e.response[0].sum for e in events[1::2]] == [5, 42]
    assert len(events[0].info.client_gid) == 16
    assert "/events/write_split" not in got

    with open(bag, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2" and reader.get_header().library == LIBRARY
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        assert summary.statistics.channel_message_counts.get(channels["/events/write_split"].id, 0) == 0
        assert all(summary.schemas[c.schema_id].encoding == "ros2msg" and c.message_encoding == "cdr"
                   for c in channels.values())
        assert "durability: 1" in channels["/rosout"].metadata["offered_qos_profiles"]
        qos = yaml.safe_load(channels["/chatter"].metadata["offered_qos_profiles"])
        assert qos[0]["reliability"] == 1 and qos[0]["deadline"]["sec"] == 9223372036
        (meta,) = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
        info = yaml.safe_load(meta.metadata["serialized_metadata"])["rosbag2_bagfile_information"]
        assert info["storage_identifier"] == "mcap" and info["message_count"] == summary.statistics.message_count
        assert {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]} == {
            c.topic: summary.statistics.channel_message_counts.get(c.id, 0) for c in channels.values()}


def test_message_definitions_concatenate_like_rosbag2():
    text = full_text("rcl_interfaces/msg/ParameterEvent")
    assert text.startswith("# This message contains a parameter event.")
    delimiters = [line for line in text.splitlines() if line.startswith("MSG: ")]
    assert delimiters == ["MSG: builtin_interfaces/Time", "MSG: rcl_interfaces/Parameter",
                          "MSG: rcl_interfaces/ParameterValue"]
    assert "\n" + "=" * 80 + "\nMSG: builtin_interfaces/Time\n" in text
    assert full_text("std_msgs/msg/String").count("MSG:") == 0


def test_foxglove_protobuf_log_decodes(tmp_path):
    from mcap_protobuf.decoder import DecoderFactory

    log = write_foxglove_protobuf(tmp_path / "cup.mcap", rate_hz=5.0, duration_s=1.0, position=(0.1, 0.2, 0.3),
                                  velocity=(1.0, 0.0, -0.1))
    with open(log, "rb") as f:
        out = [(m.log_time, d) for _, _, m, d in make_reader(f, decoder_factories=[DecoderFactory()])
               .iter_decoded_messages(topics=["/cup/pose"])]
    assert len(out) == 5
    t, pose = out[2]
    assert t == START_NS + 2 * SEC // 5
    assert pose.timestamp.seconds * SEC + pose.timestamp.nanos == t
    assert pose.pose.position.x == pytest.approx(0.1 + 0.4) and pose.pose.position.z == pytest.approx(0.3 - 0.04)
    assert pose.pose.orientation.w == 1.0 and pose.frame_id == "camera"


def test_foxglove_json_log_decodes(tmp_path):
    log = write_foxglove_json(tmp_path / "cup.mcap", rate_hz=10.0, duration_s=0.5, position=(0.0, 0.5, 0.0),
                              orientation=(0.0, 0.0, 0.7071, 0.7071))
    with open(log, "rb") as f:
        reader = make_reader(f)
        (schema,) = reader.get_summary().schemas.values()
        assert schema.encoding == "jsonschema" and schema.name == "foxglove.PoseInFrame"
        out = [(m.log_time, json.loads(m.data), c.message_encoding) for _, c, m in reader.iter_messages()]
    assert len(out) == 5 and {enc for _, _, enc in out} == {"json"}
    t, msg, _ = out[3]
    assert msg["timestamp"]["sec"] * SEC + msg["timestamp"]["nsec"] == t == START_NS + 3 * SEC // 10
    assert msg["pose"]["position"]["x"] == pytest.approx(0.05 * 0.3) and msg["pose"]["position"]["y"] == 0.5
    assert msg["pose"]["orientation"]["z"] == 0.7071
