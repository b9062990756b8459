"""Reading ichain-log/1: round trips, logs from other programs, resampling, labels, gaps and bad logs."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import IndexType

from conftest import SEC, foreign_log
from ichain_cli.errors import LogError
from ichain_cli.logs.reader import check_log, read_episode, read_raw
from ichain_cli.logs.writer import EPOCH_NS, LogWriter, write_steps
from ichain_cli.resources import data_dir
from ichain_cli.sim.registry import make_simulator

P = SEC // 3  # about one car_game control period


def grid(k: int) -> int:
    """The k-th car_game grid time from a log starting at 0."""
    return round(k * SEC / 3)


def test_round_trip_of_a_recorded_episode(tmp_path, car):
    env = make_simulator("car_game")
    demo = env.unwrapped.demonstrations[0]
    steps = list(demo.run(env, np.random.default_rng(5), 30))
    write_steps(tmp_path / "a.mcap", car, steps, source="robot", objects=demo.objects)
    ep = read_episode(tmp_path / "a.mcap", car)
    assert ep.objects == ("hand", "joystick") and ep.has_command and ep.source == "robot"
    assert len(ep.frame) == 31 and ep.n_transitions == 30
    assert list(ep.frame.columns) == ["hand.x", "hand.y", "joystick.lr", "joystick.fb", "command.x", "command.y"]
    for row, step in zip(ep.frame.itertuples(index=False), steps):
        assert row[0] == step.obs["hand"]["x"] and row[3] == step.obs["joystick"]["fb"]
    for k, step in enumerate(steps[:-1]):
        assert ep.frame["command.x"].iloc[k] == step.command["x"]
    assert ep.frame.index[0] == EPOCH_NS
    np.testing.assert_allclose(np.diff(ep.times_s), 1 / 3, atol=1e-9)


def test_schemas_in_the_file_are_the_shipped_ones(tmp_path, water):
    with LogWriter(tmp_path / "w.mcap", water, source="sim") as log:
        log.write_state("tank", {"water": 0.5, "temp": 0.1, "dwater": 0.0}, 10)
        log.write_label("tank/cup", True, 10)
    with open(tmp_path / "w.mcap", "rb") as f:
        schemas = {s.name: s.data for s in make_reader(f).get_summary().schemas.values()}
    folder = data_dir("schemas") / "messages"
    assert schemas["ichain.state.tank"] == (folder / "water_dispenser" / "ichain.state.tank.json").read_bytes()
    assert schemas["ichain.interaction"] == (folder / "ichain.interaction.json").read_bytes()


def test_types_follow_the_spec(tmp_path, water):
    msgs = [("/ichain/state/power_button", k * SEC, {"depression": k}) for k in range(5)]
    msgs += [("/ichain/state/hand", k * SEC, {"x": 0.4, "y": 0.0, "z": 0.3, "theta": 0.0, "closed": k > 2})
             for k in range(5)]
    ep = read_episode(foreign_log(tmp_path / "t.mcap", msgs, pipeline="water_dispenser"), water)
    assert ep.frame["power_button.depression"].dtype == np.int64
    assert ep.frame["hand.closed"].dtype == bool
    assert ep.frame["hand/power_button"].dtype == bool  # labelled edge, no labels: inactive
    assert list(ep.frame["hand.closed"]) == [False, False, False, True, True]
    assert not ep.frame["hand/power_button"].any()
    assert "hand/cup" not in ep.frame  # the cup is not covered, and no label was logged


def test_higher_rate_log_resamples_last_value_at_or_before(tmp_path, car):
    # The game's own recorder: car at 30 Hz, joystick at 3 Hz, starting at 0.
    msgs = [("/ichain/state/car", round(i * SEC / 30), {"x": float(i), "y": 300.0}) for i in range(301)]
    msgs += [("/ichain/state/joystick", grid(k), {"lr": k / 100, "fb": 0.0}) for k in range(31)]
    ep = read_episode(foreign_log(tmp_path / "hi.mcap", msgs), car)
    assert ep.objects == ("joystick", "car") and not ep.has_command
    assert len(ep.frame) == 31
    # every 10th car sample is the one at a grid time
    assert list(ep.frame["car.x"]) == [float(10 * k) for k in range(31)]
    assert list(ep.frame["joystick.lr"]) == [k / 100 for k in range(31)]


def test_jitter_within_tolerance_keeps_samples_on_their_step(tmp_path, car):
    rng = np.random.default_rng(0)
    msgs = []
    for k in range(40):
        for topic, msg in (("/ichain/state/joystick", {"lr": float(k), "fb": 0.0}),
                           ("/ichain/state/car", {"x": float(k), "y": 1.0})):
            msgs.append((topic, 5 * SEC + grid(k) + int(rng.integers(-3_000_000, 3_000_000)), msg))
    ep = read_episode(foreign_log(tmp_path / "j.mcap", sorted(msgs, key=lambda m: m[1])), car)
    assert list(ep.frame["joystick.lr"]) == list(ep.frame["car.x"])
    assert list(ep.frame["car.x"])[:3] == [0.0, 1.0, 2.0]
    assert len(ep.frame) in (39, 40)
    assert np.all(np.diff(ep.frame["car.x"]) == 1.0)


def test_topics_in_any_order(tmp_path, car):
    car_msgs = [("/ichain/state/car", grid(k), {"x": 10.0 * k, "y": 5.0}) for k in range(20)]
    stick_msgs = [("/ichain/state/joystick", grid(k), {"lr": 0.1, "fb": -0.01 * k}) for k in range(20)]
    by_topic = read_episode(foreign_log(tmp_path / "a.mcap", stick_msgs + car_msgs), car)
    reversed_topics = read_episode(foreign_log(tmp_path / "b.mcap", car_msgs + stick_msgs), car)
    interleaved = read_episode(
        foreign_log(tmp_path / "c.mcap", sorted(car_msgs + stick_msgs, key=lambda m: m[1])), car)
    assert by_topic.frame.equals(reversed_topics.frame) and by_topic.frame.equals(interleaved.frame)
    assert list(by_topic.frame["car.x"]) == [10.0 * k for k in range(20)]


def test_episode_covers_only_the_common_span(tmp_path, car):
    # The car starts later and the joystick ends earlier: the grid runs where both have values.
    msgs = [("/ichain/state/joystick", grid(k), {"lr": float(k), "fb": 0.0}) for k in range(0, 20)]
    msgs += [("/ichain/state/car", grid(k), {"x": float(k), "y": 0.0}) for k in range(3, 25)]
    ep = read_episode(foreign_log(tmp_path / "s.mcap", msgs), car)
    assert list(ep.frame["car.x"]) == [float(k) for k in range(3, 20)]
    assert list(ep.frame["joystick.lr"]) == [float(k) for k in range(3, 20)]
    # the car's late start and the joystick's early end are both silences of more than two periods
    assert [(g.topic, g.start_ns, g.end_ns) for g in ep.gaps] == [
        ("/ichain/state/joystick", grid(19), grid(24)), ("/ichain/state/car", 0, grid(3))]


def test_gaps_longer_than_two_periods_are_reported(tmp_path, car):
    missing = {5, 6, 7}  # a silence of 4 periods between samples 4 and 8
    msgs = [("/ichain/state/joystick", grid(k), {"lr": float(k), "fb": 0.0}) for k in range(12) if k not in missing]
    msgs += [("/ichain/state/car", grid(k), {"x": float(k), "y": 0.0}) for k in range(12) if k != 9]
    ep = read_episode(foreign_log(tmp_path / "g.mcap", msgs), car)
    assert [(g.topic, g.start_ns, g.end_ns) for g in ep.gaps] == [("/ichain/state/joystick", grid(4), grid(8))]
    assert ep.gaps[0].seconds == pytest.approx(4 / 3)
    # sample-and-hold across the gap; a single missing sample (2 periods) is not a gap
    assert list(ep.frame["joystick.lr"])[4:9] == [4.0, 4.0, 4.0, 4.0, 8.0]
    assert list(ep.frame["car.x"])[8:11] == [8.0, 8.0, 10.0]


def _water_state_msgs(n: int) -> list:
    msgs = []
    for k in range(n):
        msgs.append(("/ichain/state/hand", k * SEC, {"x": 0.4, "y": 0.0, "z": 0.3, "theta": 0.0, "closed": False}))
        msgs.append(("/ichain/state/cup", k * SEC, {"x": 0.1, "y": 0.1, "z": 0.2, "theta": 0.0, "water": 1.0,
                                                    "temp": 0.0, "dwater": 0.0}))
    return msgs


def test_labels_sample_and_hold_with_the_timing_convention(tmp_path, water):
    labels = [("/ichain/interaction/hand/cup", 2 * SEC, {"active": True}),
              ("/ichain/interaction/hand/cup", 5 * SEC + SEC // 2, {"active": False}),  # between grid times
              ("/ichain/interaction/hand/cup", 8 * SEC, {"active": True})]
    ep = read_episode(foreign_log(tmp_path / "l.mcap", _water_state_msgs(10) + labels,
                                  pipeline="water_dispenser", source="robot"), water)
    # inactive before the first label; a label holds until the next one; one between grid times
    # counts from the next grid time on.
    assert list(ep.frame["hand/cup"]) == [False, False, True, True, True, True, False, False, True, True]
    assert ep.edges == ("hand/cup",)
    # timing convention: row t+1's label says whether the edge drove the transition t -> t+1
    transitions_driven = [k for k in range(ep.n_transitions) if ep.frame["hand/cup"].iloc[k + 1]]
    assert transitions_driven == [1, 2, 3, 4, 7, 8]


def test_a_spec_with_label_topics_off_reads_its_sidecars_alone(tmp_path, water):
    # a discovered graph's spec (ichain discover --labels): the log labels an edge it lacks, and one it has
    from ichain_cli.logs.labels import LabelFile, save_labels
    from ichain_cli.spec import Interaction
    labels = [("/ichain/interaction/dispense_button/tank", 2 * SEC, {"active": True}),
              ("/ichain/interaction/hand/cup", 2 * SEC, {"active": True})]
    log = foreign_log(tmp_path / "l.mcap", _water_state_msgs(6) + labels, pipeline="water_dispenser", source="robot")
    found = water.model_copy(update={"interactions": [Interaction.model_validate({"from": "hand", "to": "cup"})]})
    with pytest.raises(LogError, match="label for unknown edge 'dispense_button/tank'"):
        read_episode(log, found)
    sidecar_only = found.model_copy(update={"label_topics": False})
    assert not read_episode(log, sidecar_only).frame["hand/cup"].any()     # the topic's True is passed over
    save_labels(log, LabelFile(edges={"hand/cup": [(3.0, 4.0)]}))
    assert list(read_episode(log, sidecar_only).frame["hand/cup"]) == [False, False, False, True, False, False]


def test_commands_hold_until_the_next(tmp_path, car):
    msgs = [("/ichain/state/hand", grid(k), {"x": 0.0, "y": 0.0}) for k in range(6)]
    msgs += [("/ichain/command", grid(k), {"x": float(k), "y": 0.0}) for k in (0, 1, 4)]
    ep = read_episode(foreign_log(tmp_path / "c.mcap", msgs, source="robot"), car)
    assert list(ep.frame["command.x"]) == [0.0, 1.0, 1.0, 1.0, 4.0, 4.0]


# -- bad logs ------------------------------------------------------------------------------

def _error(path, p) -> str:
    with pytest.raises(LogError) as info:
        read_episode(path, p)
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    return message


def _stick(n: int = 5, t0: int = 0) -> list:
    return [("/ichain/state/joystick", t0 + grid(k), {"lr": 0.0, "fb": 0.0}) for k in range(n)]


def test_wrong_pipeline(tmp_path, water):
    msg = _error(foreign_log(tmp_path / "x.mcap", _stick()), water)
    assert "log is for pipeline 'car_game', not 'water_dispenser'" in msg


def test_unknown_object_suggests(tmp_path, car):
    path = foreign_log(tmp_path / "x.mcap", _stick() + [("/ichain/state/carr", 0, {"x": 1.0, "y": 1.0})])
    assert "/ichain/state/carr: unknown object 'carr' (did you mean 'car'?)" in _error(path, car)


def test_label_on_always_active_edge(tmp_path, car):
    path = foreign_log(tmp_path / "x.mcap", _stick() + [("/ichain/interaction/hand/joystick", 0, {"active": True})])
    assert "label on always-active edge 'hand/joystick'" in _error(path, car)


def test_missing_and_unknown_fields(tmp_path, car):
    path = foreign_log(tmp_path / "x.mcap", [("/ichain/state/joystick", 0, {"lr": 0.0})])
    assert "/ichain/state/joystick at 0 ns: missing field(s) ['fb']" in _error(path, car)
    path = foreign_log(tmp_path / "y.mcap", [("/ichain/state/joystick", 0, {"lr": 0.0, "fb": 0.0, "fbb": 1})])
    assert "unknown field 'fbb' (did you mean 'fb'?)" in _error(path, car)


def test_a_10_mb_field_name_is_neither_compared_nor_quoted_whole(tmp_path, car):
    """It made a 10 MB "one line" error (and difflib compared it with every field): now quoted to 80 characters."""
    big = "k" * (10 << 20)
    path = foreign_log(tmp_path / "x.mcap", [("/ichain/state/joystick", 0, {"lr": 0.0, "fb": 0.0, big: 1})])
    message = _error(path, car)
    assert "unknown field 'kkkk" in message and "(10,485,762 characters) (available: fb, lr)" in message
    assert len(message) < 400


def test_an_available_list_names_twenty_and_says_how_many():
    from ichain_cli.errors import did_you_mean

    names = [f"joint_{k:03d}" for k in range(500)]
    text = did_you_mean("gripper", names)
    assert text.startswith("available: joint_000, joint_001") and text.endswith(", ... (500 in all)")
    assert text.count(",") == 20 and did_you_mean("joint_0100", names) == "did you mean 'joint_100'?"
    assert did_you_mean("x" * 10**6, ["x"]) == "available: x"


def test_wrong_types_and_non_finite(tmp_path, car, water):
    path = foreign_log(tmp_path / "x.mcap", [("/ichain/state/joystick", 0, {"lr": "left", "fb": 0.0})])
    assert "lr = 'left' is not a number" in _error(path, car)
    path = foreign_log(tmp_path / "n.mcap", [("/ichain/state/joystick", 0, {"lr": float("nan"), "fb": 0.0})])
    assert "lr = nan is not finite" in _error(path, car)
    path = foreign_log(tmp_path / "b.mcap", [("/ichain/state/power_button", 0, {"depression": 2.5})],
                       pipeline="water_dispenser")
    assert "depression = 2.5 is not an integer" in _error(path, water)


def test_numbers_past_what_a_float_or_a_time_holds_and_long_values_are_one_short_line(tmp_path, car):
    path = foreign_log(tmp_path / "big.mcap", [("/ichain/state/joystick", 0, {"lr": 10**400, "fb": 0.0})])
    message = _error(path, car)
    assert "lr = 1000000000" in message and "(401 characters) is too large a number" in message and len(message) < 300
    path = foreign_log(tmp_path / "long.mcap", [("/ichain/state/joystick", 0, {"lr": "x" * 10**6, "fb": 0.0})])
    message = _error(path, car)
    assert "(1,000,002 characters) is not a number" in message and len(message) < 300
    path = foreign_log(tmp_path / "late.mcap", [("/ichain/state/joystick", 0, {"lr": 0.0, "fb": 0.0}),
                                                ("/ichain/state/joystick", 2**64 - 1, {"lr": 0.0, "fb": 0.0})])
    assert "log_time 18446744073709551615 ns is past 2^63 - 1" in _error(path, car)


def test_out_of_range_is_a_validation_problem_only(tmp_path, car):
    path = foreign_log(tmp_path / "r.mcap", [("/ichain/state/joystick", grid(k), {"lr": 1.5, "fb": 0.0})
                                             for k in range(3)])
    problems = check_log(read_raw(path), car)
    assert problems and all(not q.fatal for q in problems)
    assert "lr = 1.5 is outside its range [-1, 1]" in problems[0].what
    assert read_episode(path, car).frame["joystick.lr"].iloc[0] == 1.5


def test_times_must_increase_within_a_topic(tmp_path, car):
    msgs = [("/ichain/state/joystick", t, {"lr": 0.0, "fb": 0.0}) for t in (0, P, P, 3 * P)]
    assert "log_time does not increase" in _error(foreign_log(tmp_path / "x.mcap", msgs), car)


def test_wrong_schema_name_and_missing_metadata(tmp_path, car):
    path = foreign_log(tmp_path / "x.mcap", _stick(), schema_names={"/ichain/state/joystick": "Joystick"})
    assert "schema is 'Joystick', expected 'ichain.state.joystick'" in _error(path, car)
    path = foreign_log(tmp_path / "m.mcap", _stick(), metadata={})
    assert "metadata format is None" in _error(path, car)


def test_not_an_mcap_and_empty(tmp_path, car):
    (tmp_path / "empty.mcap").write_bytes(b"")
    assert "empty file" in _error(tmp_path / "empty.mcap", car)
    (tmp_path / "text.mcap").write_text("hello, this is not a log at all")
    assert "not an MCAP file" in _error(tmp_path / "text.mcap", car)
    assert "no such file" in str(pytest.raises(LogError, read_raw, tmp_path / "none.mcap").value) \
        or "cannot open" in str(pytest.raises(LogError, read_raw, tmp_path / "none.mcap").value)


def test_truncated_and_damaged(tmp_path, car):
    good = foreign_log(tmp_path / "good.mcap", _stick(400), chunk_size=2048)
    data = good.read_bytes()
    (tmp_path / "trunc.mcap").write_bytes(data[: len(data) // 2])
    assert "truncated or unfinished" in _error(tmp_path / "trunc.mcap", car)
    # flip a byte inside the first chunk's compressed records: the CRC check must catch it
    damaged = bytearray(data)
    damaged[200] ^= 0xFF
    (tmp_path / "dmg.mcap").write_bytes(bytes(damaged))
    msg = _error(tmp_path / "dmg.mcap", car)
    assert "damaged chunk" in msg


def _many_chunks(tmp_path, n=300):
    """A car-game log of n joystick and car messages, written by the mcap library in ~1 KiB chunks."""
    msgs = []
    for k in range(n):
        msgs.append(("/ichain/state/joystick", grid(k), {"lr": 0.1, "fb": 0.0}))
        msgs.append(("/ichain/state/car", grid(k), {"x": 400.0 + k, "y": 300.0}))
    return foreign_log(tmp_path / "many.mcap", msgs, chunk_size=1024), 2 * n


def test_recover_reads_past_a_damaged_chunk_and_up_to_a_missing_footer(tmp_path, car):
    """Issue #8: a log with one damaged chunk, or cut short before its footer, is refused with one line;
    with recover, what can be read is kept and the report says how much was lost."""
    path, total = _many_chunks(tmp_path)
    with open(path, "rb") as f:
        indexes = make_reader(f).get_summary().chunk_indexes
    assert len(indexes) > 5
    data = bytearray(path.read_bytes())
    hit = indexes[len(indexes) // 2]
    for i in range(hit.chunk_start_offset + hit.chunk_length // 2, hit.chunk_start_offset + hit.chunk_length // 2 + 20):
        data[i] ^= 0xFF
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    with pytest.raises(LogError, match="damaged chunk"):
        read_raw(damaged)
    raw = read_raw(damaged, recover=True)
    kept = sum(t.count for t in raw.topics.values())
    assert raw.recovery.kept == kept and raw.recovery.lost == total - kept and 0 < raw.recovery.lost < total / 4
    assert read_episode(damaged, car, recover=True).n_transitions > 100  # and it still resamples

    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: indexes[3].chunk_start_offset + 10])  # inside the fourth chunk
    with pytest.raises(LogError, match="no valid footer|ends early"):
        read_raw(cut)
    raw = read_raw(cut, recover=True)
    assert raw.recovery.lost is None and raw.metadata is not None
    assert sum(t.count for t in raw.topics.values()) == raw.recovery.kept > 0  # the first three chunks
    with pytest.raises(LogError, match="bad magic"):  # not an MCAP at all: nothing to recover
        bad = tmp_path / "text.mcap"
        bad.write_text("not a log\n" * 10)
        read_raw(bad, recover=True)


def test_recover_on_the_command_line(tmp_path):
    from typer.testing import CliRunner

    from ichain_cli.cli import app

    path, _ = _many_chunks(tmp_path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: len(path.read_bytes()) * 2 // 3])
    runner = CliRunner()
    refused = runner.invoke(app, ["logs", "info", str(cut)])
    assert refused.exit_code == 2 and refused.stderr.count("\n") == 1 and "Traceback" not in refused.output
    info = runner.invoke(app, ["logs", "info", str(cut), "--recover"])
    assert info.exit_code == 0 and "recovered" in info.output
    validated = runner.invoke(app, ["logs", "validate", "car_game", str(cut), "--recover", "--json"])
    assert validated.exit_code == 2  # damaged, even if readable
    import json

    assert json.loads(validated.stdout)["logs"][0]["problems"][0]["what"].startswith("recovered ")


# -- files mcap reads wrongly without a word: ichain says what is wrong ---------------------------

def _json_log(path, *, reuse_id: bool = False, **writer_options):
    """A two-topic JSON log written with the mcap library; `reuse_id` gives the second channel the first's id
    (the writer's channel table is emptied between the two registrations), as a buggy recorder might."""
    import json

    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f, **writer_options)
        w.start(profile="", library="a recorder with a bug")
        sid = w.register_schema("thing", "jsonschema", b'{"type": "object"}')
        first = w.register_channel("/first_topic", "json", sid)
        for t in range(5):
            w.add_message(first, log_time=EPOCH_NS + t, publish_time=EPOCH_NS + t, data=json.dumps({"x": t}).encode())
        if reuse_id:
            w._Writer__channels.clear()          # noqa: SLF001 -- the bug under test
        second = w.register_channel("/other_topic", "json", sid)
        for t in range(5, 10):
            w.add_message(second, log_time=EPOCH_NS + t, publish_time=EPOCH_NS + t, data=json.dumps({"x": t}).encode())
        w.finish()
    return path


