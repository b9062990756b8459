"""Logs from other software on the command line: ROS 2 bags listed, mapped, learned from; sidecar labels."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from ichain_cli.cli import app
from ichain_cli.learn.segment import segment
from ichain_cli.logs.reader import iter_episodes
from ichain_cli.resources import data_dir
from ichain_cli.spec import load_pipeline

pytest.importorskip("mcap_ros2")
from fixtures import ros2_real  # noqa: E402  (after the skip: it imports mcap_ros2)

pytestmark = pytest.mark.slow   # learns stores and runs tasks end to end

runner = CliRunner()
BAGS = data_dir("sample_logs") / "water_dispenser_ros2"
NATIVE = data_dir("sample_logs") / "water_dispenser"


def run(*args: object):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture
def talker(tmp_path) -> Path:
    return ros2_real.write_talker_bag(tmp_path / "talker.mcap")


def test_logs_info_lists_a_ros2_talker_bag(talker):
    result = run("logs", "info", talker, "--json")
    assert result.exit_code == 0, result.output
    log = json.loads(result.stdout)["logs"][0]
    types = {t["topic"]: (t["schema"], t["encoding"], t["messages"]) for t in log["topics"]}
    assert types["/chatter"] == ("std_msgs/msg/String", "cdr", 3)
    assert types["/rosout"][0] == "rcl_interfaces/msg/Log"
    assert types["/parameter_events"][0] == "rcl_interfaces/msg/ParameterEvent"
    assert types["/add_two_ints/_service_event"][0] == "example_interfaces/srv/AddTwoInts_Event"
    assert types["/events/write_split"][2] == 0   # a channel without messages is listed too
    assert log["profile"] == "ros2" and log["format"] is None
    human = run("logs", "info", talker)
    assert human.exit_code == 0 and "not ichain-log/1: profile ros2" in human.stdout


def test_logs_info_with_a_pipeline_says_which_variables_a_log_has(talker):
    result = run("logs", "info", BAGS / "carry_cup-000.mcap", talker, "-p", "water_dispenser_ros2", "--json")
    assert result.exit_code == 0, result.output
    bag, other = json.loads(result.stdout)["logs"]
    assert all(v["found"] for v in bag["variables"]) and len(bag["variables"]) == 22
    closed = next(v for v in bag["variables"] if v["variable"] == "hand.closed")
    assert closed["field"] == "position[name=finger_joint]" and closed["max"] == pytest.approx(0.04)
    assert not any(v["found"] for v in other["variables"])
    assert {v["problem"] for v in other["variables"]} == {"topic not in this log"}


def _mapped_onto_talker(tmp_path: Path, topic: str, field: str) -> Path:
    spec = {"name": "chatty", "rate_hz": 1, "robot": "hand",
            "objects": {"hand": {"variables": {"x": {"range": [-1, 1]}}}},
            "command": {"x": {"range": [-1, 1]}},
            "sources": {"hand": {"x": {"topic": topic, "field": field}}}}
    path = tmp_path / "chatty.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


@pytest.mark.parametrize("topic,field,message", [
    ("/chatter", "pose.x", "/chatter at .* ns: field 'pose.x' of std_msgs/msg/String: no field 'pose' .available: data."),
    ("/chatter", "data", "field 'data' of std_msgs/msg/String: is str, not a number"),
    ("/rosout", "levl", "field 'levl' of rcl_interfaces/msg/Log: no field 'levl' .did you mean 'level'"),
    ("/add_two_ints/_service_event", "request.a", "/add_two_ints/_service_event: cannot parse its ROS 2 CDR schema"),
])
def test_mapping_a_field_a_real_bag_lacks_is_one_line_naming_topic_and_field(tmp_path, talker, topic, field, message):
    pipeline = _mapped_onto_talker(tmp_path, topic, field)
    result = run("learn", pipeline, talker, "--store", tmp_path / "store")
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.output
    assert lines[0].startswith(f"error: {talker}")
    import re
    assert re.search(message, lines[0]), lines[0]
    assert not (tmp_path / "store" / "manifest.json").exists()


def test_ros2_bags_give_the_training_data_and_models_of_the_native_logs(tmp_path):
    ros, native = load_pipeline("water_dispenser_ros2"), load_pipeline("water_dispenser")
    a, b = segment(ros, iter_episodes([BAGS], ros)), segment(native, iter_episodes([NATIVE], native))
    assert sorted(a.edges) == sorted(b.edges)
    for name in b.edges:
        for kind in ("forward", "inverse", "activation", "deactivation"):
            x, y = getattr(a.edges[name], kind), getattr(b.edges[name], kind)
            if y is None:
                assert x is None
                continue
            assert x.n == y.n, (name, kind)
            # episodes are taken in the order of their contents' digest, which the last bits of a float move
            rows_a, rows_b = (np.hstack([t.x, t.y]).round(9) for t in (x, y))
            np.testing.assert_allclose(rows_a[np.lexsort(rows_a.T)], rows_b[np.lexsort(rows_b.T)], atol=1e-9,
                                       err_msg=f"{name} {kind}")


# -- ichain label --------------------------------------------------------------------------

def test_label_appends_merges_shows_and_clears_sidecar_intervals(tmp_path):
    log = tmp_path / "c.mcap"
    shutil.copy(NATIVE / "carry_cup-000.mcap", log)
    # --replace: the edge's labels are this interval alone (without it, the label topic's are kept too:
    # tests/cli/test_label_cli.py)
    assert run("label", log, "--edge", "hand/cup", "--on", 3.2, "--off", 7.9, "--replace").exit_code == 0
    result = run("label", log, "-e", "hand/cup", "--on", 7, "--off", 9, "--json")
    assert json.loads(result.stdout)["edges"] == {"hand/cup": [[3.2, 9.0]]}
    sidecar = yaml.safe_load((tmp_path / "c.labels.yaml").read_text())
    assert sidecar == {"format": "ichain-labels/1", "time": "relative", "edges": {"hand/cup": [[3.2, 9.0]]}}
    shown = json.loads(run("label", log, "--json").stdout)["logs"][0]
    assert shown["edges"]["hand/cup"] == [[3.2, 9.0]] and shown["origin"]["hand/cup"] == "sidecar"
    assert shown["origin"]["tank/cup"] == "topic"
    ep = next(iter_episodes([log], load_pipeline("water_dispenser")))   # the sidecar wins over the label topic
    t = ep.times_s + (ep.frame.index[0] - shown_start(log)) / 1e9
    assert list(ep.frame["hand/cup"]) == list((t >= 3.2) & (t < 9.0))
    assert run("label", log, "-e", "hand/cup", "--clear").exit_code == 0
    assert "hand/cup" not in yaml.safe_load((tmp_path / "c.labels.yaml").read_text())["edges"]


def shown_start(log: Path) -> int:
    from ichain_cli.logs.reader import read_raw
    return read_raw(log).span_ns()[0]


@pytest.mark.parametrize("args,message", [
    (["--edge", "hand/cupp", "--on", "1", "--off", "2"],
     "is not a labelled edge of water_dispenser (did you mean 'hand/cup'?)"),
    (["--edge", "hand/joystick", "--on", "1", "--off", "2"], "is not a labelled edge"),
    (["--edge", "hand/cup", "--on", "1"], "give --on and --off together"),
    (["--edge", "hand/cup", "--on", "3", "--off", "2"], "need 0 <= on < off"),
    (["--accept"], "--accept keeps what --suggest proposes"),
])
def test_label_usage_errors_are_one_line(tmp_path, args, message):
    log = tmp_path / "c.mcap"
    shutil.copy(NATIVE / "carry_cup-000.mcap", log)
    result = run("label", log, *args)
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert len(result.stderr.strip().splitlines()) == 1 and message in result.stderr, result.stderr
    assert not (tmp_path / "c.labels.yaml").exists()


def test_label_suggest_recovers_the_hand_labels_of_the_sample_logs():
    """The issue's bar: IoU >= 0.9 with the true intervals for hand/cup, cup/tank and tank/cup."""
    result = run("label", NATIVE, "--suggest", "--json")
    assert result.exit_code == 0, result.output
    pooled = json.loads(result.stdout)["pooled_iou_with_labels"]
    for edge in ("hand/cup", "cup/tank", "tank/cup"):
        assert pooled[edge] >= 0.9, (edge, pooled)


def test_accepted_suggestions_label_a_bag_that_had_none(tmp_path):
    bags = tmp_path / "bags"
    bags.mkdir()
    for name in ("pour_into_tank-000", "press_dispense-000"):
        shutil.copy(BAGS / f"{name}.mcap", bags)
    p = load_pipeline("water_dispenser_ros2")
    assert not any(ep.frame[list(ep.edges)].to_numpy().any() for ep in iter_episodes([bags], p))
    result = run("label", bags, "--suggest", "--accept", "--json")
    assert result.exit_code == 0, result.output
    proposed = {Path(entry["path"]).stem: entry["edges"] for entry in json.loads(result.stdout)["logs"]}
    for ep in iter_episodes([bags], p):
        start = shown_start(ep.path)
        t = ep.times_s + (ep.frame.index[0] - start) / 1e9
        for edge, entry in proposed[ep.path.stem].items():
            want = np.zeros(t.size, dtype=bool)
            for a, b in entry["intervals"]:
                want |= (t >= a - 1e-6) & (t < b - 1e-6)
            assert list(ep.frame[edge]) == list(want), edge
    assert proposed["pour_into_tank-000"]["cup/tank"]["intervals"]


def test_a_bag_whose_schemas_are_empty_is_listed_and_mapping_it_says_why_it_cannot_decode(tmp_path):
    """Early rosbag2 MCAP plugins wrote channels with an empty ros2msg schema, or none (schema id 0)."""
    from mcap.writer import Writer
    path = tmp_path / "old.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="rosbag2_storage_mcap 0.3")
        empty = w.register_schema("std_msgs/msg/String", "ros2msg", b"")
        for topic, schema in (("/topic", empty), ("/rosout", 0)):
            channel = w.register_channel(topic, "cdr", schema)
            for k in range(3):
                w.add_message(channel, log_time=10**9 * k, publish_time=10**9 * k, data=b"\0\1\0\0\0\0\0\0")
        w.finish()
    info = run("logs", "info", path, "--json")
    assert info.exit_code == 0, info.output
    assert {t["topic"]: t["messages"] for t in json.loads(info.stdout)["logs"][0]["topics"]} == {"/topic": 3, "/rosout": 3}
    for topic, message in (("/topic", "its ROS 2 CDR schema 'std_msgs/msg/String' is empty"),
                           ("/rosout", "ROS 2 CDR messages need a schema of the matching encoding, found None")):
        result = run("learn", _mapped_onto_talker(tmp_path, topic, "data"), path, "--store", tmp_path / "s")
        assert result.exit_code == 2 and "Traceback" not in result.output
        assert message in result.stderr and topic in result.stderr, result.stderr