NO_SUMMARY = {"index_types": IndexType.NONE, "repeat_channels": False, "repeat_schemas": False, "use_statistics": False,
              "use_summary_offsets": False}


@pytest.mark.parametrize("options", [{}, {"use_chunking": False}, NO_SUMMARY], ids=["chunked", "unchunked", "no summary"])
def test_two_channels_with_one_id_are_refused_not_merged(tmp_path, options):
    good = read_raw(_json_log(tmp_path / "good.mcap", **options), decode=["/first_topic", "/other_topic"])
    assert good.topics["/first_topic"].count == 5 and good.topics["/other_topic"].count == 5
    with pytest.raises(LogError) as err:
        read_raw(_json_log(tmp_path / "bad.mcap", reuse_id=True, **options), decode=["/first_topic", "/other_topic"])
    text = str(err.value)
    assert "bad.mcap: two channels with id 1: " in text and "'/first_topic'" in text and "'/other_topic'" in text
    assert "reused a channel id" in text


@pytest.mark.parametrize("options", [{}, NO_SUMMARY], ids=["with index", "no summary"])
def test_an_unknown_chunk_compression_is_named_not_called_a_crc_failure(tmp_path, options):
    path = _json_log(tmp_path / "a.mcap", **options)
    path.write_bytes(path.read_bytes().replace(b"zstd", b"brot"))   # same length: only the name changes
    with pytest.raises(LogError) as err:
        read_raw(path)
    text = str(err.value)
    assert "is compressed with 'brot', which ichain cannot decompress" in text and "crc" not in text.lower()