def test_a_bag_of_a_built_in_domain_needs_no_pipeline_argument(tmp_path, talker):
    saved = run("inspect", BAGS / "carry_cup-000.mcap", "--save", tmp_path / "bag.rrd")
    assert saved.exit_code == 0, saved.output
    assert (tmp_path / "bag.rrd").stat().st_size > 0
    unknown = run("inspect", talker, "--save", tmp_path / "t.rrd")
    assert unknown.exit_code == 2
    assert "its topics match no built-in sources: mapping (hint: give one with --pipeline)" in unknown.stderr


REAL_BAG_DIR = Path(__file__).parent.parent / "fixtures" / "real_bags"
REAL_BAGS = sorted(REAL_BAG_DIR.rglob("*.mcap"))


def test_the_real_bags_are_here():
    """rosbag2's own test bags (tests/fixtures/real_bags/README.md): the tests below must not pass vacuously."""
    assert len(REAL_BAGS) == 6 and (REAL_BAG_DIR / "LICENSE").read_text().lstrip().startswith("Apache License")


@pytest.mark.parametrize("bag", REAL_BAGS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_real_bags_from_other_projects_are_listed_and_a_missing_field_is_one_line(tmp_path, bag):
    info = run("logs", "info", bag, "--json")
    assert info.exit_code == 0, info.output
    topics = json.loads(info.stdout)["logs"][0]["topics"]
    assert topics and all(t["schema"] for t in topics)
    first = next(t["topic"] for t in topics if t["messages"])
    result = run("learn", _mapped_onto_talker(tmp_path, first, "no_such_field"), bag, "--store", tmp_path / "s")
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert len(result.stderr.strip().splitlines()) == 1 and first in result.stderr


def test_a_chain_has_nothing_to_label():
    log = data_dir("sample_logs") / "car_game" / "self_play-000.mcap"
    result = run("label", log, "--suggest")
    assert result.exit_code == 0 and "car_game has no labelled edges" in result.stderr
    assert json.loads(run("label", log, "--suggest", "--json").stdout)["logs"] == []


def test_models_learned_from_ros2_bags_make_hot_water_and_the_run_is_learnable(tmp_path):
    """The whole loop on another program's logs: learn from the bags, run the task in the simulator of the
    same domain (its pipeline has another name), record the run, and read it back with the same pipeline."""
    store, run_log = tmp_path / "store", tmp_path / "run.mcap"
    learned = run("learn", "water_dispenser_ros2", "--store", store, "--json")
    assert learned.exit_code == 0, learned.output
    assert {(e["from"], e["to"]) for e in json.loads(learned.stdout)["edges"]} >= {("hand", "cup"), ("tank", "cup")}
    # seed 5: the cup is let go of under the spout with a little cold water left in it, and heats as the
    # hot water runs in, from a cup and a tank in states no demonstration of dispensing began in
    done = run("execute", "water_dispenser_ros2", "--task", "hot_water", "--store", store, "--seed", 5,
               "--record", run_log, "--rerun", "none", "--json")
    assert done.exit_code == 0, done.output
    assert json.loads(done.stdout)["success"] is True
    ep = next(iter_episodes([run_log], load_pipeline("water_dispenser_ros2")))   # ichain-log/1: read natively
    assert ep.objects == ("hand", "cup", "power_button", "dispense_button", "tank") and ep.n_transitions > 100
    assert ep.frame["cup.temp"].iloc[-1] >= 0.9


def test_a_renamed_spec_of_the_same_domain_is_served_by_its_simulator():
    ros, native = load_pipeline("water_dispenser_ros2"), load_pipeline("water_dispenser")
    assert ros.same_domain(native) and not ros.same_domain(load_pipeline("microwave"))
    check = run("sim", "check", "ichain/WaterDispenser-v0", "--pipeline", "water_dispenser_ros2")
    assert check.exit_code == 0, check.output
    wrong = run("sim", "check", "ichain/WaterDispenser-v0", "--pipeline", "car_game")
    assert wrong.exit_code == 2 and "simulator is for pipeline 'water_dispenser' but the spec is 'car_game'" in wrong.stderr


@pytest.mark.parametrize("bag", [b for b in REAL_BAGS if (b.parent / "metadata.yaml").exists()],
                         ids=lambda p: p.parent.name)
def test_logs_info_gives_what_rosbag2s_metadata_says(bag):
    """Each topic, its type and its message count as rosbag2 wrote them in the bag's metadata.yaml."""
    meta = yaml.safe_load((bag.parent / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    want = {t["topic_metadata"]["name"]: (t["topic_metadata"]["type"], t["message_count"])
            for t in meta["topics_with_message_count"]}
    info = run("logs", "info", bag, "--json")
    assert info.exit_code == 0, info.output
    got = json.loads(info.stdout)["logs"][0]
    topics = {t["topic"]: (t["schema"], t["messages"]) for t in got["topics"]}
    assert {name: topics.get(name) for name in want} == want
    assert got["messages"] == meta["message_count"]
    assert got["start_ns"] == meta["starting_time"]["nanoseconds_since_epoch"]


def test_a_sources_mapping_reads_the_numbers_a_real_bag_holds(tmp_path):
    """cdr_test (test_msgs BasicTypes and Arrays, written by rosbag2): scalar fields, array elements and a
    field of a nested message, each read as the bag holds it (the values rosbag2's test wrote: 123, the
    defaults' 3.1415, -3.1415, -32768, 2147483647 and 1.125)."""
    bag = REAL_BAG_DIR / "cdr_test" / "cdr_test_0.mcap"
    fields = {"i32": ("/test_topic", "int32_value", "int", [0, 1000]),
              "pi": ("/array_topic", "float64_values_default[0]", "float", [-4, 4]),
              "minus_pi": ("/array_topic", "float64_values_default[2]", "float", [-4, 4]),
              "i16_min": ("/array_topic", "int16_values_default[2]", "int", [-40000, 40000]),
              "i32_max": ("/array_topic", "int32_values_default[1]", "int", [0, 2**32]),
              "nested": ("/array_topic", "defaults_values[1].float32_value", "float", [0, 2])}
    spec = {"name": "cdr_probe", "rate_hz": 40, "robot": "probe",
            "objects": {"probe": {"variables": {k: {"type": t, "range": r} for k, (_, _, t, r) in fields.items()}}},
            "command": {"i32": {"range": [0, 1000]}},
            "sources": {"probe": {k: {"topic": topic, "field": f} for k, (topic, f, _, _) in fields.items()}}}
    path = tmp_path / "cdr_probe.yaml"
    path.write_text(yaml.safe_dump(spec))
    from mcap_ros2.reader import read_ros2_messages
    held = {}                                   # what the bag holds, decoded by mcap_ros2 alone
    for m in read_ros2_messages(str(bag)):
        if m.channel.topic == "/test_topic":
            held["i32"] = m.ros_msg.int32_value
        else:
            d = m.ros_msg
            held.update(pi=d.float64_values_default[0], minus_pi=d.float64_values_default[2],
                        i16_min=d.int16_values_default[2], i32_max=d.int32_values_default[1],
                        nested=d.defaults_values[1].float32_value)
    assert held == {"i32": 123, "pi": 3.1415, "minus_pi": -3.1415, "i16_min": -32768, "i32_max": 2147483647,
                    "nested": 1.125}
    ep = next(iter_episodes([bag], load_pipeline(path)))
    assert len(ep.frame) >= 3
    for name, value in held.items():
        assert (ep.frame[f"probe.{name}"] == value).all(), (name, ep.frame[f"probe.{name}"].tolist())
    checked = run("logs", "validate", path, bag, "--json")
    assert json.loads(checked.stdout)["logs"][0]["problems"] == []
